"""TD3's pieces against hand computations, and one update against a by-hand reference."""

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from qsne_jax.train import td3


class B(NamedTuple):
    s: jax.Array
    s2: jax.Array
    action: jax.Array
    reward: jax.Array
    terminated: jax.Array


def test_critic_target_by_hand():
    y = td3.critic_target(jnp.array([1.0, -10.0, 0.5]), jnp.array([False, True, False]),
                          jnp.array([2.0, 5.0, -1.0]), jnp.array([3.0, 4.0, -2.0]), 0.99)
    np.testing.assert_allclose(y, [1.0 + 0.99 * 2.0, -10.0, 0.5 + 0.99 * -2.0], rtol=1e-6)


def test_polyak():
    out = td3.polyak({"w": jnp.array([1.0, 2.0])}, {"w": jnp.array([3.0, -2.0])}, 0.995)
    np.testing.assert_allclose(out["w"], [0.995 * 1 + 0.005 * 3, 0.995 * 2 - 0.005 * 2], rtol=1e-6)


def test_target_smoothing_is_clipped():
    mu = jnp.zeros((20000, 2))
    a = td3.smoothed_target_action(mu, jax.random.PRNGKey(0), 0.2, 0.5)
    assert float(jnp.abs(a).max()) <= 0.5 + 1e-7
    assert abs(float(a.std()) - 0.2) < 0.02  # mostly unclipped: N(0, 0.2^2) inside +-0.5
    assert float(jnp.abs(td3.smoothed_target_action(jnp.full((100, 2), 0.9), jax.random.PRNGKey(1), 0.2, 0.5)).max()) <= 1.0


def test_to_command_maps_the_box():
    lo, hi = jnp.array([0.0, -1.0]), jnp.array([2.0, 1.0])
    np.testing.assert_allclose(td3.to_command(jnp.array([[-1.0, -1.0], [0.0, 0.5], [1.0, 1.0]]), lo, hi),
                               [[0.0, -1.0], [1.0, 0.5], [2.0, 1.0]])


# linear nets so the reference can be written out: actor mu(s) = tanh(w_a s), critic Q = w_q . [s, a]
def actor(p, b, which):
    return jnp.tanh((b.s if which == "obs" else b.s2) @ p["w"])


def critic(p, b, which, a):
    return jnp.concatenate([b.s if which == "obs" else b.s2, a], -1) @ p["w"]


def test_update_matches_a_hand_reference_and_delays_the_actor():
    rng = np.random.default_rng(0)
    batch = B(jnp.asarray(rng.normal(size=(8, 3)), jnp.float32), jnp.asarray(rng.normal(size=(8, 3)), jnp.float32),
              jnp.asarray(rng.uniform(-1, 1, (8, 2)), jnp.float32), jnp.asarray(rng.normal(size=8), jnp.float32),
              jnp.asarray(rng.uniform(size=8) < 0.3))
    a0 = {"w": jnp.asarray(rng.normal(size=(3, 2)), jnp.float32)}
    c0 = {"q1": {"w": jnp.asarray(rng.normal(size=5), jnp.float32)}, "q2": {"w": jnp.asarray(rng.normal(size=5), jnp.float32)}}
    h = td3.TD3Hyper(gamma=0.99, polyak=0.995, actor_lr=1e-3, critic_lr=1e-3, target_noise=0.2, noise_clip=0.5,
                     policy_delay=2)
    st = td3.init_state(a0, c0)
    key = jax.random.PRNGKey(3)
    st1, m1 = td3.update(st, batch, key, actor, critic, h, with_actor=False)
    # step 1 of a delay of 2: critics move, the actor and every target do not
    np.testing.assert_array_equal(st1.params.actor["w"], a0["w"])
    np.testing.assert_array_equal(st1.params.critic_targ["q1"]["w"], c0["q1"]["w"])
    assert np.isnan(float(m1["actor_loss"]))
    # the critic step by hand: y from the targets (= initial nets), gradient of the MSE, one Adam step
    a2 = td3.smoothed_target_action(actor(a0, batch, "next"), key, 0.2, 0.5)
    y = td3.critic_target(batch.reward, batch.terminated, critic(c0["q1"], batch, "next", a2), critic(c0["q2"], batch, "next", a2), 0.99)
    x = jnp.concatenate([batch.s, batch.action], -1)
    for q in ("q1", "q2"):
        g = 2.0 * ((x @ c0[q]["w"] - y)[:, None] * x).mean(0)
        want = c0[q]["w"] - 1e-3 * g / (jnp.abs(g) + 1e-8)  # Adam's first step: lr * sign(g)
        np.testing.assert_allclose(st1.params.critic[q]["w"], want, rtol=1e-4, atol=1e-6)
    # step 2: the actor moves along -dQ1/da and the targets take 0.5 % of the new nets
    st2, m2 = td3.update(st1, batch, key, actor, critic, h, with_actor=True)
    assert np.isfinite(float(m2["actor_loss"]))
    # the actor step by hand: loss -mean Q1(s, tanh(s W)) under the critic just stepped, so
    # dL/dW = -mean_i s_i^T (w_q1[3:] * (1 - tanh^2(s_i W))), and Adam's first step is lr * sign
    s_np, w_a = np.asarray(batch.s, np.float64), np.asarray(a0["w"], np.float64)
    wq = np.asarray(st2.params.critic["q1"]["w"], np.float64)[3:]
    g_a = -(s_np[:, :, None] * (wq * (1 - np.tanh(s_np @ w_a) ** 2))[:, None, :]).mean(0)
    np.testing.assert_allclose(st2.params.actor["w"], w_a - 1e-3 * np.sign(g_a), rtol=1e-5, atol=1e-7)
    # and it raises Q1 of the actor's own action on the batch (a sign error in the loss would lower it)
    q1 = lambda a: float(critic(st2.params.critic["q1"], batch, "obs", actor(a, batch, "obs")).mean())  # noqa: E731
    assert q1(st2.params.actor) > q1(a0)
    np.testing.assert_allclose(st2.params.critic_targ["q1"]["w"],
                               0.995 * c0["q1"]["w"] + 0.005 * st2.params.critic["q1"]["w"], rtol=1e-6)
    np.testing.assert_allclose(st2.params.actor_targ["w"], 0.995 * a0["w"] + 0.005 * st2.params.actor["w"], rtol=1e-6)
    assert int(st2.step) == 2 and int(st2.actor_opt.step) == 1 and int(st2.critic_opt.step) == 2


def test_rounds_delay_the_actor_to_every_second_step():
    rng = np.random.default_rng(1)
    batch = B(*(jnp.asarray(rng.normal(size=(8, 3)), jnp.float32) for _ in range(2)),
              jnp.asarray(rng.uniform(-1, 1, (8, 2)), jnp.float32), jnp.asarray(rng.normal(size=8), jnp.float32),
              jnp.zeros(8, bool))
    h = td3.TD3Hyper(0.99, 0.995, 1e-3, 1e-3, 0.2, 0.5, policy_delay=2)
    st = td3.init_state({"w": jnp.ones((3, 2))}, {"q1": {"w": jnp.ones(5)}, "q2": {"w": -jnp.ones(5)}})
    st, m = td3.rounds(st, lambda k: batch, jax.random.PRNGKey(0), 3, actor, critic, h)
    assert int(st.step) == 6 and int(st.critic_opt.step) == 6 and int(st.actor_opt.step) == 3
    assert all(np.isfinite(float(v)) for v in m.values())
