"""One XLA CPU device against one per core (the default since qsne_jax/devices.py), as an A/B:
the warm update program of ``qsne train`` timed in fresh processes, alternating the two
device counts round by round, so that this VM's drift (up to 2x within an hour) falls on both.

    python experiments/bench_devices.py [--config configs/qsne.toml] [--rounds 3]

Each child builds the trainer, compiles the one-update chunk (from the persistent compilation
cache after the first round), runs 2 updates to warm up, then 3 repeats of 4 updates; it reports
the best repeat's seconds per update. The share of CPU time the hypervisor stole during each
child (``/proc/stat``) is recorded beside it. Writes experiments/results/bench_devices.json.
"""

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def child(config: str) -> None:
    import qsne_jax  # noqa: F401  (splits the host per XLA_FLAGS, before JAX starts)
    import jax

    from qsne_jax.compile_cache import enable_compilation_cache
    from qsne_jax.config import load_config
    from qsne_jax.train import ppo
    from qsne_jax.train.loop import Trainer

    enable_compilation_cache()
    cfg = load_config(config, [])
    tr = Trainer(cfg, [0])
    ts = tr.place(tr.init())
    f, one = tr.chunk_fn(1), jax.numpy.int32(1)
    for _ in range(2):
        ts, _ = f(tr.place(ts), one)
    jax.block_until_ready(ts)
    reps = []
    for _ in range(3):
        t0 = time.perf_counter()
        for _ in range(4):
            ts, _ = f(tr.place(ts), one)
        jax.block_until_ready(ts)
        reps.append((time.perf_counter() - t0) / 4)
    print(json.dumps(dict(devices=tr.n_devices, update_s=min(reps), repeats_s=reps,
                          env_steps_per_update=ppo.samples_per_update(cfg))))


def cpu_ticks() -> tuple[int, int]:
    """(all, stolen) CPU ticks since boot."""
    f = [int(x) for x in Path("/proc/stat").read_text().split("\n")[0].split()[1:]]
    return sum(f), f[7]


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--config", default=str(ROOT / "configs" / "qsne.toml"))
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--out", default=str(ROOT / "experiments" / "results" / "bench_devices.json"))
    ap.add_argument("--child", action="store_true", help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.child:
        return child(args.config)
    from qsne_jax.devices import cores, set_host_device_count

    rounds = []
    for r in range(args.rounds):
        row = {}
        for n in (1, cores()):
            env = dict(os.environ)
            set_host_device_count(n, env)
            t0, s0 = cpu_ticks()
            out = subprocess.run([sys.executable, __file__, "--child", "--config", args.config], env=env,
                                 capture_output=True, text=True, check=True)
            t1, s1 = cpu_ticks()
            res = json.loads(out.stdout.strip().splitlines()[-1])
            res["steal_share"] = (s1 - s0) / max(1, t1 - t0)
            res["env_steps_per_s"] = res["env_steps_per_update"] / res["update_s"]
            row[str(n)] = res
            print(f"round {r}: {n} device(s) {res['update_s']:.3f} s per update "
                  f"({res['env_steps_per_s']:,.0f} env steps/s), steal {res['steal_share']:.1%}", flush=True)
        rounds.append(row)
    n = str(cores())
    result = dict(config=Path(args.config).name, cores=cores(), load_avg_1min_end=os.getloadavg()[0],
                  rounds=rounds,
                  per_core_faster_in=sum(r[n]["update_s"] < r["1"]["update_s"] for r in rounds),
                  speedup_per_round=[r["1"]["update_s"] / r[n]["update_s"] for r in rounds])
    Path(args.out).write_text(json.dumps(result, indent=2))
    print(f"one device per core faster in {result['per_core_faster_in']} of {args.rounds} rounds; "
          f"speed-up {', '.join(f'{s:.2f}x' for s in result['speedup_per_round'])} -> {args.out}")


if __name__ == "__main__":
    main()
