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
