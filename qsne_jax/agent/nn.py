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
import numpy as np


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


def lstm_scan(p: dict, state0: LSTMState, xw: jnp.ndarray, reset: jnp.ndarray, hold: jnp.ndarray
              ) -> tuple[jnp.ndarray, LSTMState]:
    """T steps of B sequences from projected inputs, with a hand-written backward pass.

    Args:
      p: the cell's params (only "wh" is read: its bias is already in ``xw``).
      state0: h, c (B, H) before step 0.
      xw: (T, B, 4H) ``lstm_input_projection`` of each step's input.
      reset: (T, B) bool, the state entering step t is zeroed first (an episode starts).
      hold: (T, B) bool, step t leaves the (reset) state as it was (its output is still computed).
    Returns:
      hs (T, B, H) every step's cell output h, and the state after step T - 1.

    Same values as a ``lax.scan`` of ``lstm_apply_projected``; the gradient (to wh, xw and
    state0) is ``jax.custom_vjp``: the reverse scan carries (dh, dc) and emits each step's gate
    gradient dz, and dL/dwh = sum_t h_{t-1}^T dz_t is one (T B, H)^T (T B, 4H) matmul after it.
    Autodiff of the scan instead did that outer product per step and wrote several buffers per
    step; at the learner's minibatches (T 64, B 4, H 128) the loop is latency-bound, so fewer
    ops per step is what counts (experiments/bench_ab.py times the learner before and after).
    """
    hs, h, c = _lstm_scan(p["wh"], xw, state0.h, state0.c, reset, hold)
    return hs, LSTMState(h, c)


def _lstm_forward(wh, xw, h0, c0, reset, hold):
    keep = 1.0 - reset.astype(xw.dtype)[..., None]
    held = hold.astype(xw.dtype)[..., None]

    def body(carry, xs):
        z_in, k, hd = xs
        hp, cp = k * carry[0], k * carry[1]
        zi, zf, zg, zo = jnp.split(z_in + hp @ wh, 4, axis=-1)
        i, f, g, o = jax.nn.sigmoid(zi), jax.nn.sigmoid(zf), jnp.tanh(zg), jax.nn.sigmoid(zo)
        c = f * cp + i * g
        h = o * jnp.tanh(c)
        # one stacked residual per step: fewer buffers written in the loop
        return (h + hd * (hp - h), c + hd * (cp - c)), (h, jnp.concatenate([hp, cp, i, f, g, o, c], -1))

    (h, c), (hs, res) = jax.lax.scan(body, (h0, c0), (xw, keep, held))
    return hs, h, c, (res, keep, held)


@jax.custom_vjp
def _lstm_scan(wh, xw, h0, c0, reset, hold):
    return _lstm_forward(wh, xw, h0, c0, reset, hold)[:3]


def _lstm_scan_fwd(wh, xw, h0, c0, reset, hold):
    hs, h, c, saved = _lstm_forward(wh, xw, h0, c0, reset, hold)
    return (hs, h, c), (wh, saved, reset, hold)


def _lstm_scan_bwd(saved, grads):
    wh, (res, keep, held), reset, hold = saved
    dhs, dh_last, dc_last = grads
    wh_t = wh.T

    def body(carry, xs):
        dh, dc = carry  # gradient of the state leaving this step
        dy, r, k, hd = xs
        hp, cp, i, f, g, o, c = jnp.split(r, 7, axis=-1)
        dh_new = (1.0 - hd) * dh + dy
        tc = jnp.tanh(c)
        dc_new = (1.0 - hd) * dc + dh_new * o * (1.0 - tc * tc)
        dz = jnp.concatenate([dc_new * g * i * (1.0 - i), dc_new * cp * f * (1.0 - f),
                              dc_new * i * (1.0 - g * g), dh_new * tc * o * (1.0 - o)], -1)
        dhp = dz @ wh_t + hd * dh
        dcp = dc_new * f + hd * dc
        return (k * dhp, k * dcp), dz

    (dh0, dc0), dz = jax.lax.scan(body, (dh_last, dc_last), (dhs, res, keep, held), reverse=True)
    hp = res[..., : wh.shape[0]]
    dwh = jnp.einsum("tbh,tbg->hg", hp, dz)
    no_grad = lambda x: np.zeros(x.shape, jax.dtypes.float0)
    return dwh, dz, dh0, dc0, no_grad(reset), no_grad(hold)


_lstm_scan.defvjp(_lstm_scan_fwd, _lstm_scan_bwd)


def count_params(tree) -> int:
    """Total number of scalars in a pytree of arrays."""
    return int(sum(x.size for x in jax.tree_util.tree_leaves(tree)))
