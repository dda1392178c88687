import jax.numpy as jnp
import numpy as np

from qsne_jax.baselines.costmap import OBSTACLE_RANGE_M, LocalCostmap, inflation_cost
from qsne_jax.sim import lidar, model

ANG = np.asarray(lidar.ray_angles_rad(), np.float64)


def _scan(ray: int, r: float) -> np.ndarray:
    s = np.full(720, -1.0)
    s[ray] = r
    return s


def test_marks_clears_and_filters():
    cm = LocalCostmap((10.0, 10.0))
    pose = np.array([5.0, 5.0, 0.0])
    cm.update(pose, _scan(0, 2.0), ANG)  # ray 0 points along +x
    assert cm.marks[100, 140] and cm.marks.sum() == 1
    cm.update(pose, _scan(1, 2.0), ANG)  # a null ray 0 clears nothing
    assert cm.marks[100, 140]
    cm.update(pose, _scan(0, 2.8), ANG)  # beyond the obstacle range: clears through, marks nothing
    assert not cm.marks[100, 140] and cm.marks.sum() == 0 and 2.8 > OBSTACLE_RANGE_M
    cm.update(pose, _scan(0, 0.2), ANG)  # inside the chassis capsule: dropped
    assert cm.marks.sum() == 0
    cm.update(pose, _scan(0, 2.0), ANG)
    cm.clear()
    assert cm.marks.sum() == 0


def test_clearance_is_a_tight_lower_bound():
    rng = np.random.default_rng(0)
    cm = LocalCostmap((10.0, 10.0))
    cells = rng.integers(70, 130, (40, 2))
    cm.marks[cells[:, 0], cells[:, 1]] = True
    poses = np.concatenate([rng.uniform(4.0, 6.0, (300, 2)), rng.uniform(-np.pi, np.pi, (300, 1))], 1)
    got = cm.clearance_m(poses, np.array([5.0, 5.0]))
    # brute force: the capsule's distance to a dense sampling of every marked cell's square
    u = (np.arange(11) / 10.0)[:, None]
    sq = np.stack(np.meshgrid(u.ravel(), u.ravel()), -1).reshape(-1, 2)
    pts = ((cells[:, None, ::-1] + sq[None]) * cm.cell_m).reshape(-1, 2)
    c, s = np.cos(poses[:, 2:3]), np.sin(poses[:, 2:3])
    dx, dy = pts[None, :, 0] - poses[:, 0:1], pts[None, :, 1] - poses[:, 1:2]
    local = np.stack([c * dx + s * dy, -s * dx + c * dy], -1)
    exact = np.asarray(model.chassis_clearance_m(jnp.asarray(local)))
    assert np.all(got <= exact + 1e-6)  # never optimistic
    assert np.all(got >= exact - 0.12)  # and conservative by little (cell diagonals + axis sampling)


def test_inflation_cost():
    c = inflation_cost(np.array([-0.01, 0.0, 0.1, 0.3]))
    assert c[0] == c[1] == 253.0
    assert np.isclose(c[2], 252.0 * np.exp(-0.3))
    assert c[3] == 0.0  # beyond the 0.55 m inflation radius of the centre
