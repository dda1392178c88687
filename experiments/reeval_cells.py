"""Re-evaluate finished study cells with the current code and compare trial by trial with what
the cell recorded: does a change of the env or the evaluation path alter any stored result?

    python experiments/reeval_cells.py experiments/results/ablate_deviations --cells no_shield paper \
        --out experiments/results/reeval_deviations.json

A cell needs its run folder (``cells/<id>/run/``, gitignored: only the machine that trained it
has it). Each cell's latest checkpoint runs on the cell's own evaluation trials (the same config,
worlds, seeds and trial keys as ``qsne ablate``); a trial matches when its outcome (success,
collision) and its step count are the recorded ones; the largest path-length difference of the
matching trials is reported apart for collided and other trials.
"""

from __future__ import annotations

import argparse
import csv
import json
import os
import platform
import time
from pathlib import Path

from qsne_jax.ablate.cells import eval_config
from qsne_jax.ablate.spec import Cell
from qsne_jax.compile_cache import enable_compilation_cache
from qsne_jax.evaluate.run import evaluate_seeds
from qsne_jax.train.run_folder import load_params


def _recorded(cdir: Path) -> dict[tuple, dict]:
    with open(cdir / "trials.csv", newline="") as f:
        return {(r["world"], int(r["seed"]), int(r["trial"])): r for r in csv.DictReader(f)}


def reeval(cdir: Path) -> dict:
    """One cell: its trials now against its ``trials.csv``."""
    cell = Cell.from_json(json.loads((cdir / "cell.json").read_text()))
    _, seeds, params, update = load_params(cdir / "run")  # raises, naming it, without a checkpoint
    cfg = cell.config()
    old = _recorded(cdir)
    t0 = time.perf_counter()
    rows = [r for world in cell.eval_worlds
            for r in evaluate_seeds(eval_config(cfg, cell.eval_set, world), list(seeds), params, cell.trials)]
    wall_s = time.perf_counter() - t0
    diffs, path_m = [], {"collided": 0.0, "not_collided": 0.0}
    for r in rows:
        o = old[(r["world"], r["seed"], r["trial"])]
        then = (o["success"] == "True", int(o["collisions"]), int(o["steps"]))
        now = (bool(r["success"]), int(r["collisions"]), int(r["steps"]))
        if then != now:
            diffs.append(dict(world=r["world"], seed=r["seed"], trial=r["trial"], recorded=then, now=now))
        elif r["path_length_m"] == r["path_length_m"]:  # not NaN
            k = "collided" if now[1] else "not_collided"
            path_m[k] = max(path_m[k], abs(float(o["path_length_m"]) - r["path_length_m"]))
    return dict(cell=cdir.name, variant=cell.variant, update=update, trials=len(rows),
                success_recorded=sum(o["success"] == "True" for o in old.values()),
                success_now=sum(bool(r["success"]) for r in rows),
                collided_recorded=sum(int(o["collisions"]) for o in old.values()),
                collided_now=sum(int(r["collisions"]) for r in rows),
                matching=len(rows) - len(diffs), differing=diffs,
                max_path_length_diff_m_of_matching=path_m, eval_wall_s=wall_s)


def main(argv: list[str] | None = None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("study", help="a study's results folder (holds cells/)")
    ap.add_argument("--cells", nargs="*", default=None,
                    help="variants to re-evaluate (default: every cell that has its run folder)")
    ap.add_argument("--out", default=None, help="JSON to write")
    args = ap.parse_args(argv)
    enable_compilation_cache()
    cells = sorted(p for p in (Path(args.study) / "cells").iterdir() if (p / "run").is_dir())
    if args.cells is not None:
        cells = [p for p in cells if p.name.split("__")[0] in args.cells]
    if not cells:
        raise SystemExit(f"{args.study}: no cell with a run folder matches")
    out = dict(machine=dict(cpu=platform.processor() or platform.machine(), cores=os.cpu_count(),
                            load_avg_1_5_15min_start=list(os.getloadavg())), study=str(args.study), cells=[])
    for cdir in cells:
        res = reeval(cdir)
        out["cells"].append(res)
        print(f"{res['variant']:<16} {res['matching']}/{res['trials']} trials as recorded; success "
              f"{res['success_recorded']} -> {res['success_now']}, collided {res['collided_recorded']} -> "
              f"{res['collided_now']} ({res['eval_wall_s']:.0f} s)", flush=True)
        if args.out:  # after every cell: an interrupted run keeps what it measured
            out["machine"]["load_avg_1_5_15min_end"] = list(os.getloadavg())
            Path(args.out).write_text(json.dumps(out, indent=2))
    return out


if __name__ == "__main__":
    main()
