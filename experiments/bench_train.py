"""End-to-end training throughput: env steps/s including the learner, and the wall time of a
1e5-step full-QSNE run (configs/qsne.toml: 16 envs x 128 steps, 4 epochs x 16 minibatches;
configs/paper.toml has the paper's 10 x 4), compile time reported apart.

    python experiments/bench_train.py [--config configs/qsne.toml] [--steps 100000]

Writes experiments/results/bench_train.json.
"""

import argparse
import json
import os
import platform
import time
from pathlib import Path

import jax
import numpy as np

from qsne_jax.cli import enable_compilation_cache
from qsne_jax.config import load_config
from qsne_jax.train import ppo
from qsne_jax.train.loop import Trainer

ROOT = Path(__file__).resolve().parent.parent


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--config", default=str(ROOT / "configs" / "qsne.toml"))
    ap.add_argument("--steps", type=int, default=100_000)
    ap.add_argument("--seeds", type=int, default=1)
    ap.add_argument("--chunk", type=int, default=7, help="updates per jitted chunk")
    ap.add_argument("--out", default=str(ROOT / "experiments" / "results" / "bench_train.json"))
    args = ap.parse_args()
    enable_compilation_cache()
    cfg = load_config(args.config, [f"ppo.total_steps={args.steps}"])
    trainer = Trainer(cfg, list(range(args.seeds)))
    n = trainer.n_updates
    t0 = time.perf_counter()
    ts = trainer.init()
    jax.block_until_ready(ts)
    init_s = time.perf_counter() - t0
    chunk = trainer.chunk_fn(args.chunk)
    t0 = time.perf_counter()
    compiled = chunk.lower(ts).compile()
    compile_s = time.perf_counter() - t0
    done, t_run = 0, 0.0
    while done + args.chunk <= n:
        t0 = time.perf_counter()
        ts, m = compiled(ts)
        jax.block_until_ready(ts)
        t_run += time.perf_counter() - t0
        done += args.chunk
    steps = done * ppo.samples_per_update(cfg) * args.seeds
    result = dict(
        machine=dict(cpu=platform.processor() or platform.machine(), cores=os.cpu_count(), jax=jax.__version__,
                     load_avg_1min=os.getloadavg()[0]),
        config=Path(args.config).name,
        seeds=args.seeds,
        updates=done,
        env_steps=steps,
        samples_per_update=ppo.samples_per_update(cfg),
        epochs=cfg.ppo.epochs,
        num_minibatches=cfg.ppo.num_minibatches,
        init_s=init_s,
        compile_s=compile_s,
        run_s=t_run,
        steps_per_s=steps / t_run,
        wall_s_for_1e5_steps_excl_compile=1e5 / (steps / t_run) * args.seeds,
        final_success_rate=float(np.nanmean(np.asarray(m["success_rate"]))),
    )
    print(json.dumps(result, indent=2))
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(json.dumps(result, indent=2))


if __name__ == "__main__":
    main()
