import numpy as np

from qsne_jax.sim import odometry


def _circle(n=200):
    t = np.linspace(0, 2 * np.pi, n)
    return np.stack([5 + 3 * np.cos(t), 5 + 3 * np.sin(t), odometry.wrap(t + np.pi / 2)], 1)


def test_zero_drift_is_exact():
    true = _circle()
    odo = odometry.drift_odometry(true, odometry.OdomDrift(), seed=0)
    np.testing.assert_allclose(odo[:, :2], true[:, :2], atol=1e-9)
    np.testing.assert_allclose(odometry.wrap(odo[:, 2] - true[:, 2]), 0, atol=1e-9)


def test_drift_grows_and_is_seeded():
    true = _circle()
    d = odometry.OdomDrift(yaw_bias_rad_per_m=0.01)
    odo = odometry.drift_odometry(true, d, seed=0)
    length = np.hypot(*np.diff(true[:, :2], axis=0).T).sum()
    # pure yaw bias: the heading error at the end is bias * path length
    assert np.isclose(odometry.wrap(odo[-1, 2] - true[-1, 2]), 0.01 * length, atol=1e-6)
    err = np.hypot(*(odo[:, :2] - true[:, :2]).T)
    assert err[0] == 0 and err[-1] > 0.5
    a = odometry.drift_odometry(true, odometry.DEFAULT_DRIFT, seed=3)
    b = odometry.drift_odometry(true, odometry.DEFAULT_DRIFT, seed=3)
    np.testing.assert_array_equal(a, b)


def test_stream_has_the_batch_model():
    # zero drift: the stream reproduces the true poses; pure yaw bias: the same deterministic
    # drift as the batch form (noise-free, so both must agree to rounding)
    true = _circle()
    s = odometry.OdometryStream(odometry.OdomDrift(), seed=0)
    np.testing.assert_allclose(np.stack([s.step(p) for p in true]), true, atol=1e-9)
    d = odometry.OdomDrift(scale_error=0.02, yaw_bias_rad_per_m=0.01)
    s = odometry.OdometryStream(d, seed=0)
    np.testing.assert_allclose(np.stack([s.step(p) for p in true]), odometry.drift_odometry(true, d, 0), atol=1e-9)
