import jax
import jax.numpy as jnp
import numpy as np

from qsne_jax.agent import risk
from qsne_jax.sim import lidar

ANG = np.asarray(lidar.ray_angles_rad(), np.float64)


def _blob_scan(cx, cy, r=0.3, wall_x=None):
    """Ranges to a disc of radius r at (cx, cy) (body frame), null elsewhere (or a wall)."""
    d = np.stack([np.cos(ANG), np.sin(ANG)], 1)
    b = d @ np.array([cx, cy])
    c = cx * cx + cy * cy - r * r
    disc = b * b - c
    hit = (disc >= 0) & (b > 0)
    out = np.where(hit, b - np.sqrt(np.maximum(disc, 0)), -1.0)
    if wall_x is not None:
        wall = np.where(np.cos(ANG) > 1e-3, wall_x / np.maximum(np.cos(ANG), 1e-3), -1.0)
        out = np.where((out < 0) & (wall > 0) & (wall < 30), wall, out)
    return jnp.asarray(out, jnp.float32)


def test_cp_on_hand_cases():
    o = risk.Obstacles(jnp.array([[3.0, 0.0], [1.0, 0.0], [0.0, 5.0]]), jnp.array([3.0, 1.0, 5.0]),
                       jnp.array([True, True, True]), jnp.array([[-2.0, 0.0], [0.0, 0.0], [0.0, 0.0]]))
    cp = np.asarray(risk.collision_probability(o, jnp.float32(0.0), 0.1))
    # obstacle 0 closes at 2 m/s from 3 m: enters the 0.67 m cone at t = (3 - 0.67) / 2
    ttc = (3.0 - risk.CONE_RADIUS_M) / 2.0
    assert np.isclose(cp[0], np.clip(0.5 * 0.1 / ttc + 0.5 * (risk.R_MAX_M - 3.0) / (risk.R_MAX_M - risk.R_MIN_M), 0, 1), atol=1e-5)
    # obstacle 1 does not move (nor does the robot): no crossing, the distance term alone
    assert np.isclose(cp[1], 0.5 * (risk.R_MAX_M - 1.0) / (risk.R_MAX_M - risk.R_MIN_M), atol=1e-6)
    # obstacle 2 is beyond r_max and static: 0 (clipped, the code would give a negative value)
    assert cp[2] == 0.0
    # the robot driving at 2 m/s towards a static obstacle is the same closing speed as case 0
    o2 = o._replace(vel=jnp.zeros((3, 2)))
    assert np.isclose(float(risk.collision_probability(o2, jnp.float32(2.0), 0.1)[0]), cp[0], atol=1e-5)


def test_clusters_find_the_blob_and_drop_the_wall():
    obs = risk.clusters(_blob_scan(2.0, 1.0, wall_x=6.0))
    assert int(obs.valid.sum()) == 1
    i = int(np.argmax(np.asarray(obs.valid)))
    assert np.linalg.norm(np.asarray(obs.xy[i]) - [2.0, 1.0]) < 0.3  # the visible arc's centroid
    assert abs(float(obs.range_m[i]) - (np.hypot(2.0, 1.0) - 0.3)) < 0.02


def test_a_blob_on_ray_zero_is_one_cluster():
    obs = risk.clusters(_blob_scan(2.0, 0.0))
    assert int(obs.valid.sum()) == 1


def test_association_tracks_a_moving_blob_while_the_robot_moves():
    # the blob moves +0.1 m in y per 0.1 s (1 m/s) while the robot drives 1 m/s along x
    dt, v, w = 0.1, 1.0, 0.0
    prev = risk.clusters(_blob_scan(3.0, -1.0))
    cur = risk.clusters(_blob_scan(3.0 - v * dt, -1.0 + 0.1))  # in the new body frame
    got = risk.associate(prev, cur, jnp.float32(v), jnp.float32(w), dt)
    i = int(np.argmax(np.asarray(got.valid)))
    np.testing.assert_allclose(np.asarray(got.vel[i]), [0.0, 1.0], atol=0.15)  # over the ground
    # turning in place: a static blob must read ~0 velocity
    w = 0.5
    p = np.array([3.0, 0.5])
    th = w * dt
    q = np.array([np.cos(th) * p[0] + np.sin(th) * p[1], -np.sin(th) * p[0] + np.cos(th) * p[1]])
    got = risk.associate(risk.clusters(_blob_scan(*p)), risk.clusters(_blob_scan(*q)), jnp.float32(0.0), jnp.float32(w), dt)
    i = int(np.argmax(np.asarray(got.valid)))
    assert np.linalg.norm(np.asarray(got.vel[i])) < 0.15


def test_riskiest_keeps_the_highest_first_not_the_lowest():
    o = risk.Obstacles(jnp.arange(20.0).reshape(10, 2), jnp.zeros(10), jnp.arange(10) < 9, jnp.zeros((10, 2)))
    cp = jnp.array([0.1, 0.9, 0.5, 0.3, 0.8, 0.2, 0.7, 0.6, 0.4, 1.0])  # slot 9 invalid
    f = np.asarray(risk.riskiest(o, cp)).reshape(8, 4)
    # CP order 0.9, 0.8, 0.7, 0.6, 0.5, 0.4, 0.3, 0.2 (slots 1, 4, 6, 7, 2, 8, 3, 5); the lowest, 0.1, is dropped
    np.testing.assert_array_equal(f[:, 0], [2.0, 8.0, 12.0, 14.0, 4.0, 16.0, 6.0, 10.0])


def test_riskiest_pads_with_zeros():
    o = risk.Obstacles(jnp.ones((10, 2)), jnp.zeros(10), jnp.arange(10) < 2, jnp.ones((10, 2)))
    f = np.asarray(risk.riskiest(o, jnp.linspace(0, 1, 10))).reshape(8, 4)
    assert np.all(f[:2] == 1.0) and np.all(f[2:] == 0.0)
