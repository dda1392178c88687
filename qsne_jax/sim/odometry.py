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


def wrap(a, xp=np):
    return (xp.asarray(a) + xp.pi) % (2 * xp.pi) - xp.pi


def relative(p0, p1, xp=np):
    """(..., 3) motion from pose p0 to p1 in p0's body frame: (d_fwd, d_lat, d_yaw). ``xp``: numpy
    or jax.numpy (the env integrates odometry inside its jitted step)."""
    dx, dy = p1[..., 0] - p0[..., 0], p1[..., 1] - p0[..., 1]
    c, s = xp.cos(p0[..., 2]), xp.sin(p0[..., 2])
    return xp.stack([c * dx + s * dy, -s * dx + c * dy, wrap(p1[..., 2] - p0[..., 2], xp)], -1)


def compose(p, d, xp=np):
    """(..., 3) pose p moved by body-frame motion d."""
    c, s = xp.cos(p[..., 2]), xp.sin(p[..., 2])
    return xp.stack([p[..., 0] + c * d[..., 0] - s * d[..., 1],
                     p[..., 1] + s * d[..., 0] + c * d[..., 1],
                     wrap(p[..., 2] + d[..., 2], xp)], -1)


def measured_motion(d, drift: OdomDrift, z, xp=np):
    """(..., 3) true body-frame motions and (..., 4) standard normals -> (..., 3) what the
    odometry measures (the model of the module docstring)."""
    dist = xp.hypot(d[..., 0], d[..., 1])
    k_fwd = 1.0 + drift.scale_error + drift.trans_std_frac * z[..., 0]
    k_lat = 1.0 + drift.scale_error + drift.trans_std_frac * z[..., 1]
    yaw = (d[..., 2] * (1.0 + drift.rot_std_frac * z[..., 2])
           + drift.yaw_bias_rad_per_m * dist + drift.rot_per_m_std_rad * dist * z[..., 3])
    return xp.stack([d[..., 0] * k_fwd, d[..., 1] * k_lat, yaw], -1)


def scaled(drift: OdomDrift, factor: float) -> OdomDrift:
    """Every term of ``drift`` times ``factor`` (0: exact odometry)."""
    return OdomDrift(**{f: getattr(drift, f) * factor for f in OdomDrift.__dataclass_fields__})


def odometry_motion(d: np.ndarray, drift: OdomDrift, rng: np.random.Generator) -> np.ndarray:
    """(n, 3) true body-frame motions -> (n, 3) what the odometry measures (draws 4 normals per
    motion from ``rng``)."""
    n = len(d)
    z_t = rng.standard_normal((n, 2))
    z = np.concatenate([z_t, rng.standard_normal(n)[:, None], rng.standard_normal(n)[:, None]], 1)
    return measured_motion(d, drift, z)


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
