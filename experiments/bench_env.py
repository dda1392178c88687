"""Env steps/s for batch 1, 16, 64, 256 in every world -> experiments/results/bench_env.json.

    python experiments/bench_env.py [--steps 200]

Same as ``qsne bench-env --out experiments/results/bench_env.json``.
"""

import sys
from pathlib import Path

from qsne_jax.cli import main

if __name__ == "__main__":
    out = Path(__file__).resolve().parent / "results" / "bench_env.json"
    sys.exit(main(["bench-env", "--out", str(out), *sys.argv[1:]]))
