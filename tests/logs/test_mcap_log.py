"""MCAP logs: training metrics round trips, recovery of unfinished files, and the inspect / plot
commands (evaluation episodes: test_mcap_scene.py)."""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import warnings
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader

from qsne_jax.logs.mcap_log import TrainLogWriter
from qsne_jax.logs.mcap_scene import EpisodeLogWriter, EpisodeStack
from qsne_jax.logs.mcap_read import McapLogReader
from test_mcap_scene import _episode_arrays, _foxglove_parsable, _raw_messages, _write

def test_train_metrics_round_trip_exact(tmp_path):
    path = tmp_path / "train.mcap"
    rows = [
        {"step": 0, "update": 0, "episodic_return": 1.25, "loss_policy": -0.0123456789012345},
        {"step": 2048, "update": 1, "episodic_return": float(np.float32(3.1)), "loss_policy": 1e-300},
    ]
    chunk = {  # K = 3 updates from one jitted chunk, numpy arrays of mixed dtypes
        "step": np.array([4096, 6144, 8192], np.int64),
        "update": np.array([2, 3, 4], np.int32),
        "episodic_return": np.array([5.5, 6.5, np.nan], np.float32),
        "loss_policy": np.array([0.1, 0.2, 0.3]),
    }
    with TrainLogWriter(path) as w:
        for r in rows:
            assert w.log_train_metrics(r) == 1
        # a return of an update where no episode ended is null without a warning
        with warnings.catch_warnings():
            warnings.simplefilter("error")
            assert w.log_train_metrics(chunk, log_time_ns=2_000_000_000_000_000_000) == 3
    # any other non-finite number is written as null too, with a warning once per name
    with TrainLogWriter(tmp_path / "nan_loss.mcap") as w, warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        w.log_train_metrics({"step": 0, "update": 0, "loss_policy": np.nan, "grad_norm": np.inf})
        w.log_train_metrics({"step": 1, "update": 1, "loss_policy": np.nan, "grad_norm": 1.0})
    assert sorted(str(c.message) for c in caught) == ["MCAP metrics: non-finite grad_norm=inf written as null",
                                                      "MCAP metrics: non-finite loss_policy=nan written as null"]
    assert [m[4]["loss_policy"] for m in _raw_messages(tmp_path / "nan_loss.mcap")] == [None, None]
    msgs = _raw_messages(path)
    assert [m[0] for m in msgs] == ["/train/metrics"] * 5
    assert {m[1] for m in msgs} == {"qsne.TrainMetrics"} and {m[2] for m in msgs} == {"jsonschema"}
    data = [m[4] for m in msgs]
    assert data[:2] == rows  # exact, ints stay ints
    assert isinstance(data[0]["step"], int)
    for i in range(3):
        assert data[2 + i]["step"] == int(chunk["step"][i])
        assert data[2 + i]["update"] == int(chunk["update"][i])
        assert data[2 + i]["loss_policy"] == float(chunk["loss_policy"][i])
    assert data[2]["episodic_return"] == float(np.float32(5.5))
    assert data[4]["episodic_return"] is None  # NaN -> null: JSON has no NaN
    times = [m[3] for m in msgs]
    assert times[-1] == 2_000_000_000_000_000_000 and times == sorted(times)

    with open(path, "rb") as f:
        (schema,) = make_reader(f).get_summary().schemas.values()
    _foxglove_parsable(json.loads(schema.data), schema.name)

    cols = McapLogReader(path).train_metrics()["/train/metrics"]
    np.testing.assert_array_equal(cols["update"], [0, 1, 2, 3, 4])
    assert np.isnan(cols["episodic_return"][-1])


def test_per_seed_topics(tmp_path):
    path = tmp_path / "seeds.mcap"
    ret = np.arange(6, dtype=np.float32).reshape(2, 3)  # (S=2 seeds, K=3 updates), vmap layout
    with TrainLogWriter(path) as w:
        upd = np.arange(3)[None].repeat(2, 0)
        n = w.log_train_metrics_per_seed({"episodic_return": ret, "update": upd}, [3, 7])
    assert n == 6
    runs = McapLogReader(path).train_metrics()
    assert sorted(runs) == ["/train/seed3/metrics", "/train/seed7/metrics"]
    np.testing.assert_array_equal(runs["/train/seed7/metrics"]["episodic_return"], ret[1])
    np.testing.assert_array_equal(runs["/train/seed7/metrics"]["seed"], [7, 7, 7])
    # a chunk's rows share the stamp of its return to the host
    with TrainLogWriter(tmp_path / "stamps.mcap") as w:
        w.log_train_metrics_per_seed({"update": np.array([[1, 2]])}, [4], log_time_ns=1_000)
        w.log_train_metrics_per_seed({"update": np.array([[3]])}, [4], log_time_ns=2_500)
    assert McapLogReader(tmp_path / "stamps.mcap").update_times_ns(4) == {1: 1_000, 2: 1_000, 3: 2_500}


def test_metrics_validation(tmp_path):
    with TrainLogWriter(tmp_path / "x.mcap") as w:
        with pytest.raises(ValueError, match="same"):
            w.log_train_metrics({"a": np.zeros(3), "b": np.zeros(2)})
        with pytest.raises(TypeError, match="numbers"):
            w.log_train_metrics({"a": "text"})
        with pytest.raises(ValueError, match="shape"):
            w.log_train_metrics({"a": np.zeros((2, 3))})


def test_tracer_is_refused(tmp_path):
    import jax
    import jax.numpy as jnp

    with TrainLogWriter(tmp_path / "x.mcap") as w:

        def inside_jit(x):
            w.log_train_metrics({"a": x})
            return x

        with pytest.raises(TypeError, match="between jitted"):
            jax.jit(inside_jit)(jnp.float32(1.0))
        assert w.log_train_metrics({"a": jnp.float32(2.0)}) == 1  # concrete arrays are fine


def test_ctrl_c_inside_with_leaves_a_complete_file(tmp_path):
    path = tmp_path / "run.mcap"
    with pytest.raises(KeyboardInterrupt):
        with TrainLogWriter(path) as w:
            w.log_train_metrics({"update": 0, "episodic_return": 1.0})
            raise KeyboardInterrupt
    rd = McapLogReader(path)
    assert rd.complete and rd.summary().message_counts == {"/train/metrics": 1}


def test_unfinished_file_copied_mid_run_reads_back(tmp_path):
    path, copy = tmp_path / "live.mcap", tmp_path / "copy.mcap"
    w = TrainLogWriter(path)
    for u in range(7):
        w.log_train_metrics({"update": u, "step": 100 * u})
    shutil.copy(path, copy)  # what a crash right now would leave: no summary, no footer
    w.finish()

    with pytest.raises(Exception):  # the seeking reader alone cannot read it
        with open(copy, "rb") as f:
            list(make_reader(f).iter_messages())
    rd = McapLogReader(copy)
    assert not rd.complete
    s = rd.summary()
    assert s.message_counts["/train/metrics"] == 7
    assert s.message_counts == McapLogReader(path).summary().message_counts
    np.testing.assert_array_equal(rd.train_metrics()["/train/metrics"]["update"], np.arange(7))

    # A torn tail (the last chunk half written) loses that chunk only.
    data = copy.read_bytes()
    for cut in (len(data) - 1, len(data) - 500, len(data) // 2):
        torn = tmp_path / f"torn{cut}.mcap"
        torn.write_bytes(data[:cut])
        st = McapLogReader(torn).summary()
        assert not st.complete and "stopped" in st.note
        assert st.message_counts.get("/train/metrics", 0) <= 7
    last_byte_lost = McapLogReader(tmp_path / f"torn{len(data) - 1}.mcap").summary()
    assert last_byte_lost.message_counts["/train/metrics"] == 7


_KILLED_WRITER = """
import sys, time
from qsne_jax.logs.mcap_log import TrainLogWriter
w = TrainLogWriter(sys.argv[1])
for u in range(5):
    w.log_train_metrics({"update": u, "episodic_return": 0.5 * u})
print("flushed", flush=True)
time.sleep(60)  # killed here, finish() never runs
"""


def test_killed_writer_subprocess_reads_back(tmp_path):
    path = tmp_path / "killed.mcap"
    env = dict(os.environ, PYTHONPATH=str(Path(__file__).resolve().parents[2]))
    proc = subprocess.Popen(
        [sys.executable, "-c", _KILLED_WRITER, str(path)], stdout=subprocess.PIPE, text=True, env=env
    )
    try:
        assert proc.stdout.readline().strip() == "flushed"
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=10)
    finally:
        if proc.poll() is None:
            proc.kill()
    rd = McapLogReader(path)
    assert not rd.complete
    cols = rd.train_metrics()["/train/metrics"]
    np.testing.assert_array_equal(cols["update"], np.arange(5))
    np.testing.assert_array_equal(cols["episodic_return"], 0.5 * np.arange(5))


def _training_file(path: Path, n: int = 40) -> Path:
    rng = np.random.default_rng(0)
    with TrainLogWriter(path) as w:
        for u in range(n):
            w.log_train_metrics(
                {
                    "step": 2048 * (u + 1),
                    "update": u,
                    "episodic_return": 10 + u + rng.normal(),
                    "success_rate": min(1.0, 0.05 + u / n),
                    "steps_to_goal": 500 - 8 * u,
                    "loss_total": 1.0 / (u + 1),
                    "entropy": 1.4 - 0.01 * u,
                },
                log_time_ns=1_700_000_000_000_000_000 + u * 1_000_000_000,
            )
    return path


def test_inspect_prints_counts_and_metrics(tmp_path, capsys):
    from qsne_jax.cli import main

    path = _training_file(tmp_path / "train.mcap")
    with EpisodeLogWriter(tmp_path / "eval.mcap") as w:
        _write(w, _episode_arrays(T=5))
    assert main(["inspect", str(path)]) == 0
    out = capsys.readouterr().out
    assert "/train/metrics" in out and "qsne.TrainMetrics" in out and "40 updates" in out
    assert "complete" in out
    line = next(ln for ln in out.splitlines() if ln.split()[1:2] == ["/train/metrics"])
    assert line.split()[-1] == "40"
    ret = next(ln for ln in out.splitlines() if ln.strip().startswith("success_rate"))
    assert "max" in ret
    assert main(["inspect", str(tmp_path / "eval.mcap")]) == 0
    out = capsys.readouterr().out
    scan = next(ln for ln in out.splitlines() if ln.split()[1:2] == ["/noisy_scan"])
    assert "foxglove.LaserScan" in scan and scan.split()[-1] == "5"
    assert "evaluation episodes: 1" in out


def test_episode_windows_pool_by_episode_counts(tmp_path, capsys):
    """Five updates in two parts (3 + 2): rates weighted by the episodes that ended, an update
    with none (NaN rates) adds nothing, a part with none reads NaN, and inspect prints them."""
    from qsne_jax.cli import main
    from qsne_jax.logs.mcap_read import episode_windows

    cols = {"update": np.arange(1, 6), "episodes": np.array([1.0, 0.0, 3.0, 0.0, 0.0]),
            "success_rate": np.array([0.0, np.nan, 1.0, np.nan, np.nan]),
            "collision_rate": np.array([1.0, np.nan, 0.0, np.nan, np.nan])}
    a, b = episode_windows(cols, parts=2)
    assert (a["first_update"], a["last_update"], a["episodes"]) == (1, 3, 4)
    assert a["success_rate"] == pytest.approx(0.75) and a["collision_rate"] == pytest.approx(0.25)  # not (0 + 1) / 2
    assert (b["first_update"], b["last_update"], b["episodes"]) == (4, 5, 0) and np.isnan(b["success_rate"])
    assert len(episode_windows(cols, parts=9)) == 5  # at most one part per update
    with TrainLogWriter(tmp_path / "train.mcap") as w:
        w.log_train_metrics({k: v for k, v in cols.items()} | {"step": cols["update"] * 8})
    assert main(["inspect", str(tmp_path / "train.mcap")]) == 0
    out = capsys.readouterr().out
    assert "    updates 3-3: 3 ended, 100 % reached the goal, 0 % collided" in out
    assert "    updates 4-4: 0 ended, - reached the goal, - collided" in out
    # the run folder `qsne train` prints reads as its train.mcap (it raised IsADirectoryError)
    assert main(["inspect", str(tmp_path)]) == 0
    assert capsys.readouterr().out == out


def test_plot_writes_png_into_the_run_folder_and_refuses_an_eval_log(tmp_path, capsys):
    from qsne_jax.cli import main

    path = _training_file(tmp_path / "train.mcap")
    out = tmp_path / "other.png"
    assert main(["plot", str(path), "--out", str(out)]) == 0
    data = out.read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 10_000
    assert main(["plot", str(tmp_path)]) == 0 and (tmp_path / "curves.png").stat().st_size > 10_000  # the run folder
    ev = tmp_path / "eval.mcap"
    with EpisodeLogWriter(ev) as w:
        _write(w, _episode_arrays(T=3))
    assert main(["plot", str(ev)]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("qsne: plot:") and "no training metrics" in err and "\n" not in err


def test_smoothing_breaks_where_no_episode_ended():
    from qsne_jax.logs.plot import ema

    y = np.array([1.0, np.nan, 3.0, np.nan])
    out = ema(y, 0.5)
    # unbiased EMA: 1, -, (0.5 * 0.5 * 1 + 0.5 * 3) / (0.5 * 0.5 + 0.5) = 1.75 / 0.75, -
    assert out[0] == 1.0 and np.isnan(out[1]) and np.isnan(out[3])
    assert abs(out[2] - 1.75 / 0.75) < 1e-12


def test_run_parts_merge_in_update_order_and_redone_steps_win(tmp_path):
    from qsne_jax.logs.mcap_read import LogError, run_train_metrics, train_log_parts

    run = tmp_path / "run"
    run.mkdir()
    # train.mcap: updates 1-4; the run died after checkpointing update 2 and resumed twice
    for name, updates, tag in (("train.mcap", [1, 2, 3, 4], 0.0), ("train_resumed_2.mcap", [3, 4, 5], 1.0),
                               ("train_resumed_10.mcap", [11, 12], 2.0)):
        with TrainLogWriter(run / name) as w:
            for u in updates:
                w.log_train_metrics_per_seed({"update": np.array([u]), "step": np.array([100 * u]),
                                              "loss_total": np.array([u + tag])}, [0])
    # numeric order of the resume points, not the names' (10 after 2)
    assert [p.name for p in train_log_parts(run)] == ["train.mcap", "train_resumed_2.mcap", "train_resumed_10.mcap"]
    m = run_train_metrics(run / "train_resumed_2.mcap")["/train/seed0/metrics"]
    np.testing.assert_array_equal(m["update"], [1, 2, 3, 4, 5, 11, 12])
    # updates 3 and 4 were redone after the resume: the resumed rows win
    np.testing.assert_array_equal(m["loss_total"], [1, 2, 4, 5, 6, 13, 14])
    # a lone file is itself; an empty folder is a clear error
    other = tmp_path / "eval.mcap"
    other.write_bytes((run / "train.mcap").read_bytes())
    assert train_log_parts(other) == [other]
    (tmp_path / "empty").mkdir()
    with pytest.raises(LogError, match="no train.mcap"):
        train_log_parts(tmp_path / "empty")


def test_inspect_reports_the_estimates_error_against_the_true_pose(tmp_path):
    from qsne_jax.logs.mcap_read import McapLogReader, format_inspect, localisation_errors_m

    path = tmp_path / "est.mcap"
    ep = _episode_arrays(T=5)
    est = ep["pose"].copy()
    est[:, 0] += np.array([0.0, 0.3, 0.4, 0.0, 1.2])  # x off by these, y exact
    with EpisodeLogWriter(path) as w:
        _write(w, ep, stack=EpisodeStack(estimate=est))
    np.testing.assert_allclose(localisation_errors_m(McapLogReader(path)), [0.0, 0.3, 0.4, 0.0, 1.2], atol=1e-5)
    text = format_inspect(path)
    assert "5 steps, position error mean 0.38 m" in text and "max 1.20 m, 20 % of steps > 0.5 m" in text
