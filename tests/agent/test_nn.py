"""Dense / LSTM building blocks against numpy formulas."""

import jax
import jax.numpy as jnp
import numpy as np

from qsne_jax.agent import nn


def test_orthogonal_init_is_orthogonal_and_scaled():
    for shape in [(8, 3), (3, 8), (5, 5)]:
        make = jax.jit(lambda k: nn.init_from_key(lambda normal: nn.orthogonal(normal, shape, scale=2.0), k))
        w = np.asarray(make(jax.random.key(0)))
        assert w.shape == shape
        g = w.T @ w if shape[0] >= shape[1] else w @ w.T
        np.testing.assert_allclose(g, 4.0 * np.eye(min(shape)), atol=1e-5)


def test_lstm_matches_numpy_equations():
    n_in, hdim = 5, 4
    p = jax.jit(lambda k: nn.init_from_key(lambda normal: nn.lstm_init(normal, n_in, hdim), k))(jax.random.key(1))
    np.testing.assert_allclose(np.asarray(p["b"][hdim : 2 * hdim]), 1.0)  # forget bias
    rng = np.random.default_rng(0)
    x = rng.normal(size=n_in).astype(np.float32)
    h0 = rng.normal(size=hdim).astype(np.float32)
    c0 = rng.normal(size=hdim).astype(np.float32)
    out = jax.jit(nn.lstm_apply)(p, nn.LSTMState(jnp.asarray(h0), jnp.asarray(c0)), jnp.asarray(x))

    sig = lambda z: 1 / (1 + np.exp(-z))
    wi, wh, b = (np.asarray(p[k]) for k in ("wi", "wh", "b"))
    z = x @ wi + h0 @ wh + b
    i, f, g, o = z[:hdim], z[hdim : 2 * hdim], z[2 * hdim : 3 * hdim], z[3 * hdim :]
    c = sig(f) * c0 + sig(i) * np.tanh(g)
    h = sig(o) * np.tanh(c)
    np.testing.assert_allclose(np.asarray(out.c), c, rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(np.asarray(out.h), h, rtol=1e-5, atol=1e-6)


def test_lstm_scan_values_and_gradients_match_autodiff_of_the_plain_scan():
    # reference: lax.scan of lstm_apply_projected with the reset and hold masks, differentiated
    # by JAX; lstm_scan has a hand-written backward pass
    t_len, b, hdim = 9, 3, 4
    p = jax.jit(lambda k: nn.init_from_key(lambda normal: nn.lstm_init(normal, 2, hdim), k))(jax.random.key(3))
    rng = np.random.default_rng(1)
    xw = jnp.asarray(rng.normal(size=(t_len, b, 4 * hdim)).astype(np.float32))
    h0, c0 = (jnp.asarray(rng.normal(size=(b, hdim)).astype(np.float32)) for _ in range(2))
    reset = np.zeros((t_len, b), bool)
    reset[0, 0] = reset[4, 1] = reset[6, 2] = True
    hold = np.zeros((t_len, b), bool)
    hold[2, 0] = hold[3, 0] = hold[4, 1] = hold[8, 2] = True  # held on a reset step too
    reset, hold = jnp.asarray(reset), jnp.asarray(hold)
    w_out, w_h, w_c = (jnp.asarray(rng.normal(size=s).astype(np.float32)) for s in [(t_len, b, hdim), (b, hdim), (b, hdim)])

    def plain(p, xw, h0, c0):
        def body(st, xs):
            z, r, hd = xs
            st = nn.LSTMState(*(jnp.where(r[:, None], 0.0, x) for x in st))
            new = nn.lstm_apply_projected(p, st, z)
            return nn.LSTMState(*(jnp.where(hd[:, None], a, n) for a, n in zip(st, new))), new.h
        st, hs = jax.lax.scan(body, nn.LSTMState(h0, c0), (xw, reset, hold))
        return hs, st

    def loss(fn):
        def f(p, xw, h0, c0):
            hs, st = fn(p, xw, h0, c0)
            return jnp.sum(hs * w_out) + jnp.sum(st.h * w_h) + jnp.sum(st.c * w_c)
        return jax.jit(jax.value_and_grad(f, argnums=(0, 1, 2, 3)))

    fast = lambda p, xw, h0, c0: nn.lstm_scan(p, nn.LSTMState(h0, c0), xw, reset, hold)
    (hs_f, st_f), (hs_p, st_p) = jax.jit(fast)(p, xw, h0, c0), jax.jit(plain)(p, xw, h0, c0)
    for a, r in [(hs_f, hs_p), (st_f.h, st_p.h), (st_f.c, st_p.c)]:
        np.testing.assert_allclose(np.asarray(a), np.asarray(r), rtol=1e-5, atol=1e-6)
    (v_f, g_f), (v_p, g_p) = loss(fast)(p, xw, h0, c0), loss(plain)(p, xw, h0, c0)
    assert abs(float(v_f) - float(v_p)) < 1e-4
    np.testing.assert_allclose(np.asarray(g_f[0]["wh"]), np.asarray(g_p[0]["wh"]), rtol=1e-4, atol=1e-5)
    assert float(jnp.abs(g_f[0]["wh"]).max()) > 0
    for a, r in zip(g_f[1:], g_p[1:]):  # xw, h0, c0
        np.testing.assert_allclose(np.asarray(a), np.asarray(r), rtol=1e-4, atol=1e-5)
    # env 0 is reset at step 0: nothing flows back to its initial state
    assert not np.asarray(g_f[2])[0].any() and np.asarray(g_f[2])[1].any()


def test_mlp_and_count():
    p = jax.jit(lambda k: nn.init_from_key(lambda normal: nn.mlp_init(normal, (3, 4, 2)), k))(jax.random.key(2))
    assert nn.count_params(p) == 3 * 4 + 4 + 4 * 2 + 2
    x = np.ones(3, np.float32)
    want = np.tanh(x @ np.asarray(p["l0"]["w"]) + np.asarray(p["l0"]["b"])) @ np.asarray(p["l1"]["w"]) + np.asarray(p["l1"]["b"])
    np.testing.assert_allclose(np.asarray(jax.jit(nn.mlp_apply)(p, jnp.asarray(x))), want, rtol=1e-5)


def test_init_from_key_slices_one_draw_in_order():
    def build(normal):
        return normal((2, 3)), normal((4,))

    a, b = jax.jit(lambda k: nn.init_from_key(build, k))(jax.random.key(5))
    flat = np.asarray(jax.random.normal(jax.random.key(5), (10,)))
    # equal to rounding: the jitted draw fuses the normal's inverse-erf polynomial into other
    # code, which may round one ulp away from the draw alone; a wrong slice is off by O(1)
    np.testing.assert_allclose(np.asarray(a).ravel(), flat[:6], rtol=1e-6, atol=0)
    np.testing.assert_allclose(np.asarray(b), flat[6:], rtol=1e-6, atol=0)
    # different keys vmap to different params
    a2, _ = jax.vmap(lambda k: nn.init_from_key(build, k))(jax.random.split(jax.random.key(0), 2))
    assert not np.allclose(np.asarray(a2[0]), np.asarray(a2[1]))
