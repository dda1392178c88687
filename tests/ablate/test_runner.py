"""Runner bookkeeping with a stand-in cell (``ablate_fakes.fake_cell``): finished cells are
skipped on rerun, a failed cell is reported and the rest go on (and it is retried next time),
cells run in parallel processes and as Ray tasks into the same layout."""

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from ablate_fakes import fake_cell

from qsne_jax.ablate.runner import run_study
from qsne_jax.ablate.spec import load_spec

SPEC = """
[study]
name = "fake"
seeds = "0-1"
trials = 4
worlds = ["lab"]
baseline = "none"
[variants.none]
agent.encoder = "none"
[variants.good]
agent.encoder = "mlp"
[variants.broken]
agent.encoder = "fourier"
"""


def _spec(tmp_path, text=SPEC):
    p = tmp_path / "ablate_fake.toml"
    p.write_text(text)
    return load_spec(p)


def _calls(out: Path) -> list[str]:
    """The lines of calls.log: a cell id per training (fake_cell), "start/stopped <id>" (slow_cell)."""
    f = out / "calls.log"
    return f.read_text().splitlines() if f.is_file() else []


def test_failed_cell_is_reported_others_finish_and_rerun_skips_finished(tmp_path):
    spec = _spec(tmp_path)
    out = tmp_path / "out"
    ids = {c.variant: c.cell_id for c in spec.cells()}
    done = run_study(spec, out, cell_fn=fake_cell, log=lambda s: None)
    assert sorted(done["ok"]) == sorted([ids["none"], ids["good"]])
    assert list(done["failed"]) == [ids["broken"]] and "always fails" in done["failed"][ids["broken"]]
    table = (out / "table.md").read_text()
    assert f"FAILED `{ids['broken']}`" in table
    assert len(_calls(out)) == 3
    # rerun: the two finished cells are skipped, the failed one is tried again (and fails again)
    done2 = run_study(spec, out, cell_fn=fake_cell, log=lambda s: None)
    assert sorted(done2["skipped"]) == sorted([ids["none"], ids["good"]]) and list(done2["failed"]) == [ids["broken"]]
    assert _calls(out)[3:] == [ids["broken"]]
    # a cell whose result was lost (interrupted before result.json) runs again, alone
    (out / "cells" / ids["good"] / "result.json").unlink()
    run_study(spec, out, cell_fn=fake_cell, log=lambda s: None)
    assert sorted(_calls(out)[4:]) == sorted([ids["good"], ids["broken"]])
    # header + 2 variants x 2 columns (alone, + shield) x 2 seeds x 4 trials
    assert (out / "trials.csv").read_text().count("\n") == 1 + 2 * 2 * 2 * 4


def test_a_cell_another_study_finished_is_adopted_under_this_studys_name(tmp_path):
    import csv

    results = tmp_path / "results"
    first = _spec(tmp_path, SPEC.replace('name = "fake"', 'name = "first"').replace("[variants.broken]\nagent.encoder = \"fourier\"\n", ""))
    run_study(first, results / "ablate_first", cell_fn=fake_cell, log=lambda s: None)
    # "mine" is "good" of the first study (same config, seeds and trials); "other" is new
    second = _spec(tmp_path, SPEC.replace('name = "fake"', 'name = "second"').replace('baseline = "none"', 'baseline = "mine"')
                   .replace("[variants.none]\nagent.encoder = \"none\"\n[variants.good]", "[variants.mine]")
                   .replace("[variants.broken]", "[variants.other]"))
    out, logs = results / "ablate_second", []
    done = run_study(second, out, cell_fn=fake_cell, log=logs.append)
    ids = {c.variant: c.cell_id for c in second.cells()}
    src = {c.variant: c.cell_id for c in first.cells()}["good"]
    assert ids["mine"].split("__")[-1] == src.split("__")[-1] and ids["mine"] != src
    assert f"adopt  {ids['mine']} from ablate_first/{src}" in logs
    assert _calls(out) == [ids["other"]] and ids["mine"] in done["skipped"]  # trained once, in the first study
    result = json.loads((out / "cells" / ids["mine"] / "result.json").read_text())
    assert (result["cell_id"], result["variant"], result["adopted_from"]) == (ids["mine"], "mine", f"ablate_first/{src}")
    with open(out / "cells" / ids["mine"] / "trials.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    with open(results / "ablate_first" / "cells" / src / "trials.csv", newline="") as f:
        orig = list(csv.DictReader(f))
    assert [dict(r, variant="good") for r in rows] == orig and {r["variant"] for r in rows} == {"mine"}
    assert "| lab | mine |" in (out / "table.md").read_text()


def test_parallel_processes_fill_the_same_layout(tmp_path):
    spec = _spec(tmp_path)
    out = tmp_path / "out"
    done = run_study(spec, out, jobs=2, cell_fn=fake_cell, log=lambda s: None)
    assert len(done["ok"]) == 2 and len(done["failed"]) == 1
    for cid in done["ok"]:
        assert json.loads((out / "cells" / cid / "result.json").read_text())["status"] == "ok"
    assert len(_calls(out)) == 3


# SIGTERM goes through the same handler as SIGINT; not run separately (each case costs ~25 s of
# spawning and imports in CI)
@pytest.mark.parametrize("how", ["kill_int", "ctrl_c_twice_in_a_terminal"])
def test_interrupting_a_parallel_study_stops_its_cells_and_starts_no_more(tmp_path, how):
    """With 2 cells in flight and 2 queued: SIGINT to the study process alone (``kill -INT``),
    started with SIGINT ignored as a shell's background job is, or SIGINT twice to its
    process group (Ctrl-C pressed twice in a terminal: each worker gets both, plus the study's
    forward, the second while its cell writes its checkpoint). Both cells in flight stop once,
    cleanly (their "stopped" line after the checkpoint), unfinished, the queued ones never start,
    and no process dies with a traceback."""
    spec_path = tmp_path / "ablate_fake.toml"
    spec_path.write_text(SPEC.replace('[variants.broken]\nagent.encoder = "fourier"',
                                      '[variants.a]\nagent.encoder = "fourier"\n[variants.b]\nagent.encoder = "pqc"'))
    out = tmp_path / "out"
    script = tmp_path / "study.py"
    script.write_text(
        "import sys\n"
        "from ablate_fakes import slow_cell\n"
        "from qsne_jax.ablate.runner import run_study\n"
        "from qsne_jax.ablate.spec import load_spec\n"
        "if __name__ == '__main__':  # the spawned workers import this file\n"
        "    try:\n"
        f"        run_study(load_spec({str(spec_path)!r}), {str(out)!r}, jobs=2, cell_fn=slow_cell, log=lambda s: None)\n"
        "    except KeyboardInterrupt:\n"
        "        sys.exit(130)\n")
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(Path(__file__).parent), os.environ.get("PYTHONPATH", "")]))
    # a background job's SIGINT is ignored (inherited by the study and its workers)
    ignore = (lambda: signal.signal(signal.SIGINT, signal.SIG_IGN)) if how == "kill_int" else None
    proc = subprocess.Popen([sys.executable, str(script)], env=env, start_new_session=True, stderr=subprocess.PIPE, text=True,
                            preexec_fn=ignore)
    try:
        deadline = time.time() + 120
        while len([x for x in _calls(out) if x.startswith("start")]) < 2:
            assert time.time() < deadline and proc.poll() is None, "the two first cells did not start"
            time.sleep(0.2)
        if how == "ctrl_c_twice_in_a_terminal":
            os.killpg(proc.pid, signal.SIGINT)
            time.sleep(0.3)  # within the cells' 1 s checkpoint
            os.killpg(proc.pid, signal.SIGINT)
        else:
            proc.send_signal(signal.SIGINT)
        _, err = proc.communicate(timeout=60)
        assert proc.returncode == 130, err
    finally:
        try:
            os.killpg(proc.pid, signal.SIGKILL)  # its workers too, if any is left
        except ProcessLookupError:
            pass
    assert "Traceback" not in err
    log = _calls(out)
    started = [x.split()[1] for x in log if x.startswith("start")]
    assert len(started) == 2  # the queued cells never started
    assert sorted(x.split()[1] for x in log if x.startswith("stopped")) == sorted(started)
    assert not list(out.glob("cells/*/result.json"))


def test_ray_backend_on_a_local_two_cpu_runtime(tmp_path):
    ray = pytest.importorskip("ray", reason="Ray is the optional 'ray' extra: pip install -e '.[ray]'")
    here = str(Path(__file__).resolve().parent)
    root = str(Path(__file__).resolve().parents[2])
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False,
             runtime_env={"env_vars": {"PYTHONPATH": os.pathsep.join([here, root])}})
    try:
        spec = _spec(tmp_path)
        out = tmp_path / "out"
        done = run_study(spec, out, backend="ray", cell_fn=fake_cell, log=lambda s: None)
        assert len(done["ok"]) == 2 and len(done["failed"]) == 1
        assert "always fails" in next(iter(done["failed"].values()))
        rows = (out / "trials.csv").read_text().splitlines()
        assert len(rows) == 1 + 2 * 2 * 4
        done2 = run_study(spec, out, backend="ray", cell_fn=fake_cell, log=lambda s: None)
        assert len(done2["skipped"]) == 2
    finally:
        ray.shutdown()


@pytest.mark.parametrize("parent, jobs, worker", [(2, 2, 1), (4, 2, 2), (2, 3, 1), (1, 1, 1)])
def test_parallel_cells_share_the_hosts_devices(monkeypatch, parent, jobs, worker):
    # a spawned worker's XLA_FLAGS before JAX starts in it: the parent's devices split over the jobs
    from qsne_jax.ablate import runner
    from qsne_jax.devices import FLAG, host_device_count

    monkeypatch.setenv("XLA_FLAGS", f"--xla_backend_optimization_level=0 {FLAG}={parent}")
    old = signal.getsignal(signal.SIGINT)
    try:
        runner._worker_init(jobs)
    finally:
        signal.signal(signal.SIGINT, old)
    assert host_device_count() == worker
    assert "--xla_backend_optimization_level=0" in os.environ["XLA_FLAGS"]
