"""The scan corrector: its loss by hand, bearing equivariance (the scan wraps), save/load, and
the mapping plumbing (an identity corrector on an undegraded stream gives the clean stream)."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from qsne_jax.agent import scan_corrector as sc
from qsne_jax.errors import QsneError


def test_loss_by_hand_with_a_constant_output():
    params = jax.tree.map(jnp.zeros_like, sc.init(jax.random.PRNGKey(0)))
    params["out"]["b"] = jnp.array([0.5])  # every ray: RANGE_M * sigmoid(0.5)
    rng = np.random.default_rng(0)
    clean = rng.uniform(0, 30, (3, 720)).astype(np.float32)
    raw = np.where(rng.uniform(size=(3, 720)) < 0.5, -1.0, clean).astype(np.float32)
    pred = sc.RANGE_M / (1 + np.exp(-0.5))
    want = np.mean(np.abs(pred - np.minimum(clean, sc.RANGE_M))) / sc.RANGE_M
    got = float(sc.loss(params, jnp.asarray(raw), jnp.asarray(raw), jnp.asarray(clean)))
    assert got == pytest.approx(want, rel=1e-5)


def test_rolling_the_scan_rolls_the_correction():
    params = sc.init(jax.random.PRNGKey(1))
    rng = np.random.default_rng(1)
    raw = np.where(rng.uniform(size=720) < 0.5, -1.0, rng.uniform(0, 20, 720)).astype(np.float32)
    fused = rng.uniform(0, 20, 720).astype(np.float32)
    a = np.asarray(sc.apply(params, jnp.asarray(raw), jnp.asarray(fused)))
    b = np.asarray(sc.apply(params, jnp.asarray(np.roll(raw, 37)), jnp.asarray(np.roll(fused, 37))))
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
                           collision=np.zeros((2, 6), bool), route_done=np.zeros((2, 6), bool), paths=[], dt_s=0.1)
    monkeypatch.setattr(sc, "load", lambda path: ({}, {}))
    monkeypatch.setattr(sc, "apply", lambda params, raw_m, fused_m: raw_m)
    out = pipeline.with_corrector(rec, tmp_path / "identity.npz")
    np.testing.assert_array_equal(out.corrected_m["net"], clean)
    assert set(pipeline.streams_of(out)) == {"raw", "fused", "clean", "corrected:net"}
