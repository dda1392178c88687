"""Perceived-risk features (Anas, Ong, Malik 2023, arXiv 2304.03593; their code: zerosansan/
td3_ddpg_sac_dqn_qlearning_sarsa_mobile_robot_navigation), in JAX: obstacles tracked in the
degraded scan, a collision probability per obstacle, and the K riskiest as observation features.

Per env and control step:
  1. Clusters (``clusters``): runs of consecutive valid rays whose neighbouring endpoints lie
     within ``GAP_M`` of each other (the null rays of the degraded scan break runs, so a cluster
     needs MIN_RAYS rays); a cluster wider than ``MAX_WIDTH_M`` is a wall, not an obstacle. Each
     kept cluster is its centroid (body frame) and its nearest range. At most ``MAX_CLUSTERS``.
  2. Association (``associate``): the previous step's obstacles, moved into the current body
     frame by the robot's own motion (unicycle, measured v and w over dt), each matched to the
     nearest current one within ``GATE_M`` (greedy, nearest first); an obstacle's velocity is
     (centroid - matched previous centroid) / dt, over the ground; unmatched ones have 0.
  3. Collision probability (``collision_probability``), the paper's
       CP = 0.5 min(1, t_c / TTC) + 0.5 (r_max - d) / (r_max - r_min)
     with TTC the time until the obstacle, moving at its velocity relative to the robot, first
     comes within the robot's width of it (the collision cone; no crossing: TTC = inf, the first
     term 0) and d its nearest range, clipped to [0, 1] (the code leaves it unclipped).
  4. Features: the K = 8 highest-CP obstacles' (x, y, vx, vy), highest first; missing slots are
     zeros (the code's padding, the robot's own position and no velocity). The code sorts by CP
     descending and keeps the LAST K, the lowest-risk ones (its environment_stage_1_nobonus.py,
     L882-883); here the highest are kept.

Constants scaled from the TurtleBot3 Burger to the Husky by the robot widths, 0.67 / 0.178 =
3.76: r_max 0.6 -> 2.26 m, r_min 0.12 -> 0.45 m, the cone's radius (the Burger's width,
0.178 m) -> the Husky's, 0.67 m. t_c is the code's control period (0.15 s there), here the
env's 0.1 s.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

from qsne_jax.sim import lidar, model

SCALE = model.HUSKY_WIDTH_M / 0.178
R_MAX_M = 0.6 * SCALE
R_MIN_M = 0.12 * SCALE
CONE_RADIUS_M = model.HUSKY_WIDTH_M
GAP_M = 0.3
MIN_RAYS = 3
MAX_WIDTH_M = 1.5
MAX_CLUSTERS = 32
GATE_M = 0.8
K = 8


class Obstacles(NamedTuple):
    xy: jax.Array  # (M, 2) body-frame centroids
    range_m: jax.Array  # (M,) nearest return
    valid: jax.Array  # (M,) bool
    vel: jax.Array  # (M, 2) body-frame velocity over the ground (m/s); 0 where untracked


def empty() -> Obstacles:
    z = jnp.zeros((MAX_CLUSTERS, 2))
    return Obstacles(z, jnp.zeros(MAX_CLUSTERS), jnp.zeros(MAX_CLUSTERS, bool), z)


def clusters(scan_m: jax.Array) -> Obstacles:
    """(720,) ranges (null < 0) -> this step's obstacles (velocities 0)."""
    valid = scan_m >= 0.0
    pts = lidar.scan_points(jnp.where(valid, scan_m, 0.0))  # (R, 2)
    near = jnp.linalg.norm(pts - jnp.roll(pts, 1, axis=0), axis=1) < GAP_M
    joined = valid & jnp.roll(valid, 1) & near  # ray i continues ray i - 1's run
    # start the labelling at a ray that does not continue its predecessor, so no run is split
    # at ray 0 (the scan is a circle)
    r0 = jnp.argmax(~joined)
    valid, pts, joined, rng_m = (jnp.roll(x, -r0, axis=0) for x in (valid, pts, joined, scan_m))
    label = jnp.cumsum(valid & ~joined) - 1
    label = jnp.where(valid & (label < MAX_CLUSTERS), label, MAX_CLUSTERS)  # the last bin is dropped
    m = MAX_CLUSTERS + 1
    count = jax.ops.segment_sum(valid.astype(jnp.float32), label, num_segments=m)[:-1]
    xy = jax.ops.segment_sum(pts * valid[:, None], label, num_segments=m)[:-1] / jnp.maximum(count, 1.0)[:, None]
    rng = jax.ops.segment_min(jnp.where(valid, rng_m, jnp.inf), label, num_segments=m)[:-1]
    lo = jax.ops.segment_min(jnp.where(valid[:, None], pts, jnp.inf), label, num_segments=m)[:-1]
    hi = jax.ops.segment_max(jnp.where(valid[:, None], pts, -jnp.inf), label, num_segments=m)[:-1]
    width = jnp.linalg.norm(hi - lo, axis=1)  # the diagonal of the cluster's bounding box
    keep = (count >= MIN_RAYS) & (width <= MAX_WIDTH_M)
    return Obstacles(jnp.where(keep[:, None], xy, 0.0), jnp.where(keep, rng, 0.0), keep, jnp.zeros((MAX_CLUSTERS, 2)))


def ego_motion(xy: jax.Array, v: jax.Array, w: jax.Array, dt_s: float) -> jax.Array:
    """(M, 2) points in the previous body frame -> the current one, after the robot moved at
    (v, w) for dt (exact unicycle arc)."""
    th = w * dt_s
    small = jnp.abs(w) < 1e-6
    w_safe = jnp.where(small, 1.0, w)
    dx = jnp.where(small, v * dt_s, v * jnp.sin(th) / w_safe)
    dy = jnp.where(small, 0.0, v * (1.0 - jnp.cos(th)) / w_safe)
    c, s = jnp.cos(th), jnp.sin(th)
    px, py = xy[:, 0] - dx, xy[:, 1] - dy
    return jnp.stack([c * px + s * py, -s * px + c * py], -1)


def associate(prev: Obstacles, cur: Obstacles, v: jax.Array, w: jax.Array, dt_s: float) -> Obstacles:
    """``cur`` with velocities from the matched ``prev`` obstacles (module docstring, step 2)."""
    prev_xy = ego_motion(prev.xy, v, w, dt_s)
    d = jnp.linalg.norm(cur.xy[:, None] - prev_xy[None], axis=-1)  # (cur, prev)
    d = jnp.where(cur.valid[:, None] & prev.valid[None], d, jnp.inf)

    def pick(carry, _):
        d, match = carry
        flat = jnp.argmin(d)
        i, j = flat // d.shape[1], flat % d.shape[1]
        ok = d[i, j] < GATE_M
        match = jnp.where(ok, match.at[i].set(j), match)
        d = jnp.where(ok, d.at[i, :].set(jnp.inf).at[:, j].set(jnp.inf), d)
        return (d, match), None

    (_, match), _ = jax.lax.scan(pick, (d, jnp.full(MAX_CLUSTERS, -1)), None, length=MAX_CLUSTERS)
    vel = jnp.where((match >= 0)[:, None], (cur.xy - prev_xy[jnp.maximum(match, 0)]) / dt_s, 0.0)
    return cur._replace(vel=vel)


def time_to_collision(xy: jax.Array, rel_vel: jax.Array) -> jax.Array:
    """(M, 2) positions and velocities relative to the robot -> (M,) the first t > 0 with
    |xy + rel_vel t| = CONE_RADIUS_M (0 when already inside), inf when it never gets that close."""
    a = jnp.sum(rel_vel ** 2, -1)
    b = 2.0 * jnp.sum(xy * rel_vel, -1)
    c = jnp.sum(xy ** 2, -1) - CONE_RADIUS_M ** 2
    disc = b * b - 4.0 * a * c
    t = (-b - jnp.sqrt(jnp.maximum(disc, 0.0))) / jnp.maximum(2.0 * a, 1e-12)
    hit = (disc >= 0.0) & (a > 1e-12) & (t > 0.0)
    return jnp.where(c <= 0.0, 0.0, jnp.where(hit, t, jnp.inf))


def collision_probability(obs: Obstacles, v: jax.Array, t_c_s: float) -> jax.Array:
    """(M,) CP in [0, 1] (0 for invalid slots); the robot moves at v along its body x."""
    rel = obs.vel - jnp.array([1.0, 0.0]) * v
    ttc = time_to_collision(obs.xy, rel)
    term_t = jnp.minimum(1.0, t_c_s / jnp.maximum(ttc, 1e-9))
    term_d = (R_MAX_M - obs.range_m) / (R_MAX_M - R_MIN_M)
    return jnp.where(obs.valid, jnp.clip(0.5 * term_t + 0.5 * term_d, 0.0, 1.0), 0.0)


def riskiest(obs: Obstacles, cp: jax.Array) -> jax.Array:
    """(K * 4,) the K highest-CP obstacles' (x, y, vx, vy), highest first; zeros where fewer."""
    order = jnp.argsort(-jnp.where(obs.valid, cp, -1.0))[:K]
    feats = jnp.concatenate([obs.xy[order], obs.vel[order]], -1)
    return jnp.where(obs.valid[order][:, None], feats, 0.0).reshape(-1)
