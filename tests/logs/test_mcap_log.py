"""MCAP logs: round trips through the plain ``mcap`` reader, Foxglove schema conformance,
recovery of unfinished files, and the inspect / plot commands."""

from __future__ import annotations

import base64
import json
import math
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

from qsne_jax.logs.mcap_log import (NULL_RANGE_M, EpisodeScans, EpisodeScene, EpisodeSemantic, EpisodeStack, McapLogWriter,
                                    SceneGeometry)
from qsne_jax.logs.mcap_read import McapLogReader

R = 720

# Required fields and JSON types of Foxglove's well-known schemas, written out from Foxglove's
# published JSON schemas (foxglove-sdk, schemas/jsonschema/*.json, the "required" lists), kept
# independent of qsne_jax.logs.foxglove_schemas on purpose.
TIME = {"sec": int, "nsec": int}
VEC3 = {"x": float, "y": float, "z": float}
QUAT = {"x": float, "y": float, "z": float, "w": float}
POSE = {"position": VEC3, "orientation": QUAT}
COLOR = {"r": float, "g": float, "b": float, "a": float}
FOXGLOVE_REQUIRED = {
    "foxglove.LaserScan": {
        "timestamp": TIME,
        "frame_id": str,
        "pose": POSE,
        "start_angle": float,
        "end_angle": float,
        "ranges": [float],
        "intensities": [float],
    },
    "foxglove.PoseInFrame": {"timestamp": TIME, "frame_id": str, "pose": POSE},
    "foxglove.FrameTransform": {
        "timestamp": TIME,
        "parent_frame_id": str,
        "child_frame_id": str,
        "translation": VEC3,
        "rotation": QUAT,
    },
    "foxglove.SceneUpdate": {
        "deletions": [{"timestamp": TIME, "type": int, "id": str}],
        "entities": [
            {
                "timestamp": TIME,
                "frame_id": str,
                "id": str,
                "lifetime": TIME,
                "frame_locked": bool,
                "metadata": [{"key": str, "value": str}],
                "arrows": [dict],
                "cubes": [{"pose": POSE, "size": VEC3, "color": COLOR}],
                "spheres": [{"pose": POSE, "size": VEC3, "color": COLOR}],
                "cylinders": [
                    {
                        "pose": POSE,
                        "size": VEC3,
                        "bottom_scale": float,
                        "top_scale": float,
                        "color": COLOR,
                    }
                ],
                "lines": [dict],
                "triangles": [dict],
                "texts": [dict],
                "models": [dict],
            }
        ],
    },
    "foxglove.Log": {
        "timestamp": TIME,
        "level": int,
        "message": str,
        "name": str,
        "file": str,
        "line": int,
    },
    # Foxglove's Grid (schemas/proto/foxglove/Grid.proto): every field required
    "foxglove.Grid": {
        "timestamp": TIME,
        "frame_id": str,
        "pose": POSE,
        "column_count": int,
        "cell_size": {"x": float, "y": float},
        "row_stride": int,
        "cell_stride": int,
        "fields": [{"name": str, "offset": int, "type": int}],
        "data": str,
    },
}


def _check(value, spec, where: str) -> None:
    """``value`` has every field of ``spec`` with the right JSON type (int passes as number)."""
    if isinstance(spec, dict):
        assert isinstance(value, dict), f"{where}: expected object, got {type(value).__name__}"
        for k, sub in spec.items():
            assert k in value, f"{where}: missing required field {k!r}"
            _check(value[k], sub, f"{where}.{k}")
    elif isinstance(spec, list):
        assert isinstance(value, list), f"{where}: expected array"
        for i, item in enumerate(value):
            _check(item, spec[0], f"{where}[{i}]")
    elif spec is float:
        assert isinstance(value, (int, float)) and not isinstance(value, bool), f"{where}: number"
        assert math.isfinite(value), f"{where}: non-finite"
    elif spec is int:
        assert isinstance(value, int) and not isinstance(value, bool), f"{where}: integer"
    else:
        assert isinstance(value, spec), f"{where}: expected {spec.__name__}"


def _foxglove_parsable(schema: dict, where: str) -> None:
    """The rules of Foxglove's JSON-schema parser (``parseJsonSchema``, mcap-support), which
    throws on anything else: objects have "type": "object" and "properties"; a field is a oneOf of
    numeric consts, or boolean/string/number/integer/object/array; array items are one of those
    but not arrays; contentEncoding only "base64" and only on a string field."""
    assert schema.get("type") == "object" and isinstance(schema.get("properties"), dict), where
    for name, field in schema["properties"].items():
        at = f"{where}.{name}"
        if isinstance(field.get("oneOf"), list):
            assert all(isinstance(alt.get("const"), (int, float)) for alt in field["oneOf"]), at
            continue
        t = field.get("type")
        assert t in ("boolean", "string", "number", "integer", "object", "array"), f"{at}: {t!r}"
        if t == "string":
            assert field.get("contentEncoding") in (None, "base64"), at
        elif t == "object":
            _foxglove_parsable(field, at)
        elif t == "array":
            item = field["items"]
            assert item.get("type") in ("boolean", "string", "number", "integer", "object"), at
            if item["type"] == "object":
                _foxglove_parsable(item, at + "[]")
            assert item.get("contentEncoding") is None, at


def _raw_messages(path: Path) -> list[tuple[str, str, str, int, dict]]:
    """(topic, schema name, schema encoding, log_time, decoded JSON) with the plain mcap reader."""
    out = []
    with open(path, "rb") as f:
        for schema, channel, message in make_reader(f).iter_messages(log_time_order=False):
            assert channel.message_encoding == "json"
            data = json.loads(message.data)
            out.append((channel.topic, schema.name, schema.encoding, message.log_time, data))
    return out


def _episode_arrays(T: int = 6, seed: int = 0) -> dict:
    rng = np.random.default_rng(seed)
    clean = rng.uniform(0.0, 30.0, (T, R)).astype(np.float32)
    valid = rng.uniform(size=(T, R)) >= 0.5
    noisy = np.clip(clean + rng.normal(0, 2.0, (T, R)).astype(np.float32), 0, 30)
    noisy = np.where(valid, noisy, NULL_RANGE_M).astype(np.float32)
    noisy[0, 0], valid[0, 0] = 0.0, True  # a genuine 0 m return must stay valid
    return dict(
        noisy_m=noisy,
        valid=valid,
        corrected_m=(clean + rng.normal(0, 0.1, (T, R))).astype(np.float32),
        clean_m=clean,
        pose=np.stack([rng.uniform(-5, 5, T), rng.uniform(-5, 5, T), rng.uniform(-3, 3, T)], 1)
        .astype(np.float32),
        cmd_vel=rng.normal(size=(T, 2)).astype(np.float32),
        goal_xy=np.array([3.5, -2.25], np.float32),
        boxes=np.array([[1.0, 2.0, 0.5, 0.25, 0.3], [-3.0, 1.0, 1.0, 0.2, 0.0]]),
        posts=np.array([[4.0, 4.0, 0.2]]),
        movers_xy=rng.normal(size=(T, 2, 2)),
        mover_radius_m=np.array([0.3, 0.4]),
        semantic_trigger=np.arange(T) % 3 == 0,
        semantic_text=[f"reading {t}" for t in range(T)],
        occupancy=rng.uniform(size=(7, 9)) < 0.3,
        cell_m=0.05,
    )


def _write(w: McapLogWriter, ep: dict, **kw):
    """``write_episode`` of ``_episode_arrays``' flat dict, in its parts."""
    return w.write_episode(
        scans=EpisodeScans(ep["noisy_m"], ep["valid"], ep["corrected_m"], ep["clean_m"]),
        pose=ep["pose"], cmd_vel=ep["cmd_vel"], goal_xy=ep["goal_xy"],
        geometry=SceneGeometry(goal_radius_m=0.5, robot_size_m=(0.99, 0.67, 0.5), lidar_height_m=0.5, obstacle_height_m=1.5),
        scene=EpisodeScene(boxes=ep["boxes"], posts=ep["posts"], movers_xy=ep["movers_xy"],
                           mover_radius_m=ep["mover_radius_m"], occupancy=ep["occupancy"], cell_m=ep["cell_m"]),
        semantic=EpisodeSemantic(ep["semantic_trigger"], ep["semantic_text"]), dt_s=0.1, **kw)


def test_null_range_matches_sim():
    from qsne_jax.sim.degrade import NULL_RANGE_M as SIM_NULL

    assert NULL_RANGE_M == SIM_NULL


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
    with McapLogWriter(path) as w:
        for r in rows:
            assert w.log_train_metrics(r) == 1
        # a return of an update where no episode ended is null without a warning
        with warnings.catch_warnings():
            warnings.simplefilter("error")
            assert w.log_train_metrics(chunk, log_time_ns=2_000_000_000_000_000_000) == 3
    # any other non-finite number is written as null too, with a warning once per name
    with McapLogWriter(tmp_path / "nan_loss.mcap") as w, warnings.catch_warnings(record=True) as caught:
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
    with McapLogWriter(path) as w:
        upd = np.arange(3)[None].repeat(2, 0)
        n = w.log_train_metrics_per_seed({"episodic_return": ret, "update": upd}, [3, 7])
    assert n == 6
    runs = McapLogReader(path).train_metrics()
    assert sorted(runs) == ["/train/seed3/metrics", "/train/seed7/metrics"]
    np.testing.assert_array_equal(runs["/train/seed7/metrics"]["episodic_return"], ret[1])
    np.testing.assert_array_equal(runs["/train/seed7/metrics"]["seed"], [7, 7, 7])
    # a chunk's rows share the stamp of its return to the host
    with McapLogWriter(tmp_path / "stamps.mcap") as w:
        w.log_train_metrics_per_seed({"update": np.array([[1, 2]])}, [4], log_time_ns=1_000)
        w.log_train_metrics_per_seed({"update": np.array([[3]])}, [4], log_time_ns=2_500)
    assert McapLogReader(tmp_path / "stamps.mcap").update_times_ns(4) == {1: 1_000, 2: 1_000, 3: 2_500}


def test_metrics_validation(tmp_path):
    with McapLogWriter(tmp_path / "x.mcap") as w:
        with pytest.raises(ValueError, match="same"):
            w.log_train_metrics({"a": np.zeros(3), "b": np.zeros(2)})
        with pytest.raises(TypeError, match="numbers"):
            w.log_train_metrics({"a": "text"})
        with pytest.raises(ValueError, match="shape"):
            w.log_train_metrics({"a": np.zeros((2, 3))})


def test_tracer_is_refused(tmp_path):
    import jax
    import jax.numpy as jnp

    with McapLogWriter(tmp_path / "x.mcap") as w:

        def inside_jit(x):
            w.log_train_metrics({"a": x})
            return x

        with pytest.raises(TypeError, match="between jitted"):
            jax.jit(inside_jit)(jnp.float32(1.0))
        assert w.log_train_metrics({"a": jnp.float32(2.0)}) == 1  # concrete arrays are fine


def test_episode_round_trip_and_foxglove_fields(tmp_path):
    path = tmp_path / "eval.mcap"
    ep = _episode_arrays(T=6)
    with McapLogWriter(path) as w:
        s0 = _write(w, ep, info={"success": True, "return": 4.5, "world": "office"})
        s1 = _write(w, _episode_arrays(T=3, seed=1))
    assert s0.start_time_ns == 0 and s0.end_time_ns == 5 * 100_000_000
    assert s1.start_time_ns == s0.end_time_ns + 1_000_000_000

    msgs = _raw_messages(path)
    counts: dict[str, int] = {}
    for topic, name, enc, t, d in msgs:
        counts[topic] = counts.get(topic, 0) + 1
        assert enc == "jsonschema"
        if name in FOXGLOVE_REQUIRED:
            _check(d, FOXGLOVE_REQUIRED[name], f"{topic}@{t}")
        if "timestamp" in d:  # header stamps agree with the MCAP log time
            assert d["timestamp"]["sec"] * 1_000_000_000 + d["timestamp"]["nsec"] == t
    per_step = ("/noisy_scan", "/scan_corrected", "/scan_clean", "/tf", "/pose", "/cmd_vel")
    for topic in per_step + ("/semantic",):
        assert counts[topic] == 6 + 3, topic
    assert counts["/eval/episode"] == counts["/goal"] == counts["/scene"] == counts["/map"] == 2
    assert counts["/scene/movers"] == 6 + 3 + 1  # + the clear of episode 0's movers
    assert counts["/semantic/log"] == 2 + 1

    by_topic = {}
    for topic, name, _, t, d in msgs:
        by_topic.setdefault(topic, []).append((name, t, d))
    # Topic -> Foxglove schema name (the name is what makes Foxglove pick its renderer).
    assert {n for n, _, _ in by_topic["/noisy_scan"]} == {"foxglove.LaserScan"}
    assert {n for n, _, _ in by_topic["/tf"]} == {"foxglove.FrameTransform"}
    assert {n for n, _, _ in by_topic["/pose"]} == {"foxglove.PoseInFrame"}
    assert {n for n, _, _ in by_topic["/scene"]} == {"foxglove.SceneUpdate"}

    scan0 = by_topic["/noisy_scan"][0][2]
    assert scan0["frame_id"] == "base_link" and scan0["start_angle"] == 0.0
    assert scan0["end_angle"] == pytest.approx(2 * math.pi * 719 / 720)
    assert len(scan0["ranges"]) == len(scan0["intensities"]) == R
    # Null rays: range 0, intensity 0; returned rays intensity 1 (a genuine 0 m return too).
    v0 = ep["valid"][0]
    assert all(r == 0.0 for r, ok in zip(scan0["ranges"], v0) if not ok)
    assert scan0["intensities"] == [int(b) for b in v0]
    assert scan0["ranges"][0] == 0.0 and scan0["intensities"][0] == 1
    tf0 = by_topic["/tf"][0][2]
    assert (tf0["parent_frame_id"], tf0["child_frame_id"]) == ("map", "base_link")
    assert tf0["translation"]["x"] == float(ep["pose"][0, 0])
    assert tf0["rotation"]["z"] == math.sin(0.5 * float(ep["pose"][0, 2]))
    scene = by_topic["/scene"][0][2]
    ents = {e["id"]: e for e in scene["entities"]}
    assert len(ents["boxes"]["cubes"]) == 2 and len(ents["posts"]["cylinders"]) == 1
    assert ents["boxes"]["cubes"][0]["size"]["x"] == 1.0  # 2 * half_x
    assert ents["posts"]["cylinders"][0]["size"]["x"] == 0.4  # 2 * radius
    assert ents["goal"]["spheres"][0]["pose"]["position"]["x"] == 3.5
    assert ents["robot"]["frame_id"] == "base_link" and ents["robot"]["frame_locked"] is True
    assert by_topic["/cmd_vel"][1][2]["v_m_s"] == float(ep["cmd_vel"][1, 0])
    header = by_topic["/eval/episode"][0][2]
    assert header["num_steps"] == 6 and header["success"] == 1 and header["world"] == "office"

    # Embedded schemas: Foxglove's names, JSON Schema, and their required lists cover Foxglove's.
    with open(path, "rb") as f:
        summary = make_reader(f).get_summary()
    for s in summary.schemas.values():
        assert s.encoding == "jsonschema"
        js = json.loads(s.data)
        assert js["title"] == s.name
        _foxglove_parsable(js, s.name)
        if s.name in FOXGLOVE_REQUIRED:
            assert set(FOXGLOVE_REQUIRED[s.name]) <= set(js["required"]), s.name

    # Our reader inverts the writer exactly (float32 ranges, the null sentinel, the mask).
    back = McapLogReader(path).episodes()
    assert len(back) == 2
    b = back[0]
    for key in ("noisy_m", "valid", "corrected_m", "clean_m"):
        np.testing.assert_array_equal(b[key], ep[key], err_msg=key)
    assert b["noisy_m"].dtype == np.float32
    np.testing.assert_array_equal(b["pose"][:, :2], ep["pose"][:, :2])
    np.testing.assert_allclose(b["pose"][:, 2], ep["pose"][:, 2], atol=1e-6)
    np.testing.assert_array_equal(b["cmd_vel"], ep["cmd_vel"])
    np.testing.assert_array_equal(b["goal_xy"], ep["goal_xy"])
    np.testing.assert_array_equal(b["semantic_trigger"], ep["semantic_trigger"])
    assert b["semantic_text"] == ep["semantic_text"]
    assert back[1]["noisy_m"].shape == (3, R)
    # the map: a foxglove.Grid whose row i is the world's row i (y up), read back exactly
    np.testing.assert_array_equal(b["occupancy"], ep["occupancy"])
    assert b["cell_m"] == 0.05
    grid = by_topic["/map"][0][2]
    assert by_topic["/map"][0][0] == "foxglove.Grid" and grid["column_count"] == 9 and grid["row_stride"] == 9
    cells = np.frombuffer(base64.b64decode(grid["data"]), np.uint8).reshape(7, 9)
    i, j = np.argwhere(ep["occupancy"])[0]
    assert cells[i, j] == 100 and cells[~ep["occupancy"]].max() == 0


def test_ctrl_c_inside_with_leaves_a_complete_file(tmp_path):
    path = tmp_path / "run.mcap"
    with pytest.raises(KeyboardInterrupt):
        with McapLogWriter(path) as w:
            w.log_train_metrics({"update": 0, "episodic_return": 1.0})
            raise KeyboardInterrupt
    rd = McapLogReader(path)
    assert rd.complete and rd.summary().message_counts == {"/train/metrics": 1}


def test_unfinished_file_copied_mid_run_reads_back(tmp_path):
    path, copy = tmp_path / "live.mcap", tmp_path / "copy.mcap"
    ep = _episode_arrays(T=4)
    w = McapLogWriter(path)
    for u in range(7):
        w.log_train_metrics({"update": u, "step": 100 * u})
    _write(w, ep)
    shutil.copy(path, copy)  # what a crash right now would leave: no summary, no footer
    w.finish()

    with pytest.raises(Exception):  # the seeking reader alone cannot read it
        with open(copy, "rb") as f:
            list(make_reader(f).iter_messages())
    rd = McapLogReader(copy)
    assert not rd.complete
    s = rd.summary()
    assert s.message_counts["/train/metrics"] == 7 and s.message_counts["/noisy_scan"] == 4
    assert s.message_counts == McapLogReader(path).summary().message_counts
    np.testing.assert_array_equal(rd.train_metrics()["/train/metrics"]["update"], np.arange(7))
    np.testing.assert_array_equal(rd.episodes()[0]["noisy_m"], ep["noisy_m"])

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
from qsne_jax.logs.mcap_log import McapLogWriter
w = McapLogWriter(sys.argv[1])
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
    with McapLogWriter(path) as w:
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
    with McapLogWriter(tmp_path / "eval.mcap") as w:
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
    with McapLogWriter(tmp_path / "train.mcap") as w:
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
    with McapLogWriter(ev) as w:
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
        with McapLogWriter(run / name) as w:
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


def test_stack_part_estimate_plan_and_costmap_window(tmp_path):
    path = tmp_path / "stack.mcap"
    ep = _episode_arrays(T=4)
    est = ep["pose"] + 0.1
    marks = np.zeros((3, 5), bool)
    marks[1, 4] = True
    plan = np.array([[0.0, 0.0], [1.0, 0.5], [2.0, 1.0]])
    with McapLogWriter(path) as w:
        _write(w, ep, stack=EpisodeStack(estimate=est, plans={0: plan, 2: plan[1:]},
                                         costmaps={1: (marks, np.array([2.0, -1.5]), 0.05)}))
    msgs = _raw_messages(path)
    got = [d for topic, *_, d in msgs if topic == "/stack/estimate"]
    assert len(got) == 4 and np.isclose(got[3]["pose"]["position"]["x"], est[3, 0])
    plans = [(t, d) for topic, _, _, t, d in msgs if topic == "/stack/plan"]
    assert [t for t, _ in plans] == [0, 2 * 100_000_000]
    pts = plans[1][1]["entities"][0]["lines"][0]["points"]
    assert [(p["x"], p["y"]) for p in pts] == [(1.0, 0.5), (2.0, 1.0)]
    (grid,) = [d for topic, *_, d in msgs if topic == "/stack/costmap"]
    assert grid["pose"]["position"]["x"] == 2.0 and grid["pose"]["position"]["y"] == -1.5
    cells = np.frombuffer(base64.b64decode(grid["data"]), np.uint8).reshape(3, 5)
    assert cells[1, 4] == 100 and cells.sum() == 100


def test_inspect_reports_the_estimates_error_against_the_true_pose(tmp_path):
    from qsne_jax.logs.mcap_read import McapLogReader, format_inspect, localisation_errors_m

    path = tmp_path / "est.mcap"
    ep = _episode_arrays(T=5)
    est = ep["pose"].copy()
    est[:, 0] += np.array([0.0, 0.3, 0.4, 0.0, 1.2])  # x off by these, y exact
    with McapLogWriter(path) as w:
        _write(w, ep, stack=EpisodeStack(estimate=est))
    np.testing.assert_allclose(localisation_errors_m(McapLogReader(path)), [0.0, 0.3, 0.4, 0.0, 1.2], atol=1e-5)
    text = format_inspect(path)
    assert "5 steps, position error mean 0.38 m" in text and "max 1.20 m, 20 % of steps > 0.5 m" in text
