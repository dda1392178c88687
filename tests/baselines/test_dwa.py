import jax.numpy as jnp
import numpy as np

from baseline_helpers import C, cast, room
from qsne_jax.baselines import dwa, planner
from qsne_jax.baselines.costmap import LocalCostmap
from qsne_jax.sim import lidar, model

ANG = np.asarray(lidar.ray_angles_rad(), np.float64)
P = dwa.DwaParams()


def _true_clearance(occ, pose):
    pts = (np.argwhere(occ)[:, ::-1] + 0.5) * C
    c, s = np.cos(pose[2]), np.sin(pose[2])
    d = pts - pose[:2]
    local = np.stack([c * d[:, 0] + s * d[:, 1], -s * d[:, 0] + c * d[:, 1]], -1)
    return float(model.chassis_clearance_m(jnp.asarray(local)[None])[0])


def _drive(occ, pose, vel, path, goal, steps):
    """Closed loop: scan (ray cast) -> costmap -> DWA -> exact unicycle motion for 0.1 s."""
    cm = LocalCostmap((occ.shape[1] * C, occ.shape[0] * C), C)
    poses, cmds = [pose], []
    for _ in range(steps):
        cm.update(pose, cast(occ, pose), ANG)
        local_goal, _ = planner.lookahead(path, pose[:2], 2.0)
        cmd, ok = dwa.choose(pose, vel, path, local_goal, cm, 0.1, 2.0, 1.0, P)
        pose = dwa.trajectories(pose, cmd[None], P)[0, 0]
        vel = cmd
        poses.append(pose)
        cmds.append((cmd, ok))
        if np.hypot(*(pose[:2] - goal)) < 0.5:
            break
    return np.array(poses), cmds


def test_window_respects_acceleration_and_box():
    s = dwa.samples(1.0, 0.5, 0.1, 2.0, 1.0, P)
    assert np.all(s[:, 0] >= 0.75 - 1e-9) and np.all(s[:, 0] <= 1.25 + 1e-9)
    assert np.all(s[:, 1] >= 0.18 - 1e-9) and np.all(s[:, 1] <= 0.82 + 1e-9)
    s0 = dwa.samples(0.0, 0.0, 0.1, 2.0, 1.0, P)
    assert s0[:, 0].min() == 0.0 and not np.any(np.all(s0 == 0.0, axis=1))  # no standing still


def test_stops_before_a_wall():
    # heading straight at a wall 3 m ahead at 1 m/s; the path and goal lie behind the wall
    occ = room(boxes=())
    occ[:, 100:104] = True  # wall at x = 5.0-5.2 m across the room
    pose, goal = np.array([2.0, 2.5, 0.0]), np.array([6.0, 2.5])
    path = np.stack([np.linspace(2.0, 6.0, 41), np.full(41, 2.5)], 1)
    poses, cmds = _drive(occ, pose, np.array([1.0, 0.0]), path, goal, 60)
    assert min(_true_clearance(occ, p) for p in poses) > 0.0  # never touched
    assert poses[:, 0].max() < 5.0 - model.CHASSIS_HALF_LEN_M - model.CHASSIS_RADIUS_M
    assert not cmds[-1][1] or cmds[-1][0][0] < 0.3  # in the end blocked or crawling, not driving on


def test_steers_around_a_box_to_the_goal():
    occ = room(boxes=((3.0, 1.6, 4.0, 3.4),))  # a 1 x 1.8 m box on the straight line
    start, goal = np.array([1.0, 2.5, 0.0]), np.array([6.0, 2.5])
    plan = planner.make_plan(occ, C, start[:2], goal, 0.5)
    path, ok = planner.path_from(plan, start[:2])
    assert ok
    poses, _ = _drive(occ, start, np.zeros(2), path, goal, 150)
    assert np.hypot(*(poses[-1, :2] - goal)) < 0.5
    assert min(_true_clearance(occ, p) for p in poses) > 0.0
