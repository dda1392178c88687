"""Adam (Kingma & Ba 2015, Algorithm 1) with global-norm gradient clipping, over pytrees.

  g      <- g * min(1, max_norm / ||g||_2)           (global norm over all leaves; optional)
  m_t     = b1 m_{t-1} + (1 - b1) g
  v_t     = b2 v_{t-1} + (1 - b2) g^2
  m_hat   = m_t / (1 - b1^t),  v_hat = v_t / (1 - b2^t)
  theta_t = theta_{t-1} - lr * m_hat / (sqrt(v_hat) + eps)

Pure functions; the state is a NamedTuple pytree, so it jits, scans and checkpoints as data.
"""

from __future__ import annotations

from typing import Any, NamedTuple

import jax
import jax.numpy as jnp

PyTree = Any


class AdamState(NamedTuple):
    step: jnp.ndarray  # () int32, number of updates applied
    mu: PyTree  # first moment, like params
    nu: PyTree  # second moment, like params


def init(params: PyTree) -> AdamState:
    zeros = jax.tree_util.tree_map(jnp.zeros_like, params)
    return AdamState(jnp.zeros((), jnp.int32), zeros, jax.tree_util.tree_map(jnp.zeros_like, params))


def global_norm(tree: PyTree) -> jnp.ndarray:
    """sqrt of the sum of squares of every element of every leaf."""
    leaves = jax.tree_util.tree_leaves(tree)
    return jnp.sqrt(sum(jnp.sum(jnp.square(x)) for x in leaves))


def clip_by_global_norm(grads: PyTree, max_norm: float) -> tuple[PyTree, jnp.ndarray]:
    """Scale ``grads`` so their global norm is at most ``max_norm``; returns (grads, norm before)."""
    norm = global_norm(grads)
    scale = jnp.minimum(1.0, max_norm / jnp.maximum(norm, 1e-12))
    return jax.tree_util.tree_map(lambda g: g * scale, grads), norm


def linear_schedule(lr: float, step: jnp.ndarray, total_steps: int, final_fraction: float = 0.0) -> jnp.ndarray:
    """lr decayed linearly from ``lr`` at step 0 to ``lr * final_fraction`` at ``total_steps``."""
    frac = jnp.clip(step / max(total_steps, 1), 0.0, 1.0)
    return lr * (1.0 - frac * (1.0 - final_fraction))


def update(
    grads: PyTree,
    state: AdamState,
    params: PyTree,
    lr: float | jnp.ndarray,
    b1: float = 0.9,
    b2: float = 0.999,
    eps: float = 1e-8,
    max_grad_norm: float | None = None,
) -> tuple[PyTree, AdamState]:
    """One Adam step. ``lr`` may be traced (e.g. ``linear_schedule(lr0, state.step, n)``).

    Returns (new_params, new_state); clipping (if ``max_grad_norm``) happens before the moments.
    """
    if max_grad_norm is not None:
        grads, _ = clip_by_global_norm(grads, max_grad_norm)
    step = state.step + 1
    mu = jax.tree_util.tree_map(lambda m, g: b1 * m + (1.0 - b1) * g, state.mu, grads)
    nu = jax.tree_util.tree_map(lambda v, g: b2 * v + (1.0 - b2) * jnp.square(g), state.nu, grads)
    t = step.astype(jnp.float32)
    c1 = 1.0 - b1**t
    c2 = 1.0 - b2**t

    def apply(p, m, v):
        return p - lr * (m / c1) / (jnp.sqrt(v / c2) + eps)

    new_params = jax.tree_util.tree_map(apply, params, mu, nu)
    return new_params, AdamState(step, mu, nu)
