"""``qsne ablate``: run every cell of a study (resumable), then write its report.

Results layout (``--out``, default ``experiments/results/ablate_<name>``):

    .gitignore          cells/*/run/ (checkpoints and MCAP logs stay out of git)
    study.json          the spec as resolved (budget, seeds, trials, variants), machine, commit, cell ids
    cells/<cell_id>/    one per (variant, training world): see ``cells.py``
    trials.csv          every trial of every finished cell of this spec
    summary.json        mean/std/CI per (variant, world, metric) and the paired tests
    table.md            the paper's table layout, CIs, extra columns, paired tests, failures
    polar.png           Figure 12 style: one panel per evaluation world
    curves_<world>.png  learning curves per variant (mean over seeds, band = min..max)

Backends: ``local`` runs cells one after another (``jobs=1``) or in ``jobs`` spawned processes;
``ray`` submits each cell as a Ray task to a running cluster (``address``) or to the Ray runtime
already initialised in this process. A cell returns its small files (trials, curves, result) in
its return value and the driver writes them, so a Ray cluster without a shared filesystem still
fills the same layout here; resuming a half-trained cell needs the run folder, i.e. a shared
``--out`` (or the same node).
"""

from __future__ import annotations

import json
import multiprocessing as mp
import os
import platform
import signal
import threading
import time
from collections.abc import Callable
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from pathlib import Path

import jax

from qsne_jax.provenance import provenance
from qsne_jax.ablate.cells import adopt, is_complete, run_cell, write_atomic
from qsne_jax.ablate.report import write_report
from qsne_jax.ablate.spec import Cell, Spec
from qsne_jax.devices import host_device_count, set_host_device_count

CELL_FILES = ("trials.csv", "curves.json", "result.json")


def default_out(spec: Spec) -> Path:
    """experiments/results/ablate_<name> under the current directory (the repository's own
    results when run from its root, as the docs do)."""
    return Path("experiments") / "results" / f"ablate_{spec.name}"


def machine() -> dict:
    try:
        load = os.getloadavg()
    except OSError:
        load = None
    return {"host_cpu": platform.processor() or platform.machine(), "cores": os.cpu_count(), "python": platform.python_version(),
                "jax": jax.__version__, "backend": jax.default_backend(), "loadavg_at_start": load}


def _with_files(fn: Callable, cell_json: dict, study_dir: str) -> dict:
    """Run ``fn`` and attach the cell's small result files to its return value."""
    res = fn(cell_json, study_dir)
    if res.get("status") == "ok":
        cdir = Path(study_dir) / "cells" / res["cell_id"]
        res["_files"] = {n: (cdir / n).read_text() for n in CELL_FILES if (cdir / n).is_file()}
    return res


# A worker process's state: whether a cell runs, and whether it was interrupted already.
_worker = {"cell": False, "interrupted": False}


def _worker_init(jobs: int) -> None:
    # also where SIGINT was ignored (inherited from a study started in the background): the
    # study's forward of a stop must reach the cell
    signal.signal(signal.SIGINT, _worker_sigint)
    # the jobs share the host's devices (qsne_jax/devices.py: one per core) instead of each
    # splitting all cores; JAX has not started in this fresh (spawned) process yet
    n = host_device_count()
    if n:
        set_host_device_count(max(1, n // jobs))


def _worker_sigint(signum, frame) -> None:
    # One KeyboardInterrupt per cell: a Ctrl-C in a terminal and the study's forward of it both
    # arrive, and the second must neither cut the first one's checkpoint short nor kill an idle
    # worker (it would die in the middle of reading its queue).
    if _worker["cell"] and not _worker["interrupted"]:
        _worker["interrupted"] = True
        raise KeyboardInterrupt


def _worker_cell(fn: Callable, cell_json: dict, study_dir: str) -> dict:
    _worker.update(cell=True, interrupted=False)
    try:
        return _with_files(fn, cell_json, study_dir)
    finally:
        _worker["cell"] = False


def _store(study_dir: Path, res: dict) -> None:
    files = res.pop("_files", None)
    if not files:
        return
    cdir = study_dir / "cells" / res["cell_id"]
    cdir.mkdir(parents=True, exist_ok=True)
    for name in CELL_FILES:  # result.json last: it marks the cell finished
        if name in files:
            write_atomic(cdir / name, files[name])


def run_study(
    spec: Spec,
    out: str | Path | None = None,
    jobs: int = 1,
    backend: str = "local",
    address: str | None = None,
    cell_fn: Callable = run_cell,
    log: Callable[[str], None] = print,
    report: bool = True,
) -> dict:
    """Run the unfinished cells of ``spec`` and write the report; returns
    {"ok": [ids], "skipped": [ids], "failed": {id: error}, "out": path}."""
    out = Path(out) if out else default_out(spec)
    (out / "cells").mkdir(parents=True, exist_ok=True)
    if not (out / ".gitignore").is_file():  # run folders (checkpoints, MCAP) are large; results are not
        (out / ".gitignore").write_text("cells/*/run/\n")
    cells = spec.cells()
    info = dict(spec.summary(), machine=machine(), provenance=provenance(), cells=[c.cell_id for c in cells],
                started=time.strftime("%Y-%m-%d %H:%M:%S"))
    write_atomic(out / "study.json", json.dumps(info, indent=2))
    for c in cells:  # the same config, seeds and trials finished in another study of this folder
        if not is_complete(out / "cells" / c.cell_id, c) and (src := adopt(c, out / "cells" / c.cell_id, out.parent)):
            log(f"adopt  {c.cell_id} from {src.parent.parent.name}/{src.name}")
    todo = [c for c in cells if not is_complete(out / "cells" / c.cell_id, c)]
    done = {"ok": [], "skipped": [c.cell_id for c in cells if c not in todo], "failed": {}, "out": str(out)}
    for cid in done["skipped"]:
        log(f"skip   {cid} (finished)")
    log(f"{spec.name}: {len(cells)} cells, {len(todo)} to run, backend {backend}, jobs {jobs}")

    def record(res: dict, t0: float) -> None:
        _store(out, res)
        cid = res["cell_id"]
        if res["status"] == "ok":
            done["ok"].append(cid)
            log(f"done   {cid} in {time.perf_counter() - t0:.0f} s")
        elif res["status"] == "skipped":
            done["skipped"].append(cid)
        else:
            done["failed"][cid] = res.get("error", "?")
            log(f"FAILED {cid}: {res.get('error')} (traceback in cells/{cid}/error.txt)")

    args = [(c.to_json(), str(out)) for c in todo]
    t0 = time.perf_counter()
    interrupted = False
    try:
        _dispatch(args, backend, jobs, cell_fn, address, record, t0, log)
    except KeyboardInterrupt:
        interrupted = True
        log("interrupted: the report covers the finished cells; rerun to continue")
    if report:
        write_report(spec, out, failed=done["failed"])
        log(f"report: {out / 'table.md'}")
    if interrupted:
        raise KeyboardInterrupt
    return done


def _dispatch(args, backend, jobs, cell_fn, address, record, t0, log) -> None:
    if backend == "ray":
        _run_ray(args, cell_fn, address, record, t0, log)
    elif backend != "local":
        raise ValueError(f"unknown backend {backend!r}; valid: local, ray")
    elif jobs <= 1:
        for a in args:
            log(f"run    {_cell_id(a)}")
            record(_safe(cell_fn, *a), t0)
    else:
        _run_processes(args, jobs, cell_fn, record, t0)


def _run_processes(args, jobs, cell_fn, record, t0) -> None:
    """The cells in ``jobs`` spawned processes (a forked child would inherit JAX's threads
    mid-flight). At most ``jobs`` cells are handed to the pool at a time: a pool holding the whole
    queue would, after an interrupt, start the next cell in each worker whose cell stopped.

    SIGINT and SIGTERM only set a flag here, read between waits, so no KeyboardInterrupt is
    raised inside ``concurrent.futures`` (say while it holds a future's lock, which ``shutdown``
    then waits on). The handlers are installed even where SIGINT was ignored: a study started
    in the background of a shell inherits SIGINT ignored, and ``kill -INT`` did nothing. On
    either signal the cells in flight get SIGINT (a Ctrl-C in a terminal reached them already, a
    ``kill`` of this process did not): each checkpoints and stays unfinished."""
    stop = threading.Event()
    main = threading.current_thread() is threading.main_thread()
    prev = {s: signal.signal(s, lambda *_: stop.set()) for s in (signal.SIGINT, signal.SIGTERM)} if main else {}
    ex = ProcessPoolExecutor(max_workers=jobs, mp_context=mp.get_context("spawn"), initializer=_worker_init, initargs=(jobs,))
    todo, running = list(args), {}
    try:
        while (todo or running) and not stop.is_set():
            while todo and len(running) < jobs:
                a = todo.pop(0)
                running[ex.submit(_worker_cell, cell_fn, *a)] = a
            finished, _ = wait(running, timeout=0.5, return_when=FIRST_COMPLETED)
            for f in finished:
                a = running.pop(f)
                try:
                    res = f.result()
                except KeyboardInterrupt:  # a cell stopped in its worker: stop the study
                    stop.set()
                    continue
                except Exception as e:  # noqa: BLE001 - the worker process itself died: report, go on
                    res = {"cell_id": _cell_id(a), "status": "failed", "error": f"{type(e).__name__}: {e}"}
                record(res, t0)
        if stop.is_set():
            for child in mp.active_children():
                os.kill(child.pid, signal.SIGINT)
    finally:
        ex.shutdown(wait=True, cancel_futures=True)
        for sig, handler in prev.items():
            signal.signal(sig, handler)
    if stop.is_set():
        raise KeyboardInterrupt


def _cell_id(args: tuple) -> str:
    return Cell.from_json(args[0]).cell_id


def _safe(fn: Callable, cell_json: dict, study_dir: str) -> dict:
    try:
        return fn(cell_json, study_dir)
    except Exception as e:  # noqa: BLE001 - a cell_fn that raises instead of reporting: go on
        return {"cell_id": _cell_id((cell_json,)), "status": "failed", "error": f"{type(e).__name__}: {e}"}


def _run_ray(args, cell_fn, address, record, t0, log) -> None:
    try:
        import ray
    except ImportError as e:
        raise RuntimeError("--backend ray needs Ray: pip install -e '.[ray]'") from e
    if not ray.is_initialized():
        ray.init(address=address or "auto", log_to_driver=False)
    task = ray.remote(num_cpus=1, max_retries=0)(_with_files)
    pending = {task.remote(cell_fn, *a): a for a in args}
    log(f"ray: {len(pending)} tasks on {ray.cluster_resources().get('CPU', 0):.0f} CPUs")
    while pending:
        ready, _ = ray.wait(list(pending), num_returns=1)
        ref = ready[0]
        a = pending.pop(ref)
        try:
            res = ray.get(ref)
        except Exception as e:  # noqa: BLE001 - the task or its worker died: report, go on
            res = {"cell_id": _cell_id(a), "status": "failed", "error": f"{type(e).__name__}: {e}"}
        record(res, t0)
