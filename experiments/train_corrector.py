"""Train the scan corrector (agent/scan_corrector.py) by supervised regression against the clean
scan, on recordings of layouts the mapping experiment never maps, and report its range error
beside the raw and the fused stream's on held-out layouts.

Data: the mapping experiment's scripted exploration routes (mapping/pipeline.py
``record_world``: pure pursuit on the true pose, standard degradation) in each of ``--worlds``,
layouts (world seeds) ``--train-seeds`` for training and ``--val-seed`` for the report; the
mapping experiment maps layout 0, so none of its scans is trained on. Every ``--every``-th scan
of a route is a sample (the last HISTORY degraded scans seen from its pose, and the clean scan).

    python experiments/train_corrector.py [--worlds office indoor outdoor parking lab]
        [--train-seeds 1 2] [--val-seed 3] [--trials 2] [--steps 3000] [--batch 64] [--lr 1e-3]

Writes qsne_jax/data/scan_corrector.npz (the parameters: the project's trained corrector, read by
experiments/mapping.py, ``qsne map --corrector`` and ``qsne eval --corrector``) and
experiments/results/scan_corrector.json: the loss curve, and per held-out world the mean |range
- clean| (m) over rays with a clean return within 15 m, for raw (its valid rays), fused (its
valid rays), the corrector's corrected range on every ray (ungated), its corrected scan on every
ray (scan) and on its kept rays (the readings it passes through), with the share of those rays
each stream covers, and the share of rays its head calls reading, corrected and null.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from qsne_jax.agent import scan_corrector as sc
from qsne_jax.compile_cache import enable_compilation_cache
from qsne_jax.config import load_config
from qsne_jax.evaluate.stats import json_ready
from qsne_jax.mapping.pipeline import MappingSettings, history_stream, record_world
from qsne_jax.train import optim
from qsne_jax.provenance import provenance


ROOT = Path(__file__).resolve().parent.parent


def samples(world: str, seed: int, trials: int, every: int) -> tuple[np.ndarray, np.ndarray]:
    """(scan histories (n, HISTORY, 720), clean scans (n, 720)) of ``trials`` routes in layout
    ``seed``."""
    rec, _, _ = record_world(load_config(None), world, [], MappingSettings(trials=trials, pose_modes=("gt",)), seed)
    hist = history_stream(rec, sc.HISTORY)
    keep = np.zeros(rec.noisy_m.shape[:2], bool)
    for i in range(trials):  # the route, not the idle time after it
        end = int(np.argmax(rec.route_done[i])) or rec.noisy_m.shape[1]
        keep[i, :end:every] = True
    return hist[keep], rec.clean_m[keep]


def errors(hist: np.ndarray, ranges: np.ndarray, scan: np.ndarray, corrected: np.ndarray, clean: np.ndarray) -> dict:
    """Mean |range - clean| (m) over rays with a clean return within RANGE_M, per stream over the
    rays it has (raw and fused: valid rays; ungated, the corrected range, and scan, the output's
    range: all; corrected: the output's kept rays), and the share of rays it has."""
    fused = np.asarray(jax.jit(jax.vmap(sc.fused))(jnp.asarray(hist)))
    ret = clean < sc.RANGE_M
    out = {}
    for name, r in (("raw", hist[:, 0]), ("fused", fused), ("ungated", ranges), ("scan", scan), ("corrected", corrected)):
        has = ret & (r >= 0.0)
        out[name] = dict(mean_abs_error_m=float(np.abs(np.minimum(r, sc.RANGE_M) - clean)[has].mean()),
                         coverage=float(has.sum() / ret.sum()))
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--worlds", nargs="+", default=["office", "indoor", "outdoor", "parking", "lab"])
    ap.add_argument("--train-seeds", nargs="+", type=int, default=[1, 2])
    ap.add_argument("--val-seed", type=int, default=3)
    ap.add_argument("--trials", type=int, default=2)
    ap.add_argument("--every", type=int, default=2)
    ap.add_argument("--steps", type=int, default=3000)
    ap.add_argument("--batch", type=int, default=64)
    ap.add_argument("--lr", type=float, default=1e-3)
    ap.add_argument("--out", default=str(ROOT / "qsne_jax" / "data" / "scan_corrector.npz"))
    ap.add_argument("--results", default=str(ROOT / "experiments" / "results" / "scan_corrector.json"))
    ap.add_argument("--report-only", action="store_true",
                    help="no training: report the parameters at --out again (after a change to how the corrected "
                         "scan is read from the network), keeping the training record of --results")
    args = ap.parse_args()
    if args.val_seed in args.train_seeds or 0 in args.train_seeds + [args.val_seed]:
        raise SystemExit("--val-seed must differ from --train-seeds, and neither may be 0 (the mapped layout)")
    enable_compilation_cache()
    if args.report_only:
        params, meta = sc.load(args.out)
        before = json.loads(Path(args.results).read_text())
        if before.get("settings") != meta:
            raise SystemExit(f"--report-only: {args.results} does not record the training of {args.out}")
        report(args, params, meta, before["command"], before["curve"], before["train_wall_s"], before["provenance"])
        return
    t0 = time.time()
    parts = [samples(w, s, args.trials, args.every) for w in args.worlds for s in args.train_seeds]
    hist, clean = (np.concatenate([p[k] for p in parts]) for k in range(2))
    print(f"{len(hist)} training scans from {len(parts)} recordings ({time.time() - t0:.0f} s)", flush=True)

    params = sc.init(jax.random.PRNGKey(0))
    opt = optim.init(params)

    @jax.jit
    def step(params, opt, h, c):
        value, grads = jax.value_and_grad(sc.loss)(params, h, c)
        params, opt = optim.update(grads, opt, params, args.lr, max_grad_norm=1.0)
        return params, opt, value

    rng = np.random.default_rng(0)
    curve, t1 = [], time.time()
    for i in range(args.steps):
        idx = rng.integers(0, len(hist), args.batch)
        params, opt, value = step(params, opt, jnp.asarray(hist[idx]), jnp.asarray(clean[idx]))
        if i % 100 == 0 or i == args.steps - 1:
            curve.append(dict(step=i, loss=float(value)))
            print(f"step {i}: loss {float(value):.4f}", flush=True)
    train_s = time.time() - t1
    meta = dict(worlds=args.worlds, train_seeds=args.train_seeds, steps=args.steps, batch=args.batch, lr=args.lr,
                scans=len(hist), history=sc.HISTORY, tol_m=sc.TOL_M)
    sc.save(args.out, params, meta)  # before the report: nothing trained is lost if it fails
    print(f"wrote {args.out}", flush=True)
    report(args, params, meta, " ".join(["python", "experiments/train_corrector.py"] + sys.argv[1:]), curve,
           round(train_s, 1), provenance())


def report(args, params: dict, meta: dict, command: str, curve: list, train_s: float, trained: dict) -> None:
    """Validation on the held-out layout, written with the training's record to --results."""
    @jax.jit
    def ranges_and_choices(params, h):
        ranges, logits = jax.vmap(sc.predict, in_axes=(None, 0))(params, h)
        return ranges, sc.choose(logits)

    val = {}
    for w in args.worlds:
        h, c = samples(w, args.val_seed, 1, args.every)
        ranges, choice = (np.concatenate(p) for p in zip(*[ranges_and_choices(params, jnp.asarray(h[i:i + 512]))
                                                           for i in range(0, len(h), 512)]))
        scan, kept = (np.asarray(a) for a in sc.corrected_scan(h[:, 0], ranges, choice))
        val[w] = dict(errors(h, ranges, scan, sc.kept_only(scan, kept), c), scans=len(h),
                      choice_share={name: float((choice == k).mean()) for k, name in enumerate(sc.CHOICES)})
        print(w, {k: (round(v["mean_abs_error_m"], 3), round(v["coverage"], 2)) for k, v in val[w].items()
                  if k in ("raw", "fused", "ungated", "scan", "corrected")}, val[w]["choice_share"], flush=True)
    out = dict(command=command, settings=meta,
               params=str(Path(args.out).relative_to(ROOT)) if Path(args.out).is_relative_to(ROOT) else args.out,
               range_m=sc.RANGE_M, p_keep=sc.P_KEEP, curve=curve, train_wall_s=train_s, validation_seed=args.val_seed,
               validation=val, provenance=trained,
               report=dict(command=" ".join(["python", "experiments/train_corrector.py"] + sys.argv[1:]),
                           provenance=provenance()))
    Path(args.results).write_text(json.dumps(json_ready(out), indent=1, allow_nan=False))
    print(f"wrote {args.results}")


if __name__ == "__main__":
    main()
