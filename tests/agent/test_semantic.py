"""Semantic module: sector summary, key, lookup, latency model, gate and the query state machine."""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from qsne_jax.agent import aggregate as agg
from qsne_jax.agent import semantic as sem
from qsne_jax.config import replace
from qsne_jax.sim.degrade import NULL_RANGE_M
from conftest import paper_config

R_MAX = 30.0
ANG = np.arange(720) * 2 * np.pi / 720
ROOM = (5.0 / np.maximum(np.abs(np.cos(ANG)), np.abs(np.sin(ANG)))).astype(np.float32)  # 10 m box

# jitted once: eager dispatch compiles every primitive separately (seconds on 2 cores)
summary_j = jax.jit(sem.sector_summary, static_argnums=1)
key_j = jax.jit(sem.situation_key, static_argnums=2)


def test_sector_summary_matches_numpy():
    rng = np.random.default_rng(0)
    scan = rng.uniform(0, 30, 720).astype(np.float32)
    scan[rng.uniform(size=720) < 0.5] = NULL_RANGE_M
    scan[agg.SECTOR_RAYS[4]] = NULL_RANGE_M  # one all-null sector
    s = np.asarray(summary_j(jnp.asarray(scan), R_MAX))
    assert s.shape == (36,)
    for k in range(12):
        v = scan[agg.SECTOR_RAYS[k]]
        v = v[v >= 0]
        if k == 4:
            assert (s[k], s[12 + k], s[24 + k]) == (R_MAX, 0.0, 1.0)
            continue
        np.testing.assert_allclose(s[k], v.mean(), rtol=1e-5)
        np.testing.assert_allclose(s[12 + k], v.var(), rtol=1e-4)  # population variance
        np.testing.assert_allclose(s[24 + k], 1 - len(v) / 60, rtol=1e-6)
    assert np.all(np.isfinite(s))


def test_situation_key_is_normalised_and_invertible():
    rng = np.random.default_rng(1)
    summary = np.concatenate([rng.uniform(0, 30, 12), rng.uniform(0, 20, 12), rng.uniform(0, 1, 12)])
    key = key_j(jnp.asarray(summary, jnp.float32), jnp.asarray(2.0), R_MAX)
    assert key.shape == (sem.KEY_DIM,)
    assert np.all(np.abs(np.asarray(key)) <= 1.0 + 1e-6)
    back, bearing = sem.key_to_summary(np.asarray(key, np.float64), R_MAX)
    np.testing.assert_allclose(back, summary, rtol=1e-4, atol=1e-4)
    np.testing.assert_allclose(bearing, 2.0, rtol=1e-5)


def test_nearest_prototype_matches_numpy():
    rng = np.random.default_rng(2)
    protos = rng.uniform(size=(50, sem.KEY_DIM)).astype(np.float32)
    keys = rng.uniform(size=(7, sem.KEY_DIM)).astype(np.float32)
    near = jax.jit(sem.nearest_prototype)
    got = np.asarray(near(jnp.asarray(keys), jnp.asarray(protos)))
    want = np.argmin(((keys[:, None] - protos[None]) ** 2).sum(-1), axis=1)
    np.testing.assert_array_equal(got, want)
    assert int(near(jnp.asarray(protos[13:14]), jnp.asarray(protos))[0]) == 13


def test_latency_model_fits_median_and_p95():
    sc = paper_config().semantic
    mu, sigma = sem.latency_lognormal(sc)
    assert math.isclose(math.exp(mu), 0.619) and math.isclose(math.exp(mu + 1.6448536 * sigma), 1.41, rel_tol=1e-6)
    x = np.asarray(jax.jit(lambda k: sem.sample_latency_s(k, sc, (200_000,)))(jax.random.key(0)))
    np.testing.assert_allclose(np.median(x), 0.619, rtol=0.01)
    np.testing.assert_allclose(np.quantile(x, 0.95), 1.41, rtol=0.02)


def test_gate_periodic_and_variance():
    sc = paper_config().semantic
    clean = summary_j(jnp.asarray(ROOM), R_MAX)
    assert float(jnp.max(sem.split_summary(clean)[1])) < 2.0
    fired = np.asarray(jax.vmap(lambda t: sem.gate(clean, t, sc)[0])(jnp.arange(25))).tolist()
    assert fired == [t % 10 == 0 for t in range(25)]
    noisy = ROOM.copy()
    noisy[agg.SECTOR_RAYS[7][::2]] += 3.0  # variance 2.25 in sector 7 only
    s = summary_j(jnp.asarray(noisy), R_MAX)
    trig, var_fired = jax.jit(lambda s: sem.gate(s, jnp.asarray(3), sc))(s)
    assert bool(trig) and bool(var_fired)


# --- the state machine ---------------------------------------------------------------------


def fixed_latency_cfg(mode, latency_s, **sem_kw):
    # A log-normal with p95 a hair above the median: every draw is latency_s (to ~1e-6).
    return replace(
        paper_config(), semantic=dict(mode=mode, latency_median_s=latency_s, latency_p95_s=latency_s * (1 + 1e-6), **sem_kw)
    )


T_RUN = 120  # one scan length for every run: one compile per config


def two_protos(failed=(False, False)):
    return sem.SemanticTables(
        jnp.asarray(np.eye(2, sem.KEY_DIM, dtype=np.float32)), jnp.ones((2, 3)), jnp.asarray(failed)
    )


def _go(cfg):
    @jax.jit
    def go(scans, resets, tables):
        d = jnp.array([5.0, 0.0, 0.0, 0.0, 0.0])

        def body(state, xs):
            scan, r, k = xs
            return sem.semantic_step(state, jnp.concatenate([scan, d]), r, k, tables, cfg)

        keys = jax.random.split(jax.random.key(0), scans.shape[0])
        return jax.lax.scan(body, sem.init_state(), (scans, resets, keys))[1]

    return go


_GO = {}


def run(cfg, scans, resets=None, tables=None):
    """Drive semantic_step for one env over scans (T, 720); returns SemanticOut of (T,) arrays."""
    t_len = scans.shape[0]
    full = np.broadcast_to(scans[-1:], (T_RUN, 720)).copy()
    full[:t_len] = scans
    r = np.zeros(T_RUN, bool)
    if resets is not None:
        r[:t_len] = resets
    if cfg not in _GO:
        _GO[cfg] = _go(cfg)
    out = _GO[cfg](jnp.asarray(full), jnp.asarray(r), tables if tables is not None else two_protos())
    return jax.tree_util.tree_map(lambda x: np.asarray(x)[:t_len], out)


def clean_scans(t_len):
    return np.broadcast_to(ROOM, (t_len, 720))


def test_async_delivery_after_latency_and_cold_start():
    out = run(fixed_latency_cfg("async", 0.35), clean_scans(25))  # 0.35 s -> 4 steps
    assert np.flatnonzero(out.issued).tolist() == [0, 10, 20]
    assert np.flatnonzero(out.delivered).tolist() == [4, 14, 24]
    assert not out.emb_valid[:4].any() and out.emb_valid[4:].all()  # cold start, then latest
    assert not out.held.any()


def test_triggers_dropped_while_in_flight():
    out = run(fixed_latency_cfg("async", 1.25), clean_scans(40))  # 13 steps in flight
    assert np.flatnonzero(out.triggered).tolist() == [0, 10, 20, 30]
    # step 10's trigger falls inside [0, 13): dropped, not queued
    assert np.flatnonzero(out.issued).tolist() == [0, 20]  # 30 falls in [20, 33): dropped too
    assert np.flatnonzero(out.delivered).tolist() == [13, 33]


def test_timeout_gives_zero_embedding():
    out = run(fixed_latency_cfg("async", 3.5), clean_scans(35))
    assert out.issued[0] and out.delivered[30]  # abandoned at 3.0 s, not at 3.5 s
    assert not out.emb_valid.any()
    # a valid embedding is zeroed when the next query times out
    state = sem.init_state()._replace(
        emb_valid=jnp.array(True), inflight=jnp.array(True), steps_left=jnp.array(1, jnp.int32),
        inflight_timeout=jnp.array(True), t_step=jnp.array(5, jnp.int32),
    )
    obs = jnp.concatenate([jnp.asarray(ROOM), jnp.zeros(5)])
    step = jax.jit(sem.semantic_step, static_argnums=5)
    new, o = step(state, obs, jnp.array(False), jax.random.key(0), two_protos(), paper_config())
    assert bool(o.delivered) and not bool(o.emb_valid) and not bool(new.emb_valid)


def test_failed_prototype_gives_zero_embedding():
    out = run(fixed_latency_cfg("async", 0.35), clean_scans(12), tables=two_protos((True, True)))
    assert out.delivered[4] and not out.emb_valid.any()


def test_lookup_returns_prototype_of_the_issuing_step():
    # prototype 0 = key of the room with the goal ahead; prototype 1 = the same with goal behind
    room = jnp.asarray(ROOM)
    s = summary_j(room, R_MAX)
    protos = jnp.stack([key_j(s, jnp.asarray(math.pi), R_MAX), key_j(s, jnp.asarray(0.0), R_MAX)])
    tables = sem.SemanticTables(protos, jnp.ones((2, 3)), jnp.zeros((2,), bool))
    out = run(fixed_latency_cfg("async", 0.35), clean_scans(6), tables=tables)
    assert out.proto[4] == 1  # goal bearing 0 in run()


def test_reset_restarts_cold():
    resets = np.zeros(20, bool)
    resets[7] = True
    out = run(fixed_latency_cfg("async", 0.35), clean_scans(20), resets=resets)
    assert out.emb_valid[4:7].all()
    assert not out.emb_valid[7:11].any() and out.emb_valid[11]  # new episode: cold start at 7
    assert np.flatnonzero(out.issued).tolist() == [0, 7, 17]  # t counts from the reset


def test_sync_holds_the_loop_while_a_query_runs():
    noisy = clean_scans(15).copy()
    noisy[:, agg.SECTOR_RAYS[2][::2]] += 3.0  # variance trigger on every step
    out = run(fixed_latency_cfg("sync", 0.35), noisy)
    # issue at 0, blocked 0..3, acts at 4 with the answer, issues again at 5, ...
    assert np.flatnonzero(out.issued).tolist() == [0, 5, 10]
    assert out.held.tolist() == [True] * 4 + [False] + [True] * 4 + [False] + [True] * 4 + [False]
    # async with the same triggers never blocks
    assert not run(fixed_latency_cfg("async", 0.35), noisy).held.any()


def test_throttled_one_query_per_5_s():
    noisy = clean_scans(120).copy()
    noisy[:, agg.SECTOR_RAYS[2][::2]] += 3.0
    out = run(fixed_latency_cfg("throttled", 0.35), noisy)
    assert out.triggered.all()
    assert np.flatnonzero(out.issued).tolist() == [0, 50, 100]


def test_off_never_queries():
    out = run(replace(paper_config(), semantic={"mode": "off"}), clean_scans(12))
    assert not (out.issued.any() or out.emb_valid.any() or out.held.any())


def test_trigger_rate_clean_vs_paper_degradation():
    scans = jnp.broadcast_to(jnp.asarray(ROOM), (40, 4, 720))
    clean = sem.measure_trigger_rate(jax.random.key(0), scans, replace(paper_config(), degrade={"condition": "clean"}))
    assert clean["gate_rate"] == pytest.approx(0.1) and clean["variance_rate"] == 0.0
    noisy = sem.measure_trigger_rate(jax.random.key(0), scans, paper_config())  # sigma = 2 m, 50 % / 50 %
    assert noisy["variance_rate"] > 0.95 and noisy["gate_rate"] > 0.95
