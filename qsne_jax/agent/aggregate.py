"""LiDAR + odometry aggregation for the PQC (paper 2.3): 725-d observation -> u in [0, 1]^6.

Observation layout (the world/env convention, fixed):
  obs[:720]    degraded ranges in metres; a null (dropped) ray is ``NULL_RANGE_M`` (-1 m), a
               valid ray is in [0, r_max]. Valid mask = ``obs[:720] >= 0``.
  obs[720:725] d_t = [dx_body_m, dy_body_m, dphi_rad, v_mps, w_radps]: goal displacement in the
               robot body frame, bearing to goal (= atan2(dy, dx)), linear and angular speed.
               With ``cfg.env.odom_frame == "world"`` it is [x_m, y_m, yaw_rad, v, w] instead.

Angle convention: ray i points at 2*pi*i/720 rad in the body frame, counter-clockwise from the
robot's forward +x axis (ray 0 forward, 180 left, 360 rear, 540 right).

Sectors: 12 sectors of 60 rays (30 deg) CENTRED on 0, 30, 60, ... deg. Sector k holds rays
(60k - 30 .. 60k + 29) mod 720, i.e. bearings [30k - 15, 30k + 15) deg. Sector 0 is straight
ahead, 3 is left (90 deg), 6 rear, 9 right (270 = -90 deg).

Directional features, paper order u = [front, right, rear, left]: the mean of three adjacent
sector estimates,
  front = sectors {11, 0, 1}  bearings [-45, 45) deg
  left  = sectors {2, 3, 4}   [45, 135) deg
  rear  = sectors {5, 6, 7}   [135, 225) deg
  right = sectors {8, 9, 10}  [225, 315) deg = [-135, -45) deg
(The authors' code labelled triplets of a scan whose ray 0 points backwards; these are the real
directions in the convention above, checked by tests with synthetic one-sided scans.)

Sector estimate: trimmed mean of the sector's valid rays, dropping floor(0.1 * n_valid) of the
lowest and as many of the highest valid ranges. A sector with no valid ray reports r_max
("no evidence of an obstacle"), a finite value, never NaN and never 0 m; how much of it was
null is carried separately by the semantic summary (``semantic.sector_summary``).

Goal: rho = hypot(dx_body, dy_body), beta = atan2(dy_body, dx_body). Normalisation:
min(s / r_max, 1) for the four directions (r_max = cfg.lidar.range_max_m = 30 m),
min(rho / rho_max, 1) with rho_max = 50 m, (beta + pi) / (2 pi) for the bearing. theta = pi * u.

World-frame variant (``odom_frame == "world"``, the paper's deliberately worse baseline): the
goal is not in d_t, so no polar goal can be formed. The two goal channels then carry the first
two numbers (x_m, y_m) "as given", mapped linearly from [-rho_max, rho_max] to [0, 1] (clipped).

All functions take a leading batch of any shape (``...``) by broadcasting; they are jittable and
have fixed shapes.
"""

from __future__ import annotations

import math

import jax.numpy as jnp
import numpy as np

from qsne_jax.obs_layout import NUM_RAYS

NUM_SECTORS = 12
RAYS_PER_SECTOR = NUM_RAYS // NUM_SECTORS  # 60
RHO_MAX_M = 50.0
TRIM_FRACTION_DENOM = 10  # floor(0.1 * n) == n // 10, exact in integers

# (12, 60) ray indices of each sector, centred on 30k deg.
SECTOR_RAYS = (
    (np.arange(NUM_SECTORS)[:, None] * RAYS_PER_SECTOR
     - RAYS_PER_SECTOR // 2
     + np.arange(RAYS_PER_SECTOR)[None, :]) % NUM_RAYS
).astype(np.int32)

# Directional triplets in the paper's order [front, right, rear, left].
DIRECTION_NAMES = ("front", "right", "rear", "left")
DIRECTION_SECTORS = np.array([[11, 0, 1], [8, 9, 10], [5, 6, 7], [2, 3, 4]], dtype=np.int32)



def sector_rays(ranges_m: jnp.ndarray) -> jnp.ndarray:
    """(..., 720) ranges -> (..., 12, 60) grouped by sector (see module docstring)."""
    return ranges_m[..., SECTOR_RAYS]


MAX_TRIM = RAYS_PER_SECTOR // TRIM_FRACTION_DENOM  # 6: at most 6 rays dropped at each end


def trimmed_sector_means(ranges_m: jnp.ndarray, range_max_m: float) -> jnp.ndarray:
    """Trimmed mean range per sector over valid rays.

    Args:
      ranges_m: (..., 720) ranges, null rays < 0 (``NULL_RANGE_M``).
      range_max_m: value reported for a sector with no valid ray.
    Returns:
      (..., 12) metres. Drops floor(0.1 n_valid) lowest and highest valid rays of each sector.

    No sort: at most 6 rays go at each end, so the sum of the n_trim smallest (largest) valid
    rays is taken by 6 rounds of "take the minimum, knock out its first occurrence", for both
    ends at once. XLA's CPU sort of 12 x 60 made this the costliest part of the agent step
    (1.2 ms at batch 16, vs ~0.2 ms this way).
    """
    r = sector_rays(ranges_m)  # (..., 12, 60)
    valid = r >= 0.0
    n_valid = jnp.sum(valid, axis=-1).astype(jnp.int32)  # (..., 12)
    n_trim = n_valid // TRIM_FRACTION_DENOM
    total = jnp.sum(jnp.where(valid, r, 0.0), axis=-1)
    # ends[0] holds r, ends[1] holds -r; invalid rays are +inf in both so never picked.
    ends = jnp.stack([jnp.where(valid, r, jnp.inf), jnp.where(valid, -r, jnp.inf)])
    iota = jnp.arange(RAYS_PER_SECTOR, dtype=jnp.int32)
    for j in range(MAX_TRIM):
        m = jnp.min(ends, axis=-1, keepdims=True)  # (2, ..., 12, 1)
        first = jnp.min(jnp.where(ends == m, iota, RAYS_PER_SECTOR), axis=-1, keepdims=True)
        drop = (j < n_trim)  # (..., 12)
        # m[0] is the smallest left, -m[1] the largest left: subtract both from the total
        total = total - jnp.where(drop, m[0, ..., 0] - m[1, ..., 0], 0.0)
        ends = jnp.where(iota == first, jnp.inf, ends)
    n_keep = n_valid - 2 * n_trim
    return jnp.where(n_keep > 0, total / jnp.maximum(n_keep, 1), range_max_m)


def directional_features(sector_m: jnp.ndarray) -> jnp.ndarray:
    """(..., 12) sector estimates -> (..., 4) [front, right, rear, left], mean of triplets."""
    return jnp.mean(sector_m[..., DIRECTION_SECTORS], axis=-1)


def polar_goal(d: jnp.ndarray) -> tuple[jnp.ndarray, jnp.ndarray]:
    """(..., 5) body-frame d_t -> (rho_m (...), beta_rad (...)) of the goal displacement."""
    dx, dy = d[..., 0], d[..., 1]
    return jnp.hypot(dx, dy), jnp.arctan2(dy, dx)


def aggregate(
    ranges_m: jnp.ndarray, d: jnp.ndarray, range_max_m: float, odom_frame: str = "body"
) -> jnp.ndarray:
    """The normalised six-vector u_t = [front, right, rear, left, rho, beta] in [0, 1].

    Args:
      ranges_m: (..., 720) ranges (null < 0).
      d: (..., 5) odometry block of the observation.
      range_max_m: r_max (30 m).
      odom_frame: "body" (polar goal) or "world" (x, y as given; see module docstring).
    Returns:
      (..., 6) float32 in [0, 1].
    """
    dirs = directional_features(trimmed_sector_means(ranges_m, range_max_m))
    u_dirs = jnp.clip(dirs / range_max_m, 0.0, 1.0)
    if odom_frame == "body":
        rho_m, beta_rad = polar_goal(d)
        u_rho = jnp.minimum(rho_m / RHO_MAX_M, 1.0)
        u_beta = (beta_rad + math.pi) / (2.0 * math.pi)
        u_goal = jnp.stack([u_rho, u_beta], axis=-1)
    elif odom_frame == "world":
        u_goal = jnp.clip((d[..., :2] / RHO_MAX_M + 1.0) * 0.5, 0.0, 1.0)
    else:
        raise ValueError(f"odom_frame must be 'body' or 'world', got {odom_frame!r}")
    return jnp.concatenate([u_dirs, u_goal], axis=-1).astype(jnp.float32)


def encoding_angles(u: jnp.ndarray) -> jnp.ndarray:
    """theta = pi * u (rad), (..., 6) -> (..., 6)."""
    return math.pi * u
