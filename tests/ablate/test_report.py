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
