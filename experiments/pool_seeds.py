"""Pool one variant's seeds over several ``learn_office.py`` results (seeds trained in separate
runs, e.g. 0-2 and then 3-4): per-seed rates side by side and t CIs over all of them.

The runs must be the same experiment: the same training config, the same
protocol (world, degradation, trials) and disjoint seeds; anything else is refused.

    python experiments/pool_seeds.py risk_td3 experiments/results/learn_office_risk.json \
        experiments/results/learn_office_risk_s34.json --out experiments/results/pool_risk_td3.json
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from qsne_jax.evaluate.stats import describe

SPLITS = ("eval_training_layouts", "eval_unseen_layouts")
RATES = ("success", "collision", "timeout")


def pool(variant: str, results: list[dict], names: list[str]) -> dict:
    """The variant's per-seed rates of every result, pooled; ``names`` label the sources."""
    runs = []
    for name, res in zip(names, results):
        if variant not in res.get("variants", {}):
            raise SystemExit(f"{name}: no variant {variant!r} (has {sorted(res.get('variants', {}))})")
        runs.append(res["variants"][variant])
    first = runs[0]
    for name, res, v in zip(names[1:], results[1:], runs[1:]):
        if v["config"] != first["config"]:
            diff = sorted(k for k in set(first["config"]) | set(v["config"]) if first["config"].get(k) != v["config"].get(k))
            raise SystemExit(f"{name}: {variant} was trained with another config (sections differ: {diff})")
        for k in ("world", "degradation", "trials"):
            if res["protocol"].get(k) != results[0]["protocol"].get(k):
                raise SystemExit(f"{name}: protocol {k} differs: {res['protocol'].get(k)!r} vs {results[0]['protocol'].get(k)!r}")
    out = dict(variant=variant, sources=names, protocol={k: results[0]["protocol"].get(k) for k in ("world", "degradation", "trials")},
               train=[dict(source=n, **v["train"]) for n, v in zip(names, runs)])
    for split in SPLITS:
        per_seed = [dict(r, source=n) for n, v in zip(names, runs) for r in v[split]["per_seed"]]
        seeds = [r["seed"] for r in per_seed]
        if len(set(seeds)) != len(seeds):
            raise SystemExit(f"{split}: seeds repeat across the runs: {seeds}")
        out[split] = dict(per_seed=per_seed, over_seeds={k: describe([r[k] for r in per_seed]) for k in RATES})
    return out


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("variant")
    ap.add_argument("results", nargs="+", type=Path, help="learn_office.py result JSONs")
    ap.add_argument("--out", type=Path, required=True)
    args = ap.parse_args()
    results = [json.loads(p.read_text()) for p in args.results]
    out = pool(args.variant, results, [p.name for p in args.results])
    args.out.write_text(json.dumps(out, indent=2))
    for split in SPLITS:
        s = out[split]
        per = " / ".join(f"{100 * r['success']:.0f}" for r in s["per_seed"])
        m = s["over_seeds"]["success"]
        print(f"{args.variant} {split}: success {100 * m['mean']:.1f} % ({per}; seeds "
              f"{[r['seed'] for r in s['per_seed']]}), t-CI {100 * m['ci_low']:.1f}-{100 * m['ci_high']:.1f} %, "
              f"collided {100 * s['over_seeds']['collision']['mean']:.1f} %, timed out {100 * s['over_seeds']['timeout']['mean']:.1f} %")
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
