"""Analytic 2-D LiDAR: 720 rays against oriented boxes and circles, jitted and batched.

Angle convention (used everywhere in qsne_jax): ray ``i`` points at ``2*pi*i/num_rays`` rad in
the robot body frame, counter-clockwise from the forward +x axis. With 720 rays: ray 0 is
forward, 180 left, 360 rear, 540 right. No hit within ``range_max_m`` reads ``range_max_m``.

Every obstacle is an extruded 2-D shape taller than the sensor plane (``sim/model.py``), so a
horizontal ray at the sensor height hits exactly the 2-D cross-section: the ranges agree with
MuJoCo's own ``mj_ray`` on the same model (``tests/sim/test_lidar.py``). The robot is not in the
obstacle arrays, so it never sees itself. An analytic caster measured ~3x faster than MuJoCo's C
``mj_multiRay`` and ~20x faster than ``mjx.ray`` on this CPU.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from qsne_jax.obs_layout import NUM_RAYS


def ray_angles_rad(num_rays: int = NUM_RAYS) -> jax.Array:
    """(R,) body-frame ray angles, ray 0 forward, counter-clockwise."""
    return jnp.arange(num_rays, dtype=jnp.float32) * (2 * jnp.pi / num_rays)


def scan_points(ranges_m: jax.Array) -> jax.Array:
    """(..., R) ranges (>= 0) -> (..., R, 2) the returns as body-frame points (x, y) in m."""
    theta = ray_angles_rad(ranges_m.shape[-1])
    return jnp.stack([ranges_m * jnp.cos(theta), ranges_m * jnp.sin(theta)], axis=-1)


def _safe_inv(x):
    return 1.0 / jnp.where(jnp.abs(x) < 1e-12, 1e-12, x)


def _aabb_hits(ox, oy, inv_x, inv_y, aabbs):
    """Ray distances to axis-aligned boxes (N, 4) = (x_min, y_min, x_max, y_max); inv_x, inv_y
    (R, 1) reciprocal ray directions. Returns (R, N), +inf on a miss. Axis-aligned boxes share
    the reciprocal per ray, so a pair costs no division."""
    tx1, tx2 = (aabbs[:, 0] - ox) * inv_x, (aabbs[:, 2] - ox) * inv_x
    ty1, ty2 = (aabbs[:, 1] - oy) * inv_y, (aabbs[:, 3] - oy) * inv_y
    t_near = jnp.maximum(jnp.minimum(tx1, tx2), jnp.minimum(ty1, ty2))
    t_far = jnp.minimum(jnp.maximum(tx1, tx2), jnp.maximum(ty1, ty2))
    return jnp.where((t_near <= t_far) & (t_far >= 0), jnp.maximum(t_near, 0.0), jnp.inf)


def _box_hits(ox, oy, cos_t, sin_t, boxes):
    """Ray distances to oriented boxes. ox, oy: scalars; cos_t, sin_t: (R,); boxes (N, 5).
    Returns (R, N), +inf where the ray misses (slab method in each box's frame)."""
    cx, cy, hx, hy, yaw = (boxes[:, i] for i in range(5))
    c, s = jnp.cos(yaw), jnp.sin(yaw)
    # origin in box frame (N,)
    px, py = ox - cx, oy - cy
    lx, ly = c * px + s * py, -s * px + c * py
    # ray direction in box frame (R, N)
    dx = cos_t[:, None] * c + sin_t[:, None] * s
    dy = sin_t[:, None] * c - cos_t[:, None] * s
    inv_x, inv_y = _safe_inv(dx), _safe_inv(dy)
    tx1, tx2 = (-hx - lx) * inv_x, (hx - lx) * inv_x
    ty1, ty2 = (-hy - ly) * inv_y, (hy - ly) * inv_y
    t_near = jnp.maximum(jnp.minimum(tx1, tx2), jnp.minimum(ty1, ty2))
    t_far = jnp.minimum(jnp.maximum(tx1, tx2), jnp.maximum(ty1, ty2))
    hit = (t_near <= t_far) & (t_far >= 0)
    # An origin inside a box (only in a collision) reads 0.
    return jnp.where(hit, jnp.maximum(t_near, 0.0), jnp.inf)


def _circle_hits(ox, oy, cos_t, sin_t, circles):
    """Ray distances to circles (M, 3) = (cx, cy, r): (R, M), +inf on a miss."""
    cx, cy, r = circles[:, 0], circles[:, 1], circles[:, 2]
    px, py = cx - ox, cy - oy  # (M,)
    along = cos_t[:, None] * px + sin_t[:, None] * py  # (R, M)
    # squared distance of the centre from the ray line, computed from the perpendicular
    # component (stable for far, near-tangent rays, unlike |p|^2 - along^2)
    perp = sin_t[:, None] * px - cos_t[:, None] * py
    disc = r * r - perp * perp
    t = along - jnp.sqrt(jnp.maximum(disc, 0.0))
    inside = px * px + py * py <= r * r
    hit = (disc >= 0) & (t >= 0)
    return jnp.where(inside, 0.0, jnp.where(hit, t, jnp.inf))


def cast(
    pose: jax.Array,
    aabbs: jax.Array,
    boxes: jax.Array,
    circles: jax.Array,
    range_max_m: float,
    num_rays: int = NUM_RAYS,
) -> jax.Array:
    """Clean ranges from one sensor pose.

    Args:
      pose: (3,) sensor x_m, y_m, yaw_rad in the world frame.
      aabbs: (N, 4) axis-aligned boxes x_min, y_min, x_max, y_max (cheap; most obstacles).
      boxes: (K, 5) oriented boxes cx, cy, half_x, half_y, yaw_rad.
      circles: (M, 3) cx, cy, radius_m (posts and pedestrians).
    Returns:
      (num_rays,) ranges in [0, range_max_m].
    """
    theta = pose[2] + ray_angles_rad(num_rays)
    cos_t, sin_t = jnp.cos(theta), jnp.sin(theta)
    best = jnp.full((num_rays,), jnp.inf, dtype=jnp.float32)
    if aabbs.shape[0]:
        inv_x, inv_y = _safe_inv(cos_t)[:, None], _safe_inv(sin_t)[:, None]
        best = jnp.minimum(best, _aabb_hits(pose[0], pose[1], inv_x, inv_y, aabbs).min(axis=1))
    if boxes.shape[0]:
        best = jnp.minimum(best, _box_hits(pose[0], pose[1], cos_t, sin_t, boxes).min(axis=1))
    if circles.shape[0]:
        best = jnp.minimum(best, _circle_hits(pose[0], pose[1], cos_t, sin_t, circles).min(axis=1))
    return jnp.minimum(best, range_max_m)
