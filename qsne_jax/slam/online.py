"""Online pose-graph SLAM for the classical stack (SLAM Toolbox's architecture; host code): no
prior map, Karto's scan matcher as the front end, a gtsam pose graph with loop closures as the
back end, and the occupancy map the planner plans on.

Per control step (``OnlineSlam.update``, the ``baselines/localise`` interface):
  * between keyframes the estimate is the last keyframe's corrected pose composed with the
    wheel odometry since it;
  * a keyframe is due after ``min_travel_m`` (0.5 m) or ``min_turn_rad`` (0.5 rad) of odometry
    (slam_toolbox's minimum_travel_distance / heading); its prior is that estimate; Karto
    matches its scan against the last ``buffer`` keyframes (their corrected poses) and a match
    of response >= ``min_response`` replaces the prior. The pose graph gets the keyframe with
    the relative pose from the last one (std ``MATCH_STD`` when matched, ``ODOM_STD`` when not);
  * loop closure: among keyframes older than ``LOOP_MIN_AGE`` keyframes whose estimate lies
    within ``LOOP_SEARCH_M`` (slam_toolbox's loop_search_maximum_distance, 3 m), the nearest one
    and its neighbours (a chain of up to ``LOOP_CHAIN`` keyframes) are matched against the new
    scan in a ``LOOP_WINDOW_M`` (4 m) search window; a response >= ``LOOP_MIN_RESPONSE``
    (slam_toolbox's fine 0.45) adds a loop edge and
    the graph is re-optimised (Levenberg-Marquardt); every keyframe takes its new pose and the
    map is rebuilt from them;
  * the map: log-odds over the world-sized grid (map frame = world frame: the graph is anchored
    at the trial's start pose, as AMCL is given it), every keyframe's valid rays integrated at
    its corrected pose (hits half a cell beyond the return, misses along the ray up to
    ``MAP_RANGE_M``), OctoMap's p_hit 0.7 / p_miss 0.4, clamped to [0.12, 0.97] (the mapping
    module's model). ``occupancy()``: p > 0.65 (map_server's occupied threshold); unknown
    cells count as free for the planner (NavFn's allow_unknown).
Null rays (< 0) never become scan points or free space.
"""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np

from qsne_jax.sim.odometry import compose, relative, wrap
from qsne_jax.slam.posegraph import PoseGraph
from qsne_jax.slam.scanmatch import KartoMatcher, MatcherSettings

ODOM_STD = (0.2, 0.2, 0.1)  # m, m, rad: an unmatched keyframe (odometry alone)
MATCH_STD = (0.05, 0.05, 0.02)
LOOP_STD = (0.1, 0.1, 0.05)
LOOP_SEARCH_M = 3.0
LOOP_MIN_AGE = 20
LOOP_CHAIN = 10
LOOP_MIN_RESPONSE = 0.45
LOOP_WINDOW_M = 4.0  # side of the loop match's translation search window
MAP_RANGE_M = 10.0
_L_HIT, _L_MISS = math.log(0.7 / 0.3), math.log(0.4 / 0.6)
_L_MIN, _L_MAX = math.log(0.12 / 0.88), math.log(0.97 / 0.03)
_L_OCC = math.log(0.65 / 0.35)


class OnlineSlam:
    """SLAM from ``start_pose`` (3,) on a map of ``shape`` (H, W) cells of ``cell_m`` (origin at
    the world's corner) for scans at ``angles_rad`` (R,)."""

    def __init__(self, start_pose: np.ndarray, shape: tuple[int, int], cell_m: float, angles_rad: np.ndarray,
                 range_max_m: float, settings: MatcherSettings = MatcherSettings()):
        self.s = settings
        self.matcher = KartoMatcher(settings, len(angles_rad), range_max_m)
        # loop closures search a wider window: the drift accumulated since the old keyframe
        self.loop_matcher = KartoMatcher(replace(settings, search_size_m=LOOP_WINDOW_M), len(angles_rad), range_max_m)
        self.angles = np.asarray(angles_rad, np.float64)
        self.range_max_m = range_max_m
        self.graph = PoseGraph(np.asarray(start_pose, np.float64))
        self.shape, self.cell_m = shape, cell_m
        self.logodds = np.zeros(shape, np.float32)
        self.scans: list = []  # Karto scans of the keyframes
        self.ranges: list[np.ndarray] = []
        self.poses = np.zeros((0, 3))  # (K, 3) corrected keyframe poses
        self.odom_at_key: np.ndarray | None = None
        self.key_odom: list[np.ndarray] = []  # the odometry pose at each keyframe
        self.matched = 0
        self.loops = 0
        self.map_version = 0  # bumps whenever the map changes (a new keyframe or a loop closure)

    def update(self, true_pose: np.ndarray, odom_pose: np.ndarray, ranges_m: np.ndarray) -> np.ndarray:
        odom_pose = np.asarray(odom_pose, np.float64)
        if self.odom_at_key is None:
            return self._add_first(ranges_m, odom_pose)
        d = relative(self.odom_at_key, odom_pose)
        prior = compose(self.poses[-1], d)
        if np.hypot(d[0], d[1]) < self.s.min_travel_m and abs(wrap(d[2])) < self.s.min_turn_rad:
            return prior
        q = self.matcher.scan(ranges_m, prior)
        best, resp = self.matcher.match(q, self.scans[-self.s.buffer:])
        ok = resp >= self.s.min_response
        pose = best if ok else prior
        self.matched += int(ok)
        self._set_pose(q, pose)
        self.graph.add_keyframe(relative(self.poses[-1], pose), MATCH_STD if ok else ODOM_STD)
        self.scans.append(q)
        self.ranges.append(np.asarray(ranges_m, np.float64))
        self.poses = np.concatenate([self.poses, pose[None]], 0)
        self.odom_at_key = odom_pose
        self.key_odom.append(odom_pose)
        if self._close_loop(q, pose):
            self.poses = self.graph.optimize()
            for scan, p in zip(self.scans, self.poses):
                self._set_pose(scan, p)
            self._rebuild_map()
        else:
            self._integrate(self.ranges[-1], pose)
        self.map_version += 1
        return self.poses[-1].copy()

    def _add_first(self, ranges_m, odom_pose) -> np.ndarray:
        pose = self.graph.poses()[0]
        q = self.matcher.scan(ranges_m, pose)
        self.scans.append(q)
        self.ranges.append(np.asarray(ranges_m, np.float64))
        self.poses = pose[None].copy()
        self.odom_at_key = odom_pose
        self.key_odom.append(odom_pose)
        self._integrate(self.ranges[0], pose)
        self.map_version += 1
        return pose.copy()

    def _set_pose(self, scan, pose) -> None:
        scan.corrected_pose = self.matcher.k.Pose2(*map(float, pose))

    def _close_loop(self, q, pose: np.ndarray) -> bool:
        k = len(self.poses) - 1
        old = np.arange(max(k - LOOP_MIN_AGE, 0))
        if len(old) == 0:
            return False
        dist = np.hypot(*(self.poses[old, :2] - pose[:2]).T)
        if dist.min() > LOOP_SEARCH_M:
            return False
        near = int(old[np.argmin(dist)])
        lo = max(0, near - LOOP_CHAIN // 2)
        chain = list(range(lo, min(lo + LOOP_CHAIN, len(old))))
        best, resp = self.loop_matcher.match(q, [self.scans[i] for i in chain])
        if resp < LOOP_MIN_RESPONSE:
            return False
        self.graph.add_loop(near, k, relative(self.poses[near], best), LOOP_STD)
        self.loops += 1
        return True

    def _integrate(self, ranges_m: np.ndarray, pose: np.ndarray) -> None:
        h, w = self.shape
        c = self.cell_m
        ok = ranges_m >= 0.0
        r, a = ranges_m[ok], self.angles[ok] + pose[2]
        hit = r < min(MAP_RANGE_M, self.range_max_m - 1e-3)
        reach = np.minimum(r, MAP_RANGE_M)
        steps = np.arange(0.5, MAP_RANGE_M / (0.5 * c)) * 0.5 * c  # samples every half cell
        along = steps[None, :] < reach[:, None]
        xs = pose[0] + np.cos(a)[:, None] * steps[None, :]
        ys = pose[1] + np.sin(a)[:, None] * steps[None, :]
        miss = self._cells(xs[along], ys[along])
        rh = r[hit] + 0.5 * c
        hits = self._cells(pose[0] + np.cos(a[hit]) * rh, pose[1] + np.sin(a[hit]) * rh)
        upd = np.zeros(h * w + 1, np.float32)
        upd[np.unique(miss)] = _L_MISS
        upd[np.unique(hits)] = _L_HIT  # a hit wins over a miss in the same scan
        self.logodds = np.clip(self.logodds + upd[:-1].reshape(h, w), _L_MIN, _L_MAX)

    def _cells(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        h, w = self.shape
        i, j = np.floor(y / self.cell_m).astype(int), np.floor(x / self.cell_m).astype(int)
        inside = (i >= 0) & (i < h) & (j >= 0) & (j < w)
        return np.where(inside, i * w + j, h * w)  # h * w: a dump cell

    def _rebuild_map(self) -> None:
        self.logodds = np.zeros(self.shape, np.float32)
        for r, p in zip(self.ranges, self.poses):
            self._integrate(r, p)

    def occupancy(self) -> np.ndarray:
        """(H, W) bool: the map's occupied cells (unknown and free are not)."""
        return self.logodds > _L_OCC

    @property
    def keyframes(self) -> int:
        return len(self.poses)


def posegraph_poses(ranges_m: np.ndarray, odom_poses: np.ndarray, active: np.ndarray, shape: tuple[int, int],
                    cell_m: float, angles_rad: np.ndarray, range_max_m: float) -> tuple[np.ndarray, dict]:
    """The mapping experiment's pose mode ``posegraph``: one episode's (T, R) scan stream and (T,
    3) odometry through ``OnlineSlam`` (anchored at the first odometry pose), then every step's
    pose from the final, loop-closed keyframe poses: its keyframe's composed with the odometry
    since it (what the optimised graph says, not what was known online). Inactive steps keep the
    last pose. Returns (T, 3) poses and stats {keyframes, matched, loops}."""
    T = len(ranges_m)
    slam = OnlineSlam(odom_poses[0], shape, cell_m, angles_rad, range_max_m)
    key_of = np.zeros(T, int)
    last = 0
    for t in range(T):
        if active[t]:
            slam.update(odom_poses[t], odom_poses[t], ranges_m[t])
            last = t
        key_of[t] = slam.keyframes - 1
    key_odom = np.asarray(slam.key_odom)
    src = np.minimum(np.arange(T), last) if active.any() else np.zeros(T, int)  # inactive: the last pose
    out = np.array([compose(slam.poses[key_of[t]], relative(key_odom[key_of[t]], odom_poses[t])) for t in src])
    return out, {"keyframes": slam.keyframes, "matched": slam.matched, "loops": slam.loops}
