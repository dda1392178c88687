"""Scan fusion (not in the paper): a robust median of the last K degraded scans -> one scan (720,).

The degradation is independent per ray and per step (``sim/degrade.py``): a reading is null with
p 0.5 and, if not, off by N(0, 2 m) with p 0.5, so only a quarter of the readings of one scan
are exact. Neighbouring rays (0.5 deg apart) and consecutive scans (0.1 s apart) see nearly the
same surface, so pooling them and taking a median keeps the exact readings and drops the rest,
as a ROS laser median filter does. With ``cfg.agent.scan_fusion_scans = K > 0`` every scan input
of the network (encoder aggregate, conv features, the "none" encoder's dense layer) reads the
fused scan; the semantic module still reads the degraded one; K = 0 is the paper's raw scan.

Per step, for one env (``step``):
  1. The stored past scans are points (x, y) in the previous body frame. They are moved into the
     current body frame by the last step's motion, integrated from the odometry speeds of obs
     (achieved (v, w) over the last control period: wheel odometry, slip included; no true pose).
  2. Each past point cloud is binned back to rays (range and bearing -> nearest ray; nearest
     point wins a shared bin), so past scan k gives a (720,) scan seen from here.
  3. Pool of ray i: rays i - WINDOW_RAYS // 2 .. i + WINDOW_RAYS // 2 (circular) of the current
     scan and of each past one, valid readings only: K * WINDOW_RAYS values.
  4. m1 = their median; the output is the median of the values within INLIER_TOL_M of m1 (the
     exact readings cluster, the noisy ones scatter), m1 where none is, and the null sentinel
     where the pool holds no valid reading. One sorting network (min/max only) sorts the pool.
  5. The current raw scan (not the fused one: the pool stays independent readings) becomes the
     newest past scan; the oldest leaves.
An episode start (``reset``) clears the history, so the first step fuses one scan spatially.

Measured on 64 office robots driven by random commands (``experiments/fusion_quality.py``):
mean |error| of min(r, 8 m), a null read as 8 m, 2.19 m raw, 0.38 m from 1 scan (spatial only),
0.11 m from 3 scans (0.08 m on rays with an obstacle within 2 m; missed obstacles 60 % -> 4 %
of those rays), 0.09 m from 4. K = 3 in base.toml; it costs ~9 ms per control step of 32 envs.

Param-free and deterministic: the rollout stores the fused observation (``policy.ActOut.obs_net``)
and the learner replays on it, so nothing in the replay depends on the fusion state.
"""

from __future__ import annotations

import functools
from typing import NamedTuple

import jax
import jax.numpy as jnp

from qsne_jax.obs_layout import NUM_RAYS
from qsne_jax.sim.degrade import NULL_RANGE_M
from qsne_jax.sim import lidar

WINDOW_RAYS = 7  # 3.5 deg: 6 cm at 1 m
INLIER_TOL_M = 0.5


class FusionState(NamedTuple):
    """Past scans of one env (add a leading B for a batch); K - 1 of them, newest first."""

    points_xy: jnp.ndarray  # (K - 1, 720, 2) past scans' points in the current body frame, m
    valid: jnp.ndarray  # (K - 1, 720) bool, False for a null ray or no past scan yet


def init_state(num_scans: int, batch_shape: tuple[int, ...] = ()) -> FusionState:
    """Empty history for K = ``num_scans`` (K <= 1 keeps no past scan: a (0, 720, ...) array)."""
    past = max(num_scans - 1, 0)
    return FusionState(
        jnp.zeros(batch_shape + (past, NUM_RAYS, 2), jnp.float32),
        jnp.zeros(batch_shape + (past, NUM_RAYS), bool),
    )


def motion(v_mps: jnp.ndarray, w_radps: jnp.ndarray, dt_s: float) -> tuple[jnp.ndarray, jnp.ndarray]:
    """Displacement (2,) in the previous body frame and heading change () of one control period
    at body speeds (v, w) (unicycle, midpoint heading: exact to second order in w dt)."""
    dtheta = w_radps * dt_s
    d = v_mps * dt_s * jnp.stack([jnp.cos(0.5 * dtheta), jnp.sin(0.5 * dtheta)])
    return d, dtheta


def to_current_frame(points_xy: jnp.ndarray, d: jnp.ndarray, dtheta: jnp.ndarray) -> jnp.ndarray:
    """Points (..., 2) of the previous body frame -> the current one, R(-dtheta) (p - d)."""
    c, s = jnp.cos(dtheta), jnp.sin(dtheta)
    q = points_xy - d
    return jnp.stack([c * q[..., 0] + s * q[..., 1], -s * q[..., 0] + c * q[..., 1]], axis=-1)


def bin_to_rays(points_xy: jnp.ndarray, valid: jnp.ndarray) -> jnp.ndarray:
    """Points (720, 2) with mask (720,) -> (720,) range per ray bin, +inf where no point fell;
    the nearest point wins a shared bin (it occludes the others)."""
    r = jnp.linalg.norm(points_xy, axis=-1)
    bearing = jnp.arctan2(points_xy[..., 1], points_xy[..., 0])
    idx = jnp.round(bearing * (NUM_RAYS / (2 * jnp.pi))).astype(jnp.int32) % NUM_RAYS
    return jnp.full((NUM_RAYS,), jnp.inf, jnp.float32).at[idx].min(jnp.where(valid, r, jnp.inf))


@functools.lru_cache(maxsize=None)
def sorting_network(n: int) -> tuple[tuple[int, int], ...]:
    """Batcher's odd-even merge sort comparators (i < j: min to i, max to j) for n inputs: the
    network for the next power of two with every comparator that touches a position >= n
    dropped (those positions hold +inf, so such a comparator never swaps)."""
    size = 1 << max(n - 1, 0).bit_length()
    pairs = []
    p = 1
    while p < size:
        k = p
        while k >= 1:
            for j in range(k % p, size - k, 2 * k):
                for i in range(min(k, size - j - k)):
                    if (i + j) // (2 * p) == (i + j + k) // (2 * p):
                        pairs.append((i + j, i + j + k))
            k //= 2
        p *= 2
    return tuple((a, b) for a, b in pairs if b < n)


def sort_columns(cols: list[jnp.ndarray]) -> list[jnp.ndarray]:
    """Sort n same-shape arrays elementwise (cols[0] the smallest) by ``sorting_network``: only
    min/max, which XLA fuses into one pass; its CPU sort of many short rows ran ~30x slower here."""
    cols = list(cols)
    for a, b in sorting_network(len(cols)):
        cols[a], cols[b] = jnp.minimum(cols[a], cols[b]), jnp.maximum(cols[a], cols[b])
    return cols


def _pick(sorted_vals: jnp.ndarray, index: jnp.ndarray) -> jnp.ndarray:
    return jnp.take_along_axis(sorted_vals, jnp.clip(index, 0, sorted_vals.shape[-1] - 1)[..., None], -1)[..., 0]


def _median_of_range(s: jnp.ndarray, first: jnp.ndarray, count: jnp.ndarray) -> jnp.ndarray:
    """Median of the sorted entries first .. first + count - 1 (last axis)."""
    return 0.5 * (_pick(s, first + (count - 1) // 2) + _pick(s, first + count // 2))


def robust_median(scans_m: jnp.ndarray) -> jnp.ndarray:
    """(S, 720) scans, +inf or negative = no reading -> (720,) fused ranges (steps 3-4 of the
    module docstring), ``NULL_RANGE_M`` where the pool of a ray has no reading.

    The pool is sorted once (no reading = +inf, at the end); the readings within INLIER_TOL_M of
    the first median m1 are then a contiguous run of the sorted pool, found by counting."""
    half = WINDOW_RAYS // 2
    cols = []
    for scan in scans_m:
        scan = jnp.where((scan >= 0.0) & jnp.isfinite(scan), scan, jnp.inf)
        cols += [jnp.roll(scan, -o) for o in range(-half, half + 1)]  # ray i sees ray i + o
    s = jnp.stack(sort_columns(cols), axis=-1)  # (720, S * W) ascending
    n = jnp.sum(jnp.isfinite(s), axis=-1)
    m1 = _median_of_range(s, jnp.zeros_like(n), n)
    below = jnp.sum(s < m1[:, None] - INLIER_TOL_M, axis=-1)
    inliers = jnp.sum(s <= m1[:, None] + INLIER_TOL_M, axis=-1) - below  # +inf is never <=
    fused = jnp.where(inliers > 0, _median_of_range(s, below, inliers), m1)
    return jnp.where(n > 0, fused, NULL_RANGE_M)


def step(state: FusionState, scan_m: jnp.ndarray, vel_body: jnp.ndarray, reset: jnp.ndarray,
         dt_s: float) -> tuple[FusionState, jnp.ndarray]:
    """One env, one control step.

    Args:
      state: the past scans (before this step).
      scan_m: (720,) this step's degraded ranges, null < 0.
      vel_body: (2,) odometry (v_mps, w_radps) achieved over the period that ended at this scan.
      reset: () bool, this scan starts an episode (the history is dropped).
    Returns:
      the new state and the fused scan (720,), null ``NULL_RANGE_M``.
    """
    d, dtheta = motion(vel_body[0], vel_body[1], dt_s)
    past_xy = to_current_frame(state.points_xy, d, dtheta)
    past_valid = state.valid & ~reset
    past_scans = jax.vmap(bin_to_rays)(past_xy, past_valid)  # (K - 1, 720)
    fused = robust_median(jnp.concatenate([scan_m[None], past_scans], axis=0))
    # a null ray gives the origin as its point; its mask keeps it out
    new_xy = jnp.concatenate([lidar.scan_points(jnp.maximum(scan_m, 0.0))[None], past_xy], axis=0)[: state.points_xy.shape[0]]
    new_valid = jnp.concatenate([(scan_m >= 0.0)[None], past_valid], axis=0)[: state.valid.shape[0]]
    return FusionState(new_xy, new_valid), fused
