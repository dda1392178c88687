"""Small neural-network building blocks as pure functions over dicts of arrays.

Every layer is a pair ``*_init(normal, ...) -> params`` and ``*_apply(params, x) -> y``; params
are plain dicts so the whole agent is one pytree the optimizer walks. ``normal`` is a source of
standard-normal draws (``init_from_key`` turns a PRNG key into one); see there for why.
"""

from __future__ import annotations

import math
from typing import Any, Callable, NamedTuple

import jax
import jax.numpy as jnp


Normal = Callable[[tuple[int, ...]], jnp.ndarray]
"""An init-time source of standard-normal draws: ``normal(shape) -> (shape) float32``."""


def init_from_key(build: Callable[[Normal], Any], key: jax.Array) -> Any:
    """Run ``build(normal)`` with every normal draw sliced from ONE ``jax.random.normal`` call.

    Why: XLA compiles each threefry call separately; the agent's ~25 draws took 8-12 s to
    compile on 2 cores, one draw of the total size takes ~0.4 s. The shapes are found by a
    first, shape-only pass (``jax.eval_shape``); ``build`` must draw the same shapes each time.
    """
    shapes: list[tuple[int, ...]] = []

    def record(shape):
        shapes.append(tuple(shape))
        return jnp.zeros(shape, jnp.float32)

    jax.eval_shape(lambda: build(record))
    sizes = [math.prod(sh) for sh in shapes]
    flat = jax.random.normal(key, (max(sum(sizes), 1),), jnp.float32)
    it = iter(range(len(shapes)))
    offsets = [0]
    for n in sizes:
        offsets.append(offsets[-1] + n)

    def take(shape):
        i = next(it)
        if tuple(shape) != shapes[i]:
            raise RuntimeError(f"init drew {shape} where the shape pass drew {shapes[i]}")
        return flat[offsets[i] : offsets[i + 1]].reshape(shape)

    return build(take)


def orthogonal(normal: Normal, shape: tuple[int, int], scale: float = 1.0) -> jnp.ndarray:
    """(fan_in, fan_out) orthogonal matrix times ``scale`` (Saxe et al.; the PPO default).

    Haar-distributed: Q of the QR of a Gaussian matrix, signs fixed so diag(R) > 0.
    """
    n_in, n_out = shape
    a = normal((max(n_in, n_out), min(n_in, n_out)))
    q, r = jnp.linalg.qr(a)
    q = q * jnp.sign(jnp.diagonal(r))[None, :]
    if n_in < n_out:
        q = q.T
    return scale * q


def dense_init(normal: Normal, n_in: int, n_out: int, scale: float = 1.0, bias: float | jnp.ndarray = 0.0) -> dict:
    """{"w": (n_in, n_out) orthogonal * scale, "b": (n_out,) = bias}."""
    return {
        "w": orthogonal(normal, (n_in, n_out), scale),
        "b": jnp.broadcast_to(jnp.asarray(bias, jnp.float32), (n_out,)).astype(jnp.float32),
    }


def dense_apply(p: dict, x: jnp.ndarray) -> jnp.ndarray:
    """(..., n_in) -> (..., n_out)."""
    return x @ p["w"] + p["b"]


def mlp_init(normal: Normal, sizes: tuple[int, ...], scale: float = 2**0.5, out_scale: float = 1.0) -> dict:
    """Dense layers sizes[0] -> sizes[1] -> ... ; hidden layers orthogonal * sqrt(2), last * out_scale."""
    layers = {}
    for i, (a, b) in enumerate(zip(sizes[:-1], sizes[1:])):
        s = out_scale if i == len(sizes) - 2 else scale
        layers[f"l{i}"] = dense_init(normal, a, b, s)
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


def lstm_init(normal: Normal, n_in: int, hidden: int, forget_bias: float = 1.0) -> dict:
    """LSTM cell: gates [i, f, g, o] stacked on the last axis of (n_in, 4H) and (H, 4H).

    Orthogonal per-gate blocks; forget-gate bias 1 so early memory is kept (Jozefowicz 2015).
    """
    wi = jnp.concatenate([orthogonal(normal, (n_in, hidden)) for _ in range(4)], axis=1)
    wh = jnp.concatenate([orthogonal(normal, (hidden, hidden)) for _ in range(4)], axis=1)
    b = jnp.zeros((4 * hidden,), jnp.float32).at[hidden : 2 * hidden].set(forget_bias)
    return {"wi": wi, "wh": wh, "b": b}


def lstm_apply(p: dict, state: LSTMState, x: jnp.ndarray) -> LSTMState:
    """One step. x: (..., n_in); state h, c: (..., H) -> new state (h is the output)."""
    return lstm_apply_projected(p, state, lstm_input_projection(p, x))


def lstm_input_projection(p: dict, x: jnp.ndarray) -> jnp.ndarray:
    """x (..., n_in) -> x W_i + b (..., 4H): the part of the gates that does not depend on the
    state, so a replay over known inputs computes it for all steps in one matmul."""
    return x @ p["wi"] + p["b"]


def lstm_apply_projected(p: dict, state: LSTMState, xw: jnp.ndarray) -> LSTMState:
    """One step from the projected input ``xw`` (..., 4H) (``lstm_input_projection``)."""
    z = xw + state.h @ p["wh"]
    i, f, g, o = jnp.split(z, 4, axis=-1)
    c = jax.nn.sigmoid(f) * state.c + jax.nn.sigmoid(i) * jnp.tanh(g)
    h = jax.nn.sigmoid(o) * jnp.tanh(c)
    return LSTMState(h, c)


def count_params(tree) -> int:
    """Total number of scalars in a pytree of arrays."""
    return int(sum(x.size for x in jax.tree_util.tree_leaves(tree)))
