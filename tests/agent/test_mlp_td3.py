"""The perceived-risk baseline's feed-forward TD3 networks against a NumPy forward pass written
from its code's definition (Linear 256 - ReLU - Linear 256 - ReLU - Linear, tanh on the actor)."""

import jax
import jax.numpy as jnp
import numpy as np

from qsne_jax.agent import mlp_td3
from qsne_jax.train.replay import Batch

O, A, N = 6, 2, 5


def _np_mlp(p, x):
    for i in range(3):
        x = x @ np.asarray(p[f"l{i}"]["w"], np.float64) + np.asarray(p[f"l{i}"]["b"], np.float64)
        if i < 2:
            x = np.maximum(x, 0.0)
    return x


def test_shapes_and_the_forward_pass_by_hand():
    actor, critic = mlp_td3.init(jax.random.PRNGKey(0), O, A)
    assert [actor[f"l{i}"]["w"].shape for i in range(3)] == [(O, 256), (256, 256), (256, A)]
    assert critic["q1"]["l0"]["w"].shape == (O + A, 256) and critic["q1"]["l2"]["w"].shape == (256, 1)
    assert not np.allclose(critic["q1"]["l0"]["w"], critic["q2"]["l0"]["w"])  # twins start apart
    rng = np.random.default_rng(0)
    obs = rng.normal(size=O).astype(np.float32) * 3.0
    act = np.array([0.3, -0.7], np.float32)
    z = _np_mlp(actor, obs.astype(np.float64))
    np.testing.assert_allclose(mlp_td3.actor_preact(actor, jnp.asarray(obs)), z, rtol=1e-4, atol=1e-6)
    np.testing.assert_allclose(mlp_td3.actor_apply(actor, jnp.asarray(obs)), np.tanh(z), rtol=1e-4, atol=1e-6)
    q = _np_mlp(critic["q2"], np.concatenate([obs, act]).astype(np.float64))[0]
    got = mlp_td3.critic_apply(critic["q2"], jnp.asarray(obs), jnp.asarray(act))
    assert got.shape == () and abs(float(got) - q) < 1e-4 * max(1.0, abs(q))


def test_actor_is_bounded_and_history_is_not_read():
    actor, critic = mlp_td3.init(jax.random.PRNGKey(1), O, A)
    # push the output far out: the tanh keeps the action inside the normalised box
    big = jax.tree.map(lambda x: x * 50.0, actor)
    obs = jnp.full(O, 10.0)
    a = mlp_td3.actor_apply(big, obs)
    assert float(jnp.abs(a).max()) <= 1.0 and float(jnp.abs(mlp_td3.actor_preact(big, obs)).max()) > 1.0
    h = jnp.ones((3, O)), jnp.ones((3, A)), jnp.ones(3, bool)
    np.testing.assert_array_equal(mlp_td3.actor_apply(actor, obs, *h), mlp_td3.actor_apply(actor, obs))


def test_batch_functions_pick_s_or_s_prime_and_match_one_sample():
    actor, critic = mlp_td3.init(jax.random.PRNGKey(2), O, A)
    rng = np.random.default_rng(2)
    f = lambda *s: jnp.asarray(rng.normal(size=s), jnp.float32)
    b = Batch(obs=f(N, O), action=f(N, A), reward=f(N), terminated=jnp.zeros(N, bool), next_obs=f(N, O),
              hist_obs=f(N, 1, O), hist_act=f(N, 1, A), hist_mask=jnp.ones((N, 1), bool),
              next_hist_obs=f(N, 1, O), next_hist_act=f(N, 1, A), next_hist_mask=jnp.ones((N, 1), bool))
    for which, x in (("obs", b.obs), ("next", b.next_obs)):
        got = mlp_td3.batch_actor(actor, b, which)
        np.testing.assert_allclose(got[3], mlp_td3.actor_apply(actor, x[3]), rtol=1e-6)
        q = mlp_td3.batch_critic(critic["q1"], b, which, b.action)
        assert q.shape == (N,)
        np.testing.assert_allclose(q[1], mlp_td3.critic_apply(critic["q1"], x[1], b.action[1]), rtol=1e-5)
    # the critic reads the action
    assert not np.allclose(mlp_td3.batch_critic(critic["q1"], b, "obs", b.action),
                           mlp_td3.batch_critic(critic["q1"], b, "obs", -b.action))
