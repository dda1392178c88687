"""Degradation statistics against the paper's operator, and its edge cases."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from qsne_jax.config import DegradeConfig
from qsne_jax.sim.degrade import NULL_RANGE_M, degrade

N = 200_000


def _run(cfg, clean_m=15.0, seed=0):
    clean = jnp.full((N,), clean_m, jnp.float32)
    r, v = jax.jit(lambda k: degrade(k, clean, cfg, 30.0))(jax.random.PRNGKey(seed))
    return np.asarray(r), np.asarray(v)


def test_both_statistics():
    r, v = _run(DegradeConfig())
    assert abs((~v).mean() - 0.5) < 0.01  # p_drop
    assert np.all(r[~v] == NULL_RANGE_M)
    err = r[v] - 15.0
    noisy = err != 0
    assert abs(noisy.mean() - 0.5) < 0.01  # p_noise among surviving rays
    assert abs(err[noisy].std() - 2.0) < 0.03  # sigma, far from the clip bounds
    assert abs(err[noisy].mean()) < 0.03


@pytest.mark.parametrize("condition,drop,noise", [("clean", 0, 0), ("noise", 0, 0.5), ("flicker", 0.5, 0)])
def test_conditions(condition, drop, noise):
    r, v = _run(DegradeConfig(condition=condition))
    assert abs((~v).mean() - drop) < 0.01
    assert abs((r[v] != 15.0).mean() - noise) < 0.01


def test_ranges_clipped_and_no_nan_with_all_dropped():
    cfg = dataclasses.replace(DegradeConfig(), p_drop=1.0)
    r, v = _run(cfg)
    assert not v.any() and np.all(r == NULL_RANGE_M) and np.isfinite(r).all()
    # near 0 and near r_max, noise must not leave [0, r_max]
    for clean_m in (0.2, 29.9):
        r, v = _run(DegradeConfig(), clean_m=clean_m, seed=1)
        assert r[v].min() >= 0.0 and r[v].max() <= 30.0


def test_independent_per_ray_and_per_key():
    _, v1 = _run(DegradeConfig(), seed=0)
    _, v2 = _run(DegradeConfig(), seed=1)
    # two steps' masks are independent: agreement ~ 0.5
    assert abs((v1 == v2).mean() - 0.5) < 0.01
    # neighbouring rays are independent too
    assert abs((v1[1:] == v1[:-1]).mean() - 0.5) < 0.01
