"""Safety shield (not in the paper): the policy's command, replaced by the nearest command whose
arc keeps the chassis clear of the scan the network reads, when the policy's own would not.

Why: trained PPO-LSTM policies with the fused scan still end 20-29 % of the 3-15 m trials in a
collision, nearly all with the chassis' front corner clipping an obstacle 50-70 deg to the side
while turning towards it (clean range 0.36-0.48 m at contact; experiments/diagnose_office.py
runs). A reactive check of the next second is what a local planner adds on top of a
learned policy (DWA's admissible velocities).

Per env and control step (``filter_command``):
  1. Obstacle points: the scan (the fused one with ``agent.scan_fusion_scans``), valid rays only,
     reduced to the nearest return of each bin of BIN_RAYS rays (every bin keeps its closest
     point, so the check stays conservative).
  2. Candidates: the policy's command and a grid of NV x NW commands over [0, max_v] x
     [-max_w, max_w].
  3. Each candidate's arc is held for 0.6 s (exact unicycle motion, sampled at
     ``CHECK_TIMES_S``); its clearance is the smallest chassis-capsule distance
     (``model.chassis_clearance_m``) to the points over those poses.
  4. The policy's command if it is admissible (clearance >= MARGIN_M, or no less than standing
     still's when the robot is already within the margin), else the admissible candidate nearest
     to it in the normalised (v / max_v, w / max_w) plane; standing still (always admissible)
     only when no other candidate is. With standing still as an ordinary candidate, 9 of the 11
     time-outs of a shielded deterministic policy (64 validation trials) were the robot standing
     for good in front of an obstacle, its policy asking for the same blocked command each step.
The shield uses only what the network observes (no pose, no map); the env executes its output
and PPO treats it as part of the env (the stored action and its log-prob are the policy's).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from qsne_jax.obs_layout import NUM_RAYS
from qsne_jax.sim import lidar, model

BIN_RAYS = 4  # 2 deg: at 1 m, 3.5 cm between kept points
MARGIN_M = 0.05
CHECK_TIMES_S = (0.1, 0.2, 0.4, 0.6)  # s along the arc; the last is the horizon
NV, NW = 7, 9
FAR_M = 1e3  # where a null ray's point is put: never the nearest


def obstacle_points(scan_m: jnp.ndarray) -> jnp.ndarray:
    """(720,) ranges, null < 0 -> (720 / BIN_RAYS, 2) body-frame points, the nearest valid
    return of each bin (FAR_M away where the bin has none). A return inside the chassis capsule
    cannot be real (the robot would be in contact) and is dropped: the noise N(0, 2 m) clipped at
    0 puts a point mass of readings at 0 m near obstacles, and a median can land on it."""
    unit = lidar.scan_points(jnp.ones_like(scan_m))  # (720, 2) ray directions
    inside = model.chassis_clearance_m(jnp.maximum(scan_m, 0.0)[:, None, None] * unit[:, None, :]) < 0.0
    r = jnp.where((scan_m >= 0.0) & ~inside, scan_m, FAR_M)
    pts = (r[:, None] * unit).reshape(-1, BIN_RAYS, 2)
    return pts[jnp.arange(NUM_RAYS // BIN_RAYS), jnp.argmin(r.reshape(-1, BIN_RAYS), axis=1)]


def arc_poses(cmd: jnp.ndarray, times_s: jnp.ndarray) -> jnp.ndarray:
    """(C, 2) commands (v, w) held from the current body pose -> (C, len(times), 3) poses
    (x, y, theta) in the current body frame (exact unicycle arcs; straight lines for w ~ 0)."""
    v, w = cmd[:, 0:1], cmd[:, 1:2]
    th = w * times_s
    small = jnp.abs(w) < 1e-4
    w_safe = jnp.where(small, 1.0, w)
    x = jnp.where(small, v * times_s, v * jnp.sin(th) / w_safe)
    y = jnp.where(small, 0.5 * v * w * times_s ** 2, v * (1.0 - jnp.cos(th)) / w_safe)
    return jnp.stack([x, y, th], axis=-1)


def arc_clearance_m(points_xy: jnp.ndarray, cmd: jnp.ndarray) -> jnp.ndarray:
    """(P, 2) obstacle points, (C, 2) commands -> (C,) the smallest chassis clearance (m) along
    each command's arc (``CHECK_TIMES_S``)."""
    poses = arc_poses(cmd, jnp.asarray(CHECK_TIMES_S, jnp.float32))  # (C, T, 3)
    c, s = jnp.cos(poses[..., 2])[..., None], jnp.sin(poses[..., 2])[..., None]  # (C, T, 1)
    dx = points_xy[:, 0] - poses[..., 0:1]  # (C, T, P)
    dy = points_xy[:, 1] - poses[..., 1:2]
    local = jnp.stack([c * dx + s * dy, -s * dx + c * dy], axis=-1)  # into each future body frame
    return jnp.min(model.chassis_clearance_m(local), axis=-1)


def candidates(max_v: float, max_w: float) -> jnp.ndarray:
    """(NV * NW, 2) the fixed command grid."""
    v, w = jnp.meshgrid(jnp.linspace(0.0, max_v, NV), jnp.linspace(-max_w, max_w, NW), indexing="ij")
    return jnp.stack([v.ravel(), w.ravel()], axis=-1)


def grid_clearance_m(scan_m: jnp.ndarray, max_v: float, max_w: float) -> jnp.ndarray:
    """(720,) scan -> (NV * NW,) each grid command's arc clearance (m), ``candidates`` order.
    Sensor-only (the scan, no pose, no map): with ``agent.clearance_input`` the network reads it."""
    return arc_clearance_m(obstacle_points(scan_m), candidates(max_v, max_w))


def filter_command(scan_m: jnp.ndarray, cmd: jnp.ndarray, max_v: float, max_w: float,
                   grid_clear_m: jnp.ndarray | None = None, margin_m: float = MARGIN_M) -> jnp.ndarray:
    """One env: (720,) scan, (2,) the policy's command -> (2,) the command to execute (module
    docstring, steps 1-4). ``grid_clear_m`` (NV * NW,): the grid's clearances when already
    computed (``grid_clearance_m``); only the policy's command and standing still are then new.
    ``margin_m``: the clearance an admissible arc keeps (the shield's is MARGIN_M)."""
    grid = candidates(max_v, max_w)
    cands = jnp.concatenate([cmd[None], jnp.zeros((1, 2)), grid], axis=0)
    if grid_clear_m is None:
        clear = arc_clearance_m(obstacle_points(scan_m), cands)
    else:
        clear = jnp.concatenate([arc_clearance_m(obstacle_points(scan_m), cands[:2]), grid_clear_m])
    # standing still is always admissible, and so is anything that keeps a robot already
    # within the margin at least as clear as standing
    ok = clear >= jnp.minimum(margin_m, clear[1])
    dist = jnp.sum(((cands - cmd) / jnp.array([max_v, max_w])) ** 2, axis=-1)
    # standing still is the last resort: a deterministic policy that keeps asking for the same
    # blocked command would otherwise stand there for good
    dist = jnp.where(jnp.all(cands == 0.0, axis=-1), dist + 1e3, dist)
    return cands[jnp.where(ok[0], 0, jnp.argmin(jnp.where(ok, dist, jnp.inf)))]


def filter_batch(scan_m: jnp.ndarray, cmd: jnp.ndarray, max_v: float, max_w: float,
                 grid_clear_m: jnp.ndarray | None = None, margin_m: float = MARGIN_M) -> jnp.ndarray:
    """(B, 720) scans, (B, 2) commands, optional (B, NV * NW) grid clearances -> (B, 2)."""
    if grid_clear_m is None:
        return jax.vmap(lambda s, c: filter_command(s, c, max_v, max_w, margin_m=margin_m))(scan_m, cmd)
    return jax.vmap(lambda s, c, g: filter_command(s, c, max_v, max_w, g, margin_m))(scan_m, cmd, grid_clear_m)
