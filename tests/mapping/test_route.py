import jax.numpy as jnp
import numpy as np

from qsne_jax.mapping import route


def test_route_visits_rooms_and_pursuit_follows_it():
    occ = np.zeros((60, 80), bool)  # 8 x 6 m, a wall at x = 4 m with a 1.2 m door
    occ[:2], occ[-2:], occ[:, :2], occ[:, -2:] = True, True, True, True
    occ[:, 39:41] = True
    occ[24:36, 39:41] = False
    path = route.plan_route(occ, 0.1, np.array([1.5, 1.5]), spacing_m=3.0)
    assert path[:, 0].max() > 5.5  # went through the door into the right room
    free = route.drivable(occ, 0.1, 0.45)
    ij = np.floor(path[:, ::-1] / 0.1).astype(int)
    assert free[ij[:, 0], ij[:, 1]].all()
    # kinematic unicycle following the path
    pose = np.array([1.5, 1.5, 0.0])
    st = route.Follower(jnp.int32(0))
    pj = jnp.asarray(path, jnp.float32)
    for _ in range(3000):
        cmd, st = route.pure_pursuit(jnp.asarray(pose, jnp.float32), pj, jnp.int32(len(path)), st)
        v, w = map(float, cmd)
        if v == 0 and w == 0:
            break
        pose = pose + 0.1 * np.array([v * np.cos(pose[2]), v * np.sin(pose[2]), w])
    assert np.hypot(*(pose[:2] - path[-1])) < 0.3


def test_mover_lane_is_avoided():
    """A 12 x 8 m room split by a car lane at y 3.5-4.5 m (a car shuttling x 3-9 m): viewpoints
    and starts stay off the lane, and the one crossing is at its end, where the car is rarest."""
    from qsne_jax.sim.worlds import Movers

    occ = np.zeros((80, 120), bool)
    occ[:2], occ[-2:], occ[:, :2], occ[:, -2:] = True, True, True, True
    movers = Movers(np.array([1], np.int32), np.array([[3.0, 4.0]], np.float32), np.array([[9.0, 4.0]], np.float32),
                    np.array([5.0], np.float32), np.array([0.0], np.float32), np.array([[1.0, 0.5]], np.float32))
    cov = route.mover_coverage(movers, occ.shape, 0.1)
    assert cov[40, 60] > 0.1 and cov[40, 5] < 0.01 and cov[10, 60] == 0.0
    starts = route.route_starts(occ, 0.1, 3, exclude=cov > 0.01)
    assert all(cov[int(y / 0.1), int(x / 0.1)] <= 0.01 for x, y in starts)
    path = route.plan_route(occ, 0.1, np.array([6.0, 1.5]), spacing_m=3.0, coverage=cov)
    assert path[:, 1].max() > 6.0  # mapped the far side of the lane too
    in_band = np.abs(path[:, 1] - 4.0) < 1.0
    assert in_band.any()
    # crossings happen beside the car's turning points, not mid-lane
    assert np.all(np.abs(path[in_band, 0] - 6.0) > 3.5)
