"""Evaluation episodes as an MCAP file Foxglove draws as-is: scans, poses, the scene, the
semantic module and a classical stack's estimate, step by step (``EpisodeLogWriter``, on the
robust file of ``mcap_log.McapFile``). Host-side, between jitted chunks, like every log.

Encoding: every channel is ``json`` with a ``jsonschema`` schema. Foxglove renders a channel by
its schema name, so scans, poses, transforms and scenes use Foxglove's well-known names and fields
(``foxglove_schemas``); metrics, ``cmd_vel`` and semantic events use small schemas of our own.
JSON keeps the files readable with nothing but the ``mcap`` package, and chunks are zstd-compressed
(``zstandard`` comes with ``mcap``), which takes most of JSON's size overhead back.

Topics (frames: ``map`` fixed, ``base_link`` on the robot, LiDAR at the robot's centre):

=====================  ======================  =================================================
topic                  schema                  when
=====================  ======================  =================================================
/eval/episode          qsne.Episode            episode start: index, steps, dt, outcome keys
/goal                  foxglove.PoseInFrame    episode start, frame map
/scene                 foxglove.SceneUpdate    episode start: goal sphere, boxes (cubes), posts
                                               (cylinders), the robot body (base_link, locked)
/map                   foxglove.Grid           episode start (if the static map is given)
/tf                    foxglove.FrameTransform every step, map -> base_link
/pose                  foxglove.PoseInFrame    every step, frame map
/noisy_scan            foxglove.LaserScan      every step, frame base_link
/scan_corrected        foxglove.LaserScan      every step (if given)
/scan_clean            foxglove.LaserScan      every step (if given)
/cmd_vel               qsne.CmdVel             every step: the command chosen at that step
/scene/movers          foxglove.SceneUpdate    every step (if moving obstacles are given)
/semantic              qsne.SemanticEvent      every step (if semantic arrays are given)
/semantic/log          foxglove.Log            steps where the gate fired (Foxglove's Log panel)
=====================  ======================  =================================================

Null rays: Foxglove draws every finite range of a ``foxglove.LaserScan`` (its renderer sets
range_min/max to -inf/+inf for this schema), JSON has no NaN/Infinity, and ``null`` becomes 0
in Foxglove's Float32Array. So a null ray is written as range **0.0** (a point at the sensor
origin, hidden inside the robot body drawn on /scene) with intensity **0**; a returned ray has
intensity **1**. The validity of every ray is therefore its intensity, never its range value
(a genuine 0 m return stays valid), and Foxglove colours null rays apart with its default
"colour by intensity". Our arrays carry nulls as ``NULL_RANGE_M`` (-1 m); the reader restores it.
/scan_corrected marks a scan corrector's rays apart: intensity **1** on the rays it keeps (the
ones to map), **0.5** on the rays whose range it gives for scan matching only
(agent/scan_corrector.py), 0 on null ones; a decoder's rays are all 1.

Time: episode messages are stamped with simulated time, ``start + step * dt_s`` (ctrl_dt 0.1 s),
from the wall-clock time the file was opened; episodes follow each other with a 1 s gap unless
``start_time_ns`` is given. Training and evaluation go in separate files (``train.mcap``,
``eval_<world>.mcap``), so each file's timeline is one kind of time.
"""

from __future__ import annotations

import base64
import json
import math
import os
import time
from dataclasses import dataclass, field
from typing import Any, Mapping

import numpy as np

from qsne_jax.logs import foxglove_schemas as fs
from qsne_jax.logs.mcap_log import NS_PER_S, McapFile, _host

# Mirrors qsne_jax.sim.degrade.NULL_RANGE_M (a test checks they agree). Not imported from there so
# that `qsne inspect` does not import jax.
NULL_RANGE_M = -1.0
MAP_FRAME = "map"
BASE_FRAME = "base_link"


@dataclass(frozen=True)
class EpisodeSpan:
    """Where ``write_episode`` put an episode on the file's timeline."""

    episode: int
    start_time_ns: int
    end_time_ns: int  # log time of the last step
    num_steps: int


def stamp(time_ns: int) -> dict[str, int]:
    """Foxglove ``time`` from integer nanoseconds."""
    return {"sec": int(time_ns // NS_PER_S), "nsec": int(time_ns % NS_PER_S)}


def yaw_quaternion(yaw_rad: float) -> dict[str, float]:
    """Quaternion (x, y, z, w) of a rotation by ``yaw_rad`` about +z."""
    half = 0.5 * float(yaw_rad)
    return {"x": 0.0, "y": 0.0, "z": math.sin(half), "w": math.cos(half)}


def pose_dict(x_m: float, y_m: float, z_m: float = 0.0, yaw_rad: float = 0.0) -> dict:
    return {
        "position": {"x": float(x_m), "y": float(y_m), "z": float(z_m)},
        "orientation": yaw_quaternion(yaw_rad),
    }


def _color(r: float, g: float, b: float, a: float = 1.0) -> dict[str, float]:
    return {"r": r, "g": g, "b": b, "a": a}


def _entity(time_ns: int, frame_id: str, entity_id: str, **prims) -> dict:
    """A ``foxglove.SceneEntity`` with every required field; lifetime 0 = until replaced."""
    ent = {
        "timestamp": stamp(time_ns),
        "frame_id": frame_id,
        "id": entity_id,
        "lifetime": {"sec": 0, "nsec": 0},
        "frame_locked": False,
        "metadata": [],
    }
    for kind in ("arrows", "cubes", "spheres", "cylinders", "lines", "triangles", "texts", "models"):
        ent[kind] = prims.pop(kind, [])
    ent.update(prims)
    return ent


def _scan_rows_json(ranges_m: np.ndarray, valid: np.ndarray, kept: np.ndarray | None = None) -> tuple[list[str], list[str]]:
    """Per-step JSON text of ``ranges`` and ``intensities`` for (T, R) scans.

    Ranges are written at float32 precision with the shortest decimal that reads back to the same
    float32 (numpy's ``astype(str)`` of a float32 array), so the round trip is exact and the text
    ~2x smaller than float64 reprs. Rays not ``valid`` (or non-finite) are written 0.0/intensity 0;
    with ``kept`` (T, R), the valid rays not kept get intensity 0.5.
    """
    r = np.asarray(ranges_m, np.float32)
    ok = np.asarray(valid, bool) & np.isfinite(r)
    r = np.where(ok, r, np.float32(0.0))
    ranges = ["[" + ",".join(row) + "]" for row in r.astype(str).tolist()]
    T, R = ok.shape
    if kept is not None:
        code = np.where(ok, np.where(np.asarray(kept, bool), 2, 1), 0)
        text = ("0", "0.5", "1")
        return ranges, ["[" + ",".join(text[c] for c in row) + "]" for row in code.tolist()]
    # "[1,0,...]" as bytes in one go: digits at even positions, commas between.
    buf = np.full((T, 2 * R + 1), ord(","), np.uint8)
    buf[:, 0], buf[:, -1] = ord("["), ord("]")
    buf[:, 1::2] = ok.astype(np.uint8) + ord("0")
    intens = [row.tobytes().decode() for row in buf] if R else ["[]"] * T
    return ranges, intens


class EpisodeLogWriter(McapFile):
    """An evaluation log (``eval_<world>.mcap``, ``baseline_<world>.mcap``): one
    ``write_episode`` per recorded trial. The first episode starts at the wall-clock time the
    writer was opened (simulated time runs from there), so files read as dated recordings."""

    def __init__(self, path: str | os.PathLike, **kwargs):
        super().__init__(path, **kwargs)
        self._opened_ns = time.time_ns()
        self._num_episodes = 0
        self._wrote_movers = False

    def write_episode(
        self,
        *,
        scans: EpisodeScans,
        pose: Any,
        cmd_vel: Any,
        goal_xy: Any,
        geometry: SceneGeometry,
        scene: EpisodeScene | None = None,
        semantic: EpisodeSemantic | None = None,
        stack: EpisodeStack | None = None,
        info: Mapping[str, Any] | None = None,
        dt_s: float,
        start_time_ns: int | None = None,
    ) -> EpisodeSpan:
        """Write one evaluation episode of T control steps: its header, then the parts (scans,
        motion, scene, semantic), step by step in time order.

        Args (arrays of numbers; numpy or concrete jax):
          scans: the LiDAR streams (``EpisodeScans``), T steps of R rays.
          pose: (T, 3) robot pose [x_m, y_m, yaw_rad] in the map frame when scan t was taken.
          cmd_vel: (T, 2) [v_m_s, w_rad_s] chosen at step t.
          goal_xy: (2,) goal position in m (map frame).
          geometry: the simulator's sizes the scene is drawn with (``SceneGeometry``).
          scene: the world (``EpisodeScene``: obstacles, movers, the static map), or None.
          semantic: the semantic module's gate and readings (``EpisodeSemantic``), or None.
          stack: a classical stack's estimate, plans and local costmaps (``EpisodeStack``), or None.
          info: flat dict of the episode's outcome (success, return, collisions, world, seed...)
            written into the /eval/episode header (numbers, bools and strings).
          dt_s: simulated seconds per step (config ``sim.ctrl_dt_s``).
          start_time_ns: log time of step 0; default the time the file was opened for the first
            episode, else 1 s after the latest message so far.
        Returns:
          the episode's index and time span.
        """
        scan_part = _ScanPart(scans, geometry)
        T = scan_part.steps
        parts = [scan_part, _MotionPart(pose, cmd_vel, T), _ScenePart(scene or EpisodeScene(), goal_xy, geometry, T)]
        if semantic is not None:
            parts.append(_SemanticPart(semantic, T))
        if stack is not None:
            parts.append(_StackPart(stack, T))

        if start_time_ns is None:
            start_time_ns = self._opened_ns if self._max_log_time_ns < 0 else self._max_log_time_ns + NS_PER_S
        t0 = int(start_time_ns)
        dt_ns = int(round(dt_s * NS_PER_S))
        episode = self._num_episodes
        self._num_episodes += 1
        header = {"episode": episode, "start_time_ns": t0, "num_steps": T, "dt_s": float(dt_s)}
        for k, v in (info or {}).items():
            if k in header:
                raise ValueError(f"info key {k!r} clashes with the episode header")
            header[k] = v if isinstance(v, str) else self._number(k, _host(v, k).item())
        self.write_json("/eval/episode", fs.EPISODE, header, t0)
        for part in parts:
            part.start(self, t0)
        for t in range(T):
            ts = t0 + t * dt_ns
            for part in parts:
                part.step(self, t, ts)
        self.flush()
        return EpisodeSpan(episode, t0, t0 + (T - 1) * dt_ns if T else t0, T)


@dataclass(frozen=True)


class SceneGeometry:
    """The sizes an episode's scene is drawn with: the simulator's (``sim/model.py`` and the env
    config), passed by the caller because this layer does not import the simulator."""

    goal_radius_m: float
    robot_size_m: tuple[float, float, float]  # length, width, height
    lidar_height_m: float
    obstacle_height_m: float


@dataclass(frozen=True)
class EpisodeScans:
    """T steps of R rays, ray i at bearing 2*pi*i/R counterclockwise from the robot's +x axis.

    noisy_m: (T, R) degraded ranges in m (``NULL_RANGE_M`` where null); valid: (T, R) bool, False
    where the ray was dropped; corrected_m: (T, R) corrected ranges (``NULL_RANGE_M`` where null),
    or None; clean_m: (T, R) noise-free ranges, or None; corrected_kept: (T, R) bool, a scan
    corrector's rays to map (the others are for scan matching only), or None (every ray)."""

    noisy_m: Any
    valid: Any
    corrected_m: Any | None = None
    clean_m: Any | None = None
    corrected_kept: Any | None = None


@dataclass(frozen=True)
class EpisodeScene:
    """The world of an episode (every field optional).

    boxes: (N, 5) static boxes [cx_m, cy_m, half_x_m, half_y_m, yaw_rad]; posts: (M, 3) static
    posts [cx_m, cy_m, radius_m]; movers_xy: (T, K, 2) moving obstacle centres per step with
    mover_radius_m, a scalar or (K,); occupancy: (H, W) bool static map, cell (i, j) centred at
    ((j + .5) cell_m, (i + .5) cell_m) in the map frame (``sim/worlds.py``), written once per
    episode as a ``foxglove.Grid`` on /map."""

    boxes: Any | None = None
    posts: Any | None = None
    movers_xy: Any | None = None
    mover_radius_m: Any = 0.3
    occupancy: Any | None = None
    cell_m: float | None = None


@dataclass(frozen=True)
class EpisodeSemantic:
    """trigger: (T,) bool, the semantic gate per step, or None; text: T strings, the LLM reading
    in force per step ('' for none), or None."""

    trigger: Any | None = None
    text: Sequence[str] | None = None


@dataclass(frozen=True)
class EpisodeStack:
    """A classical navigation stack's view (``qsne baseline``): estimate (T, 3) its pose estimate
    [x_m, y_m, yaw_rad] per step (AMCL: the particle cloud's mean); plans {step: (P, 2) global
    path}; costmaps {step: (marks (h, w) bool, lower-left corner (2,) m, cell_m)} of its local
    costmap window."""

    estimate: Any
    plans: Mapping[int, Any] = field(default_factory=dict)
    costmaps: Mapping[int, tuple] = field(default_factory=dict)


def _steps_shape(name: str, arr: np.ndarray, shape: tuple) -> np.ndarray:
    if arr.shape != shape:
        raise ValueError(f"{name}: expected {shape}, got {arr.shape}")
    return arr


class _ScanPart:
    """/noisy_scan, /scan_corrected, /scan_clean: a ``foxglove.LaserScan`` per step each."""

    def __init__(self, scans: EpisodeScans, geometry: SceneGeometry):
        noisy = _host(scans.noisy_m, "noisy_m").astype(np.float32)
        if noisy.ndim != 2:
            raise ValueError(f"noisy_m: expected (T, R), got {noisy.shape}")
        self.steps, rays = noisy.shape
        valid = _steps_shape("valid", _host(scans.valid, "valid").astype(bool), noisy.shape)
        kept = None if scans.corrected_kept is None else _steps_shape(
            "corrected_kept", _host(scans.corrected_kept, "corrected_kept").astype(bool), noisy.shape)
        streams = [("/noisy_scan", noisy, valid, None)]
        for topic, arr, name, k in (("/scan_corrected", scans.corrected_m, "corrected_m", kept),
                                    ("/scan_clean", scans.clean_m, "clean_m", None)):
            if arr is not None:
                a = _steps_shape(name, _host(arr, name).astype(np.float32), noisy.shape)
                streams.append((topic, a, a >= 0.0, k))
        self._text = [(topic, *_scan_rows_json(a, v, k)) for topic, a, v, k in streams]
        self._lidar_height_m = geometry.lidar_height_m
        self._end_angle = 2.0 * math.pi * (rays - 1) / rays

    def start(self, w: "EpisodeLogWriter", t0: int) -> None:
        pass

    def step(self, w: "EpisodeLogWriter", t: int, ts: int) -> None:
        head = json.dumps({"timestamp": stamp(ts), "frame_id": BASE_FRAME, "pose": pose_dict(0.0, 0.0, self._lidar_height_m),
                           "start_angle": 0.0, "end_angle": self._end_angle}, separators=(",", ":"))[:-1]
        for topic, ranges_txt, intens_txt in self._text:
            w._write_text(topic, fs.LASER_SCAN, f'{head},"ranges":{ranges_txt[t]},"intensities":{intens_txt[t]}}}', ts)


class _MotionPart:
    """/tf (map -> base_link), /pose and /cmd_vel per step."""

    def __init__(self, pose: Any, cmd_vel: Any, steps: int):
        self._pose = _steps_shape("pose", _host(pose, "pose").astype(np.float64), (steps, 3))
        self._cmd = _steps_shape("cmd_vel", _host(cmd_vel, "cmd_vel").astype(np.float64), (steps, 2))

    def start(self, w: "EpisodeLogWriter", t0: int) -> None:
        pass

    def step(self, w: "EpisodeLogWriter", t: int, ts: int) -> None:
        st = stamp(ts)
        x, y, yaw = self._pose[t]
        q = yaw_quaternion(yaw)
        w.write_json("/tf", fs.FRAME_TRANSFORM, {"timestamp": st, "parent_frame_id": MAP_FRAME, "child_frame_id": BASE_FRAME,
                                                 "translation": {"x": float(x), "y": float(y), "z": 0.0}, "rotation": q}, ts)
        w.write_json("/pose", fs.POSE_IN_FRAME, {"timestamp": st, "frame_id": MAP_FRAME, "pose": {
            "position": {"x": float(x), "y": float(y), "z": 0.0}, "orientation": q}}, ts)
        w.write_json("/cmd_vel", fs.CMD_VEL, {"timestamp": st, "v_m_s": float(self._cmd[t, 0]),
                                              "w_rad_s": float(self._cmd[t, 1])}, ts)


class _ScenePart:
    """Episode start: /goal, /scene (goal sphere, robot body, boxes, posts) and /map (the static
    occupancy as a ``foxglove.Grid``); every step: /scene/movers."""

    def __init__(self, scene: EpisodeScene, goal_xy: Any, geometry: SceneGeometry, steps: int):
        self._goal = _steps_shape("goal_xy", _host(goal_xy, "goal_xy").astype(np.float64).reshape(-1), (2,))
        self._scene, self._geometry = scene, geometry
        self._movers = None
        if scene.movers_xy is not None:
            m = _host(scene.movers_xy, "movers_xy").astype(np.float64)
            if m.ndim != 3 or m.shape[0] != steps or m.shape[2] != 2:
                raise ValueError(f"movers_xy: expected (T={steps}, K, 2), got {m.shape}")
            self._movers = m
            self._mover_r = np.broadcast_to(_host(scene.mover_radius_m, "mover_radius_m").astype(np.float64), m.shape[1:2])
        self._grid = None
        if scene.occupancy is not None:
            occ = _host(scene.occupancy, "occupancy").astype(bool)
            if occ.ndim != 2 or not scene.cell_m or scene.cell_m <= 0:
                raise ValueError(f"occupancy: expected (H, W) with a cell_m > 0, got {occ.shape}, cell_m {scene.cell_m}")
            self._grid = occ

    def start(self, w: "EpisodeLogWriter", t0: int) -> None:
        w.write_json("/goal", fs.POSE_IN_FRAME, {"timestamp": stamp(t0), "frame_id": MAP_FRAME,
                                                 "pose": pose_dict(self._goal[0], self._goal[1])}, t0)
        w.write_json("/scene", fs.SCENE_UPDATE, self._static(t0), t0)
        if self._grid is not None:
            w.write_json("/map", fs.GRID, occupancy_grid(self._grid, self._scene.cell_m, t0), t0)
        if w._wrote_movers:
            # SceneUpdate deletions act per topic: clear the previous episode's movers.
            w.write_json("/scene/movers", fs.SCENE_UPDATE,
                         {"deletions": [{"timestamp": stamp(t0), "type": 1, "id": ""}], "entities": []}, t0)
        w._wrote_movers = self._movers is not None

    def step(self, w: "EpisodeLogWriter", t: int, ts: int) -> None:
        if self._movers is None:
            return
        h = self._geometry.obstacle_height_m
        cyl = [{"pose": pose_dict(mx, my, 0.5 * h), "size": {"x": 2 * r, "y": 2 * r, "z": h}, "bottom_scale": 1.0,
                "top_scale": 1.0, "color": _color(0.9, 0.4, 0.1, 0.8)}
               for (mx, my), r in zip(self._movers[t].tolist(), self._mover_r.tolist())]
        w.write_json("/scene/movers", fs.SCENE_UPDATE,
                     {"deletions": [], "entities": [_entity(ts, MAP_FRAME, "movers", cylinders=cyl)]}, ts)

    def _static(self, t0: int) -> dict:
        g, sc = self._geometry, self._scene
        h, r_goal = float(g.obstacle_height_m), g.goal_radius_m
        ents = [_entity(t0, MAP_FRAME, "goal", spheres=[{
            "pose": pose_dict(self._goal[0], self._goal[1], r_goal),
            "size": {"x": 2 * r_goal, "y": 2 * r_goal, "z": 2 * r_goal}, "color": _color(0.1, 0.8, 0.2, 0.6)}])]
        # The robot body, locked to base_link: it also hides the null rays drawn at the origin.
        rx, ry, rz = (float(v) for v in g.robot_size_m)
        robot = _entity(t0, BASE_FRAME, "robot", cubes=[{"pose": pose_dict(0.0, 0.0, 0.5 * rz), "size": {"x": rx, "y": ry, "z": rz},
                                                         "color": _color(0.95, 0.75, 0.1, 1.0)}])
        robot["frame_locked"] = True
        ents.append(robot)
        if sc.boxes is not None:
            b = _host(sc.boxes, "boxes").astype(np.float64).reshape(-1, 5)
            ents.append(_entity(t0, MAP_FRAME, "boxes", cubes=[
                {"pose": pose_dict(cx, cy, 0.5 * h, yaw), "size": {"x": 2 * hx, "y": 2 * hy, "z": h},
                 "color": _color(0.5, 0.5, 0.55, 0.6)} for cx, cy, hx, hy, yaw in b.tolist()]))
        if sc.posts is not None:
            p = _host(sc.posts, "posts").astype(np.float64).reshape(-1, 3)
            ents.append(_entity(t0, MAP_FRAME, "posts", cylinders=[
                {"pose": pose_dict(cx, cy, 0.5 * h), "size": {"x": 2 * r, "y": 2 * r, "z": h}, "bottom_scale": 1.0,
                 "top_scale": 1.0, "color": _color(0.4, 0.45, 0.6, 0.6)} for cx, cy, r in p.tolist()]))
        # Deleting everything first: the previous episode's world may have other obstacles.
        return {"deletions": [{"timestamp": stamp(t0), "type": 1, "id": ""}], "entities": ents}


class _SemanticPart:
    """/semantic every step; /semantic/log (Foxglove's Log panel) where the gate fired."""

    def __init__(self, semantic: EpisodeSemantic, steps: int):
        self._trig = None
        if semantic.trigger is not None:
            self._trig = _steps_shape("semantic trigger", _host(semantic.trigger, "trigger").astype(bool).reshape(-1), (steps,))
        if semantic.text is not None and len(semantic.text) != steps:
            raise ValueError(f"semantic text: expected {steps} strings, got {len(semantic.text)}")
        self._text = semantic.text

    def start(self, w: "EpisodeLogWriter", t0: int) -> None:
        pass

    def step(self, w: "EpisodeLogWriter", t: int, ts: int) -> None:
        st = stamp(ts)
        fired = bool(self._trig[t]) if self._trig is not None else False
        text = str(self._text[t]) if self._text is not None else ""
        w.write_json("/semantic", fs.SEMANTIC_EVENT, {"timestamp": st, "step": t, "triggered": fired, "text": text}, ts)
        if fired:
            w.write_json("/semantic/log", fs.LOG, {"timestamp": st, "level": 2, "message": text, "name": "semantic",
                                                   "file": "", "line": 0}, ts)


class _StackPart:
    """/stack/estimate every step; /stack/plan (a line in the scene) and /stack/costmap (a grid)
    at the steps they were made."""

    def __init__(self, stack: EpisodeStack, steps: int):
        self._est = _steps_shape("stack estimate", _host(stack.estimate, "estimate").astype(np.float64), (steps, 3))
        self._plans, self._costmaps = dict(stack.plans), dict(stack.costmaps)

    def start(self, w: "EpisodeLogWriter", t0: int) -> None:
        pass

    def step(self, w: "EpisodeLogWriter", t: int, ts: int) -> None:
        x, y, yaw = self._est[t]
        w.write_json("/stack/estimate", fs.POSE_IN_FRAME, {"timestamp": stamp(ts), "frame_id": MAP_FRAME,
                                                             "pose": pose_dict(x, y, 0.0, yaw)}, ts)
        if t in self._plans:
            pts = [{"x": float(px), "y": float(py), "z": 0.05} for px, py in np.asarray(self._plans[t]).tolist()]
            line = {"type": 0, "pose": pose_dict(0.0, 0.0), "thickness": 0.05, "scale_invariant": False, "points": pts,
                    "color": _color(0.2, 0.4, 1.0, 0.9), "colors": [], "indices": []}
            w.write_json("/stack/plan", fs.SCENE_UPDATE, {"deletions": [], "entities": [
                _entity(ts, MAP_FRAME, "plan", lines=[line])]}, ts)
        if t in self._costmaps:
            marks, corner, cell_m = self._costmaps[t]
            w.write_json("/stack/costmap", fs.GRID, occupancy_grid(np.asarray(marks, bool), cell_m, ts, corner), ts)


def occupancy_grid(occupancy: np.ndarray, cell_m: float, time_ns: int, corner_xy=(0.0, 0.0)) -> dict:
    """A ``foxglove.Grid`` message of an (H, W) bool map whose cell (i, j) is centred at
    ((j + .5) c, (i + .5) c): origin at the map frame's origin, rows along +y, one uint8 field
    ``occupied`` (100 occupied, 0 free, as a ROS occupancy grid), data base64 (JSON bytes). A
    window of a larger map puts its cell (0, 0)'s lower-left corner at ``corner_xy`` (m)."""
    h, w = occupancy.shape
    data = np.ascontiguousarray(np.where(occupancy, 100, 0).astype(np.uint8))
    return {"timestamp": stamp(time_ns), "frame_id": MAP_FRAME, "pose": pose_dict(float(corner_xy[0]), float(corner_xy[1])),
            "column_count": int(w),
            "cell_size": {"x": float(cell_m), "y": float(cell_m)}, "row_stride": int(w), "cell_stride": 1,
            "fields": [{"name": "occupied", "offset": 0, "type": 1}],  # type 1: UINT8
            "data": base64.b64encode(data.tobytes()).decode("ascii")}
