"""Encoders: parameter counts, outputs against independent formulas, determinism."""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from qsne_jax.agent import aggregate as agg
from qsne_jax.agent import encoders, nn, pqc
from qsne_jax.config import replace
from qsne_jax.sim.degrade import NULL_RANGE_M
from conftest import paper_config


def cfg_for(encoder, **agent):
    return replace(paper_config(), agent={"encoder": encoder, **agent})


def sample_obs():
    rng = np.random.default_rng(0)
    scan = rng.uniform(0.5, 30, 720).astype(np.float32)
    scan[rng.uniform(size=720) < 0.5] = NULL_RANGE_M
    d = np.array([3.0, -2.0, math.atan2(-2, 3), 0.7, -0.2], np.float32)
    return jnp.asarray(scan), jnp.asarray(d)


aggregate = jax.jit(agg.aggregate, static_argnums=2)  # eager dispatch is slow to warm up
init = jax.jit(encoders.init, static_argnums=1)


def apply_j(cfg):
    return jax.jit(lambda p, s, d: encoders.apply(p, cfg, s, d))


@pytest.mark.parametrize(
    "encoder,agent,n_params,dim",
    [
        ("pqc", {}, 48, 6),
        ("pqc", {"n_qubits": 4, "n_layers": 2}, 16, 4),
        ("pqc", {"n_qubits": 8, "n_layers": 6}, 96, 8),
        ("mlp", {}, 58, 6),
        ("fourier", {}, 0, 6),
        ("none", {}, 726 * 64 + 64, 64),
    ],
)
def test_param_counts_and_output_dims(encoder, agent, n_params, dim):
    cfg = cfg_for(encoder, **agent)
    # shapes only (no compile); the values are checked by the tests below
    p = jax.eval_shape(lambda k: encoders.init(k, cfg), jax.random.key(0))
    assert nn.count_params(p) == n_params
    assert encoders.feature_dim(cfg) == dim
    f = jax.eval_shape(lambda p, s, d: encoders.apply(p, cfg, s, d), p, *sample_obs())
    assert f.shape == (dim,) and f.dtype == jnp.float32


def test_pqc_encoder_is_the_circuit_on_pi_u():
    cfg = cfg_for("pqc")
    p = init(jax.random.key(1), cfg)
    scan, d = sample_obs()
    u = aggregate(scan, d, 30.0)
    want = jax.jit(pqc.expectations)(math.pi * u, p["weights"])
    got = np.asarray(apply_j(cfg)(p, scan, d))
    np.testing.assert_allclose(got, np.asarray(want), atol=1e-6)
    assert np.all(np.abs(got) <= 1.0)
    np.testing.assert_allclose(np.std(np.asarray(p["weights"])), 0.1, rtol=0.4)  # 0.1 N(0, 1)


def test_mlp_encoder_against_numpy():
    cfg = cfg_for("mlp")
    p = init(jax.random.key(2), cfg)
    scan, d = sample_obs()
    u = np.asarray(aggregate(scan, d, 30.0))
    h = np.tanh(u @ np.asarray(p["l0"]["w"]) + np.asarray(p["l0"]["b"]))
    want = np.tanh(h @ np.asarray(p["l1"]["w"]) + np.asarray(p["l1"]["b"]))
    np.testing.assert_allclose(np.asarray(apply_j(cfg)(p, scan, d)), want, atol=1e-6)


def test_fourier_is_fixed_by_its_seed():
    cfg = cfg_for("fourier")
    om, b = encoders.fourier_features(cfg)
    om2, b2 = encoders.fourier_features(cfg)
    np.testing.assert_array_equal(om, om2)
    np.testing.assert_array_equal(b, b2)
    assert not np.allclose(encoders.fourier_features(cfg_for("fourier", fourier_seed=1))[0], om)
    scan, d = sample_obs()
    u = np.asarray(aggregate(scan, d, 30.0))
    np.testing.assert_allclose(np.asarray(apply_j(cfg)({}, scan, d)), np.cos(u @ om + b), atol=1e-5)


def test_none_encoder_sees_the_normalised_raw_observation():
    cfg = cfg_for("none")
    scan, d = sample_obs()
    x = np.asarray(encoders.normalised_observation(scan, d, cfg))
    s = np.asarray(scan)
    np.testing.assert_allclose(x[:720], np.where(s >= 0, s / 30.0, -1.0), rtol=1e-6)
    dx, dy, bearing, v, w = np.asarray(d)
    want_odom = [dx / 10, dy / 10, math.cos(bearing), math.sin(bearing), v / 2.0, w / 1.0]
    np.testing.assert_allclose(x[720:], want_odom, rtol=1e-6)
    p = init(jax.random.key(3), cfg)
    want = np.tanh(x @ np.asarray(p["dense"]["w"]) + np.asarray(p["dense"]["b"]))
    np.testing.assert_allclose(np.asarray(apply_j(cfg)(p, scan, d)), want, atol=1e-5)


def test_normalised_observation_keeps_the_goal_visible():
    cfg = cfg_for("none")
    scan = jnp.full(720, 20.0, jnp.float32)
    ahead = jnp.array([5.0, 0.0, 0.0, 0.0, 0.0], jnp.float32)  # goal 5 m ahead, robot at rest
    left = jnp.array([5.0 * math.cos(math.pi / 2), 5.0, math.pi / 2, 0.0, 0.0], jnp.float32)
    norm = jax.jit(lambda s, d: encoders.normalised_observation(s, d, cfg))
    x_ahead, x_left = np.asarray(norm(scan, ahead))[720:], np.asarray(norm(scan, left))[720:]
    # [dx / 10, dy / 10, cos bearing, sin bearing, v / 2, w / 1], by hand
    np.testing.assert_allclose(x_ahead, [0.5, 0.0, 1.0, 0.0, 0.0, 0.0], atol=1e-6)
    np.testing.assert_allclose(x_left, [0.0, 0.5, 0.0, 1.0, 0.0, 0.0], atol=1e-6)
    assert np.abs(x_ahead[0]) > 0.3 and np.abs(x_ahead[2]) > 0.3  # O(1), not 5 / 50 = 0.1
    # the two goals differ by O(1) in four channels, as much as a valid range does
    assert np.sum(np.abs(x_ahead - x_left)) == pytest.approx(3.0, abs=1e-5)
    # far goals clip the offsets, never the direction; null rays stay -1
    x_far = np.asarray(norm(scan.at[0].set(NULL_RANGE_M), jnp.array([-80.0, 0.0, math.pi, 1.0, -0.5])))
    np.testing.assert_allclose(x_far[720:], [-3.0, 0.0, -1.0, 0.0, 0.5, -0.5], atol=1e-6)
    assert x_far[0] == -1.0 and x_far[1] == pytest.approx(20.0 / 30.0)
    # world frame: positions over 50 m, the yaw as a unit vector
    cfg_w = replace(cfg, env={"odom_frame": "world"})
    x_w = np.asarray(encoders.normalised_observation(scan, jnp.array([25.0, 10.0, -math.pi, 0.0, 0.0]), cfg_w))
    np.testing.assert_allclose(x_w[720:], [0.5, 0.2, -1.0, 0.0, 0.0, 0.0], atol=1e-6)
