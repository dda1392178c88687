"""Occupancy grid: a hand-made room mapped from clean scans at true poses reproduces the ground
truth; null rays are skipped; hits, misses and clamping follow the sensor model."""

import jax
import jax.numpy as jnp
import numpy as np

from qsne_jax.mapping import grid, metrics
from qsne_jax.sim import lidar, worlds

CELL = 0.1


def _room():
    """6 x 5 m room (0.2 m walls) with a 1 x 0.6 m box and a post inside."""
    t = worlds.WALL_T_M
    w, h = 6.0, 5.0
    boxes = np.array([[w / 2, t / 2, w / 2, t / 2, 0], [w / 2, h - t / 2, w / 2, t / 2, 0],
                      [t / 2, h / 2, t / 2, h / 2, 0], [w - t / 2, h / 2, t / 2, h / 2, 0],
                      [4.23, 1.37, 0.5, 0.3, 0]], np.float32)
    posts = np.array([[1.61, 3.52, 0.25]], np.float32)
    return (w, h), boxes, posts


def _scans(poses, boxes, posts, num_rays=720):
    aabbs = jnp.asarray(np.concatenate([boxes[:, :2] - boxes[:, 2:4], boxes[:, :2] + boxes[:, 2:4]], 1))
    cast = jax.vmap(lambda p: lidar.cast(p, aabbs, jnp.zeros((0, 5)), jnp.asarray(posts), 30.0, num_rays))
    return np.asarray(cast(jnp.asarray(poses, jnp.float32)))


def test_room_from_clean_scans_matches_ground_truth():
    size, boxes, posts = _room()
    poses = np.array([[1.0, 1.0, 0.0], [2.8, 2.5, 1.0], [5.0, 4.0, 2.0], [1.2, 4.3, -1.0], [4.5, 2.6, 3.0],
                      [3.0, 0.8, 0.5]], np.float32)
    scans = _scans(poses, boxes, posts)
    spec = grid.GridSpec.for_world(size, CELL)
    run = grid.build_maps(jnp.asarray(poses)[None], jnp.asarray(scans)[None], jnp.ones((1, len(poses)), bool),
                          spec, grid.SensorModel())
    prob = grid.probabilities(run.logodds[0])
    gt = metrics.gt_surface(worlds.rasterize(size, boxes, posts, CELL))
    sc = metrics.score_map(prob, gt, CELL, registration=False)
    assert sc.accuracy > 0.9, sc
    assert sc.completeness > 0.9, sc
    assert sc.error_m < 0.03, sc
    # free space around the robot is known free, box interiors stay unknown (never seen)
    tri = np.asarray(grid.trinary(run.logodds[0]))
    assert tri[10, 10] == 0  # (1.05, 1.05) m, where the robot stood
    assert tri[13, 42] == -1  # inside the box
    # the first scan changed many cells
    assert int(run.changes[0, 0]) > 100
    # registration of a true-pose map stays within a cell / a degree (the F1 surface is flat
    # there) and does not lower F1
    reg_sc = metrics.score_map(prob, gt, CELL)
    reg = reg_sc.registration
    assert abs(reg.dx_m) <= 0.1 and abs(reg.dy_m) <= 0.1 and abs(reg.dtheta_rad) <= np.deg2rad(1.0), reg
    assert reg_sc.accuracy >= sc.accuracy - 0.01


def test_single_ray_hit_miss_and_clamp():
    """One ray along +x from (0.02, 0.25) with range 0.97 m in a 0.5 x 2 m grid at 0.1 m."""
    spec = grid.GridSpec((5, 20), CELL)
    model = grid.SensorModel(max_range_m=5.0)
    ranges = np.full(4, -1.0, np.float32)  # 4 rays: 0 forward, the others null
    ranges[0] = 0.97
    pose = jnp.array([0.02, 0.25, 0.0])
    d = np.asarray(grid.scan_update(pose, jnp.asarray(ranges), spec, model))
    # the hit is half a cell beyond the return at x = 0.99: x = 1.04, cell j = 10
    assert np.isclose(d[2, 10], model.l_hit)
    # samples at 0.05, 0.15, ..., 0.95 m from the sensor (x = 0.07 .. 0.97): cells 0..9 missed
    np.testing.assert_allclose(d[2, 0:10], model.l_miss)
    assert np.count_nonzero(d) == 11  # nulls touched nothing
    lo = jnp.zeros(spec.shape)
    for _ in range(50):
        lo = grid.integrate(lo, pose, jnp.asarray(ranges), spec, model)
    assert np.isclose(float(lo[2, 10]), model.l_max, atol=1e-5)
    assert np.isclose(float(lo[2, 5]), model.l_min, atol=1e-5)


def test_null_rays_are_skipped_not_free_to_max_range():
    spec = grid.GridSpec((40, 40), CELL)
    model = grid.SensorModel(max_range_m=10.0)
    ranges = np.full(720, -1.0, np.float32)
    d = np.asarray(grid.scan_update(jnp.array([2.0, 2.0, 0.0]), jnp.asarray(ranges), spec, model))
    assert not d.any()
    # a no-return reading (sensor max) clears up to max_range_m and marks no hit
    ranges[0] = 30.0
    d = np.asarray(grid.scan_update(jnp.array([2.0, 2.0, 0.0]), jnp.asarray(ranges), spec, model))
    assert (d[20, 20:] == model.l_miss).all() and not (d > 0).any()


def test_hit_cell_is_the_ground_truth_cell_for_any_subcell_surface():
    """A wall face at any sub-cell x: the marked hit cell is the wall's first occupied cell."""
    for x_face in np.linspace(2.0, 2.1, 11)[:-1]:
        occ_x = (np.arange(40) + 0.5) * CELL >= x_face
        first = int(np.argmax(occ_x))
        spec = grid.GridSpec((1, 40), CELL)
        r = np.array([x_face - 0.3], np.float32)
        d = np.asarray(grid.scan_update(jnp.array([0.3, 0.05, 0.0]), jnp.asarray(r), spec, grid.SensorModel()))
        assert int(np.argmax(d[0])) == first, x_face
