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
