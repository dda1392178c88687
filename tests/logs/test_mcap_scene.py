"""Evaluation episodes in MCAP: round trips through the plain ``mcap`` reader and Foxglove
schema conformance of every message."""

from __future__ import annotations

import base64
import json
import math
import shutil
import time
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader

from qsne_jax.logs.mcap_scene import (NULL_RANGE_M, EpisodeLogWriter, EpisodeScans, EpisodeScene, EpisodeSemantic,
                                      EpisodeStack, SceneGeometry)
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
        # a corrected scan: ranges, some null, and the rays to map (the others for scan matching only)
        corrected_m=np.where(rng.uniform(size=(T, R)) < 0.2, NULL_RANGE_M,
                             np.abs(clean + rng.normal(0, 0.1, (T, R)))).astype(np.float32),
        corrected_kept=rng.uniform(size=(T, R)) < 0.4,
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


def _write(w: EpisodeLogWriter, ep: dict, **kw):
    """``write_episode`` of ``_episode_arrays``' flat dict, in its parts."""
    return w.write_episode(
        scans=EpisodeScans(ep["noisy_m"], ep["valid"], ep["corrected_m"], ep["clean_m"], ep["corrected_kept"]),
        pose=ep["pose"], cmd_vel=ep["cmd_vel"], goal_xy=ep["goal_xy"],
        geometry=SceneGeometry(goal_radius_m=0.5, robot_size_m=(0.99, 0.67, 0.5), lidar_height_m=0.5, obstacle_height_m=1.5),
        scene=EpisodeScene(boxes=ep["boxes"], posts=ep["posts"], movers_xy=ep["movers_xy"],
                           mover_radius_m=ep["mover_radius_m"], occupancy=ep["occupancy"], cell_m=ep["cell_m"]),
        semantic=EpisodeSemantic(ep["semantic_trigger"], ep["semantic_text"]), dt_s=0.1, **kw)


def test_null_range_matches_sim():
    from qsne_jax.sim.degrade import NULL_RANGE_M as SIM_NULL

    assert NULL_RANGE_M == SIM_NULL


def test_episode_round_trip_and_foxglove_fields(tmp_path):
    path = tmp_path / "eval.mcap"
    ep = _episode_arrays(T=6)
    before = time.time_ns()
    with EpisodeLogWriter(path) as w:
        s0 = _write(w, ep, info={"success": True, "return": 4.5, "world": "office"})
        s1 = _write(w, _episode_arrays(T=3, seed=1))
    # simulated time from the wall-clock time the file was opened (not 1970)
    assert before <= s0.start_time_ns <= time.time_ns()
    assert s0.end_time_ns == s0.start_time_ns + 5 * 100_000_000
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
    # /scan_corrected: 1 on the rays to map, 0.5 on those for scan matching only, 0 on null ones
    c0, given = by_topic["/scan_corrected"][0][2], ep["corrected_m"][0] >= 0
    assert c0["intensities"] == [(1.0 if k else 0.5) if g else 0.0 for g, k in zip(given, ep["corrected_kept"][0])]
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
    # kept: the rays given (not null) that are to be mapped
    np.testing.assert_array_equal(b["corrected_kept"], ep["corrected_kept"] & (ep["corrected_m"] >= 0))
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


def test_stack_part_estimate_plan_and_costmap_window(tmp_path):
    path = tmp_path / "stack.mcap"
    ep = _episode_arrays(T=4)
    est = ep["pose"] + 0.1
    marks = np.zeros((3, 5), bool)
    marks[1, 4] = True
    plan = np.array([[0.0, 0.0], [1.0, 0.5], [2.0, 1.0]])
    with EpisodeLogWriter(path) as w:
        _write(w, ep, stack=EpisodeStack(estimate=est, plans={0: plan, 2: plan[1:]},
                                         costmaps={1: (marks, np.array([2.0, -1.5]), 0.05)}))
    msgs = _raw_messages(path)
    got = [d for topic, *_, d in msgs if topic == "/stack/estimate"]
    assert len(got) == 4 and np.isclose(got[3]["pose"]["position"]["x"], est[3, 0])
    t0 = next(t for topic, _, _, t, _ in msgs if topic == "/eval/episode")
    plans = [(t, d) for topic, _, _, t, d in msgs if topic == "/stack/plan"]
    assert [t - t0 for t, _ in plans] == [0, 2 * 100_000_000]
    pts = plans[1][1]["entities"][0]["lines"][0]["points"]
    assert [(p["x"], p["y"]) for p in pts] == [(1.0, 0.5), (2.0, 1.0)]
    (grid,) = [d for topic, *_, d in msgs if topic == "/stack/costmap"]
    assert grid["pose"]["position"]["x"] == 2.0 and grid["pose"]["position"]["y"] == -1.5
    cells = np.frombuffer(base64.b64decode(grid["data"]), np.uint8).reshape(3, 5)
    assert cells[1, 4] == 100 and cells.sum() == 100


def test_unfinished_eval_file_reads_back_its_whole_episodes(tmp_path):
    path, copy = tmp_path / "live.mcap", tmp_path / "copy.mcap"
    eps = [_episode_arrays(T=4, seed=s) for s in range(3)]
    w = EpisodeLogWriter(path)
    sizes = []
    for ep in eps:
        _write(w, ep)
        sizes.append(path.stat().st_size)
    shutil.copy(path, copy)  # what a crash right now would leave: no summary, no footer
    w.finish()
    rd = McapLogReader(copy)
    assert not rd.complete
    assert rd.summary().message_counts == McapLogReader(path).summary().message_counts
    for got, ep in zip(rd.episodes(), eps):
        np.testing.assert_array_equal(got["noisy_m"], ep["noisy_m"])
    # a torn last chunk loses that episode (each write_episode ends its chunk), not the others
    torn = tmp_path / "torn.mcap"
    torn.write_bytes(copy.read_bytes()[:(sizes[1] + sizes[2]) // 2])
    st = McapLogReader(torn).summary()
    assert st.message_counts["/eval/episode"] == 2 and st.message_counts["/noisy_scan"] == 8
