"""TD3 (Fujimoto et al. 2018) over pytrees, for the learned baselines (jittable; the project's
Adam, no optax).

Actions live in the normalised box [-1, 1]^A (a tanh actor); ``to_command`` maps them onto the
env's command box. One learner step on a replay batch (``update``):

  a'  = clip(mu_targ(s') + clip(N(0, target_noise^2), -noise_clip, noise_clip), -1, 1)
  y   = r + gamma * (1 - terminated) * min(Q1_targ(s', a'), Q2_targ(s', a'))
  critic loss = mean((Q1(s, a) - y)^2) + mean((Q2(s, a) - y)^2)
  every ``policy_delay``-th step (``rounds``): actor loss = -mean(Q1(s, mu(s))), then every target
  theta_targ <- polyak * theta_targ + (1 - polyak) * theta

Time-outs are not terminal (``terminated`` is goal or collision only), as in the official
LSTM-TD3 and Spinning Up code. The networks are given as pure functions of (params, batch):
``actor(params, batch, which) -> (N, A)`` in [-1, 1] for ``which`` "obs" (s) or "next" (s'),
and ``critic(params, batch, which, action) -> (N,)``; a critic params pytree holds both twins as
``{"q1": ..., "q2": ...}`` and ``critic`` takes one twin's params.
"""

from __future__ import annotations

from typing import Any, Callable, NamedTuple

import jax
import jax.numpy as jnp

from qsne_jax.train import optim

PyTree = Any


class TD3Params(NamedTuple):
    actor: PyTree
    critic: PyTree  # {"q1": ..., "q2": ...}
    actor_targ: PyTree
    critic_targ: PyTree


class TD3State(NamedTuple):
    params: TD3Params
    actor_opt: optim.AdamState
    critic_opt: optim.AdamState
    step: jax.Array  # () int32 learner steps taken


class TD3Hyper(NamedTuple):
    gamma: float
    polyak: float
    actor_lr: float
    critic_lr: float
    target_noise: float
    noise_clip: float
    policy_delay: int


def init_state(actor: PyTree, critic: PyTree) -> TD3State:
    """Targets start as copies of the online networks."""
    copy = lambda t: jax.tree.map(jnp.array, t)  # noqa: E731
    return TD3State(TD3Params(actor, critic, copy(actor), copy(critic)), optim.init(actor), optim.init(critic),
                    jnp.zeros((), jnp.int32))


def to_command(a: jax.Array, lo: jax.Array, hi: jax.Array) -> jax.Array:
    """(..., A) in [-1, 1] -> the env's box [lo, hi]."""
    return lo + 0.5 * (jnp.clip(a, -1.0, 1.0) + 1.0) * (hi - lo)


def smoothed_target_action(mu_next: jax.Array, key: jax.Array, target_noise: float, noise_clip: float) -> jax.Array:
    noise = jnp.clip(target_noise * jax.random.normal(key, mu_next.shape), -noise_clip, noise_clip)
    return jnp.clip(mu_next + noise, -1.0, 1.0)


def critic_target(reward: jax.Array, terminated: jax.Array, q1_next: jax.Array, q2_next: jax.Array,
                  gamma: float) -> jax.Array:
    """(N,) the clipped double-Q target y."""
    return reward + gamma * (1.0 - terminated.astype(jnp.float32)) * jnp.minimum(q1_next, q2_next)


def polyak(target: PyTree, online: PyTree, rho: float) -> PyTree:
    return jax.tree.map(lambda t, o: rho * t + (1.0 - rho) * o, target, online)


def update(state: TD3State, batch: Any, key: jax.Array, actor: Callable, critic: Callable, h: TD3Hyper,
           with_actor: bool) -> tuple[TD3State, dict]:
    """One TD3 learner step (module docstring): the critics' step, and with ``with_actor`` (static:
    the trainer makes every ``policy_delay``-th step one, ``rounds``) the actor's step and the
    targets' polyak averaging after it. Returns the new state and scalar metrics (actor_loss NaN
    without the actor step)."""
    p = state.params
    mu_next = actor(p.actor_targ, batch, "next")
    a_next = smoothed_target_action(mu_next, key, h.target_noise, h.noise_clip)
    y = jax.lax.stop_gradient(critic_target(batch.reward, batch.terminated, critic(p.critic_targ["q1"], batch, "next", a_next),
                                            critic(p.critic_targ["q2"], batch, "next", a_next), h.gamma))

    def critic_loss(cp):
        q1 = critic(cp["q1"], batch, "obs", batch.action)
        q2 = critic(cp["q2"], batch, "obs", batch.action)
        return jnp.mean((q1 - y) ** 2) + jnp.mean((q2 - y) ** 2), q1

    (c_loss, q1), c_grad = jax.value_and_grad(critic_loss, has_aux=True)(p.critic)
    critic_p, critic_opt = optim.update(c_grad, state.critic_opt, p.critic, h.critic_lr)
    metrics = dict(critic_loss=c_loss, actor_loss=jnp.float32(jnp.nan), q1_mean=jnp.mean(q1), target_mean=jnp.mean(y))
    if not with_actor:
        return TD3State(TD3Params(p.actor, critic_p, p.actor_targ, p.critic_targ), state.actor_opt, critic_opt,
                        state.step + 1), metrics

    def actor_loss(ap):
        return -jnp.mean(critic(critic_p["q1"], batch, "obs", actor(ap, batch, "obs")))

    metrics["actor_loss"], a_grad = jax.value_and_grad(actor_loss)(p.actor)
    actor_p, actor_opt = optim.update(a_grad, state.actor_opt, p.actor, h.actor_lr)
    new = TD3Params(actor_p, critic_p, polyak(p.actor_targ, actor_p, h.polyak), polyak(p.critic_targ, critic_p, h.polyak))
    return TD3State(new, actor_opt, critic_opt, state.step + 1), metrics


def rounds(state: TD3State, draw: Callable[[jax.Array], Any], key: jax.Array, n_rounds: int, actor: Callable,
           critic: Callable, h: TD3Hyper) -> tuple[TD3State, dict]:
    """``n_rounds`` x ``policy_delay`` learner steps, each on a fresh batch ``draw(key)``; the last
    step of every round also updates the actor and the targets (the delayed policy update).
    Returns the state and the metrics averaged over steps (actor_loss over the actor steps)."""

    def one_round(st, k):
        out = []
        for i, k_i in enumerate(jax.random.split(k, h.policy_delay)):
            k_draw, k_upd = jax.random.split(k_i)
            st, m = update(st, draw(k_draw), k_upd, actor, critic, h, with_actor=i == h.policy_delay - 1)
            out.append(m)
        m = {name: jnp.stack([o[name] for o in out]) for name in out[0]}
        return st, m

    state, m = jax.lax.scan(one_round, state, jax.random.split(key, n_rounds))
    return state, {name: jnp.nanmean(v) for name, v in m.items()}
