"""DWA local planner (dwa_local_planner's scheme; host, numpy, vectorised over the samples).

Each control step: (v, w) sampled on a grid over the dynamic window, the velocities reachable
within one control period from the current ones under the Husky's acceleration limits (and
inside the env's command box, which has no reverse), each held for ``sim_time_s`` on the
unicycle arc (``agent/shield.arc_poses``, the same exact arcs), and scored; lower is better:

    path_bias * (end point's distance to the global path, cells)
  + goal_bias * (end point's distance to the local goal, cells)
  + occdist_scale * (largest inflation cost along the arc)

A sample whose footprint touches a costmap mark anywhere on its arc is inadmissible, unless the
robot already touches one: then a sample is admissible if it never gets closer than the robot
is now (Nav2 would back up out of it; the env has no reverse, and without this rule a robot
that grazed a mark could never leave). Standing still is never admissible: with no admissible motion the planner reports failure and the stack runs its recoveries. Distances are in costmap cells (0.05 m) as in
dwa_local_planner, so its default weights apply: path 32, goal 24, occdist 0.01; acceleration
limits 2.5 m/s^2 and 3.2 rad/s^2, sim_time 1.7 s (its defaults). The local goal is the point
of the global path ``lookahead_m`` ahead of the robot's nearest path point.
"""

from __future__ import annotations

from dataclasses import dataclass

import jax.numpy as jnp
import numpy as np

from qsne_jax.agent.shield import arc_poses
from qsne_jax.baselines.costmap import LocalCostmap, inflation_cost


@dataclass(frozen=True)
class DwaParams:
    acc_v_mps2: float = 2.5
    acc_w_radps2: float = 3.2
    sim_time_s: float = 1.7
    sim_step_s: float = 0.1
    v_samples: int = 11
    w_samples: int = 21
    path_bias: float = 32.0
    goal_bias: float = 24.0
    occdist_scale: float = 0.01
    cell_m: float = 0.05


def samples(v0: float, w0: float, dt_s: float, max_v: float, max_w: float, p: DwaParams) -> np.ndarray:
    """(S, 2) the (v, w) grid over the dynamic window around (v0, w0), standing still removed."""
    v_lo, v_hi = max(0.0, v0 - p.acc_v_mps2 * dt_s), min(max_v, v0 + p.acc_v_mps2 * dt_s)
    w_lo, w_hi = max(-max_w, w0 - p.acc_w_radps2 * dt_s), min(max_w, w0 + p.acc_w_radps2 * dt_s)
    v, w = np.meshgrid(np.linspace(v_lo, max(v_hi, v_lo), p.v_samples),
                       np.linspace(w_lo, max(w_hi, w_lo), p.w_samples), indexing="ij")
    cmd = np.unique(np.stack([v.ravel(), w.ravel()], -1), axis=0)
    return cmd[~np.all(np.abs(cmd) < 1e-9, axis=1)]


def trajectories(pose: np.ndarray, cmd: np.ndarray, p: DwaParams) -> np.ndarray:
    """(S, 2) commands from map-frame ``pose`` (3,) -> (S, K, 3) map-frame poses at
    sim_step_s, 2 sim_step_s, ..., sim_time_s."""
    times = np.arange(1, int(round(p.sim_time_s / p.sim_step_s)) + 1) * p.sim_step_s
    body = np.asarray(arc_poses(jnp.asarray(cmd, jnp.float32), jnp.asarray(times, jnp.float32)), np.float64)
    c, s = np.cos(pose[2]), np.sin(pose[2])
    return np.stack([pose[0] + c * body[..., 0] - s * body[..., 1], pose[1] + s * body[..., 0] + c * body[..., 1],
                     pose[2] + body[..., 2]], -1)


def choose(pose: np.ndarray, vel: np.ndarray, path: np.ndarray, local_goal: np.ndarray, costmap: LocalCostmap,
           dt_s: float, max_v: float, max_w: float, p: DwaParams) -> tuple[np.ndarray, bool]:
    """The best admissible command (2,) for the robot at map-frame ``pose`` (3,) moving at
    ``vel`` (2,) = (v, w), following ``path`` (P, 2) to ``local_goal`` (2,); and whether
    there was one (False: (0, 0) and the stack recovers)."""
    cmd = samples(float(vel[0]), float(vel[1]), dt_s, max_v, max_w, p)
    traj = trajectories(pose, cmd, p)
    clear = costmap.clearance_m(traj, pose[:2])  # (S, K)
    ok = clear.min(1) > min(0.0, float(costmap.clearance_m(pose[None], pose[:2])[0]) - 1e-9)
    if not ok.any():
        return np.zeros(2), False
    end = traj[:, -1, :2]
    path_d = np.min(np.hypot(end[:, None, 0] - path[None, :, 0], end[:, None, 1] - path[None, :, 1]), axis=1)
    goal_d = np.hypot(*(end - local_goal).T)
    occ = inflation_cost(clear).max(1)
    score = (p.path_bias * path_d + p.goal_bias * goal_d) / p.cell_m + p.occdist_scale * occ
    k = int(np.argmin(np.where(ok, score, np.inf)))
    return cmd[k], True
