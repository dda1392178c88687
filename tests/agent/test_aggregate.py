"""Aggregation (paper 2.3): sector layout, trimmed means, directions, polar goal."""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from qsne_jax.agent import aggregate as _agg
from qsne_jax.sim.degrade import NULL_RANGE_M


class agg:  # the module under test, with its array functions jitted (one compile per shape)
    SECTOR_RAYS = _agg.SECTOR_RAYS
    DIRECTION_NAMES = _agg.DIRECTION_NAMES
    aggregate = staticmethod(jax.jit(_agg.aggregate, static_argnums=(2, 3)))
    trimmed_sector_means = staticmethod(jax.jit(_agg.trimmed_sector_means, static_argnums=1))
    encoding_angles = staticmethod(_agg.encoding_angles)

R_MAX = 30.0
RAY_DEG = np.arange(720) * 0.5  # ray i at 2*pi*i/720 rad = 0.5 i deg, CCW from forward


def test_sectors_partition_the_scan_and_are_centred():
    rays = agg.SECTOR_RAYS
    assert rays.shape == (12, 60)
    assert sorted(rays.ravel().tolist()) == list(range(720))  # each ray in exactly one sector
    for k in range(12):
        ang = RAY_DEG[rays[k]]
        # circular mean of the sector's bearings is 30 k deg
        c = math.degrees(math.atan2(np.sin(np.radians(ang)).mean(), np.cos(np.radians(ang)).mean())) % 360
        assert abs(((c - 30 * k + 180) % 360) - 180) < 0.3
    assert set(rays[0]) == set(range(690, 720)) | set(range(0, 30))


def _scan_with_obstacle(center_deg, half_width_deg=45.0, dist_m=2.0):
    """Free space (r_max) everywhere except an obstacle at dist_m within +-half_width of center."""
    diff = (RAY_DEG - center_deg + 180.0) % 360.0 - 180.0
    return np.where(np.abs(diff) < half_width_deg - 1e-6, dist_m, R_MAX).astype(np.float32)


@pytest.mark.parametrize(
    "name,center_deg", [("front", 0.0), ("left", 90.0), ("rear", 180.0), ("right", 270.0)]
)
def test_directional_features_point_where_they_say(name, center_deg):
    # Obstacle covering exactly the named 90 deg window [c - 45, c + 45): only that feature sees it.
    scan = _scan_with_obstacle(center_deg)
    # half the rays null, as under the paper's dropout: must not move the estimates
    scan[::2] = NULL_RANGE_M
    u = np.asarray(agg.aggregate(jnp.asarray(scan), jnp.array([5.0, 0, 0, 0, 0]), R_MAX))
    expected = {n: 1.0 for n in agg.DIRECTION_NAMES}
    expected[name] = 2.0 / R_MAX
    np.testing.assert_allclose(u[:4], [expected[n] for n in agg.DIRECTION_NAMES], atol=1e-6)


def test_narrow_obstacle_ahead_only_lowers_front():
    scan = _scan_with_obstacle(0.0, half_width_deg=15.0, dist_m=3.0)  # sector 0 only
    u = np.asarray(agg.aggregate(jnp.asarray(scan), jnp.zeros(5), R_MAX))
    np.testing.assert_allclose(u[:4], [(3.0 + 30 + 30) / 3 / 30, 1, 1, 1], atol=1e-6)


def _np_trimmed(sector_vals):
    v = np.sort(sector_vals[sector_vals >= 0])
    n = len(v)
    if n == 0:
        return R_MAX
    t = int(math.floor(0.1 * n))
    return v[t : n - t].mean()


def test_trimmed_means_match_numpy_reference():
    rng = np.random.default_rng(0)
    scans = rng.uniform(0, 30, (8, 720)).astype(np.float32)
    # per-sector null counts from 0 to 60 (covers n_valid 0, 1..9 untrimmed, 10, 60)
    for b in range(8):
        for k in range(12):
            n_null = rng.integers(0, 61) if (b, k) != (0, 0) else 60
            idx = rng.choice(agg.SECTOR_RAYS[k], n_null, replace=False)
            scans[b, idx] = NULL_RANGE_M
    got = np.asarray(agg.trimmed_sector_means(jnp.asarray(scans), R_MAX))
    want = np.array([[_np_trimmed(scans[b, agg.SECTOR_RAYS[k]]) for k in range(12)] for b in range(8)])
    np.testing.assert_allclose(got, want, rtol=1e-5)
    assert got[0, 0] == R_MAX  # an all-null sector: r_max, finite


def test_trimmed_mean_hand_values():
    scan = np.full(720, NULL_RANGE_M, np.float32)
    s0 = agg.SECTOR_RAYS[0]
    scan[s0[:20]] = np.arange(1, 21)  # n = 20 -> drop 2 each end -> mean(3..18) = 10.5
    s1 = agg.SECTOR_RAYS[1]
    scan[s1] = 5.0
    scan[s1[7]] = 0.0  # one spike low, one high: both trimmed (n = 60 -> drop 6 each end)
    scan[s1[9]] = 30.0
    s2 = agg.SECTOR_RAYS[2]
    scan[s2[:9]] = np.arange(1, 10)  # n = 9 -> floor(0.9) = 0 trimmed -> mean 5
    m = np.asarray(agg.trimmed_sector_means(jnp.asarray(scan), R_MAX))
    np.testing.assert_allclose(m[:3], [10.5, 5.0, 5.0], rtol=1e-6)
    assert np.all(m[3:] == R_MAX)
    assert np.all(np.isfinite(m))


def test_all_null_scan_is_no_obstacle_not_zero():
    scan = jnp.full((720,), NULL_RANGE_M)
    u = agg.aggregate(scan, jnp.array([1.0, 0, 0, 0, 0]), R_MAX)
    assert np.all(np.isfinite(np.asarray(u)))
    np.testing.assert_allclose(np.asarray(u[:4]), 1.0)


def test_polar_goal_and_normalisation():
    scan = jnp.full((720,), 15.0)
    cases = [
        ([3.0, 4.0], 5.0 / 50, (math.atan2(4, 3) + math.pi) / (2 * math.pi)),
        ([0.0, 2.0], 2.0 / 50, 0.75),  # goal to the left: beta = +90 deg
        ([0.0, -2.0], 2.0 / 50, 0.25),  # right
        ([10.0, 0.0], 10.0 / 50, 0.5),  # straight ahead
        ([-100.0, 1e-6], 1.0, 1.0),  # clipped distance, bearing ~ +pi
    ]
    for (dx, dy), rho_n, beta_n in cases:
        d = jnp.array([dx, dy, math.atan2(dy, dx), 0.5, 0.1])
        u = np.asarray(agg.aggregate(scan, d, R_MAX))
        np.testing.assert_allclose(u, [0.5, 0.5, 0.5, 0.5, rho_n, beta_n], atol=1e-6)
    theta = np.asarray(agg.encoding_angles(jnp.asarray(u)))
    np.testing.assert_allclose(theta, math.pi * u, rtol=1e-6)


def test_world_frame_variant_feeds_xy_as_given():
    d = jnp.array([25.0, -50.0, 1.0, 0.0, 0.0])
    u = np.asarray(agg.aggregate(jnp.full((720,), 30.0), d, R_MAX, "world"))
    np.testing.assert_allclose(u[4:], [0.75, 0.0], atol=1e-6)


def test_broadcasts_over_leading_axes():
    rng = np.random.default_rng(1)
    scans = rng.uniform(0, 30, (2, 3, 720)).astype(np.float32)
    scans[rng.uniform(size=scans.shape) < 0.5] = NULL_RANGE_M
    d = rng.normal(size=(2, 3, 5)).astype(np.float32)
    u = np.asarray(agg.aggregate(jnp.asarray(scans), jnp.asarray(d), R_MAX))
    assert u.shape == (2, 3, 6)
    one = np.asarray(agg.aggregate(jnp.asarray(scans[1, 2]), jnp.asarray(d[1, 2]), R_MAX))
    np.testing.assert_allclose(u[1, 2], one, rtol=1e-6)
    assert np.all((u >= 0) & (u <= 1))
