"""The analytic LiDAR against MuJoCo's own mj_ray on the same model, and closed forms."""

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

from qsne_jax.env.nav import NavEnv, mover_poses
from qsne_jax.sim import lidar, model
from conftest import paper_config


def _mj_ray_scan(m, d, pose, robot_body, range_max_m=30.0):
    ang = pose[2] + 2 * np.pi * np.arange(720) / 720
    origin = np.array([pose[0], pose[1], model.LIDAR_HEIGHT_M], np.float64)
    out = np.empty(720)
    geomid = np.zeros(1, np.int32)
    for i, a in enumerate(ang):
        dist = mujoco.mj_ray(m, d, origin, np.array([np.cos(a), np.sin(a), 0.0]), None, 1, robot_body, geomid)
        out[i] = range_max_m if (dist < 0 or dist > range_max_m) else dist
    return out


@pytest.mark.parametrize("name", ["office", "construction", "parking"])
def test_agrees_with_mj_ray(name):
    cfg = paper_config([f"world.name={name}", "world.seed=3"])
    env = NavEnv(cfg)
    m = model.build_mj_model(env.worlds[0], cfg.sim)
    d = mujoco.MjData(m)
    robot = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, model.ROBOT_BODY)
    scan = jax.jit(env.scan)
    rng = np.random.default_rng(0)
    cells = env.worlds[0].free_cells_m
    errs = []
    for k in range(8):
        x, y = cells[rng.integers(len(cells))]
        pose = np.array([x, y, rng.uniform(-np.pi, np.pi)], np.float32)
        t_s = 0.7 * k
        # the robot stands at the sensor pose in MuJoCo too: mj_ray must not see it (bodyexclude)
        d.qpos[:] = pose
        if env.n_movers:
            mp = np.asarray(mover_poses(env.arrays, 0, t_s))
            d.mocap_pos[:, :2] = mp[:, :2]
            d.mocap_quat[:] = np.stack([np.cos(mp[:, 2] / 2), 0 * mp[:, 2], 0 * mp[:, 2], np.sin(mp[:, 2] / 2)], 1)
        mujoco.mj_forward(m, d)
        ref = _mj_ray_scan(m, d, pose, robot)
        ours = np.asarray(scan(jnp.asarray(pose), 0, jnp.float32(t_s)))
        errs.append(np.abs(ours - ref))
    err = np.concatenate(errs)
    assert err.max() < 1e-3, f"worst ray differs by {err.max():.2e} m"
    assert (err < 1e-4).mean() > 0.99


def test_square_room_closed_form():
    # 10 x 10 m room of four walls, sensor at (3, 4) facing +x (ray 0 forward, CCW)
    t = 0.1
    walls = np.array([[5, t / 2, 5, t / 2, 0], [5, 10 - t / 2, 5, t / 2, 0],
                      [t / 2, 5, t / 2, 5, 0], [10 - t / 2, 5, t / 2, 5, 0]], np.float32)
    aabbs = jnp.asarray(np.concatenate([walls[:, :2] - walls[:, 2:4], walls[:, :2] + walls[:, 2:4]], 1))
    pose = jnp.array([3.0, 4.0, 0.0])
    r = np.asarray(lidar.cast(pose, aabbs, jnp.zeros((0, 5)), jnp.zeros((0, 3)), 30.0))
    np.testing.assert_allclose(r[0], 10 - t - 3, atol=1e-5)  # forward: east wall
    np.testing.assert_allclose(r[180], 10 - t - 4, atol=1e-5)  # left: north wall
    np.testing.assert_allclose(r[360], 3 - t, atol=1e-5)  # rear: west wall
    np.testing.assert_allclose(r[540], 4 - t, atol=1e-5)  # right: south wall
    # 45 degrees (ray 90): the nearer of the east (6.9 / cos) and north (5.9 / sin) walls
    np.testing.assert_allclose(r[90], 5.9 * np.sqrt(2), atol=1e-4)
    # the same room as one rotated box path must give the same ranges
    r_obb = np.asarray(lidar.cast(pose, jnp.zeros((0, 4)), jnp.asarray(walls), jnp.zeros((0, 3)), 30.0))
    np.testing.assert_allclose(r_obb, r, atol=1e-4)


def test_circle_and_max_range():
    circles = jnp.array([[5.0, 0.0, 1.0]])
    r = np.asarray(lidar.cast(jnp.array([0.0, 0.0, 0.0]), jnp.zeros((0, 4)), jnp.zeros((0, 5)), circles, 30.0))
    np.testing.assert_allclose(r[0], 4.0, atol=1e-5)
    # tangent bound: rays beyond asin(1/5) miss; rear hemisphere sees nothing -> max range
    half_width = np.arcsin(1 / 5)
    ang = np.arange(720) * 2 * np.pi / 720
    ang = np.where(ang > np.pi, ang - 2 * np.pi, ang)
    assert np.all(r[np.abs(ang) > half_width + 1e-3] == 30.0)
    assert np.all(r[np.abs(ang) < half_width - 1e-3] < 5.0)
    # yaw turns the scan: facing +y, the circle is on the right (ray 540)
    r2 = np.asarray(lidar.cast(jnp.array([0.0, 0.0, np.pi / 2]), jnp.zeros((0, 4)), jnp.zeros((0, 5)), circles, 30.0))
    np.testing.assert_allclose(r2[540], 4.0, atol=1e-4)
