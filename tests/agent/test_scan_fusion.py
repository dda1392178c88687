"""Scan fusion against hand geometry: the frame change, the binning, the robust median, and a
robot driving at a wall whose clean ranges are known in closed form."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from qsne_jax.agent import policy, scan_fusion
from qsne_jax.config import ConfigError
from qsne_jax.sim.degrade import NULL_RANGE_M, degrade
from qsne_jax.sim.lidar import ray_angles_rad
from conftest import paper_config

N = scan_fusion.NUM_RAYS
DT = 0.1


def wall_scan(x_wall_m: float, r_max: float = 30.0) -> np.ndarray:
    """Clean ranges (720,) from the origin, heading +x, of a wall x = x_wall (infinite in y);
    rays that miss it read r_max."""
    th = np.asarray(ray_angles_rad(N), np.float64)
    c = np.cos(th)
    with np.errstate(divide="ignore"):
        r = np.where(c > 1e-9, x_wall_m / c, np.inf)
    return np.minimum(r, r_max).astype(np.float32)


def test_frame_change_matches_world_geometry():
    # robot at the origin facing +x drives v = 1 m/s, w = 0.5 rad/s for 0.1 s: a world point,
    # expressed in the old and in the new body frame, must be the same point
    v, w = 1.0, 0.5
    d, dth = scan_fusion.motion(jnp.float32(v), jnp.float32(w), DT)
    assert float(dth) == pytest.approx(0.05)
    # midpoint heading: displacement 0.1 m at 0.025 rad
    np.testing.assert_allclose(np.asarray(d), [0.1 * np.cos(0.025), 0.1 * np.sin(0.025)], rtol=1e-6)
    p_old = jnp.array([[2.0, 1.0]])
    p_new = np.asarray(scan_fusion.to_current_frame(p_old, d, dth))[0]
    # by hand: new pose (dx, dy, 0.05); world point (2, 1) in it
    dx, dy = float(d[0]), float(d[1])
    c, s = np.cos(0.05), np.sin(0.05)
    want = [c * (2 - dx) + s * (1 - dy), -s * (2 - dx) + c * (1 - dy)]
    np.testing.assert_allclose(p_new, want, rtol=1e-6)


def test_binning_nearest_wins_and_empty_bins_are_inf():
    th = np.asarray(ray_angles_rad(N))
    pts = np.zeros((N, 2), np.float32)
    valid = np.zeros(N, bool)
    # ray 10 at 3 m, and a second point on ray 10's bearing at 2 m (it occludes); ray 700 at 5 m
    for i, (k, r) in enumerate([(10, 3.0), (10, 2.0), (700, 5.0)]):
        pts[i] = [r * np.cos(th[k]), r * np.sin(th[k])]
        valid[i] = True
    pts[3] = [1.0, 0.0]  # invalid: must not count
    out = np.asarray(scan_fusion.bin_to_rays(jnp.asarray(pts), jnp.asarray(valid)))
    assert out[10] == pytest.approx(2.0, rel=1e-5)
    assert out[700] == pytest.approx(5.0, rel=1e-5)
    assert np.isinf(np.delete(out, [10, 700])).all()


def test_robust_median_keeps_the_cluster_and_nulls_empty_pools():
    scans = np.full((3, N), 2.0, np.float32)
    rng = np.random.default_rng(0)
    # a quarter of the readings off by N(0, 2 m) (the degradation's noise), half null
    mask = rng.random((3, N))
    scans[mask < 1 / 4] += rng.normal(0, 2.0, (mask < 1 / 4).sum()).astype(np.float32)
    scans[(mask >= 1 / 4) & (mask < 1 / 2)] = NULL_RANGE_M
    # rays 100..120 have no reading at all in any scan (wider than the window)
    scans[:, 100:121] = NULL_RANGE_M
    out = np.asarray(scan_fusion.robust_median(jnp.asarray(scans)))
    half = scan_fusion.WINDOW_RAYS // 2
    empty = np.arange(100 + half, 121 - half)
    assert (out[empty] == NULL_RANGE_M).all()
    rest = np.setdiff1d(np.arange(N), np.arange(100 - half, 121 + half))
    # the inlier median is the exact 2 m wherever the exact readings are the majority of the
    # values near the first median; allow the rare pool dominated by outliers
    assert np.mean(np.abs(out[rest] - 2.0) < 1e-6) > 0.95
    assert np.isfinite(out).all()


def test_driving_at_a_wall_fuses_to_the_current_clean_scan():
    # clean scans of a wall 3 m ahead while the robot drives at it: the history moved by the
    # odometry speeds must line up with the newest scan; without the motion it would not
    v = jnp.array([1.5, 0.0])
    x0 = 3.0
    state = scan_fusion.init_state(3)
    for t in range(3):
        scan = jnp.asarray(wall_scan(x0 - 1.5 * DT * t))
        state, fused = scan_fusion.step(state, scan, v, jnp.bool_(t == 0), DT)
    want = wall_scan(x0 - 0.3)
    ahead = np.r_[np.arange(0, 60), np.arange(N - 60, N)]  # +-30 deg: ranges 2.7-3.1 m
    err = np.abs(np.asarray(fused)[ahead] - want[ahead])
    assert err.max() < 0.03, err.max()
    # a history taken as if the robot stood still is 0.15-0.3 m long: the median then lies off
    # for the rays where old readings are the majority
    state = scan_fusion.init_state(3)
    for t in range(3):
        scan = jnp.asarray(wall_scan(x0 - 1.5 * DT * t))
        state, stale = scan_fusion.step(state, scan, jnp.zeros(2), jnp.bool_(t == 0), DT)
    assert np.abs(np.asarray(stale)[ahead] - want[ahead]).max() > 0.1


def test_reset_drops_the_history():
    far = jnp.asarray(wall_scan(3.0))
    near = jnp.asarray(wall_scan(1.0))
    state = scan_fusion.init_state(3)
    state, _ = scan_fusion.step(state, far, jnp.zeros(2), jnp.bool_(True), DT)
    state, _ = scan_fusion.step(state, far, jnp.zeros(2), jnp.bool_(False), DT)
    _, fused_reset = scan_fusion.step(state, near, jnp.zeros(2), jnp.bool_(True), DT)
    _, fused_kept = scan_fusion.step(state, near, jnp.zeros(2), jnp.bool_(False), DT)
    _, alone = scan_fusion.step(scan_fusion.init_state(3), near, jnp.zeros(2), jnp.bool_(True), DT)
    np.testing.assert_array_equal(np.asarray(fused_reset), np.asarray(alone))
    # two old 3 m scans outvote one 1 m scan straight ahead
    assert float(fused_kept[0]) == pytest.approx(3.0, abs=2e-3)  # window rays: 3 / cos(1.5 deg)
    assert float(fused_reset[0]) == pytest.approx(1.0, abs=2e-3)


def test_fusion_beats_the_raw_degraded_scan():
    cfg = paper_config()
    clean = jnp.asarray(wall_scan(2.0, r_max=cfg.lidar.range_max_m))
    state = scan_fusion.init_state(3)
    for t in range(3):
        scan, _ = degrade(jax.random.key(t), clean, cfg.degrade, cfg.lidar.range_max_m)
        state, fused = scan_fusion.step(state, scan, jnp.zeros(2), jnp.bool_(t == 0), DT)
    ahead = np.r_[np.arange(0, 120), np.arange(N - 120, N)]
    raw_ok = np.asarray(scan)[ahead] >= 0
    raw_err = np.abs(np.asarray(scan)[ahead] - np.asarray(clean)[ahead])[raw_ok]
    fused_err = np.abs(np.asarray(fused)[ahead] - np.asarray(clean)[ahead])
    assert (np.asarray(fused)[ahead] >= 0).all()
    assert np.median(fused_err) < 0.02 and fused_err.mean() < 0.1 * raw_err.mean(), (fused_err.mean(), raw_err.mean())


def test_policy_reads_the_fused_scan_and_off_is_the_raw_one():
    cfg = paper_config(["agent.scan_fusion_scans=3", "semantic.mode=off"])
    obs = jnp.concatenate([jnp.asarray(wall_scan(2.0))[None].repeat(2, 0), jnp.zeros((2, 5))], axis=1)
    obs = obs.at[1, :300].set(NULL_RANGE_M)
    reset = jnp.array([True, True])
    carry = policy.init_carry(cfg, (2,))
    # jitted: run eagerly, the policy's hundreds of ops each compile on their own (~20 s)
    params = jax.jit(policy.init, static_argnums=1)(jax.random.key(0), cfg)
    _, out = policy.jit_act_batch(cfg)(params, None, carry, obs, reset, jax.random.key(1))
    want = jax.jit(jax.vmap(lambda o: scan_fusion.step(scan_fusion.init_state(3), o[:N], o[-2:], jnp.bool_(True), DT)[1]))(obs)
    np.testing.assert_array_equal(np.asarray(out.obs_net[:, :N]), np.asarray(want))
    np.testing.assert_array_equal(np.asarray(out.obs_net[:, N:]), np.asarray(obs[:, N:]))
    off = paper_config(["agent.scan_fusion_scans=0", "semantic.mode=off"])
    fusion_off = policy.init_carry(off, (2,)).fusion
    _, same = policy.fuse_batch(fusion_off, obs, reset, off)
    np.testing.assert_array_equal(np.asarray(same), np.asarray(obs))
    # K = 0 computes nothing: the jitted body hands obs through as it is
    inner = jax.make_jaxpr(lambda f, o, r: policy.fuse_batch(f, o, r, off))(fusion_off, obs, reset).eqns[0].params["jaxpr"]
    assert inner.eqns == [] and inner.jaxpr.outvars[-1] is inner.jaxpr.invars[-2]


def test_scan_fusion_scans_is_range_checked():
    with pytest.raises(ConfigError, match="agent.scan_fusion_scans"):
        paper_config(["agent.scan_fusion_scans=-1"])


@pytest.mark.parametrize("n", [1, 2, 7, 21])
def test_stable_ranks_are_numpys_stable_argsort(n):
    rng = np.random.default_rng(n)
    x = rng.normal(size=(n, 50)).astype(np.float32)
    x[:, :5] = np.inf  # no-reading entries rank last
    x[0, 5:10] = x[1 % n, 5:10]  # ties: the earlier position ranks first
    x[:, 10:12] = 1.0
    want = np.argsort(np.argsort(x, axis=0, kind="stable"), axis=0, kind="stable")
    got = np.stack([np.asarray(r) for r in scan_fusion.stable_ranks([jnp.asarray(r) for r in x])])
    np.testing.assert_array_equal(got, want)


def reference_robust_median(scans: np.ndarray) -> np.ndarray:
    """The module docstring's steps 3-4 in numpy, one ray at a time, with np.sort."""
    half = scan_fusion.WINDOW_RAYS // 2
    out = np.empty(N, np.float32)
    for i in range(N):
        pool = scans[:, [(i + o) % N for o in range(-half, half + 1)]].ravel()
        pool = np.sort(pool[(pool >= 0) & np.isfinite(pool)])
        if pool.size == 0:
            out[i] = NULL_RANGE_M
            continue
        med = lambda v: 0.5 * (v[(v.size - 1) // 2] + v[v.size // 2])
        m1 = med(pool)
        near = pool[(pool >= m1 - scan_fusion.INLIER_TOL_M) & (pool <= m1 + scan_fusion.INLIER_TOL_M)]
        out[i] = med(near) if near.size else m1
    return out


def test_robust_median_matches_a_numpy_sort_reference():
    rng = np.random.default_rng(3)
    clean = rng.uniform(0.3, 8.0, N).astype(np.float32)
    scans = np.repeat(clean[None], 3, 0)
    u = rng.random((3, N))
    scans[u < 0.25] += rng.normal(0, 2.0, (u < 0.25).sum()).astype(np.float32)
    scans[(u >= 0.25) & (u < 0.5)] = NULL_RANGE_M
    scans[1:, 200:260] = np.inf  # past bins no point fell in
    scans[:, 400:430] = NULL_RANGE_M  # pools with nothing
    scans[:, 500:520] = 4.0  # ties
    got = np.asarray(scan_fusion.robust_median(jnp.asarray(scans)))
    np.testing.assert_allclose(got, reference_robust_median(scans), rtol=1e-6, atol=1e-6)


def test_a_longer_history_starts_with_the_policys_fusion():
    """The newest 3 scans of a 5-scan history are the 3-scan fusion's pool: their robust median
    is ``step``'s fused scan, bitwise (the scan corrector reads its fused channel this way)."""
    rng = np.random.default_rng(7)
    t = 25
    scans = np.where(rng.uniform(size=(t, 720)) < 0.5, -1.0, rng.uniform(0.3, 20, (t, 720))).astype(np.float32)
    vel = np.stack([rng.uniform(0, 1, t), rng.uniform(-1, 1, t)], 1).astype(np.float32)
    first = np.arange(t) % 11 == 0

    def run(k, fn):
        body = lambda st, x: fn(st, x[0], x[1], x[2], 0.1)  # noqa: E731
        return jax.lax.scan(body, scan_fusion.init_state(k), (jnp.asarray(scans), jnp.asarray(vel), jnp.asarray(first)))[1]

    fused3 = np.asarray(jax.jit(lambda: run(3, scan_fusion.step))())
    hist5 = jax.jit(lambda: run(5, scan_fusion.history))()
    assert hist5.shape == (t, 5, 720)
    np.testing.assert_array_equal(np.asarray(hist5[:, 0]), scans)
    np.testing.assert_array_equal(np.asarray(jax.vmap(scan_fusion.robust_median)(hist5[:, :3])), fused3)
