"""The scan corrector: its loss by hand, bearing equivariance (the scan wraps), save/load, and
the mapping plumbing (an identity corrector on an undegraded stream gives the clean stream)."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from qsne_jax.agent import nn, scan_corrector as sc
from qsne_jax.errors import QsneError


def _history(rng, n):
    """(n, HISTORY, 720) degraded scans: null (-1) or no point (+inf) on some rays."""
    clean = rng.uniform(0.3, 20, (n, 1, 720))
    h = np.repeat(clean, sc.HISTORY, axis=1) + rng.normal(0, 2, (n, sc.HISTORY, 720)) * (rng.uniform(size=(n, sc.HISTORY, 720)) < 0.3)
    h = np.where(rng.uniform(size=h.shape) < 0.5, -1.0, h)
    h[:, 1:][rng.uniform(size=h[:, 1:].shape) < 0.1] = np.inf
    return h.astype(np.float32), clean[:, 0].astype(np.float32)


def test_untrained_corrector_is_the_fused_scan_and_the_loss_by_hand():
    """The last layer starts at 0: the output is the fused scan (no reading -> RANGE_M); with a
    constant correction c every ray is clip(base + c), and the loss is its mean L1 / RANGE_M."""
    from qsne_jax.agent import scan_fusion

    rng = np.random.default_rng(0)
    hist, clean = _history(rng, 3)
    clean = clean * 1.5  # some clean ranges beyond RANGE_M
    params = sc.init(jax.random.PRNGKey(0))
    f = np.asarray(jax.vmap(lambda h: scan_fusion.robust_median(h[: sc.FUSED_SCANS]))(jnp.asarray(hist)))
    base = np.where(f >= 0, np.minimum(f, sc.RANGE_M), sc.RANGE_M)
    np.testing.assert_array_equal(np.asarray(jax.vmap(sc.apply, in_axes=(None, 0))(params, jnp.asarray(hist))), base)
    params["out"]["b"] = jnp.array([-0.75])
    pred = np.clip(base - 0.75, 0, sc.RANGE_M)
    want = np.mean(np.abs(pred - np.minimum(clean, sc.RANGE_M))) / sc.RANGE_M
    got = float(sc.loss(params, jnp.asarray(hist), jnp.asarray(clean)))
    assert got == pytest.approx(want, rel=1e-5)


def test_channels_are_each_scan_and_the_fused_one():
    """Ray i's channels: each scan's range / RANGE_M (0 where null or no point) and valid flag,
    this scan first, then the robust median of the newest FUSED_SCANS (scan_fusion)."""
    from qsne_jax.agent import scan_fusion

    hist, _ = _history(np.random.default_rng(4), 1)
    x = np.asarray(sc.ray_channels(jnp.asarray(hist[0]), sc.fused(jnp.asarray(hist[0]))))
    assert x.shape == (720, sc.NUM_CHANNELS_IN)
    for k in range(sc.HISTORY):
        ok = (hist[0, k] >= 0) & np.isfinite(hist[0, k])
        np.testing.assert_array_equal(x[:, 2 * k + 1], ok.astype(np.float32))
        np.testing.assert_allclose(x[:, 2 * k], np.where(ok, np.minimum(hist[0, k], sc.RANGE_M) / sc.RANGE_M, 0.0), rtol=1e-6)
    f = np.asarray(scan_fusion.robust_median(jnp.asarray(hist[0, : sc.FUSED_SCANS])))
    np.testing.assert_array_equal(x[:, -1], (f >= 0).astype(np.float32))
    np.testing.assert_allclose(x[:, -2], np.where(f >= 0, np.minimum(f, sc.RANGE_M) / sc.RANGE_M, 0.0), rtol=1e-6)


def test_rolling_the_scan_rolls_the_correction():
    params = sc.init(jax.random.PRNGKey(1))
    params["out"] = nn.dense_init(lambda shape: jax.random.normal(jax.random.PRNGKey(2), shape), sc.WIDTH, 1, scale=0.5)
    hist, _ = _history(np.random.default_rng(1), 1)
    a = np.asarray(sc.apply(params, jnp.asarray(hist[0])))
    b = np.asarray(sc.apply(params, jnp.asarray(np.roll(hist[0], 37, axis=-1))))
    np.testing.assert_allclose(np.roll(a, 37), b, rtol=1e-5, atol=1e-5)
    assert a.shape == (720,) and (a >= 0).all() and (a <= sc.RANGE_M).all()


def test_save_load_and_a_wrong_file(tmp_path):
    params = sc.init(jax.random.PRNGKey(2))
    sc.save(tmp_path / "c.npz", params, {"steps": 3})
    back, meta = sc.load(tmp_path / "c.npz")
    assert meta == {"steps": 3}
    jax.tree.map(np.testing.assert_array_equal, params, back)
    with pytest.raises(QsneError, match="scan corrector not found"):
        sc.load(tmp_path / "none.npz")
    bad = dict(params, out={"w": jnp.zeros((3, 1)), "b": jnp.zeros(1)})
    sc.save(tmp_path / "bad.npz", bad, {})
    with pytest.raises(QsneError, match="not a scan corrector of this shape"):
        sc.load(tmp_path / "bad.npz")


def test_identity_corrector_on_an_undegraded_stream_is_the_clean_stream(monkeypatch, tmp_path):
    from qsne_jax.mapping import pipeline, record

    rng = np.random.default_rng(3)
    clean = rng.uniform(0.5, 14.0, (2, 6, 720)).astype(np.float32)
    rec = record.Recording(noisy_m=clean.copy(), valid=np.ones_like(clean, bool), clean_m=clean, corrected_m={},
                           pose=np.zeros((2, 6, 3), np.float32), cmd_vel=np.zeros((2, 6, 2), np.float32),
                           collisions=np.zeros(2, int), route_done=np.zeros((2, 6), bool), paths=[], dt_s=0.1)
    monkeypatch.setattr(sc, "load", lambda path: ({}, {}))
    monkeypatch.setattr(sc, "apply", lambda params, scans_m: scans_m[0])  # this step's scan
    out = pipeline.with_corrector(rec, tmp_path / "identity.npz")
    np.testing.assert_array_equal(out.corrected_m["net"], clean)
    assert set(pipeline.streams_of(out)) == {"raw", "fused", "clean", "corrected:net"}
