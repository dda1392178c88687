"""k-means in JAX: k-means++ seeding, then jitted Lloyd iterations. Deterministic for a key.

The cache keys are the centroids of situation keys collected from rollouts; the agent looks an
embedding up by the nearest centroid (squared Euclidean distance), which is exactly the
assignment step here, so the clusters this module makes are the lookup's Voronoi cells.

Shapes: ``x`` (N, D) float32 points, ``centroids`` (K, D), ``assign`` (N,) int32.
"""

from __future__ import annotations

from functools import partial
from typing import NamedTuple

import jax
import jax.numpy as jnp

# Rows of x per distance block: bounds the (block, K) distance matrix to ~block*K*4 bytes
# (8192 x 1024 -> 32 MB) so N = 1e6 situations still fit in memory.
_BLOCK = 8192


class KMeansResult(NamedTuple):
    centroids: jax.Array  # (K, D) float32
    assign: jax.Array  # (N,) int32, index of each point's nearest centroid
    inertia: jax.Array  # () float32, mean squared distance of a point to its centroid
    iterations: jax.Array  # () int32, Lloyd iterations run
    empty: jax.Array  # () int32, clusters left empty after the last iteration


def _sq_dists(x: jax.Array, c: jax.Array) -> jax.Array:
    """(n, D), (K, D) -> (n, K) squared distances, as |x|^2 - 2 x.c + |c|^2 (one matmul)."""
    d2 = (
        jnp.sum(x * x, axis=1, keepdims=True)
        - 2.0 * x @ c.T
        + jnp.sum(c * c, axis=1)[None, :]
    )
    return jnp.maximum(d2, 0.0)  # the expansion can go slightly negative in float32


def _pad_blocks(x: jax.Array) -> tuple[jax.Array, int]:
    n = x.shape[0]
    block = min(_BLOCK, n)
    n_blocks = -(-n // block)
    pad = n_blocks * block - n
    xp = jnp.pad(x, ((0, pad), (0, 0)))
    return xp.reshape(n_blocks, block, x.shape[1]), n


@jax.jit
def nearest(x: jax.Array, centroids: jax.Array) -> tuple[jax.Array, jax.Array]:
    """Nearest centroid of each point.

    Args:
      x: (N, D) points.
      centroids: (K, D).
    Returns:
      index (N,) int32 and squared distance (N,) float32.
    """
    xb, n = _pad_blocks(x)

    def one(_, xi):
        d2 = _sq_dists(xi, centroids)
        return None, (jnp.argmin(d2, axis=1).astype(jnp.int32), jnp.min(d2, axis=1))

    _, (idx, d2) = jax.lax.scan(one, None, xb)
    return idx.reshape(-1)[:n], d2.reshape(-1)[:n]


@jax.jit
def nearest_points(x: jax.Array, centroids: jax.Array) -> jax.Array:
    """For each centroid, the index (K,) int32 of the point of x (N, D) closest to it: the
    real situation that stands for a prototype when it is described."""
    xb, n = _pad_blocks(x)
    block = xb.shape[1]
    k = centroids.shape[0]

    def one(carry, inp):
        best_d2, best_i = carry
        b, xi = inp
        d2 = _sq_dists(xi, centroids)  # (block, K)
        rows = b * block + jnp.arange(block)
        d2 = jnp.where((rows < n)[:, None], d2, jnp.inf)  # padding rows never win
        i = jnp.argmin(d2, axis=0)
        d = jnp.min(d2, axis=0)
        better = d < best_d2
        return (jnp.where(better, d, best_d2), jnp.where(better, b * block + i, best_i)), None

    init = (jnp.full((k,), jnp.inf), jnp.zeros((k,), jnp.int32))
    (_, best_i), _ = jax.lax.scan(one, init, (jnp.arange(xb.shape[0]), xb))
    return best_i.astype(jnp.int32)


@partial(jax.jit, static_argnames=("k",))
def kmeans_pp_init(key: jax.Array, x: jax.Array, k: int) -> jax.Array:
    """k-means++ seeding (Arthur & Vassilvitskii 2007): each new centre is a point drawn with
    probability proportional to its squared distance to the nearest centre so far.

    Args:
      key: PRNG key.
      x: (N, D) points, N >= k.
      k: number of centres.
    Returns:
      (k, D) initial centres, all rows of x.
    """
    n = x.shape[0]
    k0, key = jax.random.split(key)
    first = jax.random.randint(k0, (), 0, n)
    centres = jnp.zeros((k, x.shape[1]), x.dtype).at[0].set(x[first])
    d2 = jnp.sum((x - x[first]) ** 2, axis=1)

    def body(i, carry):
        centres, d2, key = carry
        key, sub = jax.random.split(key)
        total = jnp.sum(d2)
        # All points already coincide with a centre (fewer distinct points than k): draw
        # uniformly rather than from log(0) = -inf everywhere.
        logits = jnp.where(total > 0, jnp.log(jnp.maximum(d2, 1e-30)), 0.0)
        logits = jnp.where((total > 0) & (d2 <= 0), -jnp.inf, logits)
        j = jax.random.categorical(sub, logits)
        c = x[j]
        centres = centres.at[i].set(c)
        d2 = jnp.minimum(d2, jnp.sum((x - c) ** 2, axis=1))
        return centres, d2, key

    centres, _, _ = jax.lax.fori_loop(1, k, body, (centres, d2, key))
    return centres


@partial(jax.jit, static_argnames=("max_iters",))
def lloyd(
    x: jax.Array, centroids: jax.Array, max_iters: int = 50, tol: float = 1e-6
) -> KMeansResult:
    """Lloyd iterations from ``centroids`` until the relative drop of the inertia is below
    ``tol`` or ``max_iters`` is reached. An empty cluster keeps its previous centroid (it is a
    data point from the seeding, so it stays a plausible situation).

    Args:
      x: (N, D) points.
      centroids: (K, D) start.
    """
    k = centroids.shape[0]

    def step(c):
        idx, d2 = nearest(x, c)
        sums = jax.ops.segment_sum(x, idx, num_segments=k)
        counts = jax.ops.segment_sum(jnp.ones_like(d2), idx, num_segments=k)
        new_c = jnp.where(counts[:, None] > 0, sums / jnp.maximum(counts, 1.0)[:, None], c)
        return new_c, jnp.mean(d2), jnp.sum(counts == 0).astype(jnp.int32)

    def cond(state):
        _, prev, cur, it, _ = state
        rel_drop = (prev - cur) / jnp.maximum(cur, 1e-12)
        # Before the first step both are inf (and inf - inf is nan): always take one step.
        return (it < max_iters) & ((it < 1) | (rel_drop > tol))

    def body(state):
        c, _, cur, it, _ = state
        new_c, inertia, empty = step(c)
        return new_c, cur, inertia, it + 1, empty

    inf = jnp.array(jnp.inf, jnp.float32)
    c, _, _, iters, _ = jax.lax.while_loop(
        cond, body, (centroids, inf, inf, jnp.int32(0), jnp.int32(0))
    )
    idx, d2 = nearest(x, c)
    counts = jax.ops.segment_sum(jnp.ones_like(d2), idx, num_segments=k)
    return KMeansResult(c, idx, jnp.mean(d2), iters, jnp.sum(counts == 0).astype(jnp.int32))


def kmeans(key: jax.Array, x: jax.Array, k: int, max_iters: int = 50, tol: float = 1e-6) -> KMeansResult:
    """k-means++ seeding then Lloyd. Same key and x -> same result.

    Args:
      key: PRNG key.
      x: (N, D) float32 points, N >= k.
      k: number of clusters.
    """
    x = jnp.asarray(x, jnp.float32)
    if x.ndim != 2:
        raise ValueError(f"kmeans: x must be (N, D), got shape {x.shape}")
    if x.shape[0] < k:
        raise ValueError(f"kmeans: {x.shape[0]} points are fewer than k = {k} clusters")
    return lloyd(x, kmeans_pp_init(key, x, k), max_iters=max_iters, tol=tol)
