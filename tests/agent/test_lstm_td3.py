import jax
import jax.numpy as jnp
import numpy as np

from qsne_jax.agent import lstm_td3, nn


def _hist(rng, h=5, o=4, a=2):
    return jnp.asarray(rng.normal(size=(h, o)), jnp.float32), jnp.asarray(rng.normal(size=(h, a)), jnp.float32)


def test_masked_front_equals_the_unpadded_window():
    # the official code reads a left-aligned window at its true length: masked entries in
    # front must give the same memory as running the LSTM over the real entries alone
    rng = np.random.default_rng(0)
    actor, _ = lstm_td3.init(jax.random.PRNGKey(0), 4, 2)
    ho, ha = _hist(rng)
    mask = jnp.array([False, False, True, True, True])
    got = lstm_td3.memory(actor, ho, ha, mask)
    x = jax.nn.relu(nn.dense_apply(actor["mem_in"], jnp.concatenate([ho[2:], ha[2:]], -1)))
    s = nn.LSTMState(jnp.zeros(128), jnp.zeros(128))
    for t in range(3):
        s = nn.lstm_apply(actor["lstm"], s, x[t])
    np.testing.assert_allclose(got, s.h, rtol=1e-5, atol=1e-6)
    # and whatever sits in the masked entries does not matter
    ho2 = ho.at[:2].set(99.0)
    np.testing.assert_allclose(lstm_td3.memory(actor, ho2, ha, mask), got, rtol=1e-6)
    assert np.all(np.asarray(lstm_td3.memory(actor, ho, ha, jnp.zeros(5, bool))) == 0.0)


def test_shapes_bounds_and_the_critic_reads_the_action():
    rng = np.random.default_rng(1)
    actor, critic = lstm_td3.init(jax.random.PRNGKey(1), 4, 2)
    ho, ha = _hist(rng)
    mask = jnp.ones(5, bool)
    obs = jnp.asarray(rng.normal(size=4), jnp.float32)
    a = lstm_td3.actor_apply(actor, obs * 100.0, ho, ha, mask)
    assert a.shape == (2,) and float(jnp.abs(a).max()) <= 1.0
    q = lstm_td3.critic_apply(critic["q1"], obs, jnp.array([0.5, -0.5]), ho, ha, mask)
    q2 = lstm_td3.critic_apply(critic["q1"], obs, jnp.array([-0.5, 0.5]), ho, ha, mask)
    assert q.shape == () and float(q) != float(q2)
    assert not np.allclose(critic["q1"]["cur"]["l0"]["w"], critic["q2"]["cur"]["l0"]["w"])  # twins differ


def _np_mlp(p, x, hidden_act):
    n = len(p)
    for i in range(n):
        x = x @ np.asarray(p[f"l{i}"]["w"], np.float64) + np.asarray(p[f"l{i}"]["b"], np.float64)
        if i < n - 1:
            x = hidden_act(x)
    return x


def test_critic_and_actor_against_a_numpy_forward():
    """The official architecture written out in numpy (float64): memory = LSTM over
    relu(dense([obs_t, act_t])) of the real entries, gates [i, f, g, o]; current =
    relu(mlp([obs, action])) with ReLU between layers; head = mlp([memory, current]); the
    actor takes tanh of its head, the critic its one output."""
    relu = lambda x: np.maximum(x, 0.0)  # noqa: E731
    sig = lambda x: 1 / (1 + np.exp(-x))  # noqa: E731
    rng = np.random.default_rng(4)
    actor, critics = lstm_td3.init(jax.random.PRNGKey(3), 4, 2)
    ho, ha = _hist(rng)
    mask = np.array([False, True, True, True, True])
    obs, act = rng.normal(size=4), rng.uniform(-1, 1, 2)

    def forward(p, cur_in):
        x = relu(np.concatenate([np.asarray(ho), np.asarray(ha)], -1) @ np.asarray(p["mem_in"]["w"], np.float64)
                 + np.asarray(p["mem_in"]["b"], np.float64))
        wi, wh, b = (np.asarray(p["lstm"][k], np.float64) for k in ("wi", "wh", "b"))
        h = c = np.zeros(128)
        for t in range(5):
            if not mask[t]:
                continue
            i, fg, g, o = np.split(x[t] @ wi + b + h @ wh, 4)
            c = sig(fg) * c + sig(i) * np.tanh(g)
            h = sig(o) * np.tanh(c)
        cur = relu(_np_mlp(p["cur"], cur_in, relu))
        return _np_mlp(p["head"], np.concatenate([h, cur]), relu)

    q = lstm_td3.critic_apply(critics["q1"], jnp.asarray(obs, jnp.float32), jnp.asarray(act, jnp.float32), ho, ha,
                              jnp.asarray(mask))
    np.testing.assert_allclose(float(q), forward(critics["q1"], np.concatenate([obs, act]))[0], rtol=1e-4, atol=1e-5)
    a = lstm_td3.actor_apply(actor, jnp.asarray(obs, jnp.float32), ho, ha, jnp.asarray(mask))
    np.testing.assert_allclose(np.asarray(a), np.tanh(forward(actor, obs)), rtol=1e-4, atol=1e-6)
