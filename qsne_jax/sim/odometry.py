"""Wheel odometry with configurable drift, derived from the true trajectory (host, numpy).

Odometry model (the "odometry motion model" of Probabilistic Robotics 5.4, plus a systematic
part): the true motion between consecutive poses is read in the body frame of the earlier pose
as (d_fwd_m, d_lat_m, d_yaw_rad); the odometry sees

    d_fwd'  = d_fwd * (1 + scale_error + N(0, trans_std_frac^2))
    d_lat'  = d_lat * (1 + scale_error + N(0, trans_std_frac^2))
    d_yaw'  = d_yaw * (1 + N(0, rot_std_frac^2)) + yaw_bias_rad_per_m * |d|
              + N(0, (rot_per_m_std_rad * |d|)^2)

with |d| the distance travelled, and composes them from the true start pose (the map frame
is anchored at the start, as a SLAM node anchors its map at its first scan). ``OdomDrift()``
(all zero) reproduces the true poses exactly; ``DEFAULT_DRIFT`` is "broadly reliable" (paper
2.2): 1 % scale error, 1 % random per step, and a yaw bias of 0.003 rad (0.17 deg) per metre,
which turns a 60 m route by ~0.2 rad (and its far end by metres) unless the scans correct it.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class OdomDrift:
    scale_error: float = 0.0
    trans_std_frac: float = 0.0
    rot_std_frac: float = 0.0
    yaw_bias_rad_per_m: float = 0.0
    rot_per_m_std_rad: float = 0.0


DEFAULT_DRIFT = OdomDrift(scale_error=0.01, trans_std_frac=0.01, rot_std_frac=0.01,
                          yaw_bias_rad_per_m=0.003, rot_per_m_std_rad=0.005)


def wrap(a):
    return (np.asarray(a) + np.pi) % (2 * np.pi) - np.pi


def relative(p0: np.ndarray, p1: np.ndarray) -> np.ndarray:
    """(..., 3) motion from pose p0 to p1 in p0's body frame: (d_fwd, d_lat, d_yaw)."""
    dx, dy = p1[..., 0] - p0[..., 0], p1[..., 1] - p0[..., 1]
    c, s = np.cos(p0[..., 2]), np.sin(p0[..., 2])
    return np.stack([c * dx + s * dy, -s * dx + c * dy, wrap(p1[..., 2] - p0[..., 2])], -1)


def compose(p: np.ndarray, d: np.ndarray) -> np.ndarray:
    """(..., 3) pose p moved by body-frame motion d."""
    c, s = np.cos(p[..., 2]), np.sin(p[..., 2])
    return np.stack([p[..., 0] + c * d[..., 0] - s * d[..., 1],
                     p[..., 1] + s * d[..., 0] + c * d[..., 1],
                     wrap(p[..., 2] + d[..., 2])], -1)


def odometry_motion(d: np.ndarray, drift: OdomDrift, rng: np.random.Generator) -> np.ndarray:
    """(n, 3) true body-frame motions -> (n, 3) what the odometry measures (the model of the
    module docstring; draws 4 normals per motion from ``rng``)."""
    dist = np.hypot(d[:, 0], d[:, 1])
    n = len(d)
    k_t = 1.0 + drift.scale_error + drift.trans_std_frac * rng.standard_normal((n, 2))
    yaw = (d[:, 2] * (1.0 + drift.rot_std_frac * rng.standard_normal(n))
           + drift.yaw_bias_rad_per_m * dist + drift.rot_per_m_std_rad * dist * rng.standard_normal(n))
    return np.stack([d[:, 0] * k_t[:, 0], d[:, 1] * k_t[:, 1], yaw], 1)


def drift_odometry(true_poses: np.ndarray, drift: OdomDrift, seed: int) -> np.ndarray:
    """(T, 3) odometry poses from (T, 3) true poses, starting at the true first pose."""
    true_poses = np.asarray(true_poses, np.float64)
    d_odom = odometry_motion(relative(true_poses[:-1], true_poses[1:]), drift, np.random.default_rng(seed))
    out = np.empty_like(true_poses)
    out[0] = true_poses[0]
    for t in range(len(d_odom)):
        out[t + 1] = compose(out[t], d_odom[t])
    return out


class OdometryStream:
    """``drift_odometry`` one pose at a time, for a controller in the loop: ``step(true_pose)``
    returns the odometry pose after the motion from the previous true pose (the first call
    returns the true pose itself)."""

    def __init__(self, drift: OdomDrift, seed: int):
        self.drift, self.rng = drift, np.random.default_rng(seed)
        self.true_prev: np.ndarray | None = None
        self.odom: np.ndarray | None = None

    def step(self, true_pose: np.ndarray) -> np.ndarray:
        true_pose = np.asarray(true_pose, np.float64)
        if self.true_prev is None:
            self.odom = true_pose.copy()
        else:
            d = odometry_motion(relative(self.true_prev, true_pose)[None], self.drift, self.rng)[0]
            self.odom = compose(self.odom, d)
        self.true_prev = true_pose
        return self.odom
