"""Training curves of several ``learn_office.py`` results in one figure (success, collision and
time-out rates of the training episodes against env steps and against wall seconds), e.g. the
learned baselines beside QSNE. Each run is its own line (a variant trained in two runs, seeds
0-2 and 3-4, gets two: their wall clocks are not one clock); the random and scripted floors come
from the first result that has them.

    python experiments/plot_learning.py experiments/results/learn_office_qsne_shield.json \
        experiments/results/learn_office_td3_lr3e4.json experiments/results/learn_office_risk.json \
        experiments/results/learn_office_risk_s34.json --out experiments/results/learning_baselines.png
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from qsne_jax.logs.plot import plot_protocol_curves


def lines(results: list[dict]) -> dict:
    """learn_office's plot input with one entry per (run, variant), named by its seeds."""
    out: dict = {"variants": {}, "floors": {}}
    for res in results:
        out["floors"] = out["floors"] or res.get("floors", {})
        for variant, v in res.get("variants", {}).items():
            seeds = sorted(v.get("curves", {}), key=int)
            name = f"{variant}, seeds {','.join(seeds)}"
            if name in out["variants"]:
                raise SystemExit(f"{name} appears in two results")
            out["variants"][name] = {"curves": v.get("curves", {})}
    return out


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("results", nargs="+", type=Path)
    ap.add_argument("--out", type=Path, required=True)
    args = ap.parse_args()
    out = lines([json.loads(p.read_text()) for p in args.results])
    plot_protocol_curves(out, args.out)
    print("drew " + "; ".join(out["variants"]) + f" -> {args.out}")


if __name__ == "__main__":
    main()
