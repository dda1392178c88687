"""World generation: every name and seed builds with a fixed structure; free cells are free and
reachable; the occupancy grid matches the obstacles."""

import numpy as np
import pytest
from scipy import ndimage

from qsne_jax.sim import worlds


@pytest.mark.parametrize("name", worlds.WORLD_NAMES)
def test_builds_for_every_seed_with_fixed_structure(name):
    built = [worlds.build_world(name, seed) for seed in range(6)]
    w0 = built[0]
    assert w0.size_m == worlds.SIZES_M[name]
    for w in built:
        assert w.boxes.shape == w0.boxes.shape and w.posts.shape == w0.posts.shape
        assert len(w.movers) == len(w0.movers)
        assert np.isfinite(w.boxes).all() and (w.boxes[:, 2:4] > 0).all()
    assert not np.array_equal(built[0].boxes, built[1].boxes), "seeds must change the layout"
    np.testing.assert_array_equal(worlds.build_world(name, 2).boxes, built[2].boxes)  # deterministic


@pytest.mark.parametrize("name", worlds.WORLD_NAMES)
def test_free_cells_have_clearance_and_are_connected(name):
    w = worlds.build_world(name, 1, clearance_m=0.7)
    occ = w.occupancy
    dist_m = ndimage.distance_transform_edt(~occ) * w.cell_m
    ij = np.floor(w.free_cells_m[:, ::-1] / w.cell_m).astype(int)
    clearance = dist_m[ij[:, 0], ij[:, 1]]
    assert clearance.min() > 0.7
    # all candidate cells lie in one connected free region for the footprint
    free = dist_m > worlds.ROBOT_RADIUS_M * 0.6
    labels, _ = ndimage.label(free)
    assert len(np.unique(labels[ij[:, 0], ij[:, 1]])) == 1


def test_occupancy_matches_a_known_box():
    occ = worlds.rasterize((4.0, 3.0), np.array([[2.02, 1.52, 0.5, 0.25, 0.0]]), np.zeros((0, 3)), 0.1)
    assert occ.shape == (30, 40)
    assert occ.sum() == 10 * 5  # 1.0 x 0.5 m at 0.1 m cells
    assert occ[15, 20] and not occ[15, 26] and not occ[19, 20]
    rot = worlds.rasterize((4.0, 3.0), np.array([[2.02, 1.52, 0.5, 0.25, np.pi / 2]]), np.zeros((0, 3)), 0.1)
    assert rot.sum() == 50 and rot[19, 20] and not rot[15, 26]


def test_bad_name_is_a_clear_error():
    with pytest.raises(ValueError, match="world.name = 'ofice': unknown world; valid worlds: office"):
        worlds.build_world("ofice")


def test_parking_has_moving_cars_and_pedestrians():
    mv = worlds.build_world("parking", 0).movers
    cars = mv.kind == 1
    assert cars.sum() >= 2 and (~cars).sum() >= 2
    assert np.all((mv.speed_mps[cars] >= 5) & (mv.speed_mps[cars] <= 10))
