"""The perceived-risk baseline's TD3 networks (its code's ``td3.py``): feed-forward, two hidden
layers of 256 ReLU; actor obs -> A (tanh, the normalised box), twin critics [obs, action] -> 1.
Pure ``init``/``apply`` functions with the signatures of ``agent/lstm_td3.py`` (the history
arguments are accepted and not read), so ``train/td3_loop.py`` drives either.
Shapes: one sample; batch with ``jax.vmap``.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from qsne_jax.agent import nn

HIDDEN = 256


def init(key: jax.Array, obs_dim: int, act_dim: int) -> tuple[dict, dict]:
    """(actor params, critic params {"q1", "q2"})."""
    ka, k1, k2 = jax.random.split(key, 3)
    actor = nn.init_from_key(lambda n: nn.mlp_init(n, (obs_dim, HIDDEN, HIDDEN, act_dim), out_scale=0.01), ka)
    q = [nn.init_from_key(lambda n: nn.mlp_init(n, (obs_dim + act_dim, HIDDEN, HIDDEN, 1)), k) for k in (k1, k2)]
    return actor, {"q1": q[0], "q2": q[1]}


def actor_preact(p: dict, obs: jax.Array, hist_obs=None, hist_act=None, mask=None) -> jax.Array:
    """(O,) -> (A,) the actor's output before its tanh."""
    return nn.mlp_apply(p, obs, act=jax.nn.relu)


def actor_apply(p: dict, obs: jax.Array, hist_obs=None, hist_act=None, mask=None) -> jax.Array:
    """(O,) -> (A,) in [-1, 1]."""
    return jnp.tanh(actor_preact(p, obs))


def critic_apply(p: dict, obs: jax.Array, action: jax.Array, hist_obs=None, hist_act=None, mask=None) -> jax.Array:
    """(O,), (A,) -> () Q."""
    return nn.mlp_apply(p, jnp.concatenate([obs, action]), act=jax.nn.relu)[0]


def batch_actor(p: dict, b, which: str) -> jax.Array:
    """``train/td3``'s actor over a ``train/replay.Batch``: (N, A) at s ("obs") or s' ("next")."""
    return jax.vmap(actor_apply, (None, 0))(p, b.obs if which == "obs" else b.next_obs)


def batch_critic(p: dict, b, which: str, action: jax.Array) -> jax.Array:
    """(N,) Q at (s, action) or (s', action)."""
    return jax.vmap(critic_apply, (None, 0, 0))(p, b.obs if which == "obs" else b.next_obs, action)
