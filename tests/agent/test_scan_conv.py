"""Scan conv encoder: circular equivariance, wrap-around, null rays, against numpy, shapes."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from qsne_jax.agent import nn, scan_conv
from qsne_jax.config import replace
from qsne_jax.sim.degrade import NULL_RANGE_M
from conftest import paper_config

F = 16  # small head keeps the compiles short; the trunk is the same at any F
CFG = replace(paper_config(), agent={"scan_features": "conv", "scan_features_dim": F})

init = jax.jit(lambda key: nn.init_from_key(lambda normal: scan_conv.init(normal, CFG), key))
apply = jax.jit(scan_conv.apply)
trunk = jax.jit(scan_conv.trunk)


@pytest.fixture(scope="module")
def params():
    return init(jax.random.key(0))


def degraded_scan(seed, n=None):
    """(720,) or (n, 720): ranges in [0, 30] m with half of the valid ones noisy, half null."""
    rng = np.random.default_rng(seed)
    shape = (720,) if n is None else (n, 720)
    r = rng.uniform(0.3, 12.0, shape)
    r = np.clip(r + np.where(rng.uniform(size=shape) < 0.5, rng.normal(0, 2.0, shape), 0.0), 0, 30)
    r[rng.uniform(size=shape) < 0.5] = NULL_RANGE_M
    return jnp.asarray(r, jnp.float32)


def test_shapes_parameter_count_and_flops():
    cfg64 = replace(paper_config(), agent={"scan_features": "conv"})
    p = jax.eval_shape(lambda k: nn.init_from_key(lambda n: scan_conv.init(n, cfg64), k), jax.random.key(0))
    assert nn.count_params(p) == (2 * 8 * 16 + 16) + (16 * 4 * 32 + 32) + (45 * 32 * 64 + 64) == 94_576
    out = jax.eval_shape(scan_conv.apply, p, jnp.zeros(720, jnp.float32))
    assert out.shape == (64,) and out.dtype == jnp.float32
    assert scan_conv.forward_flops(64) == 460_800 < 1_000_000
    assert scan_conv.feature_dim(cfg64) == 64 and scan_conv.feature_dim(paper_config()) == 0
    assert jax.eval_shape(scan_conv.trunk, p, jnp.zeros(720)).shape == (45, 32)


def test_conv_layers_against_numpy_with_modular_indices(params):
    x = np.asarray(scan_conv.ray_channels(degraded_scan(1)))  # (720, 2)
    for name, (kernel, stride, _), n_in in (("conv1", scan_conv.CONV_LAYERS[0], 720),
                                              ("conv2", scan_conv.CONV_LAYERS[1], 180)):
        w = np.asarray(params[name]["w"])
        b = np.asarray(params[name]["b"])
        c_in = x.shape[1]
        start = -((kernel - stride) // 2)
        want = np.stack([
            sum(x[(stride * j + start + t) % n_in] @ w[t * c_in : (t + 1) * c_in] for t in range(kernel)) + b
            for j in range(n_in // stride)
        ])
        got = np.asarray(jax.jit(scan_conv.circular_conv, static_argnums=(2, 3))(params[name], jnp.asarray(x), kernel, stride))
        np.testing.assert_allclose(got, want, atol=1e-5)
        x = np.maximum(want, 0.0)
    np.testing.assert_allclose(np.asarray(trunk(params, degraded_scan(1))), x, atol=1e-5)


def test_rolling_the_scan_by_the_total_stride_rolls_the_trunk(params):
    assert scan_conv.TOTAL_STRIDE == 16
    scan = degraded_scan(2)
    base = np.asarray(trunk(params, scan))
    for m in (1, 7, -3):
        got = np.asarray(trunk(params, jnp.roll(scan, 16 * m)))
        np.testing.assert_allclose(got, np.roll(base, m, axis=0), atol=1e-6)
    # and not a symmetry the trunk has for free: a roll by 8 rays is not a roll of the map
    half = np.asarray(trunk(params, jnp.roll(scan, 8)))
    assert not any(np.allclose(half, np.roll(base, m, axis=0), atol=1e-3) for m in range(45))


def test_obstacle_straddling_ray_0_is_the_same_obstacle_moved_to_the_middle(params):
    background = np.full(720, 20.0, np.float32)
    straddle = background.copy()
    straddle[np.arange(-8, 8) % 720] = 1.0  # rays 712..719 and 0..7: 8 deg centred ahead
    shift = 22 * 16  # 352 rays: the obstacle is then rays 344..359, by the rear
    middle = np.roll(straddle, shift)
    assert np.all(middle[344:360] == 1.0) and middle[0] == 20.0 and middle[719] == 20.0
    t_straddle = np.asarray(trunk(params, jnp.asarray(straddle)))
    t_middle = np.asarray(trunk(params, jnp.asarray(middle)))
    t_bg = np.asarray(trunk(params, jnp.asarray(background)))
    np.testing.assert_allclose(t_middle, np.roll(t_straddle, 22, axis=0), atol=1e-6)
    # the straddling obstacle is seen on both sides of the seam and only there: position k sees
    # rays 16k - 2 .. 16k + 17, so positions 0 (rays -2..17) and 44 (702..721)
    changed = np.any(np.abs(t_straddle - t_bg) > 1e-6, axis=1)
    assert list(np.flatnonzero(changed)) == [0, 44]
    assert not np.allclose(np.asarray(apply(params, jnp.asarray(straddle))), np.asarray(apply(params, jnp.asarray(background))))


def test_null_rays_enter_only_through_the_mask_channel(params):
    scan = degraded_scan(3)
    null = np.asarray(scan) < 0
    ch = np.asarray(scan_conv.ray_channels(scan))
    assert np.all(ch[null] == 0.0)  # near and mask both exactly 0
    assert np.all(ch[~null, 1] == 1.0)
    r = np.asarray(scan)[~null]
    np.testing.assert_allclose(ch[~null, 0], 1.0 - np.minimum(r, 8.0) / 8.0, atol=1e-6)

    all_null = jnp.full(720, NULL_RANGE_M, jnp.float32)
    all_far = jnp.full(720, 30.0, jnp.float32)
    ch_null, ch_far = np.asarray(scan_conv.ray_channels(all_null)), np.asarray(scan_conv.ray_channels(all_far))
    np.testing.assert_array_equal(ch_null[:, 0], ch_far[:, 0])  # the range channel agrees...
    assert np.all(ch_null[:, 1] == 0.0) and np.all(ch_far[:, 1] == 1.0)  # ...the mask does not
    assert np.max(np.abs(np.asarray(apply(params, all_null)) - np.asarray(apply(params, all_far)))) > 1e-3

    # any negative sentinel gives the same output, bit for bit
    want = np.asarray(apply(params, scan))
    for sentinel in (-0.5, -7.0, -1e6, -np.inf):
        other = jnp.where(scan < 0, sentinel, scan)
        np.testing.assert_array_equal(np.asarray(apply(params, other)), want)

    # and no gradient flows back into a null ray's value
    g = np.asarray(jax.jit(jax.grad(lambda s: jnp.sum(scan_conv.apply(params, s))))(scan))
    assert np.all(g[null] == 0.0) and np.all(np.isfinite(g))
    near_valid = ~null & (np.asarray(scan) < 8.0)
    assert np.mean(g[near_valid] != 0.0) > 0.5  # valid near rays do drive the features


def test_finite_outputs_and_gradients_under_vmap_and_scan(params):
    scans = jnp.stack([
        jnp.full(720, NULL_RANGE_M), jnp.zeros(720), jnp.full(720, 30.0), jnp.full(720, 8.0),
        degraded_scan(4), degraded_scan(5),
    ]).astype(jnp.float32)  # (6, 720)
    batched = jax.jit(jax.vmap(scan_conv.apply, in_axes=(None, 0)))(params, scans)
    assert batched.shape == (6, F)
    assert np.all(np.isfinite(np.asarray(batched))) and np.all(np.abs(np.asarray(batched)) <= 1.0)
    one = np.stack([np.asarray(apply(params, s)) for s in scans])
    np.testing.assert_allclose(np.asarray(batched), one, atol=1e-6)

    # inside lax.scan over time (T=3) of a vmapped batch (B=2), as the learner's replay runs it
    seq = scans.reshape(3, 2, 720)

    def loss(p):
        def step(acc, s):
            f = jax.vmap(scan_conv.apply, in_axes=(None, 0))(p, s)
            return acc + jnp.sum(f**2), f
        total, fs = jax.lax.scan(step, 0.0, seq)
        return total, fs

    (total, fs), grads = jax.jit(jax.value_and_grad(loss, has_aux=True))(params)
    np.testing.assert_allclose(np.asarray(fs).reshape(6, F), np.asarray(batched), atol=1e-6)
    leaves = jax.tree_util.tree_leaves(grads)
    assert all(np.all(np.isfinite(np.asarray(g))) for g in leaves)
    assert all(np.any(np.asarray(g) != 0.0) for g in leaves)  # every layer learns
