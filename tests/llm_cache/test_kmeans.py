"""k-means in JAX: determinism, recovery of separated clusters, the helpers."""

import jax
import numpy as np
import pytest

from qsne_jax.llm_cache.kmeans import kmeans, nearest, nearest_points


def _blobs(seed=0, k=6, per=50, d=4):
    rng = np.random.default_rng(seed)
    centres = rng.normal(size=(k, d)) * 20.0
    x = np.concatenate([c + rng.normal(size=(per, d)) for c in centres]).astype(np.float32)
    return x, centres, np.repeat(np.arange(k), per)


def test_recovers_separated_clusters_and_is_deterministic():
    x, centres, labels = _blobs()
    r = kmeans(jax.random.key(3), x, 6)
    r2 = kmeans(jax.random.key(3), x, 6)
    np.testing.assert_array_equal(np.asarray(r.centroids), np.asarray(r2.centroids))
    assign = np.asarray(r.assign)
    # Each true blob maps to one cluster, and the mapping is a bijection.
    mapping = {t: set(assign[labels == t]) for t in range(6)}
    assert all(len(v) == 1 for v in mapping.values())
    assert len({next(iter(v)) for v in mapping.values()}) == 6
    assert float(r.inertia) == pytest.approx(4.0, rel=0.25)  # d = 4 unit-variance dims
    assert int(r.empty) == 0
    # A different seed still finds the same partition on data this clear.
    r3 = kmeans(jax.random.key(4), x, 6)
    assert float(r3.inertia) == pytest.approx(float(r.inertia), rel=1e-4)


def test_nearest_and_nearest_points():
    x, _, _ = _blobs(per=20)
    c = x[[3, 50, 101]]
    idx, d2 = nearest(x, c)
    brute = ((x[:, None, :] - c[None]) ** 2).sum(-1)
    np.testing.assert_array_equal(np.asarray(idx), brute.argmin(1))
    np.testing.assert_allclose(np.asarray(d2), brute.min(1), rtol=1e-4, atol=1e-3)
    np.testing.assert_array_equal(np.asarray(nearest_points(x, c)), [3, 50, 101])


def test_more_clusters_than_points_is_an_error():
    with pytest.raises(ValueError, match="fewer than k"):
        kmeans(jax.random.key(0), np.zeros((3, 2), np.float32), 4)


def test_duplicate_points_do_not_give_nan():
    x = np.repeat(np.eye(3, dtype=np.float32), 4, axis=0)  # 3 distinct points, 12 rows
    r = kmeans(jax.random.key(0), x, 5)
    assert np.all(np.isfinite(np.asarray(r.centroids)))
    assert float(r.inertia) == pytest.approx(0.0, abs=1e-6)
