"""Table 11 regenerated: QSNE against the learned baselines for degraded sensing (LSTM-TD3 and
perceived-risk DRL, trained on the QSNE protocol: ``configs/lstm_td3.toml``,
``configs/risk_td3.toml``), SLAM-based navigation and LIO-SAM, on the paired evaluation trials
(keys 10000 + i: the same layouts, start/goal and degradation stream for every method) of
office, indoor, outdoor and parking, condition "both", with the paper's numbers beside ours.

    qsne train --config qsne.toml --seeds 0-4 --out runs/qsne      # and lstm_td3.toml, risk_td3.toml
    python experiments/table11.py [--qsne runs/qsne ...] [--lstm-td3 runs/lstm_td3 ...] [--risk-td3 runs/risk_td3 ...]
        [--worlds office indoor outdoor parking] [--trials 100] [--tag _x]

A method given several run folders (one config, seeds trained in separate runs) is evaluated on
all their seeds together. The learned baselines read QSNE's observation stack (the fused scan,
the waypoint, the grid clearances: ``agent/td3_features.py``), so the table compares learners
on the same inputs.

Every learned policy was trained on office only (other worlds are transfers) and acts
deterministically, alone (the headline) and with the safety shield on the same trials (its
column gives the share of commands the shield replaced). Per (world, method): success with its
Wilson 95 % interval, path length and time to goal (successful trials), collisions per trial,
mean +- std over seeds x trials. Against QSNE, the policy alone: QSNE minus the method in
success and in collided (0/1) by the seed-cluster bootstrap (``stats.seed_bootstrap``: seeds
drawn, then trials within them; a learned method pairs with QSNE by seed and trial, the stack, one
deterministic run, by trial), Holm's adjustment over the table's tests, and the smallest
difference each test detects (80 % power) under the table; McNemar's exact test by trial,
pooled, beside it. The paper's claims (QSNE above each method; its Table 11 is the mean over its
three sites) get a verdict (``ablate.report.judge``) on indoor, outdoor and parking pooled.
SLAM-based navigation is the classical stack of Table 4 on online pose-graph SLAM (``qsne baseline
slam``: Karto's matcher, a gtsam pose graph with loop closures, no prior map). LIO-SAM needs a 3-D
LiDAR and an IMU, which this 2-D-scan Husky does not have: its row says so.
Cost on this 2-core CPU, estimated from the trainers' measured iteration times (quiet machine):
LSTM-TD3 ~1.2 h per seed and perceived-risk DRL ~45 min per seed at 8e5 steps, QSNE ~10 min per
seed; evaluation ~5-10 min per world and method at 100 trials x 5 seeds x 2 columns, the SLAM stack
~15-30 min per world (host-side, one trial at a time). About 11 CPU-h for the table at 5 seeds.
Writes experiments/results/table11<tag>.json and table11<tag>.md; a cell of an earlier call with the
same protocol and the same run (folder and update) is kept, not recomputed, and the statistics
are recomputed from all cells at every call.
"""

import argparse
import json
import os
import platform
import sys
import time
from pathlib import Path

import jax
import numpy as np

from qsne_jax.ablate.report import VERDICT_LEVEL, claim_test, judge, with_collided
from qsne_jax.baselines.run import baseline_summary, run_baseline
from qsne_jax.compile_cache import enable_compilation_cache
from qsne_jax.config import replace, with_overrides
from qsne_jax.evaluate.run import evaluate_columns, split_columns
from qsne_jax.errors import QsneError
from qsne_jax.evaluate.stats import add_holm, fmt_p, fmt_pm, mcnemar_by_trial, seed_bootstrap, summarize, wilson
from qsne_jax.train.loop import schedule
from qsne_jax.train.run_folder import load_runs

ROOT = Path(__file__).resolve().parent.parent
RESULTS = ROOT / "experiments" / "results"
# Table 11 of the paper (real robot, 10 trials per environment, averaged over its three
# environments): success %, path m, time s, collisions per trial, each (mean, std)
PAPER = {
    "LSTM-TD3": ((58, 13), (14.0, 1.8), (76, 11), (0.82, 0.55)),
    "perceived-risk DRL": ((64, 11), (13.2, 1.5), (70, 9), (0.55, 0.42)),
    "LIO-SAM": ((61, 12), (13.6, 1.6), (73, 10), (0.68, 0.48)),
    "SLAM Toolbox": ((60, 13), (13.5, 1.5), (72, 9), (0.66, 0.46)),
    "QSNE": ((75, 9), (11.3, 1.1), (57, 6), (0.27, 0.25)),
}
METRICS = ("success", "path_length_m", "time_to_goal_s", "collisions")
TESTED = ("success", "collided")  # QSNE minus each method, the policy alone
SITES = ("indoor", "outdoor", "parking")  # the paper's three environments, averaged in its Table 11
LIO_SAM = "not applicable: LIO-SAM is 3-D LiDAR-inertial odometry (a 3-D LiDAR and an IMU); this Husky has a 2-D scan"


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    # a method may be several run folders of one config (seeds trained in separate runs)
    ap.add_argument("--qsne", nargs="+", default=[str(ROOT / "runs" / "qsne")])
    ap.add_argument("--lstm-td3", nargs="+", default=[str(ROOT / "runs" / "lstm_td3")])
    ap.add_argument("--risk-td3", nargs="+", default=[str(ROOT / "runs" / "risk_td3")])
    ap.add_argument("--worlds", nargs="+", default=["office", "indoor", "outdoor", "parking"])
    ap.add_argument("--trials", type=int, default=100)
    ap.add_argument("--tag", default="")
    args = ap.parse_args()
    enable_compilation_cache()
    runs = {"QSNE": args.qsne, "LSTM-TD3": args.lstm_td3, "perceived-risk DRL": args.risk_td3}
    out = dict(command="python experiments/table11.py " + " ".join(sys.argv[1:]),
               machine=dict(cpu=platform.processor() or platform.machine(), cores=os.cpu_count(), jax=jax.__version__,
                            load_avg_1min_at_start=os.getloadavg()[0]),
               protocol=dict(trials=args.trials, trial_keys="10000 + i", condition="both", goals_m="world's 3-15 m",
                             trained_on="office"),
               paper=PAPER, methods={}, cells={})
    out_path = RESULTS / f"table11{args.tag}.json"
    old = json.loads(out_path.read_text()) if out_path.exists() else {}
    loaded, update_of = {}, {}
    for name, dirs in runs.items():
        missing = [d for d in dirs if not (Path(d) / "checkpoints").is_dir()]
        if missing:
            out["methods"][name] = dict(run=missing, status="not trained (no run folder)")
            continue
        try:
            cfg, seeds, params, update = load_runs(dirs)
        except QsneError as e:  # runs that cannot be pooled: one line, as every bad input here
            raise SystemExit(str(e)) from e
        loaded[name] = (cfg, seeds, params)
        update_of[name] = update
        run = _rel(dirs[0]) if len(dirs) == 1 else [_rel(d) for d in dirs]
        out["methods"][name] = dict(run=run, status="trained", algorithm=cfg.algorithm, seeds=seeds,
                                    update=update, env_steps_per_seed=update * schedule(cfg)[1])
        if cfg.algorithm != "ppo":  # the official codes take one learner step per transition
            out["methods"][name]["learner_steps_per_transition"] = cfg.td3.updates_per_step
    out["methods"]["SLAM Toolbox"] = dict(status="the classical stack on online pose-graph SLAM (Karto + gtsam, no prior "
                                          "map; qsne baseline slam)")
    out["methods"]["LIO-SAM"] = dict(status=LIO_SAM)
    if "QSNE" not in loaded:
        raise SystemExit(f"no QSNE run at {args.qsne}: the table is paired against it")
    for name, (_, seeds, _) in loaded.items():  # pairs by (seed, trial): seed s of a method against QSNE's seed s
        if set(seeds) != set(loaded["QSNE"][1]):
            raise SystemExit(f"{name} has seeds {seeds}: it must have QSNE's {loaded['QSNE'][1]} to pair with it "
                             "by seed and trial")
    same_protocol = old.get("protocol") == out["protocol"]
    for world in args.worlds:
        cell = {}
        for name, (cfg, seeds, params) in loaded.items():
            prev = old.get("cells", {}).get(world, {}).get(name) if same_protocol else None
            was = old.get("methods", {}).get(name, {})
            if prev is not None and (was.get("run"), was.get("update")) == (out["methods"][name]["run"], update_of[name]):
                cell[name] = prev  # this policy's cell from an earlier call (same run, update, trials)
                continue
            t0 = time.time()
            cols = split_columns(evaluate_columns(replace(cfg, world={"name": world}, degrade={"condition": "both"}),
                                                  seeds, params, args.trials))
            rows, shielded = cols["alone"], cols.get("shield", [])  # the policy alone: the headline
            cell[name] = dict(summary=summarize(rows, METRICS), wall_s=round(time.time() - t0, 1), rows=rows,
                              summary_shield=summarize(shielded, METRICS + ("shield_rate",)) if shielded else None,
                              rows_shield=shielded)
        prev = old.get("cells", {}).get(world, {}).get("SLAM Toolbox") if same_protocol else None
        if prev is not None:
            cell["SLAM Toolbox"] = prev
        else:
            t0 = time.time()
            cfg = replace(loaded["QSNE"][0], world={"name": world}, degrade={"condition": "both"})
            rows = run_baseline(with_overrides(cfg, ["baseline.localisation=slam"]), args.trials).rows
            cell["SLAM Toolbox"] = dict(summary=baseline_summary(rows), rows=rows, wall_s=round(time.time() - t0, 1))
        out["cells"][world] = cell
        print(world + ": " + ", ".join(f"{n} {np.mean([r['success'] for r in c['rows']]):.0%}" for n, c in cell.items()),
              flush=True)
        out.update(tests=comparisons(out["cells"]), verdicts=claim_verdicts(out["cells"]))
        RESULTS.mkdir(parents=True, exist_ok=True)
        out_path.write_text(json.dumps(out, indent=1))
    (RESULTS / f"table11{args.tag}.md").write_text(markdown(out))


def _test(q_rows: list[dict], rows: list[dict], metric: str) -> dict:
    """QSNE minus a method in ``metric`` by the seed-cluster bootstrap, McNemar by trial beside it."""
    q, m = with_collided(q_rows), with_collided(rows)
    t = seed_bootstrap(q, m, metric)
    if metric == "success":
        t["mcnemar_pooled_p"] = mcnemar_by_trial(q, m)["pooled"]["p"]
    return t


def comparisons(cells: dict) -> list[dict]:
    """Every method against QSNE in every world, per ``TESTED`` metric, Holm-adjusted together."""
    out = []
    for world, cell in cells.items():
        for name, c in cell.items():
            if name != "QSNE":
                out += [dict(world=world, method=name, **_test(cell["QSNE"]["rows"], c["rows"], m)) for m in TESTED]
    add_holm(out)
    return out


def _sites(cells: dict, method: str) -> list[dict]:
    """A method's rows of the paper's sites as one set of trials (a trial is (world, i))."""
    return [dict(r, trial=k * 1_000_000 + r["trial"]) for k, w in enumerate(SITES) for r in cells[w][method]["rows"]]


def claim_verdicts(cells: dict) -> list[dict]:
    """The paper's claim per method, QSNE succeeds more often, on the paper's three sites pooled:
    the paper's gap (its QSNE mean minus the method's), ours with its interval, and a verdict
    (Holm over these claims)."""
    if not all(w in cells for w in SITES):
        return [dict(method=m, verdict="not run yet (needs indoor, outdoor and parking)")
                for m in PAPER if m not in ("QSNE", "LIO-SAM")]
    q = _sites(cells, "QSNE")
    out = []
    for m in PAPER:
        if m in ("QSNE", "LIO-SAM"):
            continue
        row = dict(method=m, text=f"QSNE succeeds more often than {m} (Table 11: {PAPER['QSNE'][0][0]} vs {PAPER[m][0][0]} %)",
                   paper_points=PAPER["QSNE"][0][0] - PAPER[m][0][0])
        if not all(m in cells[w] for w in SITES):
            out.append(dict(row, verdict="not run yet"))
            continue
        out.append(dict(row, **claim_test(q, _sites(cells, m), "success")))
    judge(out)
    return out


def _rel(run: str) -> str:
    p = Path(run).resolve()
    return str(p.relative_to(ROOT)) if p.is_relative_to(ROOT) else run


def markdown(out: dict) -> str:
    lines = ["# Table 11 regenerated (experiments/table11.py)", "",
             f"{out['protocol']['trials']} paired trials per world (keys 10000 + i), condition both, goals at the "
             f"world's 3-15 m; every learned policy trained on office only. Machine: {out['machine']['cores']}-core "
             f"{out['machine']['cpu']}, JAX {out['machine']['jax']}.", "", "Methods:", ""]
    for name, m in out["methods"].items():
        run = ", ".join(f"`{r}`" for r in m["run"]) if isinstance(m.get("run"), list) else f"`{m.get('run')}`"
        extra = f" {run}, {m['algorithm']}, seeds {m['seeds']}, {m['env_steps_per_seed']:,} env steps per seed" \
            if m.get("status") == "trained" else ""
        if "learner_steps_per_transition" in m:
            extra += f", {m['learner_steps_per_transition']:g} learner steps per transition (the official code: 1)"
        lines.append(f"- {name}: {m['status']}{extra}")
    tests = {(t["world"], t["method"], t["metric"]): t for t in out.get("tests", [])}
    lines += ["", "The policy alone (its command drives) in every row; with the safety shield on the same trials in "
              "the last column (success %, share of commands it replaced). QSNE minus the method, points, with the "
              "seed-cluster bootstrap's 95 % interval and Holm's p over the table's tests.", "",
              "| world | method | success % [Wilson 95 %] | path m | time s | collisions/trial | "
              "QSNE - method, success | QSNE - method, collided | + shield |", "|---|---|---|---|---|---|---|---|---|"]
    for world, cell in out["cells"].items():
        for name, c in cell.items():
            s, rows = c["summary"], c["rows"]
            w = wilson(sum(bool(r["success"]) for r in rows), len(rows))
            diffs = []
            for m in TESTED:
                t = tests.get((world, name, m))
                diffs.append("" if t is None else f"{100 * t['diff']:+.1f} [{100 * t['ci'][0]:+.1f}, {100 * t['ci'][1]:+.1f}], "
                                                  f"p {fmt_p(t['p_holm'])}")
            sh = c.get("summary_shield")
            sh_txt = "-" if not sh else (f"{100 * sh['success']['mean']:.0f} % ({100 * sh['shield_rate']['mean']:.1f} % "
                                         "replaced)")
            lines.append(f"| {world} | {name} | {100 * w['rate']:.0f} [{100 * w['low']:.0f}, {100 * w['high']:.0f}] | "
                         f"{fmt_pm(s, 'path_length_m')} | {fmt_pm(s, 'time_to_goal_s')} | "
                         f"{fmt_pm(s, 'collisions', 1, '.2f')} | {diffs[0]} | {diffs[1]} | {sh_txt} |")
        for name in ("SLAM Toolbox", "LIO-SAM"):
            if name not in cell:
                lines.append(f"| {world} | {name} | {out['methods'][name]['status']} | | | | | | |")
    if tests:
        mdd = [100 * t["mdd_baseline"] for t in tests.values() if t["metric"] == "success" and t["mdd_baseline"] > 0]
        lines += ["", f"{len(tests)} tests, Holm-adjusted together. The smallest success difference these tests detect "
                  "(80 % power at alpha 0.05, from each method's own spread over seeds and trials): "
                  + (f"{min(mdd):.1f}-{max(mdd):.1f} points." if mdd else "none to size it from (no spread).")
                  + " McNemar's exact test by trial, pooled over seeds (it treats a network's trials as independent "
                  "draws), is in the JSON beside each (mcnemar_pooled_p)."]
    if out.get("verdicts"):
        lines += ["", "The paper's claims, on indoor, outdoor and parking pooled (the paper's Table 11 is the mean over "
                  f"its three sites; Holm over the claims, verdict at p < {VERDICT_LEVEL}):", "",
                  "| claim | paper | ours (points, 95 % CI) | Holm p | verdict |", "|---|---|---|---|---|"]
        for v in out["verdicts"]:
            ours = "-" if "improvement_points" not in v else \
                f"{v['improvement_points']:+.1f} [{v['ci_points'][0]:+.1f}, {v['ci_points'][1]:+.1f}]"
            pts = f"{v['paper_points']:+g}" if v.get("paper_points") is not None else "-"
            lines.append(f"| {v.get('text', v['method'])} | {pts} | {ours} | "
                         f"{fmt_p(v['p_holm']) if 'p_holm' in v else '-'} | {v['verdict']} |")
    lines += ["", "The paper's Table 11 (real robot, mean over its three environments, 10 trials each):", "",
              "| method | success % | path m | time s | collisions/trial |", "|---|---|---|---|---|"]
    for name, v in out["paper"].items():
        lines.append(f"| {name} | {v[0][0]} ± {v[0][1]} | {v[1][0]} ± {v[1][1]} | {v[2][0]} ± {v[2][1]} | "
                     f"{v[3][0]} ± {v[3][1]} |")
    return "\n".join(lines) + "\n"


if __name__ == "__main__":
    main()
