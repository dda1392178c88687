"""The classical navigation stack (move_base / Nav2 in miniature; host, numpy): localisation
(``localise``: the true pose or AMCL on the saved map; or ``slam/online``: pose-graph SLAM with
no prior map, whose own map the planner then plans on), a global plan on the map (``planner``), a local costmap from the current
degraded scan (``costmap``) and DWA (``dwa``), with Nav2's recoveries, at the RL agent's
control rate (``sim.ctrl_dt_s``); a trial succeeds as the agent's do, when the true pose comes
within ``env.goal_radius_m`` (0.5 m) of the goal.

Per control step (``NavStack.step``):
  1. localise: the pose estimate from the scan and the wheel odometry (or the true pose);
  2. mark/clear the local costmap with the scan at that estimate;
  3. every ``REPLAN_EVERY_STEPS`` (1 s, Nav2's 1 Hz replanning), descend the goal's potential
     from the estimate again (the potential is built once per goal);
  4. within ``GOAL_TOLERANCE_M`` of the estimate: stand still ("arrived"). It is Nav2's
     xy_goal_tolerance, half the env's radius, so a few cm of localisation error do not stop
     the robot just outside the env's goal;
  5. DWA towards the point ``LOOKAHEAD_M`` ahead on the path. Without an admissible command
     the robot stops (so the next window holds the slow and turning commands); a failure (no
     admissible command for ``FAILURE_TOLERANCE_S``, Nav2's controller failure tolerance, or
     the progress checker: < 0.5 m moved in 10 s) starts the next recovery of a
     round robin, as Nav2's default behaviour tree: clear the local costmap, spin 90 deg, wait
     5 s. Nav2's fourth, backing up, is left out: the env's command box (the agent's too) has
     no reverse. After ``max_failures`` failures the stack aborts and stands still.
An unreachable goal (``planner``) stands still from the start: the trial times out and its row
says ``unreachable``.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import numpy as np

from qsne_jax.baselines import dwa, planner
from qsne_jax.baselines.costmap import LocalCostmap
from qsne_jax.baselines.localise import AMCL_SETTINGS, Amcl, Oracle, import_amcl
from qsne_jax.slam.online import OnlineSlam
from qsne_jax.config import Config
from qsne_jax.errors import import_extra
from qsne_jax.sim import worlds
from qsne_jax.sim.odometry import DEFAULT_DRIFT, OdometryStream, wrap

LOOKAHEAD_M = 2.0
GOAL_TOLERANCE_M = 0.25
REPLAN_EVERY_STEPS = 10
PROGRESS_RADIUS_M = 0.5  # Nav2's SimpleProgressChecker
PROGRESS_TIME_S = 10.0
FAILURE_TOLERANCE_S = 0.3
SPIN_RAD = math.pi / 2  # Nav2's default spin recovery
WAIT_S = 5.0
COSTMAP_LOG_EVERY = 10  # steps between the local-costmap snapshots kept for the logs
RECOVERIES = ("clear", "spin", "wait")
# with slam, the global potential is rebuilt on the SLAM map this often (slam_toolbox's
# map_update_interval, 5 s) when the map changed; the path is still re-descended every second
SLAM_REPLAN_EVERY_STEPS = 50
MODES = ("navigate", "clear", "spin", "wait", "arrived", "aborted", "unreachable")


def check_source(cfg: Config) -> None:
    """``MissingExtra`` for AMCL or SLAM without their extras."""
    src = cfg.baseline.localisation
    if src == "amcl":
        import_amcl()
    if src == "slam":
        import_extra("gtsam", "baselines", "the slam localisation's pose graph")
        import_extra("karto_scanmatcher", "mapping", "the slam localisation's scan matcher")


@dataclass
class StackMap:
    """The saved map of one layout: occupancy (H, W) bool at ``cell_m`` (the world's static
    obstacles rasterised at ``baseline.map_cell_m``) and the world's size."""

    occupancy: np.ndarray
    cell_m: float
    size_m: tuple[float, float]

    @staticmethod
    def of(world: worlds.World, cell_m: float) -> "StackMap":
        return StackMap(worlds.rasterize(world.size_m, world.boxes, world.posts, cell_m), cell_m, world.size_m)


@dataclass
class StepInfo:
    estimate: np.ndarray  # (3,) the pose estimate used this step
    mode: str
    loop_s: float  # host time of this step (localisation, costmap, planning, DWA)


@dataclass
class NavStack:
    cfg: Config
    map: StackMap
    start_pose: np.ndarray
    goal_xy: np.ndarray
    angles_rad: np.ndarray
    odom_seed: int
    params: dwa.DwaParams = field(default_factory=dwa.DwaParams)
    log_costmaps: bool = False

    def __post_init__(self):
        b = self.cfg.baseline
        check_source(self.cfg)
        if b.localisation in ("oracle", "env"):  # "env": step() is handed the env's estimate
            self.localiser = Oracle()
        elif b.localisation == "amcl":
            self.localiser = Amcl(self.map.occupancy, self.map.cell_m, self.angles_rad, self.cfg.lidar.range_max_m,
                                  self.start_pose, AMCL_SETTINGS[b.amcl])
        else:  # no prior map: the planner plans on the SLAM map (see _replan)
            self.localiser = OnlineSlam(self.start_pose, self.map.occupancy.shape, self.map.cell_m, self.angles_rad,
                                        self.cfg.lidar.range_max_m)
        self.odometry = OdometryStream(DEFAULT_DRIFT, self.odom_seed)
        self.costmap = LocalCostmap(self.map.size_m, self.map.cell_m)
        known = self.map.occupancy if b.localisation != "slam" else np.zeros_like(self.map.occupancy)
        self.plan = planner.make_plan(known, self.map.cell_m, self.start_pose[:2], self.goal_xy, b.plan_inflation_m)
        self.plan_version = -1
        self.path, ok = planner.path_from(self.plan, self.start_pose[:2])
        self.mode = "navigate" if ok else "unreachable"
        self.t = 0
        self.failures = 0
        self.blocked_steps = 0
        self.recovery_until = 0
        self.spin_left = 0.0
        self.anchor_xy, self.anchor_t = self.start_pose[:2].copy(), 0
        self.paths: dict[int, np.ndarray] = {0: self.path}  # step -> global path, for the logs
        self.costmaps: dict[int, tuple] = {}  # step -> local costmap window, with log_costmaps

    def _fail(self) -> None:
        self.failures += 1
        if self.failures > self.cfg.baseline.max_failures:
            self.mode = "aborted"
            return
        self.mode = RECOVERIES[(self.failures - 1) % len(RECOVERIES)]
        dt = self.cfg.sim.ctrl_dt_s
        if self.mode == "clear":
            self.costmap.clear()
            self.recovery_until = self.t + 1
        elif self.mode == "spin":
            self.spin_left = SPIN_RAD
        else:
            self.recovery_until = self.t + int(round(WAIT_S / dt))

    def step(self, ranges_m: np.ndarray, vel: np.ndarray, true_pose: np.ndarray,
             env_estimate: np.ndarray | None = None) -> tuple[np.ndarray, StepInfo]:
        """One control step: (720,) degraded ranges (null < 0), (2,) measured (v, w), (3,) the
        true pose (the odometry is derived from it; the oracle reads it), (3,) the env's pose
        estimate (read with baseline.localisation "env") -> (2,) command."""
        t0 = time.perf_counter()
        cfg = self.cfg
        odom = self.odometry.step(true_pose)
        est = self.localiser.update(env_estimate if cfg.baseline.localisation == "env" else true_pose, odom, ranges_m)
        self.costmap.update(est, ranges_m, self.angles_rad)
        if self.log_costmaps and self.t % COSTMAP_LOG_EVERY == 0:
            self.costmaps[self.t] = self.costmap.window(est[:2]) + (self.costmap.cell_m,)
        cmd = self._decide(est, np.asarray(vel, np.float64), cfg)
        self.t += 1
        return cmd, StepInfo(est, self.mode, time.perf_counter() - t0)

    def _decide(self, est: np.ndarray, vel: np.ndarray, cfg: Config) -> np.ndarray:
        s = cfg.sim
        if self.mode in ("aborted", "unreachable", "arrived"):
            return np.zeros(2)
        if np.hypot(*(est[:2] - self.goal_xy)) < GOAL_TOLERANCE_M:
            self.mode = "arrived"
            return np.zeros(2)
        if self.mode == "spin":
            w = min(s.max_w_radps, self.spin_left / s.ctrl_dt_s)
            turn = np.array([[0.0, w]])
            if self.costmap.clearance_m(dwa.trajectories(est, turn, self.params)[:, :3], est[:2]).min() <= 0.0:
                self.spin_left = 0.0
            self.spin_left -= w * s.ctrl_dt_s
            if self.spin_left > 1e-6:
                return turn[0]
            self._resume()
        elif self.mode in ("clear", "wait"):
            if self.t < self.recovery_until:
                return np.zeros(2)
            self._resume()
        if isinstance(self.localiser, OnlineSlam) and self.t % SLAM_REPLAN_EVERY_STEPS == 0:
            self._replan(est)
        if self.t % REPLAN_EVERY_STEPS == 0:
            path, ok = planner.path_from(self.plan, est[:2])
            if ok:
                self.path = path
                self.paths[self.t] = path
        if np.hypot(*(est[:2] - self.anchor_xy)) >= PROGRESS_RADIUS_M:
            self.anchor_xy, self.anchor_t = est[:2].copy(), self.t
        elif (self.t - self.anchor_t) * s.ctrl_dt_s > PROGRESS_TIME_S:
            self._fail()
            return np.zeros(2)
        local_goal, _ = planner.lookahead(self.path, est[:2], LOOKAHEAD_M)
        cmd, ok = dwa.choose(est, vel, self.path, local_goal, self.costmap, s.ctrl_dt_s, s.max_v_mps, s.max_w_radps,
                             self.params)
        self.blocked_steps = 0 if ok else self.blocked_steps + 1
        if self.blocked_steps * s.ctrl_dt_s > FAILURE_TOLERANCE_S:
            self.blocked_steps = 0
            self._fail()
        return cmd

    def _replan(self, est: np.ndarray) -> None:
        """The potential on the SLAM map as it is now (unknown cells free); a map on which the
        goal is unreachable (phantom marks sealing a passage) keeps the previous potential."""
        slam = self.localiser
        if slam.map_version == self.plan_version:
            return
        plan = planner.make_plan(slam.occupancy(), self.map.cell_m, est[:2], self.goal_xy, self.cfg.baseline.plan_inflation_m)
        self.plan_version = slam.map_version
        if plan.free.any():
            self.plan = plan

    def _resume(self) -> None:
        self.mode = "navigate"
        self.anchor_xy, self.anchor_t = np.full(2, np.inf), self.t  # the next step re-anchors


def pose_error(est: np.ndarray, true: np.ndarray) -> tuple[float, float]:
    return float(np.hypot(*(est[:2] - true[:2]))), float(abs(wrap(est[2] - true[2])))
