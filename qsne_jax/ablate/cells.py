"""One cell of a study: train a config for all its seeds in one vmapped program, evaluate every
seed on the paper's fixed trials in each evaluation world, and write the results atomically.

Cell folder ``<study>/cells/<cell_id>/``:
  cell.json     the cell (variant, overrides, seeds, worlds), written first
  run/          the training run folder (``train/run_folder.py``); a half-finished one is resumed
  trials.csv    one row per (eval world, seed, trial)
  curves.json   the training curves per seed (step, success_rate, episodic_return, entropy)
  result.json   written last (atomically): its presence marks the cell as finished
  trials_long.csv, long.json  where the spec asks for long-band trials: the same rows at start-goal
                15-40 m, and (written last) their count; a finished cell without them, or with
                another count, is evaluated again at the long band only, from its checkpoint
  error.txt     the traceback of a failed attempt (removed when the cell later succeeds)

A cell's id ends in the hash of what decides its results (``Cell.key``), so two studies that
train the same config on the same seeds and trials share a cell: ``adopt`` copies a complete one
from a sibling study's folder under this study's variant name instead of training it again.

``run_cell`` is a plain top-level function of JSON-able arguments so a process pool or a Ray
task can run it; it never raises (a failure comes back as ``status="failed"``).
"""

from __future__ import annotations

import csv
import json
import math
import os
import time
import traceback
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from qsne_jax import obs_layout
from qsne_jax.ablate.spec import Cell
from qsne_jax.agent import policy
from qsne_jax.logs.metrics import EVAL_NAMES
from qsne_jax.agent.semantic_cache import load_tables
from qsne_jax.compile_cache import enable_compilation_cache
from qsne_jax.config import with_overrides
from qsne_jax.evaluate.run import band_config, evaluate_columns
from qsne_jax.logs.mcap_read import run_train_metrics
from qsne_jax.provenance import provenance
from qsne_jax.train import checkpoint, loop, ppo, run_folder

TRIAL_FIELDS = (("variant", "train_world", "world", "shield", "seed", "trial") + EVAL_NAMES
                + ("layout", "start_x_m", "start_y_m", "goal_x_m", "goal_y_m"))
CURVE_KEYS = ("step", "success_rate", "episodic_return", "entropy", "steps_to_goal", "steps_per_s")


def write_atomic(path: Path, text: str) -> None:
    """Write to a temp file beside ``path`` and rename: a reader never sees half a file."""
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    tmp.write_text(text)
    os.replace(tmp, path)


def is_finished(cell_dir: Path) -> bool:
    try:
        return json.loads((cell_dir / "result.json").read_text()).get("status") == "ok"
    except (FileNotFoundError, json.JSONDecodeError):
        return False


def long_done(cell_dir: Path, long_trials: int) -> bool:
    """The cell's long-band trials are there, as many as asked (none asked: done)."""
    if long_trials == 0:
        return True
    try:
        return json.loads((cell_dir / "long.json").read_text()).get("trials") == long_trials
    except (FileNotFoundError, json.JSONDecodeError):
        return False


def is_complete(cell_dir: Path, cell: Cell) -> bool:
    """Finished, and evaluated at the long band where the spec asks for it."""
    return is_finished(cell_dir) and long_done(cell_dir, cell.long_trials)


def steps_to_threshold(step: np.ndarray, success: np.ndarray, threshold: float) -> float:
    """First env step at which the training success rate reaches ``threshold``; NaN if never.
    ``step`` and ``success`` are (U,) per update (success NaN where no episode ended)."""
    ok = np.isfinite(success) & (success >= threshold)
    return float(step[np.argmax(ok)]) if ok.any() else float("nan")


def early_mean(step: np.ndarray, values: np.ndarray, early_steps: int) -> float:
    """Mean of ``values`` (U,) over updates whose env step is <= ``early_steps`` (at least the
    first update, so a run shorter than the window still reports a number)."""
    m = step <= early_steps
    m[0] = True
    v = values[m]
    v = v[np.isfinite(v)]
    return float(v.mean()) if len(v) else float("nan")


def _curves(run_dir: Path, seeds: tuple[int, ...]) -> dict:
    """{seed: {metric: list}} of the whole run (every part of a resumed one, ``run_train_metrics``)."""
    out: dict[str, dict[str, list]] = {}
    for topic, m in run_train_metrics(run_dir).items():
        seed = topic.rstrip("/").split("seed")[-1].split("/")[0]
        n = len(m.get("step", []))
        out[seed] = {k: [None if not math.isfinite(x) else float(x) for x in m.get(k, np.full(n, np.nan))]
                     for k in CURVE_KEYS}
    return {str(s): out.get(str(s), {k: [] for k in CURVE_KEYS}) for s in seeds}


def _latency_ms(cfg, params, tables, calls: int = 200) -> dict:
    """Batch-1 deterministic act (semantic step + network + head), jitted: median and p95 ms."""
    p = jax.tree.map(lambda x: x[0], params)
    act = policy.jit_act_batch(cfg, deterministic=True)
    carry = policy.init_carry(cfg, (1,))
    obs = jnp.full((1, obs_layout.OBS_SIZE), 5.0, jnp.float32)
    reset = jnp.zeros((1,), bool)
    key = jax.random.PRNGKey(0)
    jax.block_until_ready(act(p, tables, carry, obs, reset, key))
    times = []
    for _ in range(calls):
        t0 = time.perf_counter()
        carry, out = act(p, tables, carry, obs, reset, key)
        jax.block_until_ready(out.action)
        times.append((time.perf_counter() - t0) * 1e3)
    return {"median_ms": float(np.median(times)), "p95_ms": float(np.percentile(times, 95)), "calls": calls}


def run_cell(cell_json: dict, study_dir: str, quiet: bool = True) -> dict:
    """Train + evaluate one cell; returns {"cell_id", "status": "ok"|"failed"|"skipped", ...}."""
    cell = Cell.from_json(cell_json)
    cdir = Path(study_dir) / "cells" / cell.cell_id
    if is_complete(cdir, cell):
        return {"cell_id": cell.cell_id, "status": "skipped"}
    finished = is_finished(cdir)
    cdir.mkdir(parents=True, exist_ok=True)
    write_atomic(cdir / "cell.json", json.dumps(cell.to_json(), indent=2))
    t_start = time.perf_counter()
    try:
        if finished:  # trained and evaluated before the spec asked for the long band
            _long_band(cell, cdir)
            result = json.loads((cdir / "result.json").read_text())
        else:
            result = _run(cell, cdir, quiet)
    except KeyboardInterrupt:
        raise  # not a failure: the cell stays unfinished and resumes on the next run
    except Exception as e:  # noqa: BLE001 - a failed cell is reported, the study goes on
        write_atomic(cdir / "error.txt", traceback.format_exc())
        return {"cell_id": cell.cell_id, "status": "failed", "error": f"{type(e).__name__}: {e}",
                    "wall_s": time.perf_counter() - t_start}
    (cdir / "error.txt").unlink(missing_ok=True)
    return result


def _run(cell: Cell, cdir: Path, quiet: bool) -> dict:
    enable_compilation_cache()
    cfg = cell.config()
    seeds = list(cell.seeds)
    run_dir = cdir / "run"
    # resume a half-trained run (interrupted study); a run folder without checkpoint restarts
    resume = (run_dir / "config.json").is_file() and checkpoint.latest(run_dir) is not None
    t0 = time.perf_counter()
    loop.train(cfg, seeds, run_dir, resume=resume, quiet=quiet)
    if checkpoint.latest(run_dir) is None:
        # stopped before its first checkpoint: nothing to evaluate, not a failure
        raise KeyboardInterrupt("training stopped before its first checkpoint")
    # the run's own account (every part, a killed one's included); a run folder begun before
    # checkpoints recorded it: this process's training plus what an earlier one reported
    train_wall_s = checkpoint.read_meta(checkpoint.latest(run_dir)).get("train_wall_s")
    if train_wall_s is None:
        train_wall_s = time.perf_counter() - t0 + (_previous_train_s(cdir) if resume else 0.0)
    write_atomic(cdir / "train_time.json", json.dumps({"train_wall_s": train_wall_s}))

    t1 = time.perf_counter()
    cfg, seeds_run, params, update = run_folder.load_params(run_dir)
    assert list(seeds_run) == seeds
    if update < ppo.num_updates(cfg):
        # train() returns normally after Ctrl-C / SIGTERM (it checkpoints first): the cell is
        # not finished, and the study stops here; a rerun resumes from the checkpoint
        raise KeyboardInterrupt(f"training stopped at update {update} of {ppo.num_updates(cfg)}")
    rows = _evaluate(cell, cfg, seeds, params, cell.trials)
    eval_wall_s = time.perf_counter() - t1
    write_trials(cdir / "trials.csv", rows)

    curves = _curves(run_dir, cell.seeds)
    write_atomic(cdir / "curves.json", json.dumps(curves))
    per_seed = {}
    for s, c in curves.items():
        step = np.asarray(c["step"], float)
        if not len(step):
            continue
        succ = np.asarray([np.nan if v is None else v for v in c["success_rate"]], float)
        ent = np.asarray([np.nan if v is None else v for v in c["entropy"]], float)
        per_seed[s] = {"steps_to_threshold": steps_to_threshold(step, succ, cell.success_threshold),
                           "early_entropy_nats": early_mean(step, ent, cell.early_steps),
                           "final_step": float(step[-1])}
    extra: dict = {}
    tables = load_tables(cfg)
    if "latency" in cell.measure:
        extra["latency"] = _latency_ms(cfg, params, tables)
    # parameter counts are cheap (shapes only): always recorded
    pc = policy.param_count(cfg, tables.embeddings.shape[1])
    extra["params"] = {"encoder": int(pc.get("encoder", 0)), "total": int(pc["total"])}
    result = dict(cell_id=cell.cell_id, status="ok", variant=cell.variant, world=cell.world,
                  eval_worlds=list(cell.eval_worlds), seeds=seeds, trials=cell.trials, update=update,
                  env_steps_per_seed=int(per_seed and max(v["final_step"] for v in per_seed.values()) or 0),
                  train_wall_s=train_wall_s, eval_wall_s=eval_wall_s, resumed=resume, per_seed=per_seed,
                  provenance=provenance(), **extra)
    write_atomic(cdir / "result.json", json.dumps(result, indent=2))
    _long_band(cell, cdir)
    return result


def _evaluate(cell: Cell, cfg, seeds: list[int], params, trials: int, band: str | None = None) -> list[dict]:
    """Both columns of every seed on ``trials`` fixed trials in each evaluation world, at the
    config's own start-goal distances or at ``band``'s."""
    rows = []
    for world in cell.eval_worlds:
        c = eval_config(cfg, cell.eval_set, world)
        rows += [dict(variant=cell.variant, train_world=cell.world, **r)
                 for r in evaluate_columns(band_config(c, band) if band else c, seeds, params, trials)]
    return rows


def write_trials(path: Path, rows: list[dict], fields: tuple[str, ...] = TRIAL_FIELDS) -> None:
    """``rows`` as a CSV of ``fields``, written atomically; a field a row lacks is blank (a cell
    stored before that metric existed)."""
    tmp = path.with_name(f".{path.name}.tmp")
    with open(tmp, "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=fields)
        w.writeheader()
        for r in rows:
            w.writerow({k: r.get(k, "") for k in fields})
    os.replace(tmp, path)


def _long_band(cell: Cell, cdir: Path) -> None:
    """The finished cell's long-band trials (``cell.long_trials`` per world and seed), from its
    latest checkpoint, unless they are there already."""
    if long_done(cdir, cell.long_trials):
        return
    t0 = time.perf_counter()
    cfg, seeds, params, _ = run_folder.load_params(cdir / "run")
    write_trials(cdir / "trials_long.csv", _evaluate(cell, cfg, list(seeds), params, cell.long_trials, "long"))
    write_atomic(cdir / "long.json", json.dumps({"trials": cell.long_trials, "eval_wall_s": time.perf_counter() - t0,
                                                 "provenance": provenance()}))


ADOPTED_FILES = ("curves.json", "train_time.json", "long.json")


def adopt(cell: Cell, cdir: Path, results: Path) -> Path | None:
    """Copy into ``cdir`` a complete cell with ``cell``'s key from any study folder under
    ``results`` (``ablate_*/cells/*__<world>__<key>``), renamed to ``cell.variant``; the source
    folder, or None where there is none. The run folder stays behind (results only)."""
    for src in sorted(results.glob(f"ablate_*/cells/*__{cell.world}__{cell.key}")):
        if src.resolve() == cdir.resolve() or not is_complete(src, cell):
            continue
        cdir.mkdir(parents=True, exist_ok=True)
        write_atomic(cdir / "cell.json", json.dumps(cell.to_json(), indent=2))
        for name in ("trials.csv", "trials_long.csv"):
            if (src / name).is_file():
                with open(src / name, newline="") as f:
                    reader = csv.DictReader(f)
                    rows = [dict(r, variant=cell.variant) for r in reader]
                write_trials(cdir / name, rows, tuple(reader.fieldnames))
        for name in ADOPTED_FILES:
            if (src / name).is_file():
                write_atomic(cdir / name, (src / name).read_text())
        result = json.loads((src / "result.json").read_text())
        result.update(cell_id=cell.cell_id, variant=cell.variant, adopted_from=f"{src.parent.parent.name}/{src.name}")
        write_atomic(cdir / "result.json", json.dumps(result, indent=2))  # last: marks it finished
        return src
    return None


def eval_config(cfg, eval_set: tuple[str, ...], world: str):
    """The evaluation config: the trained ``cfg`` with the ``eval_set`` overrides and ``world``
    (validated like any config)."""
    return with_overrides(cfg, [*eval_set, f"world.name={world}"])


def _previous_train_s(cdir: Path) -> float:
    try:
        return float(json.loads((cdir / "train_time.json").read_text())["train_wall_s"])
    except (FileNotFoundError, json.JSONDecodeError, KeyError):
        return 0.0
