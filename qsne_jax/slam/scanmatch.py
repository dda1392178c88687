"""Pose mode (c): odometry corrected by scan matching with OpenKarto's correlative scan matcher
(PyPI ``karto-scanmatcher`` 1.0.0, the matcher inside SLAM Toolbox, C++ via pybind11; host code).

The front end of a SLAM node without loop closure, run on one scan stream (the same stream that
is then mapped, so a degraded stream degrades the poses too):

  * keyframes: the first scan, then every scan after the robot has moved ``min_travel_m``
    (0.5 m) or turned ``min_turn_rad`` (0.5 rad) by odometry since the last keyframe;
  * a new keyframe's prior is the last keyframe's corrected pose composed with the odometry
    motion since it; Karto matches the scan against the last ``buffer`` (10) keyframes at their
    corrected poses (its coarse-to-fine correlation search over +-search_size_m/2 and
    +-search_angle_rad, with its distance/angle penalty on moving away from the prior) and the
    best pose becomes the keyframe's corrected pose. A match whose response is below
    ``min_response`` keeps the prior (odometry only), as slam_toolbox does;
  * non-keyframe scans get the latest keyframe's corrected pose composed with the odometry
    motion since it.

Rays: null readings (< 0) must not become scan points. This build of Karto turns every reading
into a point, a -1 m one included (measured: half the rays at -1 m threw a match 5 m off, see
``tests/mapping/test_scanmatch.py``), so nulls are passed as ``range_max_m + 1``, beyond
``range_threshold_m``, the readings Karto does drop; no-return readings (30 m) are beyond it too.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from qsne_jax.sim.odometry import compose, relative, wrap
from qsne_jax.obs_layout import NUM_RAYS


@dataclass(frozen=True)
class MatcherSettings:
    search_size_m: float = 1.0  # side of the square translation search window
    resolution_m: float = 0.05  # correlation grid
    smear_deviation_m: float = 0.1  # slam_toolbox's default 0.1
    search_angle_rad: float = 0.35  # +-20 deg coarse search (Karto default)
    coarse_angle_res_rad: float = 0.0349  # 2 deg
    fine_angle_res_rad: float = 0.00349  # 0.2 deg
    range_threshold_m: float = 15.0  # rays beyond it are not matched (the grid's usable range)
    min_travel_m: float = 0.5  # slam_toolbox's minimum_travel_distance
    min_turn_rad: float = 0.5  # and minimum_travel_heading
    buffer: int = 10
    min_response: float = 0.1
    penalize: bool = True
    refine: bool = True


def available() -> bool:
    try:
        import karto_scanmatcher  # noqa: F401
    except ImportError:
        return False
    return True


def _require():
    try:
        import karto_scanmatcher as k
    except ImportError as e:  # pragma: no cover - exercised only without the extra
        raise ImportError("pose mode 'scanmatch' needs the 'mapping' extra: pip install -e '.[mapping]' "
                          "(karto-scanmatcher==1.0.0)") from e
    return k


class KartoMatcher:
    """One scan matcher (Karto ``Wrapper``) for 360-degree scans of ``num_rays`` rays."""

    def __init__(self, settings: MatcherSettings = MatcherSettings(), num_rays: int = NUM_RAYS, range_max_m: float = 30.0):
        k = _require()
        self.k = k
        self.s = settings
        cfg = k.ScanMatcherConfig()
        cfg.search_size = settings.search_size_m
        cfg.resolution = settings.resolution_m
        cfg.smear_deviation = settings.smear_deviation_m
        cfg.coarse_search_angle_offset = settings.search_angle_rad
        cfg.coarse_angle_resolution = settings.coarse_angle_res_rad
        cfg.fine_search_angle_resolution = settings.fine_angle_res_rad
        cfg.range_threshold = settings.range_threshold_m
        self.cfg = cfg
        self.matcher = k.Wrapper(cfg)
        res = 2 * np.pi / num_rays
        # ray i at i * res, ray 0 forward, CCW: the angle convention of sim/lidar.py
        self.laser = k.LaserScanConfig(0.0, res * (num_rays - 1), res, 0.0, range_max_m,
                                       settings.range_threshold_m, "lidar")
        self._n = 0
        self.range_max_m = range_max_m

    def scan(self, ranges_m: np.ndarray, pose: np.ndarray):
        """A Karto LocalizedRangeScan at ``pose`` (odometric and corrected)."""
        p = self.k.Pose2(float(pose[0]), float(pose[1]), float(pose[2]))
        self._n += 1
        r = np.asarray(ranges_m, np.float64)
        r = np.where(r < 0.0, self.range_max_m + 1.0, r)  # nulls: beyond the range threshold
        return self.k.LocalizedRangeScan(self.laser, r.tolist(), p, p, self._n, 0.0)

    def match(self, query, base: list) -> tuple[np.ndarray, float]:
        """(best pose (3,), response in [0, 1]) of ``query`` against ``base`` scans."""
        r = self.matcher.match_scan(query, base, self.s.penalize, self.s.refine)
        return np.array([r.best_pose.x, r.best_pose.y, r.best_pose.yaw]), float(r.response)


def scanmatch_poses(
    ranges_m: np.ndarray,
    odom_poses: np.ndarray,
    active: np.ndarray | None = None,
    settings: MatcherSettings = MatcherSettings(),
    range_max_m: float = 30.0,
) -> tuple[np.ndarray, dict]:
    """Corrected poses of one episode.

    Args:
      ranges_m: (T, R) the scan stream (nulls < 0).
      odom_poses: (T, 3) odometry poses (``odometry.drift_odometry``).
      active: (T,) bool steps of the episode (later steps keep the last pose).
    Returns:
      (T, 3) corrected poses and stats {keyframes, matched, mean_response}.
    """
    T, R = ranges_m.shape
    active = np.ones(T, bool) if active is None else np.asarray(active, bool)
    m = KartoMatcher(settings, R, range_max_m)
    out = np.array(odom_poses, np.float64, copy=True)
    keys: list = []
    last_key_odom = last_key_corr = None
    n_match, n_keys, responses = 0, 1, []
    for t in range(T):
        if not active[t]:
            out[t] = out[t - 1] if t else out[t]
            continue
        if last_key_odom is None:
            keys.append(m.scan(ranges_m[t], odom_poses[t]))
            last_key_odom, last_key_corr = odom_poses[t], odom_poses[t].copy()
            out[t] = last_key_corr
            continue
        d = relative(last_key_odom, odom_poses[t])
        prior = compose(last_key_corr, d)
        if np.hypot(d[0], d[1]) >= settings.min_travel_m or abs(wrap(d[2])) >= settings.min_turn_rad:
            q = m.scan(ranges_m[t], prior)
            best, resp = m.match(q, keys[-settings.buffer:])
            responses.append(resp)
            if resp >= settings.min_response:
                n_match += 1
                q.corrected_pose = m.k.Pose2(*map(float, best))
                pose = best
            else:
                pose = prior
            keys.append(q)
            keys = keys[-settings.buffer:]
            n_keys += 1
            last_key_odom, last_key_corr = odom_poses[t], pose
            out[t] = pose
        else:
            out[t] = prior
    stats = {"keyframes": n_keys, "matched": n_match,
                 "mean_response": float(np.mean(responses)) if responses else float("nan")}
    return out, stats
