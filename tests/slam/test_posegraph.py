import numpy as np
import pytest

from qsne_jax.sim.odometry import compose, relative, wrap

pytest.importorskip("gtsam", reason="optional extra 'baselines' (gtsam) not installed")
from qsne_jax.slam.posegraph import PoseGraph  # noqa: E402


def test_square_loop_closes():
    # a 4 m square driven counter-clockwise in 1 m keyframes, measured with a yaw bias of
    # 0.03 rad per edge (odometry alone ends ~1 m off), then one loop closure back to the start
    true = [np.array([0.0, 0.0, 0.0])]
    for side in range(4):
        for k in range(4):
            last = k == 3
            true.append(compose(true[-1], np.array([1.0, 0.0, np.pi / 2 if last else 0.0])))
    true = np.array(true)
    g = PoseGraph(true[0])
    odo = [true[0]]
    for k in range(1, len(true)):
        rel = relative(true[k - 1], true[k]) + np.array([0.0, 0.0, 0.03])
        g.add_keyframe(rel, (0.05, 0.05, 0.05))
        odo.append(compose(odo[-1], rel))
    drift = np.hypot(*(np.array(odo)[-1, :2] - true[-1, :2]))
    assert drift > 0.5
    np.testing.assert_allclose(g.poses(), np.array(odo), atol=1e-9)  # before closing: odometry
    g.add_loop(0, len(true) - 1, relative(true[0], true[-1]), (0.01, 0.01, 0.01))
    est = g.optimize()
    err = np.hypot(*(est[:, :2] - true[:, :2]).T)
    assert err[-1] < 0.05 and err.max() < 0.3 < drift  # the closure spreads the drift round the loop
    assert np.all(np.abs(wrap(est[:, 2] - true[:, 2])) < 0.1)


def test_bad_loop_index():
    g = PoseGraph(np.zeros(3))
    with pytest.raises(ValueError, match="keyframes"):
        g.add_loop(0, 3, np.zeros(3), (0.1, 0.1, 0.1))
