"""How much of the protocol's success rests on the true pose? The trained protocol runs
(experiments/learn_office.py's run folders, trained with the simulator's pose) evaluated on the
same fixed trials (keys 10000 + i, office, standard degradation, deterministic policy, both
columns) with the goal offset and the waypoint computed from a pose estimate instead
(``env.localisation``), each of ``--sources``:
  odometry_x<k>  wheel odometry dead-reckoned from the start pose with the drift model of
                 sim/odometry.py (``DEFAULT_DRIFT``, "broadly reliable") times k;
  amcl_<s>       the jitted particle filter on the static map (sim/localiser.py) fed that
                 odometry (x1) and the degraded scan, with settings s: paper or nav2.
Only the pose source differs from the true-pose evaluation: same physics, scans and noise
draws, so the trials pair exactly (McNemar's exact test per seed and pooled).

    python experiments/localise_office.py [--tag _teach20] [--variants qsne] [--runs DIR ...]
        [--sources odometry_x1 odometry_x3 amcl_paper amcl_nav2] [--trials 100] [--long-trials 100]

``--runs``: the one variant's run folders (one config, seeds trained in separate runs, pooled) in
place of runs/learn_office<tag>/<variant>.

A band with 0 trials is skipped; what an earlier call wrote for other bands and sources stays.

The true-pose rows are read from experiments/results/learn_office<tag>.json where it holds the
same trials, else evaluated here. Writes experiments/results/localise_office<tag>.json (per
column, band and pose source: per-seed rates, the pooled Wilson intervals, every trial, the paired
tests against the true pose, and the estimate's position error: mean over each trial and at its end).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path


from qsne_jax.compile_cache import enable_compilation_cache
from qsne_jax.config import pose_source, replace
from qsne_jax.evaluate.run import band_config, evaluate_columns, split_columns
from qsne_jax.evaluate.stats import column_report, describe, json_ready, mcnemar_by_trial, seed_bootstrap
from qsne_jax.train.run_folder import load_runs
from qsne_jax.provenance import provenance


ROOT = Path(__file__).resolve().parent.parent
RESULTS = ROOT / "experiments" / "results"
TRIAL_KEYS = ("seed", "trial", "success", "collisions", "timeout", "steps", "shield_rate", "path_length_m",
              "loc_error_mean_m", "loc_error_final_m")
BAND_KEYS = {"short": "eval_training_layouts", "long": "eval_training_layouts_long"}


def column(rows: list[dict]) -> dict:
    """``stats.column_report`` plus the estimate's error over the trials (where rows have it)."""
    loc = {k: describe([r[k] for r in rows]) for k in ("loc_error_mean_m", "loc_error_final_m") if rows[0].get(k) is not None}
    return dict(column_report(rows, TRIAL_KEYS), loc_error_over_trials=loc)


def source_settings(name: str) -> dict:
    """``--sources`` name -> the env settings it evaluates under."""
    kind, _, arg = name.partition("_")
    if kind == "odometry" and arg.startswith("x"):
        return {"localisation": "odometry", "odom_drift_scale": float(arg[1:])}
    if kind == "amcl" and arg in ("paper", "nav2"):
        return {"localisation": "amcl", "amcl": arg, "odom_drift_scale": 1.0}
    raise SystemExit(f"unknown pose source {name!r}: odometry_x<k> or amcl_paper / amcl_nav2")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--tag", default="_teach20", help="which learn_office<tag> runs and results")
    ap.add_argument("--variants", nargs="+", default=["qsne"])
    ap.add_argument("--sources", nargs="+", default=["odometry_x1", "odometry_x3", "amcl_paper", "amcl_nav2"])
    ap.add_argument("--trials", type=int, default=100, help="3-15 m trials (0: none)")
    ap.add_argument("--long-trials", type=int, default=100, help="15-40 m trials (0: none)")
    ap.add_argument("--runs", nargs="+", help="the variant's run folder(s), pooled (one variant only)")
    args = ap.parse_args()
    if args.runs and len(args.variants) != 1:
        raise SystemExit("--runs names the run folders of one variant: give --variants one name")
    for name in args.sources:  # a bad name fails before any evaluation
        source_settings(name)
    enable_compilation_cache()
    out_path = RESULTS / f"localise_office{args.tag}.json"
    out = json.loads(out_path.read_text()) if out_path.exists() else {}
    earlier = out.get("protocol", {})  # a skipped band keeps the trial count it was run with
    out.update(command=" ".join(["python", "experiments/localise_office.py"] + sys.argv[1:]),
               protocol=dict(world="office", degradation="both (p_drop 0.5, p_noise 0.5, sigma 2 m)",
                             trials=args.trials or earlier.get("trials", 0),
                             long_trials=args.long_trials or earlier.get("long_trials", 0), trial_keys="10000 + i",
                             policy="deterministic (mean)",
                             pose_sources={"true": "the simulator's pose",
                                           "odometry_x<k>": "DEFAULT_DRIFT x k, dead-reckoned from the start pose",
                                           "amcl_<s>": "particle filter on the static map, odometry x1 + degraded scan, "
                                                       "settings s (sim/localiser.py)"}),
               provenance=provenance())
    learn = RESULTS / f"learn_office{args.tag}.json"
    learned = json.loads(learn.read_text()).get("variants", {}) if learn.exists() else {}
    bands = [(band, n) for band, n in (("short", args.trials), ("long", args.long_trials)) if n]
    for variant in args.variants:
        run_dirs = [Path(r).absolute() for r in args.runs] if args.runs else [ROOT / "runs" / f"learn_office{args.tag}" / variant]
        cfg, seeds, params, update = load_runs(run_dirs)
        v = out.setdefault("variants", {}).setdefault(variant, {})
        runs = [str(r.relative_to(ROOT)) if r.is_relative_to(ROOT) else str(r) for r in run_dirs]
        v.update(run=runs[0] if len(runs) == 1 else runs, update=update, seeds=seeds, trained_with=pose_source(cfg.env))
        for band, trials in bands:
            b = v.setdefault(band, {})
            # learn_office evaluated the run under its own pose source: its rows are the true
            # pose's only where it was trained on the true pose
            stored = learned.get(variant, {}).get(BAND_KEYS[band], {}) if cfg.env.localisation == "true" else {}
            true_cols = {c: stored[c]["trials"] for c in ("alone", "shield") if c in stored}
            if not true_cols or any(len(t) != trials * len(seeds) for t in true_cols.values()):
                t0 = time.time()
                c = replace(band_config(cfg, band), env={"localisation": "true"})
                true_cols = split_columns(evaluate_columns(c, seeds, params, trials))
                print(f"{variant} {band} true pose evaluated in {time.time() - t0:.0f} s", flush=True)
            b["true"] = {c: column(rs) for c, rs in true_cols.items()}
            for name in args.sources:
                t0 = time.time()
                c = replace(band_config(cfg, band), env=source_settings(name))
                cols = split_columns(evaluate_columns(c, seeds, params, trials))
                b[name] = {col: dict(column(rs), against_true_pose=mcnemar_by_trial(rs, true_cols[col]),
                                     against_true_pose_seeds=seed_bootstrap(rs, true_cols[col])) for col, rs in cols.items()}
                b[name]["wall_s"] = round(time.time() - t0, 1)
                RESULTS.mkdir(parents=True, exist_ok=True)
                out_path.write_text(json.dumps(json_ready(out), indent=1, allow_nan=False))
                for col, r in b[name].items():
                    if col == "wall_s":
                        continue
                    print(f"{variant} {band} {name} {col}: success {r['over_seeds']['success']['mean']:.1%} "
                          f"(true pose {b['true'][col]['over_seeds']['success']['mean']:.1%}), collided "
                          f"{r['over_seeds']['collision']['mean']:.1%}; per seed {[s['success'] for s in r['per_seed']]}; "
                          f"pooled McNemar p {r['against_true_pose']['pooled']['p']:.3g}", flush=True)
    print(f"wrote {out_path}")


if __name__ == "__main__":
    main()
