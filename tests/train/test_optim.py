"""Adam against a hand-computed update; clipping against the closed form."""

import math

import jax
import jax.numpy as jnp
import numpy as np

from qsne_jax.train import optim


def test_adam_first_step_by_hand():
    # step 1: m = 0.1 g, v = 0.001 g^2, m_hat = g, v_hat = g^2 -> p - lr * g / (|g| + eps)
    p = {"w": jnp.array([1.0, -2.0]), "b": jnp.array(3.0)}
    g = {"w": jnp.array([0.5, -4.0]), "b": jnp.array(0.0)}
    new, st = optim.update(g, optim.init(p), p, lr=0.1)
    np.testing.assert_allclose(np.asarray(new["w"]), [0.9, -1.9], rtol=1e-6)
    np.testing.assert_allclose(float(new["b"]), 3.0)  # zero gradient: no move
    assert int(st.step) == 1


def test_adam_two_steps_against_numpy():
    b1, b2, eps, lr = 0.9, 0.999, 1e-8, 0.1
    p0 = np.array([1.0, -0.5, 2.0])
    grads = [np.array([0.5, 0.2, -1.0]), np.array([-1.0, 0.3, -0.5])]
    # numpy, written out from Kingma & Ba Algorithm 1
    m = np.zeros(3)
    v = np.zeros(3)
    p = p0.copy()
    for t, g in enumerate(grads, start=1):
        m = b1 * m + (1 - b1) * g
        v = b2 * v + (1 - b2) * g * g
        p = p - lr * (m / (1 - b1**t)) / (np.sqrt(v / (1 - b2**t)) + eps)
    # the first coordinate by hand: after step 1 p = 0.9; step 2: m = -0.055, v = 0.00124975,
    # m_hat = -0.055 / 0.19, v_hat = 0.00124975 / 0.001999 -> p = 0.9 + 0.03661...
    m_hat = -0.055 / 0.19
    v_hat = 0.00124975 / (1 - 0.999**2)
    np.testing.assert_allclose(p[0], 0.9 - 0.1 * m_hat / math.sqrt(v_hat), rtol=1e-7)
    np.testing.assert_allclose(p[0], 0.93661, atol=1e-5)

    params = {"x": jnp.asarray(p0, jnp.float32)}
    st = optim.init(params)
    step = jax.jit(lambda g, s, q: optim.update(g, s, q, lr))
    for g in grads:
        params, st = step({"x": jnp.asarray(g, jnp.float32)}, st, params)
    np.testing.assert_allclose(np.asarray(params["x"]), p, rtol=1e-5)
    np.testing.assert_allclose(np.asarray(st.mu["x"]), m, rtol=1e-5)
    np.testing.assert_allclose(np.asarray(st.nu["x"]), v, rtol=1e-5)


def test_global_norm_clipping_closed_form():
    g = {"a": jnp.array([3.0, 4.0]), "b": jnp.array([[12.0]])}  # global norm 13
    np.testing.assert_allclose(float(optim.global_norm(g)), 13.0)
    clipped, norm = optim.clip_by_global_norm(g, 6.5)
    np.testing.assert_allclose(float(norm), 13.0)
    np.testing.assert_allclose(np.asarray(clipped["a"]), [1.5, 2.0], rtol=1e-6)
    np.testing.assert_allclose(np.asarray(clipped["b"]), [[6.0]], rtol=1e-6)
    np.testing.assert_allclose(float(optim.global_norm(clipped)), 6.5, rtol=1e-6)
    same, _ = optim.clip_by_global_norm(g, 20.0)  # under the limit: untouched
    np.testing.assert_allclose(np.asarray(same["a"]), [3.0, 4.0])


def test_update_clips_before_the_moments():
    p = {"a": jnp.zeros(2), "b": jnp.zeros((1, 1))}
    g = {"a": jnp.array([3.0, 4.0]), "b": jnp.array([[12.0]])}
    _, st = optim.update(g, optim.init(p), p, lr=1e-3, max_grad_norm=1.0)
    # m = 0.1 * g / 13
    np.testing.assert_allclose(np.asarray(st.mu["a"]), 0.1 * np.array([3.0, 4.0]) / 13, rtol=1e-5)


def test_linear_schedule():
    np.testing.assert_allclose(float(optim.linear_schedule(3e-4, jnp.array(0), 100)), 3e-4)
    np.testing.assert_allclose(float(optim.linear_schedule(3e-4, jnp.array(50), 100)), 1.5e-4, rtol=1e-6)
    np.testing.assert_allclose(float(optim.linear_schedule(3e-4, jnp.array(150), 100)), 0.0, atol=1e-12)
    np.testing.assert_allclose(float(optim.linear_schedule(1.0, jnp.array(100), 100, 0.1)), 0.1, rtol=1e-6)
