"""Does it learn? Full QSNE and PPO-LSTM trained on office under the standard degradation
(p_drop 0.5, N(0, 2 m) on half the rest), then 10 fixed evaluation trials each (the paper's
deterministic policy), beside a uniform random policy on the same trials. For a tighter
estimate each is also run on ``--wide-trials`` (100) trials, deterministic and sampled (the
stochastic policy it trains with; fixed noise stream).

    python experiments/learning_check.py [--steps 200000] [--seeds 0-1]

Writes experiments/results/learning_check.json (curves, success rates, budget, machine) and
experiments/results/learning_check.png. Runs go to runs/learning_check/<variant>.
"""

import argparse
import dataclasses
import json
import os
import platform
import shutil
import time
from pathlib import Path

import jax
import numpy as np

from qsne_jax.compile_cache import enable_compilation_cache
from qsne_jax.config import load_config, parse_seeds
from qsne_jax.env.nav import NavEnv
from qsne_jax.evaluate.run import evaluate_run, evaluate_seeds
from qsne_jax.evaluate.stats import seed_rates
from qsne_jax.env.episodes import random_commands
from qsne_jax.evaluate.trials import run_commands
from qsne_jax.logs.mcap_read import run_train_metrics
from qsne_jax.logs.plot import plot_training_curves
from qsne_jax.train.loop import train
from qsne_jax.train.run_folder import load_params
from qsne_jax.train.ppo import num_updates

ROOT = Path(__file__).resolve().parent.parent
RESULTS = ROOT / "experiments" / "results"


def random_policy_success(cfg, trials: int) -> dict:
    """The same fixed trials as ``evaluate`` with uniform random commands."""
    env = NavEnv(cfg)
    succ, coll, _ = run_commands(cfg, env, random_commands(env), trials)
    return dict(success_rate=float(succ.mean()), collision_rate=float(coll.mean()), trials=trials)


def wide_eval(run_dir: Path, trials: int) -> dict:
    """Success / collision / timeout rates on ``trials`` trials, deterministic and sampled:
    per seed and pooled over seeds."""
    cfg, seeds, params, _ = load_params(run_dir)
    out = {}
    for mode in ("deterministic", "sampled"):
        per_seed = seed_rates(evaluate_seeds(cfg, seeds, params, trials, deterministic=mode == "deterministic"))
        out[mode] = dict(success_rate=float(np.mean([r["success"] for r in per_seed])),
                         collision_rate=float(np.mean([r["collision"] for r in per_seed])),
                         timeout_rate=float(np.mean([r["timeout"] for r in per_seed])), trials=trials, seeds=list(seeds),
                         success_rate_per_seed=[r["success"] for r in per_seed])
    return out


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--steps", type=int, default=200_000)
    ap.add_argument("--seeds", default="0-1")
    ap.add_argument("--trials", type=int, default=10)
    ap.add_argument("--wide-trials", type=int, default=100)
    ap.add_argument("--variants", nargs="+", default=["qsne", "ppo_lstm"])
    ap.add_argument("--tag", default="", help="suffix of the result files, e.g. _3e5")
    args = ap.parse_args()
    enable_compilation_cache()

    seeds = parse_seeds(args.seeds)
    out = {"machine": dict(cpu=platform.processor() or platform.machine(), cores=os.cpu_count(), jax=jax.__version__),
           "budget": dict(env_steps_per_seed=args.steps, seeds=seeds, trials=args.trials, wide_trials=args.wide_trials,
                          world="office", degradation="both (p_drop 0.5, p_noise 0.5, sigma 2 m)"),
           "variants": {}}
    for variant in args.variants:
        cfg = load_config(ROOT / "configs" / f"{variant}.toml",
                          [f"ppo.total_steps={args.steps}", "log.updates_per_chunk=7",
                           "log.checkpoint_every_updates=14"])
        run_dir = ROOT / "runs" / f"learning_check{args.tag}" / variant
        shutil.rmtree(run_dir, ignore_errors=True)  # a rerun starts over
        t0 = time.perf_counter()
        train(cfg, seeds, run_dir)
        train_s = time.perf_counter() - t0
        if load_params(run_dir)[3] < num_updates(cfg):  # Ctrl-C / SIGTERM: train() checkpointed and returned
            raise SystemExit(f"{variant}: training was interrupted; nothing written to {RESULTS}")
        ev = evaluate_run(run_dir, trials=args.trials)
        curves = run_train_metrics(run_dir)
        out["variants"][variant] = dict(
            train_wall_s=train_s,
            config=dataclasses.asdict(cfg),
            eval=ev["summary"],
            eval_wide=wide_eval(run_dir, args.wide_trials),
            curves={topic: {k: [None if not np.isfinite(x) else float(x) for x in v]
                            for k, v in m.items() if k in ("step", "episodic_return", "success_rate", "steps_to_goal")}
                    for topic, m in curves.items()},
        )
        print(variant, json.dumps(ev["summary"]["success"]), flush=True)
    out["random_policy"] = random_policy_success(load_config(ROOT / "configs" / "qsne.toml"), args.trials)
    out["random_policy_wide"] = random_policy_success(load_config(ROOT / "configs" / "qsne.toml"), args.wide_trials)
    print("random", out["random_policy"], flush=True)
    RESULTS.mkdir(parents=True, exist_ok=True)
    (RESULTS / f"learning_check{args.tag}.json").write_text(json.dumps(out, indent=2))
    for variant in args.variants:
        plot_training_curves(ROOT / "runs" / f"learning_check{args.tag}" / variant / "train.mcap",
                             RESULTS / f"learning_check{args.tag}_{variant}.png")


if __name__ == "__main__":
    main()
