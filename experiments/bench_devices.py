"""One XLA CPU device against one per core (the default since qsne_jax/devices.py), as an A/B:
the warm update program of ``qsne train`` timed in fresh processes, alternating the two
device counts round by round (the order reversed in odd rounds since 2026-12-22), so that this
VM's drift (up to 2x within an hour) falls on both.

    python experiments/bench_devices.py [--config configs/qsne.toml] [--rounds 3]
    python experiments/bench_devices.py --flags default= noynn=--xla_cpu_experimental_ynn_fusion_type=

With ``--flags NAME=XLA_FLAGS ...`` the rounds alternate over those XLA flag sets instead (each
on the default device count, one per core), the first set the baseline of the speed-ups.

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
    ap.add_argument("--flags", nargs="+", metavar="NAME=XLA_FLAGS",
                    help="A/B of XLA flag sets (the first the baseline) instead of device counts")
    ap.add_argument("--child", action="store_true", help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.child:
        return child(args.config)
    from qsne_jax.devices import cores, set_host_device_count

    # each side: (XLA_FLAGS to run with, or None for the caller's, device count)
    if args.flags:
        sides = {name: (flags, cores()) for name, _, flags in (f.partition("=") for f in args.flags)}
        if len(sides) < 2 or len(sides) != len(args.flags):
            ap.error("--flags needs two or more NAME=XLA_FLAGS sets with distinct names")
    else:
        sides = {"1": (None, 1), str(cores()): (None, cores())}
    names = list(sides)
    rounds = []
    for r in range(args.rounds):
        row = {}
        for name in (names if r % 2 == 0 else names[::-1]):
            env = dict(os.environ)
            flags, n = sides[name]
            if flags is not None:
                env["XLA_FLAGS"] = flags
            set_host_device_count(n, env)
            t0, s0 = cpu_ticks()
            out = subprocess.run([sys.executable, __file__, "--child", "--config", args.config], env=env,
                                 capture_output=True, text=True, check=True)
            t1, s1 = cpu_ticks()
            res = json.loads(out.stdout.strip().splitlines()[-1])
            res["steal_share"] = (s1 - s0) / max(1, t1 - t0)
            res["env_steps_per_s"] = res["env_steps_per_update"] / res["update_s"]
            res["xla_flags"] = env.get("XLA_FLAGS", "")
            row[name] = res
            print(f"round {r}: {name} {res['update_s']:.3f} s per update "
                  f"({res['env_steps_per_s']:,.0f} env steps/s), steal {res['steal_share']:.1%}", flush=True)
        rounds.append(row)
        write(args, names, rounds, cores())


def write(args, names: list[str], rounds: list[dict], cores: int) -> None:
    """The JSON of the rounds so far: each side's speed-up over the first per round."""
    base = names[0]
    speedup = {n: [r[base]["update_s"] / r[n]["update_s"] for r in rounds] for n in names[1:]}
    result = dict(config=Path(args.config).name, cores=cores, load_avg_1min_end=os.getloadavg()[0],
                  baseline=base, rounds=rounds,
                  faster_than_baseline_in={n: sum(s > 1 for s in v) for n, v in speedup.items()},
                  speedup_per_round=speedup)
    Path(args.out).write_text(json.dumps(result, indent=2))
    for n, v in speedup.items():
        print(f"{n} against {base}: faster in {result['faster_than_baseline_in'][n]} of {len(rounds)} rounds; "
              f"speed-up {', '.join(f'{s:.2f}x' for s in v)} -> {args.out}", flush=True)


if __name__ == "__main__":
    main()
