"""Jitted log-odds occupancy grid fed by 2-D scans and poses (the SLAM consumer's map).

Frames: world x right, y up (``sim/worlds.py``); cell (i, j) of an (H, W) grid with origin
``origin_xy_m`` covers x in origin_x + [j, j+1) * cell_m, y in origin_y + [i, i+1) * cell_m, so a
grid with origin (0, 0) and the world's cell size lines up cell for cell with the world's
static occupancy grid (the ground truth of ``mapping/metrics.py``). Ray ``r`` of a scan points
at ``yaw + 2*pi*r/R`` (``sim/lidar.py``).

Update per scan (ray sampling, one update per cell per scan):
  * a ray is *usable* when its range is >= 0: null rays of the degraded scan (``NULL_RANGE_M``
    = -1) are skipped, never taken as free space to max range;
  * a usable ray with range < min(max_range_m, range_max_m - tol) is a *hit*: the cell of the
    point half a cell beyond the return, along the ray, gets the hit update. A return lies on
    an obstacle's surface and the ground-truth rasteriser marks a cell occupied when its centre
    is inside the obstacle, so the occupied cell is the one just behind the surface: half a cell
    further puts the hit there whatever the surface's sub-cell position (the return's own cell
    is the free cell in front of the surface about half the time);
  * every usable ray marks the cells of samples at (k + 1/2) * step_m along it, up to its range
    (or ``max_range_m``, Gmapping's maxUrange, for longer and no-return rays), as *misses*;
  * per cell and scan: hit wins over miss (a ray grazing a wall does not erase the hit of the
    ray that ended there), then log-odds += l_hit or l_miss, clamped to [l_min, l_max].

Probabilities are ``sigmoid(logodds)``. The trinary map (``trinary``) is ROS map_server's
reading: occupied p > 0.65, free p < 0.196, else unknown.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

OCC_THRESHOLD = 0.65  # paper 3.2 theta_occ (map_server's occupied_thresh)
FREE_THRESHOLD = 0.196  # map_server's free_thresh


def logit(p: float) -> float:
    return math.log(p / (1.0 - p))


@dataclass(frozen=True)
class GridSpec:
    """Static grid geometry (hashable: closed over by jit)."""

    shape: tuple[int, int]  # (H, W) cells
    cell_m: float = 0.1
    origin_xy_m: tuple[float, float] = (0.0, 0.0)

    @staticmethod
    def for_world(size_m: tuple[float, float], cell_m: float = 0.1) -> GridSpec:
        """The grid of a world ``size_m`` (x, y) at ``cell_m``: the ground truth's cells."""
        return GridSpec((round(size_m[1] / cell_m), round(size_m[0] / cell_m)), cell_m)

    def cell_centres_m(self) -> tuple[np.ndarray, np.ndarray]:
        """(W,) x and (H,) y of the cell centres."""
        xs = self.origin_xy_m[0] + (np.arange(self.shape[1]) + 0.5) * self.cell_m
        ys = self.origin_xy_m[1] + (np.arange(self.shape[0]) + 0.5) * self.cell_m
        return xs, ys


@dataclass(frozen=True)
class SensorModel:
    """Inverse sensor model (probabilities, turned into log-odds) and ray limits.

    p_hit 0.7 / p_miss 0.4 / clamp [0.12, 0.97] are OctoMap's defaults; max_range_m 15 m plays
    Gmapping's maxUrange (usable range): returns beyond it only clear space up to it.
    """

    p_hit: float = 0.7
    p_miss: float = 0.4
    p_min: float = 0.12
    p_max: float = 0.97
    max_range_m: float = 15.0
    range_max_m: float = 30.0  # the sensor's no-return reading
    step_m: float | None = None  # ray sample spacing; None: one cell

    @property
    def l_hit(self) -> float:
        return logit(self.p_hit)

    @property
    def l_miss(self) -> float:
        return logit(self.p_miss)

    @property
    def l_min(self) -> float:
        return logit(self.p_min)

    @property
    def l_max(self) -> float:
        return logit(self.p_max)


def _flat_index(spec: GridSpec, x_m: jax.Array, y_m: jax.Array) -> jax.Array:
    """Flat cell index of points; H*W (a dump cell past the end) outside the grid."""
    h, w = spec.shape
    j = jnp.floor((x_m - spec.origin_xy_m[0]) / spec.cell_m).astype(jnp.int32)
    i = jnp.floor((y_m - spec.origin_xy_m[1]) / spec.cell_m).astype(jnp.int32)
    inside = (i >= 0) & (i < h) & (j >= 0) & (j < w)
    return jnp.where(inside, i * w + j, h * w)


def scan_update(
    pose: jax.Array, ranges_m: jax.Array, spec: GridSpec, model: SensorModel
) -> jax.Array:
    """(H, W) log-odds increment of one scan.

    Args:
      pose: (3,) sensor x_m, y_m, yaw_rad in the grid's world frame.
      ranges_m: (R,) ranges; < 0 (null) rays are skipped.
    Returns:
      (H, W) float32: l_hit on hit cells, l_miss on traversed cells that no ray ended in, else 0.
    """
    h, w = spec.shape
    n_rays = ranges_m.shape[0]
    step_m = model.step_m or spec.cell_m
    n_samples = math.ceil(model.max_range_m / step_m)
    theta = pose[2] + jnp.arange(n_rays, dtype=jnp.float32) * (2 * jnp.pi / n_rays)
    c, s = jnp.cos(theta), jnp.sin(theta)
    usable = ranges_m >= 0.0
    # no-return readings (at the sensor's max) are not hits; 1 mm tolerance for float32
    hit = usable & (ranges_m < jnp.minimum(model.max_range_m, model.range_max_m - 1e-3))
    free_len_m = jnp.where(usable, jnp.minimum(ranges_m, model.max_range_m), 0.0)
    t_m = (jnp.arange(n_samples, dtype=jnp.float32) + 0.5) * step_m  # (S,)
    along = t_m[None, :] < free_len_m[:, None]  # (R, S)
    miss_idx = _flat_index(spec, pose[0] + c[:, None] * t_m, pose[1] + s[:, None] * t_m)
    miss_idx = jnp.where(along, miss_idx, h * w)
    end_m = ranges_m + 0.5 * spec.cell_m
    hit_idx = jnp.where(hit, _flat_index(spec, pose[0] + c * end_m, pose[1] + s * end_m), h * w)
    miss = jnp.zeros(h * w + 1, jnp.bool_).at[miss_idx.reshape(-1)].set(True)
    hits = jnp.zeros(h * w + 1, jnp.bool_).at[hit_idx].set(True)
    delta = jnp.where(hits, model.l_hit, jnp.where(miss, model.l_miss, 0.0))
    return delta[: h * w].reshape(h, w).astype(jnp.float32)


def integrate(
    logodds: jax.Array, pose: jax.Array, ranges_m: jax.Array, spec: GridSpec, model: SensorModel
) -> jax.Array:
    """(H, W) log-odds after one scan: add ``scan_update`` and clamp."""
    return jnp.clip(logodds + scan_update(pose, ranges_m, spec, model), model.l_min, model.l_max)


def trinary(logodds: jax.Array) -> jax.Array:
    """(..., H, W) int8: 1 occupied (p > 0.65), 0 free (p < 0.196), -1 unknown."""
    occ = logodds > logit(OCC_THRESHOLD)
    free = logodds < logit(FREE_THRESHOLD)
    return jnp.where(occ, 1, jnp.where(free, 0, -1)).astype(jnp.int8)


class MapRun(NamedTuple):
    logodds: jax.Array  # (H, W) final map
    changes: jax.Array  # (T,) int32 cells whose trinary state changed at each step


def build_map(
    poses: jax.Array,
    ranges_m: jax.Array,
    active: jax.Array,
    spec: GridSpec,
    model: SensorModel,
) -> MapRun:
    """Map a scan stream (``lax.scan`` over time, one scan per step).

    Args:
      poses: (T, 3) sensor poses x_m, y_m, yaw_rad.
      ranges_m: (T, R) ranges (null < 0 skipped).
      active: (T,) bool, scans to integrate (others leave the map unchanged).
    Returns:
      MapRun: the final (H, W) log-odds and (T,) per-step trinary change counts (the input of
      ``metrics.mapping_time``).
    """

    def step(carry, x):
        lo, tri = carry
        pose, r, on = x
        new = jnp.where(on, integrate(lo, pose, r, spec, model), lo)
        new_tri = trinary(new)
        return (new, new_tri), jnp.sum(new_tri != tri).astype(jnp.int32)

    lo0 = jnp.zeros(spec.shape, jnp.float32)
    (lo, _), changes = jax.lax.scan(step, (lo0, trinary(lo0)), (poses, ranges_m, active))
    return MapRun(lo, changes)


def build_maps(poses, ranges_m, active, spec: GridSpec, model: SensorModel) -> MapRun:
    """``build_map`` vmapped over trials: poses (N, T, 3), ranges (N, T, R), active (N, T);
    jitted once per (spec, model, shapes)."""
    return _build_maps_jit(spec, model)(poses, ranges_m, active)


_JIT_CACHE: dict = {}


def _build_maps_jit(spec: GridSpec, model: SensorModel):
    key = (spec, model)
    if key not in _JIT_CACHE:
        _JIT_CACHE[key] = jax.jit(jax.vmap(lambda p, r, a: build_map(p, r, a, spec, model)))
    return _JIT_CACHE[key]


def probabilities(logodds) -> np.ndarray:
    """(..., H, W) occupancy probabilities."""
    return 1.0 / (1.0 + np.exp(-np.asarray(logodds, np.float64)))
