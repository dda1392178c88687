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
    """The last layer starts at 0 with "corrected" chosen: the choice is the fused scan (no
    reading -> RANGE_M) on every ray. With a constant correction c and
    constant logits the rays mapped (``kept_only``) are the readings where "reading" has at least
    P_KEEP of the softmax, no others (a sure corrected range included), and the loss is the
    mean L1 of clip(base + c) / RANGE_M plus CHOICE_WEIGHT x the mean cross-entropy against the
    right choice: the reading if within TOL_M of the clean range, else the corrected range if
    within TOL_M, else null."""
    from qsne_jax.agent import scan_fusion

    rng = np.random.default_rng(0)
    hist, clean = _history(rng, 3)
    clean = clean * 1.5  # some clean ranges beyond RANGE_M
    params = sc.init(jax.random.PRNGKey(0))
    f = np.asarray(jax.vmap(lambda h: scan_fusion.robust_median(h[: sc.FUSED_SCANS]))(jnp.asarray(hist)))
    base = np.where(f >= 0, np.minimum(f, sc.RANGE_M), sc.RANGE_M)
    ranges, logits = jax.vmap(sc.predict, in_axes=(None, 0))(params, jnp.asarray(hist))
    np.testing.assert_array_equal(np.asarray(ranges), base)
    assert (np.asarray(logits).argmax(-1) == 1).all()  # "corrected": the fused scan, on every ray
    pred = np.clip(base - 0.75, 0, sc.RANGE_M)
    reading = hist[:, 0]
    # every kind of ray: readings within TOL_M of the clean range, corrected ones within it, neither
    clean[:, :100] = pred[:, :100] + 0.02
    has = reading >= 0
    clean[:, 100:300] = np.where(has[:, 100:300], np.minimum(reading[:, 100:300], sc.RANGE_M) - 0.03, clean[:, 100:300])
    null = np.full_like(pred, -1.0)
    # softmax: (8, 4, -1) -> 0.982 on the reading, 0.993 on "corrected" where there is none (not
    # mapped); (-1, 5, 0.25) -> 0.989 / 0.991 on "corrected" (not mapped); (1, 1.5, 0) -> at most
    # 0.82: null (below P_KEEP); (0, -2, 1) -> null chosen
    assert sc.P_KEEP == 0.97
    read = np.where(has, np.minimum(reading, sc.RANGE_M), pred)
    for logits, want_scan, want_mapped in (((8.0, 4.0, -1.0), read, np.where(has, read, null)), ((-1.0, 5.0, 0.25), pred, null),
                                           ((1.0, 1.5, 0.0), pred, null), ((0.0, -2.0, 1.0), pred, null)):
        params["out"]["b"] = jnp.array([-0.75, *logits])
        scan, kept = jax.vmap(sc.apply, in_axes=(None, 0))(params, jnp.asarray(hist))
        np.testing.assert_allclose(np.asarray(scan), want_scan, rtol=1e-6)  # every ray: what a scan matcher reads
        np.testing.assert_allclose(sc.kept_only(scan, kept), want_mapped, rtol=1e-6)
        clean_c = np.minimum(clean, sc.RANGE_M)
        err = np.abs(pred - clean_c)
        right = np.where(np.abs(np.minimum(reading, sc.RANGE_M) - clean_c) < sc.TOL_M, 0, np.where(err < sc.TOL_M, 1, 2))
        assert all((right == k).sum() > 50 for k in range(3))
        lg = np.broadcast_to(np.array(logits), (*right.shape, 3)).copy()
        lg[..., 0] = np.where(has, lg[..., 0], -np.inf)  # NO_READING_LOGIT: no probability
        logp = lg - np.log(np.exp(lg).sum(-1, keepdims=True))
        ce = -np.take_along_axis(logp, right[..., None], -1)[..., 0].mean()
        want = err.mean() / sc.RANGE_M + sc.CHOICE_WEIGHT * ce
        got = float(sc.loss(params, jnp.asarray(hist), jnp.asarray(clean)))
        assert got == pytest.approx(want, rel=1e-5)


def test_the_choice_is_made_ray_by_ray():
    """Logits that vary by ray (a random last layer): ``apply`` gives, ray by ray, the reading,
    kept, where the softmax puts at least P_KEEP on it; elsewhere ``predict``'s corrected range,
    not kept (``kept_only`` nulls it), even where the softmax is that sure of it; "reading" is
    never chosen where this scan has no reading; the loss's gradient is finite."""
    from qsne_jax.sim.degrade import NULL_RANGE_M

    params = sc.init(jax.random.PRNGKey(3))
    params["out"] = nn.dense_init(lambda shape: jax.random.normal(jax.random.PRNGKey(4), shape), sc.WIDTH, 4, scale=0.5)
    hist, clean = _history(np.random.default_rng(5), 2)
    h = jnp.asarray(hist[0])
    logits = np.asarray(sc.predict(params, h)[1])
    params["out"]["b"] = jnp.asarray(np.r_[0.0, -np.nanmedian(np.where(logits > sc.NO_READING_LOGIT, logits, np.nan), axis=0)])
    params["out"] = jax.tree.map(lambda a: 6.0 * a, params["out"])  # logits far apart: many rays sure of a choice
    corrected, logits = (np.asarray(a) for a in sc.predict(params, h))
    pick = logits.argmax(-1)
    p = np.exp(logits - logits.max(-1, keepdims=True))
    sure = (p / p.sum(-1, keepdims=True)).max(-1) >= sc.P_KEEP
    assert all(30 < (sure & (pick == k)).sum() for k in range(3)) and 30 < (~sure).sum()
    assert not ((pick == 0) & (hist[0, 0] < 0)).any()
    ranges, kept = (np.asarray(a) for a in sc.apply(params, h))
    # every ray has a range: the reading where it is the sure choice, else the corrected range
    np.testing.assert_array_equal(ranges, np.where(sure & (pick == 0), np.minimum(hist[0, 0], sc.RANGE_M), corrected))
    # kept: the rays where the reading is the sure choice, never a corrected range, sure or not
    np.testing.assert_array_equal(kept, sure & (pick == 0))
    want = np.where(sure & (pick == 0), np.minimum(hist[0, 0], sc.RANGE_M), NULL_RANGE_M)
    np.testing.assert_array_equal(sc.kept_only(ranges, kept), want)
    grads = jax.grad(sc.loss)(params, jnp.asarray(hist), jnp.asarray(clean))
    assert all(np.isfinite(np.asarray(g)).all() for g in jax.tree.leaves(grads))


def test_channels_are_each_scan_and_the_fused_one():
    """Ray i's channels: each scan's range / RANGE_M (0 where null or no point) and valid flag,
    this scan first, then the robust median of the newest FUSED_SCANS (scan_fusion), then each
    scan's (range - fused) / TOL_M."""
    from qsne_jax.agent import scan_fusion

    hist, _ = _history(np.random.default_rng(4), 1)
    x = np.asarray(sc.ray_channels(jnp.asarray(hist[0]), sc.fused(jnp.asarray(hist[0]))))
    assert x.shape == (720, sc.NUM_CHANNELS_IN)
    for k in range(sc.HISTORY):
        ok = (hist[0, k] >= 0) & np.isfinite(hist[0, k])
        np.testing.assert_array_equal(x[:, 2 * k + 1], ok.astype(np.float32))
        np.testing.assert_allclose(x[:, 2 * k], np.where(ok, np.minimum(hist[0, k], sc.RANGE_M) / sc.RANGE_M, 0.0), rtol=1e-6)
    f = np.asarray(scan_fusion.robust_median(jnp.asarray(hist[0, : sc.FUSED_SCANS])))
    k = 2 * sc.HISTORY
    np.testing.assert_array_equal(x[:, k + 1], (f >= 0).astype(np.float32))
    np.testing.assert_allclose(x[:, k], np.where(f >= 0, np.minimum(f, sc.RANGE_M) / sc.RANGE_M, 0.0), rtol=1e-6)
    # agreement with the fused scan, in TOL_M: clipped, and "far" where either has no reading
    for j in range(sc.HISTORY):
        h = hist[0, j]
        both = (h >= 0) & np.isfinite(h) & (f >= 0)
        d = np.clip((np.minimum(np.where(both, h, 0), sc.RANGE_M) - np.minimum(np.where(both, f, 0), sc.RANGE_M)) / sc.TOL_M,
                    -sc.AGREE_CLIP, sc.AGREE_CLIP)
        np.testing.assert_allclose(x[:, k + 2 + j], np.where(both, d, sc.AGREE_CLIP), rtol=1e-4, atol=1e-3)
    assert ((np.abs(x[:, k + 2:]) < 1) & (np.abs(x[:, k + 2:]) > 0)).any()  # some rays agree within TOL_M, inexactly


def test_rolling_the_scan_rolls_the_correction():
    params = sc.init(jax.random.PRNGKey(1))
    params["out"] = nn.dense_init(lambda shape: jax.random.normal(jax.random.PRNGKey(2), shape), sc.WIDTH, 4, scale=0.5)
    hist, _ = _history(np.random.default_rng(1), 1)
    a = [np.asarray(x) for x in sc.predict(params, jnp.asarray(hist[0]))]
    b = [np.asarray(x) for x in sc.predict(params, jnp.asarray(np.roll(hist[0], 37, axis=-1)))]
    for x, y in zip(a, b):
        np.testing.assert_allclose(np.roll(x, 37, axis=0), y, rtol=1e-5, atol=1e-5)
    assert a[0].shape == (720,) and (a[0] >= 0).all() and (a[0] <= sc.RANGE_M).all()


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
    from qsne_jax.sim.degrade import NULL_RANGE_M

    rng = np.random.default_rng(3)
    clean = rng.uniform(0.5, 14.0, (2, 6, 720)).astype(np.float32)
    rec = record.Recording(noisy_m=clean.copy(), valid=np.ones_like(clean, bool), clean_m=clean, corrected_m={}, corrected_kept={},
                           pose=np.zeros((2, 6, 3), np.float32), cmd_vel=np.zeros((2, 6, 2), np.float32),
                           collisions=np.zeros(2, int), route_done=np.zeros((2, 6), bool), paths=[], dt_s=0.1)
    monkeypatch.setattr(sc, "load", lambda path: ({}, {}))
    # this step's scan, every other ray kept
    monkeypatch.setattr(sc, "apply", lambda params, scans_m: (scans_m[0], jnp.arange(720) % 2 == 0))
    out = pipeline.with_corrector(rec, tmp_path / "identity.npz")
    np.testing.assert_array_equal(out.corrected_m["net"], clean)
    streams = pipeline.streams_of(out)
    assert set(streams) == {"raw", "fused", "agreeing", "clean", "corrected:net"}
    # matched on every ray, mapped on the kept ones; the other streams the same for both
    np.testing.assert_array_equal(streams["corrected:net"].matched_m, clean)
    np.testing.assert_array_equal(streams["corrected:net"].mapped_m[..., ::2], clean[..., ::2])
    assert (streams["corrected:net"].mapped_m[..., 1::2] == NULL_RANGE_M).all()
    assert streams["raw"].matched_m is streams["raw"].mapped_m
    assert pipeline.scan_coverage(out)["corrected:net"] == 0.5
    err = pipeline.decoder_error(out)
    assert err["corrected:net"] == 0.0 and err["corrected:net (every ray)"] == 0.0
