"""A particle-filter localiser on the saved map, in JAX (jittable, one filter per env, vmapped
with the env batch): what the robot's own sensors give it, the degraded scan and drifting wheel
odometry, against the static map of its world.

The ingredients are AMCL's (Nav2's ``amcl``; Thrun, Burgard, Fox, Probabilistic Robotics 4.3,
5.4, 6.4):
  motion    the "differential" odometry motion model: the odometry's motion since the last
            filter update as (rot1, trans, rot2), each particle moved by it with Gaussian noise
            of standard deviations sqrt(alpha1 rot1^2 + alpha2 trans^2) (rotations) and
            sqrt(alpha3 trans^2 + alpha4 (rot1^2 + rot2^2)) (translation), rot folded into
            [0, pi/2] as Nav2 does, so driving backwards is not noisier;
  sensor    the likelihood field: ``max_beams`` rays spread evenly over the scan, null rays and
            max-range readings skipped; each endpoint read in the map's distance field d (m to
            the nearest occupied cell, nearest cell, DIST_MAX_M beyond the map);
            pz = z_hit exp(-d^2 / (2 sigma_hit^2)) + z_rand / range_max (log pz tabulated per
            cell once per map, ``log_likelihood_field``: a lookup per beam), and a particle's weight
            multiplied by the product of pz over the beams (Probabilistic Robotics 6.4, Nav2's
            ``likelihood_field_prob`` without beam skipping), summed as logs: not Nav2's default
            ``likelihood_field``, 1 + sum(pz^3), which weighs a scan so little against the
            motion noise that the cloud drifted away (experiments/localiser_check.py, Nav2's
            settings: more than 0.5 m off on 43-96 % of the steps in outdoor and parking; with
            the product on none, in every world, clean or degraded, either settings);
  gates     an update only after the odometry moved update_min_d or turned update_min_a since
            the last one (and at the first scan); in between, the estimate is the last
            update's moved by the odometry since (the map -> odom transform);
  resample  low-variance (systematic) resampling at every update;
  estimate  the weighted mean of the particles (circular mean of yaw) after the sensor update.
Differences from Nav2, stated: the product sensor model (above) in place of its default, a
fixed particle count (``min_particles``; no KLD adaptation, so the batch has one shape), the
mean of the whole cloud instead of the heaviest cluster's, no recovery particles (Nav2's
alpha_slow / alpha_fast are 0 by default too), nearest-cell lookups on the world's 0.1 m grid.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from scipy import ndimage

from qsne_jax.sim import odometry

DIST_MAX_M = 2.0  # distance field clip (Nav2's laser_likelihood_max_dist)
# Readings closer than this are dropped, as a LaserScan's range_min drops them: they lie inside
# the chassis, so no obstacle returned them (the N(0, 2 m) noise clipped at 0 m piles readings
# there, and each would read as a wall at the particle's own position).
RANGE_MIN_M = 0.3


@dataclass(frozen=True)
class AmclSettings:
    min_particles: int = 500
    max_particles: int = 2000
    alpha_slow: float = 0.0
    alpha_fast: float = 0.0
    alphas: tuple[float, float, float, float, float] = (0.2, 0.2, 0.2, 0.2, 0.2)
    z_hit: float = 0.5
    z_short: float = 0.05
    z_max: float = 0.05
    z_rand: float = 0.5
    sigma_hit: float = 0.2
    lambda_short: float = 0.1
    chi_outlier: float = 0.05
    max_beams: int = 60
    update_min_d: float = 0.25
    update_min_a: float = 0.2
    init_std_xy_m: float = 0.5
    init_std_yaw_rad: float = 0.26


# nav2: Nav2's defaults. paper: the paper's reduced robustness (3.1): 100 particles and z_hit
# 0.05, the rest as nav2 (Nav2's min of 500 would exceed the max of 100).
AMCL_SETTINGS = {"nav2": AmclSettings(), "paper": replace(AmclSettings(), min_particles=100, max_particles=100, z_hit=0.05)}


class FilterState(NamedTuple):
    """One env's filter."""

    particles: jax.Array  # (P, 3) x, y, yaw in the map (world) frame
    weights: jax.Array  # (P,) normalised
    odom_ref: jax.Array  # (3,) the odometry pose at the last update
    pose_ref: jax.Array  # (3,) the estimate at the last update
    estimate: jax.Array  # (3,) the current estimate
    updates: jax.Array  # () int32 filter updates so far


def distance_field(occupancy: np.ndarray, cell_m: float) -> np.ndarray:
    """(H, W) bool occupancy -> (H, W) float32 distance (m) from each cell's centre to the nearest
    occupied cell's centre, at most DIST_MAX_M (0 on occupied cells)."""
    if not occupancy.any():
        return np.full(occupancy.shape, DIST_MAX_M, np.float32)
    return np.minimum(ndimage.distance_transform_edt(~occupancy) * cell_m, DIST_MAX_M).astype(np.float32)


def beam_indices(num_rays: int, max_beams: int) -> np.ndarray:
    """The rays the sensor model reads: ``max_beams`` spread evenly (Nav2's step)."""
    step = max(1, num_rays // max_beams)
    return np.arange(0, num_rays, step)[:max_beams]


def log_pz(d_m, s: AmclSettings, range_max_m: float):
    """log of the likelihood field's pz at distance ``d_m`` (m) from the nearest obstacle."""
    return np.log(s.z_hit * np.exp(-np.square(d_m) / (2.0 * s.sigma_hit ** 2)) + s.z_rand / range_max_m)


def log_likelihood_field(occupancy: np.ndarray, cell_m: float, s: AmclSettings, range_max_m: float) -> np.ndarray:
    """(H, W) bool occupancy -> (H, W) float32 log pz of each cell's ``distance_field``: the
    sensor model's table (a nearest-cell lookup of d, then pz of it, is a lookup of pz)."""
    return log_pz(distance_field(occupancy, cell_m).astype(np.float64), s, range_max_m).astype(np.float32)


def sensor_log_weights(log_field: jax.Array, cell_m: float, particles: jax.Array, ranges_m: jax.Array,
                       angles_rad: jax.Array, s: AmclSettings, range_max_m: float) -> jax.Array:
    """(P, 3) particles, (B,) ranges (null < 0) at (B,) body-frame angles -> (P,) the log of the
    likelihood field's factor, the sum over used beams of log pz read in ``log_field``
    (``log_likelihood_field``; log pz(DIST_MAX_M) off the map); 0 when no beam is used: the scan
    then leaves the weights as they are."""
    used = (ranges_m >= RANGE_MIN_M) & (ranges_m < range_max_m)
    r = jnp.where(used, ranges_m, 0.0)
    # cos / sin of (yaw + beam angle) by the sum formulas: P + B transcendentals, not 2 P B
    c, sn = jnp.cos(particles[:, 2:3]), jnp.sin(particles[:, 2:3])
    ca, sa = jnp.cos(angles_rad), jnp.sin(angles_rad)
    x = particles[:, 0:1] + r * (c * ca - sn * sa)  # (P, B)
    y = particles[:, 1:2] + r * (sn * ca + c * sa)
    h, w = log_field.shape
    j = jnp.floor(x / cell_m).astype(jnp.int32)
    i = jnp.floor(y / cell_m).astype(jnp.int32)
    inside = (i >= 0) & (i < h) & (j >= 0) & (j < w)
    lp = jnp.where(inside, log_field[jnp.clip(i, 0, h - 1), jnp.clip(j, 0, w - 1)],
                   float(log_pz(DIST_MAX_M, s, range_max_m)))
    return jnp.sum(jnp.where(used, lp, 0.0), axis=1)


def _fold(a: jax.Array) -> jax.Array:
    """|a| folded into [0, pi/2]: a rotation and its reverse count alike (Nav2's rot noise)."""
    a = jnp.abs(odometry.wrap(a, jnp))
    return jnp.minimum(a, jnp.pi - a)


def sample_motion(key: jax.Array, particles: jax.Array, moved: jax.Array, alphas) -> jax.Array:
    """(P, 3) particles moved by ``moved`` (3,), the odometry's body-frame motion, with the
    differential model's noise (module docstring)."""
    trans = jnp.hypot(moved[0], moved[1])
    rot1 = jnp.where(trans < 0.01, 0.0, jnp.arctan2(moved[1], moved[0]))
    rot2 = odometry.wrap(moved[2] - rot1, jnp)
    n1, n2 = _fold(rot1), _fold(rot2)
    a1, a2, a3, a4, _ = alphas
    z = jax.random.normal(key, (particles.shape[0], 3))
    r1 = rot1 - jnp.sqrt(a1 * n1 ** 2 + a2 * trans ** 2) * z[:, 0]
    t = trans - jnp.sqrt(a3 * trans ** 2 + a4 * n1 ** 2 + a4 * n2 ** 2) * z[:, 1]
    r2 = rot2 - jnp.sqrt(a1 * n2 ** 2 + a2 * trans ** 2) * z[:, 2]
    th = particles[:, 2] + r1
    return jnp.stack([particles[:, 0] + t * jnp.cos(th), particles[:, 1] + t * jnp.sin(th),
                      odometry.wrap(th + r2, jnp)], -1)


def mean_pose(particles: jax.Array, weights: jax.Array) -> jax.Array:
    """(3,) weighted mean position and circular mean yaw."""
    xy = weights @ particles[:, :2]
    yaw = jnp.arctan2(weights @ jnp.sin(particles[:, 2]), weights @ jnp.cos(particles[:, 2]))
    return jnp.concatenate([xy, yaw[None]])


def systematic_resample(key: jax.Array, particles: jax.Array, weights: jax.Array) -> jax.Array:
    """Low-variance resampling: P evenly spaced pointers with one random offset."""
    p = weights.shape[0]
    pointers = (jax.random.uniform(key) + jnp.arange(p)) / p
    idx = jnp.searchsorted(jnp.cumsum(weights), pointers)
    return particles[jnp.clip(idx, 0, p - 1)]


def init(key: jax.Array, pose0: jax.Array, s: AmclSettings) -> FilterState:
    """A cloud of ``s.min_particles`` drawn around ``pose0`` (3,) with the settings' initial
    standard deviations (what an operator's "2D pose estimate" sets); no update yet."""
    std = jnp.array([s.init_std_xy_m, s.init_std_xy_m, s.init_std_yaw_rad])
    pts = pose0 + std * jax.random.normal(key, (s.min_particles, 3))
    pts = pts.at[:, 2].set(odometry.wrap(pts[:, 2], jnp))
    n = s.min_particles
    return FilterState(pts, jnp.full((n,), 1.0 / n), pose0, pose0, pose0, jnp.int32(0))


def update(key: jax.Array, f: FilterState, odom_pose: jax.Array, ranges_m: jax.Array, log_field: jax.Array,
           cell_m: float, s: AmclSettings, range_max_m: float, num_rays: int) -> FilterState:
    """One control step: the filter after the odometry reads ``odom_pose`` (3,) and the scan
    ``ranges_m`` (num_rays,) arrives, on the map's ``log_likelihood_field`` (of ``s`` and
    ``range_max_m``). A full update (motion, sensor, resampling) where the gates open; else only
    the estimate moves with the odometry."""
    beams = beam_indices(num_rays, s.max_beams)
    angles = jnp.asarray(2.0 * np.pi * beams / num_rays, jnp.float32)
    moved = odometry.relative(f.odom_ref, odom_pose, jnp)
    gate = ((jnp.hypot(moved[0], moved[1]) >= s.update_min_d) | (jnp.abs(moved[2]) >= s.update_min_a)
            | (f.updates == 0))
    k_motion, k_resample = jax.random.split(key)
    pts = jnp.where(f.updates > 0, sample_motion(k_motion, f.particles, moved, s.alphas), f.particles)
    # a product of 60 factors down to z_rand / range_max each underflows float32: normalise in logs
    w = jax.nn.softmax(jnp.log(f.weights) + sensor_log_weights(log_field, cell_m, pts, ranges_m[beams], angles, s, range_max_m))
    est = mean_pose(pts, w)
    n = w.shape[0]
    full = FilterState(systematic_resample(k_resample, pts, w), jnp.full((n,), 1.0 / n), odom_pose, est, est,
                       f.updates + 1)
    coast = f._replace(estimate=odometry.compose(f.pose_ref, moved, jnp))
    return jax.tree.map(lambda a, b: jnp.where(gate, a, b), full, coast)
