"""How hard is the task? A hand-written reactive controller on the evaluation trials.

The controller sees the true body-frame goal and either the clean scan (an oracle no agent
has) or the degraded scan the agents get (nulls read as 30 m). It steers at the goal bearing,
turns towards the more open side when the closest ray in the front +-29 deg is nearer than
1.2 m, and slows down near obstacles. Nothing is learned: it bounds what a purely reactive
policy without memory can do, and a random policy is the floor.

    python experiments/scripted_baseline.py [--worlds office lab] [--trials 128]

Writes experiments/results/scripted_baseline.json. Trials are the evaluation trials
(evaluate/trials.py keys), so the first 10 are exactly the ones `qsne eval` runs.
"""

import argparse
import json
import os
import platform
import time
from pathlib import Path

import jax
import jax.numpy as jnp

from qsne_jax.compile_cache import enable_compilation_cache
from qsne_jax.config import load_config
from qsne_jax.env.nav import NavEnv
from qsne_jax.baselines.scripted import command
from qsne_jax.evaluate.trials import run_commands

ROOT = Path(__file__).resolve().parent.parent
RESULTS = ROOT / "experiments" / "results"


def run(cfg, trials: int, scan: str) -> dict:
    env = NavEnv(cfg)

    def commands(s, _):
        src = s.info["clean_scan"] if scan == "clean" else s.obs[:, :720]
        return jax.vmap(command)(s.obs, src)

    succ, coll, steps = run_commands(cfg, env, commands, trials)
    return dict(
        success_rate=float(succ.mean()),
        collision_rate=float(coll.mean()),
        timeout_rate=float((~succ & ~coll).mean()),
        first10_success=int(succ[:10].sum()),
        mean_steps_success=float(steps[succ].mean()) if succ.any() else None,
    )


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--worlds", nargs="+", default=["office"])
    ap.add_argument("--trials", type=int, default=128)
    ap.add_argument("--set", action="append", default=[], help="config override, e.g. world.start_goal_max_m=5")
    ap.add_argument("--tag", default="")
    args = ap.parse_args()
    enable_compilation_cache()
    out = dict(
        machine=dict(cpu=platform.processor() or platform.machine(), cores=os.cpu_count(), jax=jax.__version__,
                     load_avg_1m_at_start=os.getloadavg()[0]),
        trials=args.trials, overrides=args.set, worlds={},
    )
    for world in args.worlds:
        cfg = load_config(ROOT / "configs" / "qsne.toml", [f"world.name={world}", *args.set])
        w = cfg.world
        out["worlds"][world] = dict(start_goal_m=[w.start_goal_min_m, w.start_goal_max_m], horizon=cfg.env.horizon)
        for scan in ("clean", "degraded"):
            t = time.time()
            r = run(cfg, args.trials, scan)
            r["wall_s"] = round(time.time() - t, 1)
            out["worlds"][world][scan] = r
            print(world, scan, r, flush=True)
    RESULTS.mkdir(parents=True, exist_ok=True)
    path = RESULTS / f"scripted_baseline{args.tag}.json"
    path.write_text(json.dumps(out, indent=2))
    print("wrote", path)


if __name__ == "__main__":
    main()
