"""Table 4 regenerated: the classical stack (AMCL on the saved map + global plan + DWA,
``qsne baseline amcl``) against the best learned policy, on the paired evaluation trials (keys
10000 + i: the same layouts, start/goal and degradation stream for both) of office, indoor,
outdoor and parking, per degradation condition, with the paper's numbers beside ours; and the
stack's sanity bound (the true pose and clean scans on office at 3-15 m).

    python experiments/table4.py [--run runs/learn_office_shield/ppo_lstm] [--worlds office indoor outdoor parking]
        [--conditions both noise flicker] [--trials 10] [--amcl paper] [--sanity-trials 50] [--tag _x]

The policy is the run's (every seed in it), trained on office only: on the other worlds it is a
transfer. The policy is scored alone (shield off: the network's command drives; the tests
use this column) and with the safety shield, on the same trials. Per (world, condition): success, path length and time to goal (successful trials),
collisions per trial, mean +- std over trials (the policy's over seeds x trials), and paired
tests by trial (the policy's per-trial mean over seeds against the stack's trial): paired t on
success and collisions. The stack's failure modes the paper describes, counted from its rows:
  halted     timed out with the estimate within 0.3 m of the truth at the end (phantom marks
             in the costmap stopping a well-localised robot; aborted or stuck);
  pose_jump  the estimate jumped > 0.5 m more than the robot moved in one step;
  shifted    collided with the estimate > 0.3 m off at the end.
Writes experiments/results/table4<tag>.json (cells of earlier calls with the same policy and protocol
kept) and table4<tag>.md.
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
from qsne_jax.evaluate.stats import fmt_pm, paired_t, summarize, trial_means
from qsne_jax.train.loop import load_params

ROOT = Path(__file__).resolve().parent.parent
RESULTS = ROOT / "experiments" / "results"
# Table 4 of the paper (real robot, 10 trials each, condition "both"): success %, path m,
# time s, collisions per trial, each (mean, std)
PAPER = {
    "indoor": {"AMCL": ((80, 13), (10.5, 1.4), (50, 7), (0.3, 0.5)), "QSNE": ((85, 8), (9.0, 0.7), (45, 4), (0.1, 0.3))},
    "outdoor": {"AMCL": ((55, 15), (13.5, 2.0), (65, 10), (0.7, 0.6)), "QSNE": ((75, 9), (12.0, 1.0), (55, 5), (0.3, 0.4))},
    "parking": {"AMCL": ((20, 18), (16.5, 2.9), (85, 14), (1.2, 0.9)), "QSNE": ((65, 10), (13.0, 1.3), (70, 7), (0.4, 0.4))},
}
METRICS = ("success", "path_length_m", "time_to_goal_s", "collisions")


def failure_modes(rows: list[dict]) -> dict:
    return dict(
        halted=sum(r["timeout"] and r["loc_error_final_m"] < 0.3 for r in rows),
        pose_jump=sum(r["loc_jump_max_m"] > 0.5 for r in rows),
        shifted=sum(r["collisions"] > 0 and r["loc_error_final_m"] > 0.3 for r in rows),
    )


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--run", default=str(ROOT / "runs" / "learn_office_shield" / "ppo_lstm"))
    ap.add_argument("--worlds", nargs="+", default=["office", "indoor", "outdoor", "parking"])
    ap.add_argument("--conditions", nargs="+", default=["both", "noise", "flicker"])
    ap.add_argument("--trials", type=int, default=10)
    ap.add_argument("--amcl", default="paper", choices=["paper", "nav2"])
    ap.add_argument("--sanity-trials", type=int, default=50)
    ap.add_argument("--tag", default="", help="results go to table4<tag>.json / .md")
    args = ap.parse_args()
    enable_compilation_cache()
    cfg_run, seeds, params, update = load_params(args.run)
    out = dict(command="python experiments/table4.py " + " ".join(sys.argv[1:]),
               machine=dict(cpu=platform.processor() or platform.machine(), cores=os.cpu_count(), jax=jax.__version__,
                            load_avg_1min_at_start=os.getloadavg()[0]),
               policy=dict(run=str(Path(args.run).relative_to(ROOT)) if Path(args.run).is_relative_to(ROOT) else args.run,
                           seeds=seeds, update=update),
               protocol=dict(trials=args.trials, trial_keys="10000 + i", amcl_settings=args.amcl, goals_m="world's 3-15 m"),
               paper=PAPER)
    out_path = RESULTS / f"table4{args.tag}.json"
    # cells of earlier calls with the same policy and protocol are kept (one call per condition
    # set, e.g. every world at "both", then office at "noise" and "flicker")
    old = json.loads(out_path.read_text()) if out_path.exists() else {}
    same = old.get("policy") == out["policy"] and old.get("protocol") == out["protocol"]
    out["cells"] = old.get("cells", {}) if same else {}
    if same and "sanity_oracle_clean_office" in old:
        out["sanity_oracle_clean_office"] = old["sanity_oracle_clean_office"]
    if args.sanity_trials and "sanity_oracle_clean_office" not in out:
        t0 = time.time()
        c = with_overrides(cfg_run, ["baseline.localisation=oracle", "degrade.condition=clean"])
        rows = run_baseline(c, args.sanity_trials).rows
        out["sanity_oracle_clean_office"] = dict(summary=baseline_summary(rows), wall_s=round(time.time() - t0, 1))
        print(f"sanity (oracle, clean, office): success {np.mean([r['success'] for r in rows]):.0%} "
              f"of {len(rows)}", flush=True)
        out_path.write_text(json.dumps(out, indent=1))
    for world in args.worlds:
        for cond in args.conditions:
            t0 = time.time()
            cfg = replace(cfg_run, world={"name": world}, degrade={"condition": cond})
            cols = split_columns(evaluate_columns(cfg, seeds, params, args.trials))
            pol, pol_shield = cols["alone"], cols.get("shield", [])
            t1 = time.time()
            amcl = run_baseline(with_overrides(cfg, ["baseline.localisation=amcl", f"baseline.amcl={args.amcl}"]),
                                args.trials).rows
            tests = {k: paired_t(trial_means(pol, k, args.trials), trial_means(amcl, k, args.trials))
                     for k in ("success", "collisions")}
            out["cells"][f"{world}/{cond}"] = dict(
                policy=summarize(pol, METRICS), policy_shield=summarize(pol_shield, METRICS + ("shield_rate",)),
                amcl=baseline_summary(amcl), paired=tests,
                amcl_failure_modes=failure_modes(amcl), policy_wall_s=round(t1 - t0, 1),
                amcl_wall_s=round(time.time() - t1, 1), policy_rows=pol, policy_shield_rows=pol_shield, amcl_rows=amcl)
            ps, am = np.mean([r["success"] for r in pol]), np.mean([r["success"] for r in amcl])
            pss = np.mean([r["success"] for r in pol_shield]) if pol_shield else float("nan")
            print(f"{world}/{cond}: policy alone {ps:.0%}, policy + shield {pss:.0%}, AMCL stack {am:.0%}; AMCL failure modes "
                  f"{failure_modes(amcl)} ({time.time() - t0:.0f} s)", flush=True)
            out_path.write_text(json.dumps(out, indent=1))
    (RESULTS / f"table4{args.tag}.md").write_text(markdown(out))


def markdown(out: dict) -> str:
    lines = ["# Table 4 regenerated (experiments/table4.py)", "",
             f"Policy: `{out['policy']['run']}` (seeds {out['policy']['seeds']}, trained on office); stack: AMCL "
             f"({out['protocol']['amcl_settings']} settings) + global plan + DWA. {out['protocol']['trials']} paired "
             "trials per cell (keys 10000 + i), goals at the world's 3-15 m. Machine: "
             f"{out['machine']['cores']}-core {out['machine']['cpu']}, JAX {out['machine']['jax']}.", ""]
    if "sanity_oracle_clean_office" in out:
        s = out["sanity_oracle_clean_office"]["summary"]
        lines += [f"Sanity bound (true pose, clean scans, office): success {fmt_pm(s, 'success', 100, '.0f')} % over "
                  f"{s['success']['n']} trials.", ""]
    lines += ["| world / condition | method | success % | path m | time s | collisions/trial | paired p (success) |",
              "|---|---|---|---|---|---|---|"]
    for key, c in out["cells"].items():
        world, cond = key.split("/")
        methods = [("policy alone (ours)", c["policy"])]
        if c.get("policy_shield"):
            methods.append((f"policy + shield (ours; {100 * c['policy_shield']['shield_rate']['mean']:.0f} % of "
                            "commands replaced)", c["policy_shield"]))
        for name, s in methods + [("AMCL stack (ours)", c["amcl"])]:
            p = c["paired"]["success"]["p"] if name.startswith("AMCL") else ""
            p = "" if p == "" else ("-" if not np.isfinite(p) else f"{p:.3g}")
            lines.append(f"| {key} | {name} | {fmt_pm(s, 'success', 100, '.0f')} | {fmt_pm(s, 'path_length_m')} | "
                         f"{fmt_pm(s, 'time_to_goal_s')} | {fmt_pm(s, 'collisions', 1, '.2f')} | {p} |")
        if cond == "both" and world in PAPER:
            for name in ("AMCL", "QSNE"):
                v = PAPER[world][name]
                lines.append(f"| {key} | paper {name} | {v[0][0]} ± {v[0][1]} | {v[1][0]} ± {v[1][1]} | "
                             f"{v[2][0]} ± {v[2][1]} | {v[3][0]} ± {v[3][1]} | |")
    lines += ["", "AMCL failure modes counted from the rows (halted / pose jump / collided after a shifted pose):", ""]
    for key, c in out["cells"].items():
        f = c["amcl_failure_modes"]
        lines.append(f"- {key}: {f['halted']} / {f['pose_jump']} / {f['shifted']} of {c['amcl']['success']['n']}")
    return "\n".join(lines) + "\n"


if __name__ == "__main__":
    main()
