"""Choosing settings, on trials that are never reported: train named override sets on office
(standard degradation) and evaluate each on the VALIDATION trials (keys 20000 + i, disjoint from
the reported trials 10000 + i of ``qsne eval`` and experiments/learn_office.py).

    python experiments/tune_office.py --name NAME --config configs/qsne.toml --set k=v ... \
        [--steps 500000] [--seeds 0] [--trials 100]

Each call trains one setting (all seeds in one vmapped program) and adds one entry to
experiments/results/tune_office.json (the entry of the same name is replaced), so a study is a
list of calls and nothing finished is lost when one is interrupted. Runs go to runs/tune/<name>;
a finished run there is evaluated again, not retrained. Each entry holds the policy alone
(shield off) and the policy + shield, on the 3-15 m band and, with ``--long-trials N``, on
N trials of the 15-40 m band (``config.BANDS_M``).
"""

import argparse
import json
import os
import platform
import shutil
import time
from pathlib import Path

import numpy as np

from qsne_jax.compile_cache import enable_compilation_cache
from qsne_jax.config import load_config, parse_seeds, to_dict
from qsne_jax.evaluate.run import band_config, evaluate_columns, split_columns
from qsne_jax.evaluate.stats import seed_rates
from qsne_jax.evaluate.trials import VALIDATION_KEY_BASE
from qsne_jax.logs.mcap_read import run_train_metrics
from qsne_jax.train.loop import train
from qsne_jax.train.run_folder import load_params
from qsne_jax.train.ppo import num_updates

ROOT = Path(__file__).resolve().parent.parent
OUT = ROOT / "experiments" / "results" / "tune_office.json"


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--name", required=True)
    ap.add_argument("--config", default=str(ROOT / "configs" / "qsne.toml"))
    ap.add_argument("--set", nargs="*", default=[], dest="overrides")
    ap.add_argument("--steps", type=int, default=500_000)
    ap.add_argument("--seeds", default="0")
    ap.add_argument("--trials", type=int, default=100)
    ap.add_argument("--long-trials", type=int, default=0, help="validation trials of the 15-40 m band (0: none)")
    args = ap.parse_args()
    enable_compilation_cache()
    seeds = parse_seeds(args.seeds)
    cfg = load_config(args.config, [*args.overrides, f"ppo.total_steps={args.steps}", "log.updates_per_chunk=4",
                                    "log.checkpoint_every_updates=8"])
    run_dir = ROOT / "runs" / "tune" / args.name
    data = json.loads(OUT.read_text()) if OUT.exists() else {"entries": []}
    old = next((e for e in data["entries"] if e["name"] == args.name), None)
    try:
        done = load_params(run_dir)[3] >= num_updates(cfg)
    except Exception:  # no run there, or an unreadable one: train anew
        done = False
    if done:
        train_s = old["train_wall_s"] if old else None
    else:
        shutil.rmtree(run_dir, ignore_errors=True)
        t0 = time.perf_counter()
        train(cfg, seeds, run_dir)
        train_s = time.perf_counter() - t0
    cfg, seeds, params, update = load_params(run_dir)
    if update < num_updates(cfg):
        raise SystemExit(f"{args.name}: training was interrupted; nothing written")

    def rates(band, trials):
        rows = evaluate_columns(band_config(cfg, band), seeds, params, trials, key_base=VALIDATION_KEY_BASE)
        return {col: [dict(seed=r["seed"], success_rate=r["success"], collision_rate=r["collision"],
                           timeout_rate=r["timeout"], shield_rate=r["shield_rate"]) for r in seed_rates(rs)]
                for col, rs in split_columns(rows).items()}

    bands = {"short": rates("short", args.trials)}
    if args.long_trials:
        bands["long"] = rates("long", args.long_trials)
    per_seed = bands["short"]["alone"]
    curves = run_train_metrics(run_dir)
    curve = {topic: {k: [None if not np.isfinite(x) else round(float(x), 4) for x in v[::4]]
                     for k, v in m.items() if k in ("step", "success_rate", "collision_rate", "episode_length")}
             for topic, m in curves.items()}
    from qsne_jax import provenance

    entry = dict(name=args.name, provenance=provenance.provenance(), config=Path(args.config).name, overrides=args.overrides, steps=args.steps,
                 seeds=seeds, trials=args.trials, trial_keys=f"{VALIDATION_KEY_BASE} + i", train_wall_s=None if train_s is None else round(train_s, 1),
                 machine=dict(cpu=platform.processor() or platform.machine(), cores=os.cpu_count(),
                              load_avg_1min=os.getloadavg()[0]),
                 long_trials=args.long_trials, validation=per_seed, bands=bands,
                 success_rate_mean=float(np.mean([r["success_rate"] for r in per_seed])),
                 resolved=to_dict(cfg), curves=curve)
    data = json.loads(OUT.read_text()) if OUT.exists() else {"entries": []}  # another call may have written since
    data["entries"] = [e for e in data["entries"] if e["name"] != args.name] + [entry]
    OUT.parent.mkdir(parents=True, exist_ok=True)
    OUT.write_text(json.dumps(data, indent=1))
    for band, cols in bands.items():
        for col, rs in cols.items():
            print(f"{args.name} {band} {col}: validation success "
                  f"{[r['success_rate'] for r in rs]} collided {[r['collision_rate'] for r in rs]} "
                  f"shield-replaced {[round(r['shield_rate'], 3) for r in rs]}", flush=True)
    print(f"{args.name}: train {train_s} s", flush=True)


if __name__ == "__main__":
    main()
