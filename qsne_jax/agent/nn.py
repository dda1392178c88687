"""Small neural-network building blocks as pure functions over dicts of arrays.

Every layer is a pair ``*_init(key, ...) -> params`` and ``*_apply(params, x) -> y``; params
are plain dicts so the whole agent is one pytree the optimizer walks.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp


def orthogonal(key: jax.Array, shape: tuple[int, int], scale: float = 1.0) -> jnp.ndarray:
    """(fan_in, fan_out) orthogonal matrix times ``scale`` (Saxe et al.; the PPO default)."""
    n_in, n_out = shape
    a = jax.random.normal(key, (max(n_in, n_out), min(n_in, n_out)), jnp.float32)
    q, r = jnp.linalg.qr(a)
    q = q * jnp.sign(jnp.diagonal(r))[None, :]  # unique, uniformly distributed
    if n_in < n_out:
        q = q.T
    return scale * q[:n_in, :n_out]


def dense_init(key: jax.Array, n_in: int, n_out: int, scale: float = 1.0, bias: float | jnp.ndarray = 0.0) -> dict:
    """{"w": (n_in, n_out) orthogonal * scale, "b": (n_out,) = bias}."""
    return {
        "w": orthogonal(key, (n_in, n_out), scale),
        "b": jnp.broadcast_to(jnp.asarray(bias, jnp.float32), (n_out,)).astype(jnp.float32),
    }


def dense_apply(p: dict, x: jnp.ndarray) -> jnp.ndarray:
    """(..., n_in) -> (..., n_out)."""
    return x @ p["w"] + p["b"]


def mlp_init(key: jax.Array, sizes: tuple[int, ...], scale: float = 2**0.5, out_scale: float = 1.0) -> dict:
    """Dense layers sizes[0] -> sizes[1] -> ... ; hidden layers orthogonal * sqrt(2), last * out_scale."""
    keys = jax.random.split(key, len(sizes) - 1)
    layers = {}
    for i, (a, b) in enumerate(zip(sizes[:-1], sizes[1:])):
        s = out_scale if i == len(sizes) - 2 else scale
        layers[f"l{i}"] = dense_init(keys[i], a, b, s)
    return layers


def mlp_apply(p: dict, x: jnp.ndarray, act=jnp.tanh, final_act=None) -> jnp.ndarray:
    """Apply an ``mlp_init`` stack: ``act`` between layers, ``final_act`` (or none) at the end."""
    n = len(p)
    for i in range(n):
        x = dense_apply(p[f"l{i}"], x)
        if i < n - 1:
            x = act(x)
        elif final_act is not None:
            x = final_act(x)
    return x


class LSTMState(NamedTuple):
    """h, c: (..., H)."""

    h: jnp.ndarray
    c: jnp.ndarray


def lstm_init(key: jax.Array, n_in: int, hidden: int, forget_bias: float = 1.0) -> dict:
    """LSTM cell: gates [i, f, g, o] stacked on the last axis of (n_in, 4H) and (H, 4H).

    Orthogonal per-gate blocks; forget-gate bias 1 so early memory is kept (Jozefowicz 2015).
    """
    k_i, k_h = jax.random.split(key)
    wi = jnp.concatenate([orthogonal(k, (n_in, hidden)) for k in jax.random.split(k_i, 4)], axis=1)
    wh = jnp.concatenate([orthogonal(k, (hidden, hidden)) for k in jax.random.split(k_h, 4)], axis=1)
    b = jnp.zeros((4 * hidden,), jnp.float32).at[hidden : 2 * hidden].set(forget_bias)
    return {"wi": wi, "wh": wh, "b": b}


def lstm_apply(p: dict, state: LSTMState, x: jnp.ndarray) -> LSTMState:
    """One step. x: (..., n_in); state h, c: (..., H) -> new state (h is the output)."""
    z = x @ p["wi"] + state.h @ p["wh"] + p["b"]
    i, f, g, o = jnp.split(z, 4, axis=-1)
    c = jax.nn.sigmoid(f) * state.c + jax.nn.sigmoid(i) * jnp.tanh(g)
    h = jax.nn.sigmoid(o) * jnp.tanh(c)
    return LSTMState(h, c)


def count_params(tree) -> int:
    """Total number of scalars in a pytree of arrays."""
    return int(sum(x.size for x in jax.tree_util.tree_leaves(tree)))
