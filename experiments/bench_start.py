"""Start-up of a training run as `qsne train` meets it: wall seconds from ``train()`` to the end
of its first and of its second chunk, cold (no persistent compilation cache), then a third
chunk of one update, with the chunk times read from the run's MCAP stamps. The second chunk
shows whether the chunk program was compiled again (on several devices it was, before e2288ef:
the state came back split); the third, whether a run's shorter last chunk compiles a program of
its own (it did, before the chunk program took its update count as an argument).

    python experiments/bench_start.py [--config configs/qsne.toml] [--chunk 13] [--seeds 1] [--out PATH]
    XLA_FLAGS=--xla_force_host_platform_device_count=1 python experiments/bench_start.py  # one device (default: one per core)

Writes experiments/results/bench_start.json (default), with machine, devices and load.
"""

import argparse
import json
import os
import platform
import shutil
import tempfile
import time
from pathlib import Path

import jax

from qsne_jax.config import load_config
from qsne_jax.logs.mcap_read import McapLogReader
from qsne_jax.train import loop

ROOT = Path(__file__).resolve().parent.parent


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--config", default=str(ROOT / "configs" / "qsne.toml"))
    ap.add_argument("--chunk", type=int, default=13, help="updates per chunk (the peer script's interval)")
    ap.add_argument("--seeds", type=int, default=1)
    ap.add_argument("--out", default=str(ROOT / "experiments" / "results" / "bench_start.json"))
    args = ap.parse_args()
    load0 = os.getloadavg()[0]
    cfg = load_config(args.config, [f"log.updates_per_chunk={args.chunk}"])
    seeds = list(range(args.seeds))
    run = Path(tempfile.mkdtemp()) / "run"
    t0_ns = time.time_ns()
    loop.train(cfg, seeds, run, quiet=True, max_updates=2 * args.chunk + 1)
    stamps = McapLogReader(run / "train.mcap").update_times_ns()
    first_s = (stamps[args.chunk] - t0_ns) / 1e9
    second_s = (stamps[2 * args.chunk] - stamps[args.chunk]) / 1e9
    short_s = (stamps[2 * args.chunk + 1] - stamps[2 * args.chunk]) / 1e9
    shutil.rmtree(run.parent, ignore_errors=True)
    result = dict(
        machine=dict(cpu=platform.processor() or platform.machine(), cores=os.cpu_count(), jax=jax.__version__,
                     devices=len(jax.devices()), xla_flags=os.environ.get("XLA_FLAGS", ""),
                     load_avg_1min_start=load0, load_avg_1min_end=os.getloadavg()[0]),
        config=Path(args.config).name, seeds=args.seeds, updates_per_chunk=args.chunk,
        train_to_first_chunk_end_s=first_s, second_chunk_s=second_s, train_to_second_chunk_end_s=first_s + second_s,
        short_third_chunk_s=short_s, short_third_chunk_updates=1,
    )
    print(json.dumps(result, indent=2))
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(json.dumps(result, indent=2))


if __name__ == "__main__":
    main()
