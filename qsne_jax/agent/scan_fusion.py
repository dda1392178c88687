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
     where the pool holds no valid reading. The pool is ranked by counting, not sorted.
  5. The current raw scan (not the fused one: the pool stays independent readings) becomes the
     newest past scan; the oldest leaves.
An episode start (``reset``) clears the history, so the first step fuses one scan spatially.

Measured on 64 office robots driven by random commands (``experiments/fusion_quality.py``):
mean |error| of min(r, 8 m), a null read as 8 m, 2.19 m raw, 0.38 m from 1 scan (spatial only),
0.11 m from 3 scans (0.08 m on rays with an obstacle within 2 m; missed obstacles 60 % -> 4 %
of those rays), 0.09 m from 4. K = 3 by default; it costs 1.6-2.0 ms per control step of 32
envs (4.1-4.3 ms with the sorting network the ranking replaced; experiments/bench_ab.py, a
2-core AMD EPYC VM).

Param-free and deterministic: the rollout stores the fused observation (``policy.ActOut.obs_net``)
and the learner replays on it, so nothing in the replay depends on the fusion state.
"""

from __future__ import annotations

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
    x, y = points_xy[..., 0], points_xy[..., 1]
    r = jnp.sqrt(x * x + y * y)  # elementwise: no reduction over an axis of 2
    bearing = jnp.arctan2(y, x)
    idx = jnp.round(bearing * (NUM_RAYS / (2 * jnp.pi))).astype(jnp.int32) % NUM_RAYS
    return jnp.full((NUM_RAYS,), jnp.inf, jnp.float32).at[idx].min(jnp.where(valid, r, jnp.inf))


def stable_ranks(cols: list[jnp.ndarray]) -> list[jnp.ndarray]:
    """n same-shape arrays -> n int32 arrays: the rank of each value among the n at the same
    index (0 = smallest; equal values ranked by list position), a permutation of 0 .. n-1.

    By counting (n^2 elementwise comparisons, summed as n separate arrays), not sorting: XLA
    fuses them into a few passes. A min/max sorting network of the 21 pool values became 21
    fusions that each recomputed most of the network, summing the comparisons over a stacked
    (n, n, ...) axis hit XLA's slow CPU reductions over a short axis, and its CPU sort of many
    short rows was slower still (experiments/bench_ab.py: the fusion step of 32 envs 4.1-4.3 ms
    with the sorting network, 1.6-2.0 ms now)."""
    n = len(cols)
    below = lambda i, j: (cols[i] <= cols[j]) if i < j else (cols[i] < cols[j])  # i ranks below j
    return [sum((below(i, j).astype(jnp.int32) for i in range(n) if i != j), jnp.zeros(cols[j].shape, jnp.int32))
            for j in range(n)]


def _count(masks) -> jnp.ndarray:
    return sum(m.astype(jnp.int32) for m in masks)


def _kth(cols: list[jnp.ndarray], ranks: list[jnp.ndarray], k: jnp.ndarray) -> jnp.ndarray:
    """The k-th smallest (0-based) of ``cols`` at every index, k clipped to 0 .. n-1."""
    k = jnp.clip(k, 0, len(cols) - 1)
    return sum(jnp.where(r == k, c, 0.0) for c, r in zip(cols, ranks))


def _median_of_range(cols, ranks, first, count):
    """Median of the order statistics first .. first + count - 1 of ``cols``."""
    return 0.5 * (_kth(cols, ranks, first + (count - 1) // 2) + _kth(cols, ranks, first + count // 2))


def robust_median(scans_m: jnp.ndarray) -> jnp.ndarray:
    """(S, 720) scans, +inf or negative = no reading -> (720,) fused ranges (steps 3-4 of the
    module docstring), ``NULL_RANGE_M`` where the pool of a ray has no reading.

    The pool is ranked once (no reading = +inf, ranked last); the readings within INLIER_TOL_M
    of the first median m1 are then a contiguous run of order statistics, found by counting."""
    half = WINDOW_RAYS // 2
    cols = []
    for scan in scans_m:
        scan = jnp.where((scan >= 0.0) & jnp.isfinite(scan), scan, jnp.inf)
        cols += [jnp.roll(scan, -o) for o in range(-half, half + 1)]  # ray i sees ray i + o
    ranks = stable_ranks(cols)
    n = _count(jnp.isfinite(c) for c in cols)
    m1 = _median_of_range(cols, ranks, jnp.zeros_like(n), n)
    below = _count(c < m1 - INLIER_TOL_M for c in cols)
    inliers = _count(c <= m1 + INLIER_TOL_M for c in cols) - below  # +inf is never <=
    fused = jnp.where(inliers > 0, _median_of_range(cols, ranks, below, inliers), m1)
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
    state, scans = history(state, scan_m, vel_body, reset, dt_s)
    return state, robust_median(scans)


def history(state: FusionState, scan_m: jnp.ndarray, vel_body: jnp.ndarray, reset: jnp.ndarray,
            dt_s: float) -> tuple[FusionState, jnp.ndarray]:
    """Steps 1, 2 and 5 of ``step``: the new state and the (K, 720) scans seen from here, this
    one first, then the past ones newest first (+inf where no past point fell, or none yet)."""
    d, dtheta = motion(vel_body[0], vel_body[1], dt_s)
    past_xy = to_current_frame(state.points_xy, d, dtheta)
    past_valid = state.valid & ~reset
    past_scans = jax.vmap(bin_to_rays)(past_xy, past_valid)  # (K - 1, 720)
    # a null ray gives the origin as its point; its mask keeps it out
    new_xy = jnp.concatenate([lidar.scan_points(jnp.maximum(scan_m, 0.0))[None], past_xy], axis=0)[: state.points_xy.shape[0]]
    new_valid = jnp.concatenate([(scan_m >= 0.0)[None], past_valid], axis=0)[: state.valid.shape[0]]
    return FusionState(new_xy, new_valid), jnp.concatenate([scan_m[None], past_scans], axis=0)


def history_stream(scans_m: jnp.ndarray, vel_body: jnp.ndarray, num_scans: int, dt_s: float) -> jnp.ndarray:
    """One recorded stream, (T, 720) degraded scans and (T, 2) odometry speeds, its first step
    starting the history -> (T, K, 720) each step's ``history`` of K = ``num_scans`` scans."""

    def body(state, x):
        return history(state, x[0], x[1], x[2], dt_s)

    first = jnp.arange(scans_m.shape[0]) == 0
    return jax.lax.scan(body, init_state(num_scans), (scans_m, vel_body, first))[1]

