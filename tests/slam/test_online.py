"""Online SLAM in a room (scans from the tests' own ray caster): a drive round a loop with drifting
odometry stays localised, closes the loop and maps the walls it saw."""

import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "baselines"))
from baseline_helpers import C, cast, room  # noqa: E402

from qsne_jax.sim import lidar  # noqa: E402
from qsne_jax.sim.odometry import compose, relative  # noqa: E402

pytest.importorskip("gtsam", reason="optional extra 'baselines' (gtsam) not installed")
pytest.importorskip("karto_scanmatcher", reason="optional extra 'mapping' (karto-scanmatcher) not installed")
from qsne_jax.slam.online import OnlineSlam  # noqa: E402

ANG = np.asarray(lidar.ray_angles_rad(), np.float64)
CORNERS = [(2.0, 1.0), (5.8, 1.0), (5.8, 4.0), (2.0, 4.0), (2.0, 1.0), (4.0, 1.0)]  # round once, then 2 m on


def _drive():
    """True poses along CORNERS: 0.1 m steps, turns on the spot in 0.1 rad steps."""
    poses = [np.array([2.0, 1.0, 0.0])]
    for (x0, y0), (x1, y1) in zip(CORNERS[:-1], CORNERS[1:]):
        heading = np.arctan2(y1 - y0, x1 - x0)
        while abs(np.angle(np.exp(1j * (heading - poses[-1][2])))) > 1e-6:
            d = np.angle(np.exp(1j * (heading - poses[-1][2])))
            poses.append(poses[-1] + [0.0, 0.0, np.clip(d, -0.1, 0.1)])
        n = int(round(np.hypot(x1 - x0, y1 - y0) / 0.1))
        for k in range(1, n + 1):
            poses.append(np.array([x0 + (x1 - x0) * k / n, y0 + (y1 - y0) * k / n, heading]))
    return poses


def test_slam_corrects_drift_closes_the_loop_and_maps_the_walls():
    occ = room()
    truth = _drive()
    odom = [truth[0].copy()]
    for a, b in zip(truth[:-1], truth[1:]):  # 5 % long and 0.03 rad of yaw per metre: drifts
        d = relative(a, b)
        odom.append(compose(odom[-1], d * [1.05, 1.05, 1.0] + [0.0, 0.0, 0.03 * np.hypot(d[0], d[1])]))
    slam = OnlineSlam(truth[0], occ.shape, C, ANG, 30.0)
    est = [slam.update(t, o, cast(occ, t)) for t, o in zip(truth, odom)]
    err = np.hypot(*(np.array(est)[:, :2] - np.array(truth)[:, :2]).T)
    odom_err = np.hypot(*(np.array(odom)[:, :2] - np.array(truth)[:, :2]).T)
    assert odom_err[-1] > 0.5  # the odometry alone ends far off
    assert err.max() < 0.2 and err[-1] < 0.1
    assert slam.loops >= 1 and slam.matched >= 0.9 * (slam.keyframes - 1)
    # the map: occupied cells lie on true obstacles (one cell of slack), and the walls seen are there
    mapped = slam.occupancy()
    grown = occ | np.roll(occ, 1, 0) | np.roll(occ, -1, 0) | np.roll(occ, 1, 1) | np.roll(occ, -1, 1)
    assert mapped.sum() > 400
    assert (mapped & grown).sum() / mapped.sum() > 0.95
    wall = np.zeros_like(occ)
    wall[2, 10:130] = True  # the inside face of the bottom wall, which every lap of y = 1 m sees
    assert (mapped & (np.roll(wall, -1, 0) | wall | np.roll(wall, 1, 0))).any(0)[10:130].mean() > 0.9


def test_null_rays_are_neither_points_nor_free_space():
    occ = room()
    pose = np.array([3.0, 2.5, 0.0])
    r = cast(occ, pose)
    r[::2] = -1.0  # half the rays dropped
    slam = OnlineSlam(pose, occ.shape, C, ANG, 30.0)
    slam.update(pose, pose, r)
    full = OnlineSlam(pose, occ.shape, C, ANG, 30.0)
    full.update(pose, pose, cast(occ, pose))
    # every cell the dropped-ray map touched, the full scan touched too (nulls add nothing)
    assert ((slam.logodds != 0) & (full.logodds == 0)).sum() == 0
    assert (slam.logodds != 0).sum() < (full.logodds != 0).sum()


def test_posegraph_poses_take_the_final_graph():
    from qsne_jax.slam.online import posegraph_poses

    occ = room()
    truth = np.array(_drive())
    odom = [truth[0].copy()]
    for a, b in zip(truth[:-1], truth[1:]):
        d = relative(a, b)
        odom.append(compose(odom[-1], d * [1.05, 1.05, 1.0] + [0.0, 0.0, 0.03 * np.hypot(d[0], d[1])]))
    odom = np.array(odom)
    scans = np.stack([cast(occ, t) for t in truth])
    active = np.ones(len(truth), bool)
    active[-5:] = False  # the episode ended: its last pose is kept
    poses, st = posegraph_poses(scans, odom, active, occ.shape, C, ANG, 30.0)
    err = np.hypot(*(poses[:, :2] - truth[:, :2]).T)
    assert st["loops"] >= 1 and err[:-5].max() < 0.1  # after the closures the whole track is corrected
    np.testing.assert_array_equal(poses[-5:], np.repeat(poses[-6:-5], 5, 0))
