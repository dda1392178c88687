"""Table 11 regenerated: QSNE against the learned baselines for degraded sensing (LSTM-TD3 and
perceived-risk DRL, trained on the QSNE protocol: ``configs/lstm_td3.toml``,
``configs/risk_td3.toml``), SLAM-based navigation and LIO-SAM, on the paired evaluation trials
(keys 10000 + i: the same layouts, start/goal and degradation stream for every method) of
office, indoor, outdoor and parking, condition "both", with the paper's numbers beside ours.

    python experiments/table11.py [--qsne runs/learn_office_teach20/qsne]
        [--lstm-td3 runs/learn_office_td3_5seeds/lstm_td3]
        [--risk-td3 runs/learn_office_risk/risk_td3 runs/learn_office_risk_s34/risk_td3]
        [--worlds office indoor outdoor parking] [--trials 10] [--tag _x]

A method given several run folders (one config, seeds trained in separate runs) is evaluated on
all their seeds together.

Every learned policy was trained on office only (other worlds are transfers) and acts
deterministically. Per (world, method): success, path length and time to goal (successful
trials), collisions per trial, mean +- std over seeds x trials; the success rate's Student-t
95 % CI over seeds; paired t-tests by trial against QSNE (each method's per-trial mean over its
seeds) on success and collisions. A method whose run folder is missing is listed as not trained.
SLAM-based navigation is the classical stack of Table 4 on online pose-graph SLAM (``qsne baseline
slam``: Karto's matcher, a gtsam pose graph with loop closures, no prior map). LIO-SAM needs a 3-D
LiDAR and an IMU, which this 2-D-scan Husky does not have: its row says so.
Writes experiments/results/table11<tag>.json and table11<tag>.md; a cell of an earlier call with the
same protocol and the same run (folder and update) is kept, not recomputed.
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

from qsne_jax.baselines.run import baseline_summary, run_baseline
from qsne_jax.compile_cache import enable_compilation_cache
from qsne_jax.config import replace, with_overrides
from qsne_jax.evaluate.run import evaluate_columns, split_columns
from qsne_jax.errors import QsneError
from qsne_jax.evaluate.stats import describe, fmt_pm, paired_t, seed_rates, summarize, trial_means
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
LIO_SAM = "not applicable: LIO-SAM is 3-D LiDAR-inertial odometry (a 3-D LiDAR and an IMU); this Husky has a 2-D scan"


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    # a method may be several run folders of one config (seeds trained in separate runs)
    ap.add_argument("--qsne", nargs="+", default=[str(ROOT / "runs" / "learn_office_teach20" / "qsne")])
    ap.add_argument("--lstm-td3", nargs="+", default=[str(ROOT / "runs" / "learn_office_td3_5seeds" / "lstm_td3")])
    ap.add_argument("--risk-td3", nargs="+", default=[str(ROOT / "runs" / n / "risk_td3")
                                                       for n in ("learn_office_risk", "learn_office_risk_s34")])
    ap.add_argument("--worlds", nargs="+", default=["office", "indoor", "outdoor", "parking"])
    ap.add_argument("--trials", type=int, default=10)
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
    out["methods"]["SLAM Toolbox"] = dict(status="the classical stack on online pose-graph SLAM (Karto + gtsam, no prior "
                                          "map; qsne baseline slam)")
    out["methods"]["LIO-SAM"] = dict(status=LIO_SAM)
    if "QSNE" not in loaded:
        raise SystemExit(f"no QSNE run at {args.qsne}: the table is paired against it")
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
                              success_ci_over_seeds=describe(r["success"] for r in seed_rates(rows)),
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
        q = cell["QSNE"]["rows"]
        for name, c in cell.items():
            if name != "QSNE":
                c["paired_vs_qsne"] = {k: paired_t(trial_means(c["rows"], k, args.trials), trial_means(q, k, args.trials))
                                       for k in ("success", "collisions")}
        out["cells"][world] = cell
        print(world + ": " + ", ".join(f"{n} {np.mean([r['success'] for r in c['rows']]):.0%}" for n, c in cell.items()),
              flush=True)
        RESULTS.mkdir(parents=True, exist_ok=True)
        out_path.write_text(json.dumps(out, indent=1))
    (RESULTS / f"table11{args.tag}.md").write_text(markdown(out))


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
        lines.append(f"- {name}: {m['status']}{extra}")
    lines += ["", "The policy alone (its command drives) in every row; with the safety shield on the same trials in "
              "the last column (success %, share of commands it replaced).", "",
              "| world | method | success % | 95 % CI over seeds | path m | time s | collisions/trial | "
              "paired p vs QSNE (success / collisions) | + shield |", "|---|---|---|---|---|---|---|---|---|"]
    for world, cell in out["cells"].items():
        for name, c in cell.items():
            s = c["summary"]
            ci = c.get("success_ci_over_seeds", {})
            ci_txt = "-" if not ci or not np.isfinite(ci.get("ci_low", np.nan)) else \
                f"{100 * ci['ci_low']:.0f}-{100 * ci['ci_high']:.0f}"
            p = c.get("paired_vs_qsne")
            p_txt = "" if p is None else " / ".join("-" if not np.isfinite(p[k]["p"]) else f"{p[k]['p']:.3g}"
                                                     for k in ("success", "collisions"))
            sh = c.get("summary_shield")
            sh_txt = "-" if not sh else (f"{100 * sh['success']['mean']:.0f} % ({100 * sh['shield_rate']['mean']:.0f} % "
                                         "replaced)")
            lines.append(f"| {world} | {name} | {fmt_pm(s, 'success', 100, '.0f')} | {ci_txt} | "
                         f"{fmt_pm(s, 'path_length_m')} | {fmt_pm(s, 'time_to_goal_s')} | "
                         f"{fmt_pm(s, 'collisions', 1, '.2f')} | {p_txt} | {sh_txt} |")
        for name in ("SLAM Toolbox", "LIO-SAM"):
            if name not in cell:
                lines.append(f"| {world} | {name} | {out['methods'][name]['status']} | | | | | | |")
    lines += ["", "p '-': the paired differences do not vary (e.g. 100 % against 0 % on every trial) and the t statistic "
              "is undefined; the 95 % CI is Student-t over seeds, unclipped.", "",
              "The paper's Table 11 (real robot, mean over its three environments, 10 trials each):", "",
              "| method | success % | path m | time s | collisions/trial |", "|---|---|---|---|---|"]
    for name, v in out["paper"].items():
        lines.append(f"| {name} | {v[0][0]} ± {v[0][1]} | {v[1][0]} ± {v[1][1]} | {v[2][0]} ± {v[2][1]} | "
                     f"{v[3][0]} ± {v[3][1]} |")
    return "\n".join(lines) + "\n"


if __name__ == "__main__":
    main()
