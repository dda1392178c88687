"""Report of a study from finished cells (written by the stand-in cell): tables in the paper's
layout with named tests, Figure 12 normalisation, figure files."""

import math

from ablate_fakes import fake_cell

from qsne_jax.ablate.report import polar_scores, write_report
from qsne_jax.ablate.runner import run_study
from qsne_jax.ablate.spec import load_spec

SPEC = """
[study]
name = "rep"
seeds = "0-2"
trials = 6
worlds = ["lab", "indoor"]
baseline = "none"
[study.eval_worlds]
indoor = ["office"]
[variants.none]
agent.encoder = "none"
[variants.good]
agent.encoder = "mlp"
"""


def test_report_files_tables_and_polar_normalisation(tmp_path):
    p = tmp_path / "ablate_rep.toml"
    p.write_text(SPEC)
    spec = load_spec(p)
    out = tmp_path / "out"
    run_study(spec, out, cell_fn=fake_cell, log=lambda s: None)
    for name in ("trials.csv", "summary.json", "table.md", "polar.png", "curves_lab.png", "curves_indoor.png"):
        assert (out / name).stat().st_size > 0, name
    table = (out / "table.md").read_text()
    assert "| Environment | Variant | Success Rate (%) | Path Length (m) | Time to Goal (s) | Collisions/Trial |" in table
    # "good" succeeds on trials 0, 2, 4 of 6 for each of 3 seeds: 50 %; std over 18 0/1 values
    std = math.sqrt(18 * 0.25 / 17) * 100  # sum of squared deviations 18 * 0.5^2, n - 1 = 17
    assert f"| lab | good | 50 ± {std:.0f} |" in table
    assert "| office (trained on indoor) | good |" in table
    assert "| lab | good | success | McNemar exact |" in table and "| lab | good | success | paired t |" in table
    assert "| lab | good | path_length_m | Wilcoxon signed-rank |" in table
    assert "Seeds × trials" in table and "| 3 × 6 |" in table
    # both columns on the same trials: "good" collides alone on trial 3 of each seed (3 of 18),
    # never with the shield, which replaced a quarter of its commands
    from qsne_jax.evaluate.stats import wilson

    w = lambda k, n: f"{100 * wilson(k, n)['rate']:.1f} [{100 * wilson(k, n)['low']:.1f}, {100 * wilson(k, n)['high']:.1f}]"
    assert f"| lab | good | {w(9, 18)} | {w(3, 18)} | {w(9, 18)} | {w(0, 18)} | 25.0 % |" in table
    import json

    summ = json.loads((out / "summary.json").read_text())
    # McNemar: "good" wins 9 of 18 pairs, never loses: p = 2 / 2^9
    t = next(t for t in summ["tests"] if t["env"] == "lab" and t["metric"] == "success" and t["test"] == "McNemar exact")
    assert t["n_pairs"] == 18 and t["n_seeds"] == 3 and abs(t["p"] - 2 / 2**9) < 1e-12
    # seeds as clusters: "good" - "none" per trial is 1, 0, 1, 0, 1, 0 in every seed (success) and
    # -1 on trial 0 alone (collided: "none" collides on 0 and 3, "good" on 3)
    seed = {(t["env"], t["metric"]): t for t in summ["seed_tests"]}
    assert len(seed) == 6 and {t["test"] for t in seed.values()} == {"seed-cluster bootstrap"}
    s, c = seed[("lab", "success")], seed[("lab", "collided")]
    assert abs(s["diff"] - 0.5) < 1e-12 and abs(c["diff"] + 1 / 6) < 1e-12 and s["n_seeds"] == 3 and s["n_trials"] == 6
    # a draw at or below 0 needs all 18 drawn trials odd, (1/2)^18: 0.04 such draws expected in
    # 10,000 (the fixed bootstrap seed happens to draw one: p = 2 / 10,000)
    assert s["p"] <= 2 / 10_000
    # a draw at or above 0 draws no trial 0 in any seed: (5/6)^18 = 0.038 of the draws, two-sided
    assert abs(c["p"] - 2 * (5 / 6) ** 18) < 0.01
    assert abs(s["mdd"] / s["se"] - (1.959964 + 0.841621)) < 1e-5
    # the baseline's spread: "none" never succeeds (no spread), and collides on 2 of 6 trials in
    # every seed: the mean of 18 trial draws has se sqrt((1/3)(2/3) / 18)
    assert s["mdd_baseline"] == 0.0 and "| 3 × 6 |" in table and "n/a (baseline without spread)" in table
    assert abs(c["mdd_baseline"] - (1.959964 + 0.841621) * math.sqrt(2) * math.sqrt(2 / 9 / 18)) < 0.03
    # Holm over the table's six tests, by hand: the i-th smallest p times (6 - i), made non-decreasing
    ps = sorted(t["p"] for t in seed.values())
    holm, run = [], 0.0
    for i, p_ in enumerate(ps):
        run = max(run, min(1.0, p_ * (6 - i)))
        holm.append(run)
    assert sorted(t["p_holm"] for t in seed.values()) == holm
    assert "| lab | good | success | +50.0 [" in table and "## Against `none`, seeds as clusters" in table
    sc = polar_scores(summ)
    # success: v / max; "none" never succeeds, so it has no path length or time (drawn at 0);
    # collisions (lower is better, (max - v) / (max - min)): "none" 2/6 = the worst, "good" 1/6 = the best;
    # "good" has the same path length and time everywhere (all equal -> 1)
    for env in ("lab", "indoor", "office (trained on indoor)"):
        assert sc[env]["none"] == [0.0, 0.0, 0.0, 0.0]
        assert sc[env]["good"] == [1.0, 1.0, 1.0, 1.0]


def test_a_split_study_pools_a_variants_cells_as_one_row(tmp_path):
    """seeds_per_cell = 1: three cells per variant and world, reported as the unsplit study is
    (the same rows, tests and seed counts), their training rows merged; a run of the first seed
    alone (a smaller budget) leaves cells the full run skips."""
    split = SPEC.replace('seeds = "0-2"', 'seeds = "0-2"\nseeds_per_cell = 1') + '[budgets.one]\nseeds = [0]\n'
    p = tmp_path / "ablate_rep.toml"
    p.write_text(split)
    out = tmp_path / "out"
    run_study(load_spec(p, budget="one"), out, cell_fn=fake_cell, log=lambda s: None)
    assert len((out / "calls.log").read_text().split()) == 4  # 2 variants x 2 worlds, seed 0
    spec = load_spec(p)
    write_report(spec, out)  # the full study's report with seed 0 alone: seeds 1 and 2 listed as missing
    part = (out / "table.md").read_text()
    assert "| lab | good | 50 ± " in part and "| 1 × 6 |" in part and "| 3 × 6 |" not in part
    for seed in (1, 2):
        line = next(x for x in part.splitlines() if x.startswith(f"- not finished, seeds [{seed}]: "))
        assert line.count("`") == 8  # its 4 cells
    run_study(spec, out, cell_fn=fake_cell, log=lambda s: None)
    calls = (out / "calls.log").read_text().split()
    assert len(calls) == 12 and len(set(calls)) == 12  # seed 0's cells were not trained again
    table = (out / "table.md").read_text()
    std = math.sqrt(18 * 0.25 / 17) * 100
    assert f"| lab | good | 50 ± {std:.0f} |" in table and "| 3 × 6 |" in table
    # one training row per variant and world: 3 seeds reaching the threshold, 3 x 1 s of training
    rows = [line for line in table.splitlines() if line.startswith("| good | lab |")]
    assert len(rows) == 1 and "| 96 (3/3) |" in rows[0] and "| 0.1 |" in rows[0]
    assert "Seeds per cell: 1 (a variant's 3 cells pooled; train time summed)" in table
    # per seed: "good" succeeds on trials 0, 2, 4 of 6 and collides on trial 3; "none" collides on 0 and 3
    assert "| lab | good | 0, 1, 2 | 50 / 50 / 50 | 17 / 17 / 17 |" in table
    assert "| lab | none | 0, 1, 2 | 0 / 0 / 0 | 33 / 33 / 33 |" in table
    import json

    summ = json.loads((out / "summary.json").read_text())
    t = next(t for t in summ["tests"] if t["env"] == "lab" and t["metric"] == "success" and t["test"] == "McNemar exact")
    assert t["n_pairs"] == 18 and t["n_seeds"] == 3 and abs(t["p"] - 2 / 2**9) < 1e-12
    assert not summ["missing"]


def _rows(variant: str, outcome, seeds=range(3), trials=range(12), world="lab") -> list[dict]:
    """Trial rows of ``variant``: ``outcome(seed, trial)`` -> (success, collided)."""
    out = []
    for s in seeds:
        for t in trials:
            ok, hit = outcome(s, t)
            out.append(dict(variant=variant, world=world, env=world, seed=s, trial=t, success=ok, collisions=int(hit)))
    return out


def test_claim_verdicts_by_hand():
    from pathlib import Path

    from qsne_jax.ablate.report import claim_verdicts, format_table
    from qsne_jax.ablate.spec import spec_from_dict

    claims = {
        "sure": dict(text="A beats B", variant="a", than="b", metric="success", paper_points=100),
        "too_small": dict(text="A beats B by less", variant="a", than="b", metric="success", paper_points=50),
        "wrong_way": dict(text="B collides less", variant="b", than="a", metric="collided"),
        "ceiling": dict(text="C beats D", variant="c", than="d", metric="success", paper_points=15),
        "too_big": dict(text="E beats F by 40", variant="e", than="f", metric="success", paper_points=40),
        "unsized": dict(text="E beats F", variant="e", than="f", metric="success"),
        "pending": dict(text="G beats A", variant="g", than="a", metric="success"),
    }
    enc = {"a": "none", "b": "mlp", "c": "pqc", "d": "fourier", "e": "none", "f": "mlp", "g": "pqc"}
    raw = {"study": {"name": "claims", "seeds": "0-2", "trials": 12, "worlds": ["lab"], "baseline": "a"},
           "variants": {v: {"agent": {"encoder": e}} for v, e in enc.items()}, "claims": claims}
    spec = spec_from_dict(raw, Path("ablate_claims.toml"))
    g = {("lab", v): rs for v, rs in {
        "a": _rows("a", lambda s, t: (True, False)),
        "b": _rows("b", lambda s, t: (False, True)),
        # D fails one trial of 36 (97.2 %): 2.8 points of room for the paper's +15; C is the same
        "c": _rows("c", lambda s, t: (not (s == 0 and t == 0), False)),
        "d": _rows("d", lambda s, t: (not (s == 0 and t == 0), False)),
        # E and F each succeed on half the trials, on different halves: the difference is 0
        # with an interval of about +-23 points (12 trials x 3 alike seeds)
        "e": _rows("e", lambda s, t: (t % 2 == 0, False)),
        "f": _rows("f", lambda s, t: (t % 4 < 2, False)),
    }.items()}
    v = {r["claim"]: r for r in claim_verdicts(spec, ["lab"], g)}
    # A - B is +100 points in every bootstrap draw: p = 1 / 10001, x 6 tests by Holm at most
    assert v["sure"]["ci_points"] == [100.0, 100.0] and v["sure"]["p_holm"] <= 6 / 10_001
    assert v["sure"]["verdict"] == "agrees"
    assert v["too_small"]["verdict"] == "agrees in direction, not in size (paper +50)"
    # B collides in every trial, A in none: the claimed improvement is -100 points
    assert v["wrong_way"]["improvement_points"] == -100.0 and v["wrong_way"]["verdict"] == "disagrees"
    assert abs(v["ceiling"]["room_points"] - 100 / 36) < 1e-9 and v["ceiling"]["verdict"].startswith("cannot tell at this size: 2.8 points")
    assert v["too_big"]["improvement_points"] == 0.0 and v["too_big"]["ci_points"][1] < 40
    assert v["too_big"]["verdict"] == "disagrees with the paper's size (+40 above our interval)"
    assert v["unsized"]["verdict"].startswith("cannot tell at this size (it detects ")
    assert v["pending"]["verdict"] == "not run yet" and "p_holm" not in v["pending"]
    table = format_table(spec, {"describe": {}, "envs": [], "variants": [], "tests": [], "claims": list(v.values())},
                         {}, {}, [])
    assert "| A beats B | lab | a / b | success | +100 | +100.0 [+100.0, +100.0] (3 × 12) |" in table
    assert "| G beats A | lab | g / a | success | - | - | - | not run yet |" in table
