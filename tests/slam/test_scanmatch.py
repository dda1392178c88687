"""Karto (karto-scanmatcher) corrects drifting odometry on clean scans of a room."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from qsne_jax.slam import scanmatch
from qsne_jax.sim import odometry
from qsne_jax.sim import lidar

pytest.importorskip("karto_scanmatcher")


def _room_scans(poses):
    boxes = np.array([[4, 0.1, 4, 0.1], [4, 5.9, 4, 0.1], [0.1, 3, 0.1, 3], [7.9, 3, 0.1, 3], [5.5, 2.0, 0.6, 0.4],
                      [2.0, 4.2, 0.3, 0.5]], np.float32)
    aabbs = jnp.asarray(np.concatenate([boxes[:, :2] - boxes[:, 2:], boxes[:, :2] + boxes[:, 2:]], 1))
    f = jax.vmap(lambda p: lidar.cast(p, aabbs, jnp.zeros((0, 5)), jnp.array([[6.5, 4.5, 0.2]]), 30.0))
    return np.asarray(f(jnp.asarray(poses, jnp.float32)))


def test_scanmatch_beats_drifting_odometry():
    n = 120
    s = np.linspace(0, 1, n)
    true = np.stack([1.5 + 4.5 * s, 1.2 + 3.5 * s ** 2, np.arctan2(7.0 * s, 4.5)], 1)
    scans = _room_scans(true)
    odo = odometry.drift_odometry(true, odometry.OdomDrift(scale_error=0.05, yaw_bias_rad_per_m=0.03), seed=0)
    corr, stats = scanmatch.scanmatch_poses(scans.astype(np.float64), odo)
    e_odo = np.hypot(*(odo[:, :2] - true[:, :2]).T)
    e_sm = np.hypot(*(corr[:, :2] - true[:, :2]).T)
    assert e_odo[-1] > 0.25
    assert e_sm[-1] < 0.1, (e_sm[-1], stats)
    assert stats["matched"] >= stats["keyframes"] - 2
    # null rays (half of them) are dropped by Karto, not read as hits at -1 m
    nulls = scans.copy()
    nulls[:, ::2] = -1.0
    corr2, _ = scanmatch.scanmatch_poses(nulls.astype(np.float64), odo)
    assert np.hypot(*(corr2[-1, :2] - true[-1, :2])) < 0.15
