"""A stand-in for ``cells.run_cell`` that writes a cell's files in milliseconds, so the runner's
bookkeeping (resume, failures, processes, Ray) is tested without training. Importable by name
from spawned processes (they inherit sys.path) and by Ray workers (PYTHONPATH in runtime_env)."""

import csv
import json
from pathlib import Path

from qsne_jax.ablate.cells import TRIAL_FIELDS, is_finished, write_atomic
from qsne_jax.ablate.spec import Cell

# success of trial t for each variant: "good" succeeds on even trials, others on none
SUCCESS = {"good": lambda t: t % 2 == 0}


def fake_cell(cell_json: dict, study_dir: str) -> dict:
    cell = Cell.from_json(cell_json)
    cdir = Path(study_dir) / "cells" / cell.cell_id
    if is_finished(cdir):
        return {"cell_id": cell.cell_id, "status": "skipped"}
    with open(Path(study_dir) / "calls.log", "a") as f:  # one line per training, across processes
        f.write(cell.cell_id + "\n")
    if cell.variant == "broken":
        raise RuntimeError("this variant always fails")
    cdir.mkdir(parents=True, exist_ok=True)
    ok = SUCCESS.get(cell.variant, lambda t: False)
    with open(cdir / "trials.csv", "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=TRIAL_FIELDS)
        w.writeheader()
        for world in cell.eval_worlds:
            for shield in (False, True):  # the policy alone, then with the shield: it never collides
                for seed in cell.seeds:
                    for t in range(cell.trials):
                        s = ok(t)
                        coll = int(not s and t % 3 == 0 and not shield)
                        w.writerow({"variant": cell.variant, "train_world": cell.world, "world": world, "shield": shield,
                                    "seed": seed, "trial": t,
                                    "success": s, "path_length_m": 5.0 + t if s else 1.0, "time_to_goal_s": 10.0 + t if s
                                    else float("nan"), "collisions": coll, "timeout": not s and not coll, "steps": 100,
                                    "trigger_rate": 0.1, "shield_rate": 0.25 if shield else 0.0, "staleness_s": 0.5,
                                    "layout": 0, "start_x_m": t, "start_y_m": 0.0, "goal_x_m": t + 3.0, "goal_y_m": 1.0})
    curves = {str(s): {"step": [32.0, 64.0, 96.0], "success_rate": [0.0, 0.5, 0.9], "episodic_return": [1, 2, 3],
                       "entropy": [1.0, 0.8, 0.6], "steps_to_goal": [None, None, None], "steps_per_s": [1, 1, 1]}
              for s in cell.seeds}
    write_atomic(cdir / "curves.json", json.dumps(curves))
    per_seed = {str(s): {"steps_to_threshold": 96.0, "early_entropy_nats": 0.9, "final_step": 96.0} for s in cell.seeds}
    res = {"cell_id": cell.cell_id, "status": "ok", "variant": cell.variant, "world": cell.world,
           "eval_worlds": list(cell.eval_worlds), "seeds": list(cell.seeds), "trials": cell.trials, "update": 3,
           "env_steps_per_seed": 96, "train_wall_s": 1.0, "eval_wall_s": 1.0, "per_seed": per_seed,
           "params": {"encoder": 48, "total": 1000}}
    write_atomic(cdir / "result.json", json.dumps(res))
    return res


def slow_cell(cell_json: dict, study_dir: str) -> dict:
    """A cell that trains for up to a minute, logging its start and, if interrupted (SIGINT),
    its stop a second later (the checkpoint), and then stays unfinished like a real cell
    (``KeyboardInterrupt`` out)."""
    import time

    cell = Cell.from_json(cell_json)
    log = Path(study_dir) / "calls.log"
    with open(log, "a") as f:
        f.write(f"start {cell.cell_id}\n")
    try:
        for _ in range(600):
            time.sleep(0.1)
    except KeyboardInterrupt:
        time.sleep(1.0)  # its checkpoint being written: a second SIGINT now would cut it short
        with open(log, "a") as f:
            f.write(f"stopped {cell.cell_id}\n")
        raise
    return fake_cell(cell_json, study_dir)
