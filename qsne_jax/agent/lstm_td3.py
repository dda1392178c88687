"""LSTM-TD3's actor and critics (Meng et al., IROS 2021; the official code LinghengMeng/LSTM-TD3,
``lstm_td3/lstm_td3_main.py`` at its CLI defaults), as pure ``init``/``apply`` functions.

  memory   history of the last H (observation, previous action) pairs -> dense 128 ReLU ->
           LSTM(128) -> its output after the last real entry
  current  actor: obs -> 128 ReLU -> 128 ReLU; critic: [obs, action] -> 128 ReLU -> 128 ReLU
  head     [memory, current] -> 128 ReLU -> actor: A, tanh (the normalised box [-1, 1]^A,
           ``train/td3.to_command`` maps it onto the env's); critic: 1, linear

Histories are re-encoded from a zero state every step (no carried hidden state). They come
oldest first with masked entries (before the episode's start) at the front (``train/replay``);
a masked entry leaves the LSTM state unchanged, so the output is what the official code's
left-aligned, zero-padded window gives at its true length. Where it differs from the official
code:
  - the critics' memory reads past actions too: the CLI's ``critic_hist_with_past_act`` is True
    but never reaches ``lstm_td3()`` (L942-964), so the official runs used observations only;
    the paper's design and the CLI's intent are followed here;
  - an empty history (an episode's first step) gives a zero memory: the official code clamps
    the length to 1 and reads the LSTM's output on one zero entry.
Shapes: one sample; batch with ``jax.vmap``.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from qsne_jax.agent import nn

HIDDEN = 128


def init_branch(normal: nn.Normal, obs_dim: int, act_dim: int, critic: bool) -> dict:
    cur_in = obs_dim + (act_dim if critic else 0)
    return {
        "mem_in": nn.dense_init(normal, obs_dim + act_dim, HIDDEN, scale=2**0.5),
        "lstm": nn.lstm_init(normal, HIDDEN, HIDDEN),
        "cur": nn.mlp_init(normal, (cur_in, HIDDEN, HIDDEN), out_scale=2**0.5),
        "head": nn.mlp_init(normal, (2 * HIDDEN, HIDDEN, 1 if critic else act_dim), out_scale=1.0 if critic else 0.01),
    }


def init(key: jax.Array, obs_dim: int, act_dim: int) -> tuple[dict, dict]:
    """(actor params, critic params {"q1", "q2"})."""
    ka, k1, k2 = jax.random.split(key, 3)
    actor = nn.init_from_key(lambda n: init_branch(n, obs_dim, act_dim, critic=False), ka)
    q1 = nn.init_from_key(lambda n: init_branch(n, obs_dim, act_dim, critic=True), k1)
    q2 = nn.init_from_key(lambda n: init_branch(n, obs_dim, act_dim, critic=True), k2)
    return actor, {"q1": q1, "q2": q2}


def memory(p: dict, hist_obs: jax.Array, hist_act: jax.Array, mask: jax.Array) -> jax.Array:
    """(H, O), (H, A), (H,) bool -> (128,) the LSTM's output after the last real entry."""
    x = jax.nn.relu(nn.dense_apply(p["mem_in"], jnp.concatenate([hist_obs, hist_act], -1)))
    xw = nn.lstm_input_projection(p["lstm"], x)

    def step(state, inp):
        xw_t, m = inp
        new = nn.lstm_apply_projected(p["lstm"], state, xw_t)
        return jax.tree.map(lambda a, b: jnp.where(m, a, b), new, state), None

    zero = nn.LSTMState(jnp.zeros(HIDDEN), jnp.zeros(HIDDEN))
    state, _ = jax.lax.scan(step, zero, (xw, mask))
    return state.h


def actor_preact(p: dict, obs: jax.Array, hist_obs: jax.Array, hist_act: jax.Array, mask: jax.Array) -> jax.Array:
    """(O,), history -> (A,) the actor's output before its tanh (how saturated it is)."""
    cur = jax.nn.relu(nn.mlp_apply(p["cur"], obs, act=jax.nn.relu))
    h = jnp.concatenate([memory(p, hist_obs, hist_act, mask), cur])
    return nn.mlp_apply(p["head"], h, act=jax.nn.relu)


def actor_apply(p: dict, obs: jax.Array, hist_obs: jax.Array, hist_act: jax.Array, mask: jax.Array) -> jax.Array:
    """(O,), history -> (A,) in [-1, 1]."""
    return jnp.tanh(actor_preact(p, obs, hist_obs, hist_act, mask))


def critic_apply(p: dict, obs: jax.Array, action: jax.Array, hist_obs: jax.Array, hist_act: jax.Array,
                 mask: jax.Array) -> jax.Array:
    """(O,), (A,), history -> () Q."""
    cur = jax.nn.relu(nn.mlp_apply(p["cur"], jnp.concatenate([obs, action]), act=jax.nn.relu))
    h = jnp.concatenate([memory(p, hist_obs, hist_act, mask), cur])
    return nn.mlp_apply(p["head"], h, act=jax.nn.relu)[0]


def batch_actor(p: dict, b, which: str) -> jax.Array:
    """``train/td3``'s actor over a ``train/replay.Batch``: (N, A) at s ("obs") or s' ("next")."""
    if which == "obs":
        return jax.vmap(actor_apply, (None, 0, 0, 0, 0))(p, b.obs, b.hist_obs, b.hist_act, b.hist_mask)
    return jax.vmap(actor_apply, (None, 0, 0, 0, 0))(p, b.next_obs, b.next_hist_obs, b.next_hist_act, b.next_hist_mask)


def batch_critic(p: dict, b, which: str, action: jax.Array) -> jax.Array:
    """``train/td3``'s critic over a batch: (N,) Q at (s, action) or (s', action)."""
    if which == "obs":
        return jax.vmap(critic_apply, (None, 0, 0, 0, 0, 0))(p, b.obs, action, b.hist_obs, b.hist_act, b.hist_mask)
    return jax.vmap(critic_apply, (None, 0, 0, 0, 0, 0))(p, b.next_obs, action, b.next_hist_obs, b.next_hist_act,
                                                        b.next_hist_mask)
