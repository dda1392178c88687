"""Safety shield: arcs against integrated motion, clearance against brute force, the choice of
command, and a closed-loop drive at a wall in the simulator."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from qsne_jax.agent import shield
from qsne_jax.config import ConfigError
from qsne_jax.sim import model
from conftest import paper_config

ANG = np.arange(720) * 2 * np.pi / 720


def _integrate(v, w, t_s, n=20000):
    """Unicycle pose after t_s by fine Euler steps (the reference for the closed form)."""
    x = y = th = 0.0
    dt = t_s / n
    for _ in range(n):
        x += v * np.cos(th) * dt
        y += v * np.sin(th) * dt
        th += w * dt
    return x, y, th


def _capsule_distance(p):
    """Distance from a point (2,) to the chassis capsule, by its definition in sim/model.py."""
    hl, r = model.CHASSIS_HALF_LEN_M, model.CHASSIS_RADIUS_M
    cx = np.clip(p[0], -hl, hl)
    return np.hypot(p[0] - cx, p[1]) - r


def test_arcs_match_integrated_motion():
    cmds = jnp.array([[1.0, 0.0], [0.5, -0.7], [0.0, 1.0], [2.0, 5e-5]])
    poses = np.asarray(shield.arc_poses(cmds, jnp.array([0.3, 0.6])))
    for (v, w), per in zip(np.asarray(cmds), poses):
        for t, got in zip((0.3, 0.6), per):
            np.testing.assert_allclose(got, _integrate(v, w, t, 2000), atol=2e-3)


def test_arc_clearance_is_the_brute_force_minimum():
    rng = np.random.default_rng(0)
    pts = rng.uniform(-1.5, 1.5, (40, 2)).astype(np.float32)
    pts = pts[[_capsule_distance(p) > 0.02 for p in pts]]
    cmds = np.array([[0.8, 0.4], [0.3, -1.0], [0.0, 0.0]], np.float32)
    got = np.asarray(shield.arc_clearance_m(jnp.asarray(pts), jnp.asarray(cmds)))
    for (v, w), g in zip(cmds, got):
        want = np.inf
        for t in shield.CHECK_TIMES_S:
            x, y, th = _integrate(v, w, t, 2000)
            c, s = np.cos(th), np.sin(th)
            for p in pts:
                d = p - (x, y)
                want = min(want, _capsule_distance(np.array([c * d[0] + s * d[1], -s * d[0] + c * d[1]])))
        assert g == pytest.approx(want, abs=3e-3)


def _wall_ahead(x_m):
    """(720,) ranges of an infinite wall x = x_m in front (nulls elsewhere)."""
    c = np.cos(ANG)
    r = np.where(c > 0.05, x_m / np.maximum(c, 1e-6), -1.0)
    return jnp.asarray(np.where(r > 30.0, -1.0, r), jnp.float32)


def test_command_choice():
    # jitted: eagerly, each of the shield's ~100 ops compiles on its own (~7 s)
    filter_command = jax.jit(shield.filter_command, static_argnums=(2, 3))
    wall = _wall_ahead(0.9)
    # a command that keeps clear passes unchanged
    safe = jnp.array([0.3, 0.2])
    np.testing.assert_array_equal(filter_command(_wall_ahead(5.0), safe, 2.0, 1.0), safe)
    # full speed at a wall 0.9 m ahead: replaced by an admissible command near it
    out = np.asarray(filter_command(wall, jnp.array([1.5, 0.0]), 2.0, 1.0))
    pts = shield.obstacle_points(wall)
    assert float(shield.arc_clearance_m(pts, jnp.asarray(out)[None])[0]) >= shield.MARGIN_M
    assert 0.0 < out[0] < 1.5
    # readings inside the chassis are artefacts, not obstacles: they block nothing
    ghost = _wall_ahead(5.0).at[100:110].set(0.0)
    np.testing.assert_array_equal(filter_command(ghost, safe, 2.0, 1.0), safe)
    # already within the margin of the wall: standing still, or backing off the wall's way, is all
    # that is left; driving on into it is not
    close = _wall_ahead(model.HUSKY_LENGTH_M / 2 + 0.02)
    out = np.asarray(filter_command(close, jnp.array([1.0, 0.0]), 2.0, 1.0))
    assert out[0] == 0.0
    # blocked ahead, free to turn: it turns on the spot rather than stand (a deterministic policy
    # asking for the same blocked command would otherwise stand there for good)
    assert out[1] != 0.0
    pts = shield.obstacle_points(close)
    assert float(shield.arc_clearance_m(pts, jnp.asarray(out)[None])[0]) >= float(shield.arc_clearance_m(pts, jnp.zeros((1, 2)))[0])


def test_grid_clearance_closed_form_and_reuse_by_the_filter():
    """The grid's clearances (the network's clearance input): straight ahead at a wall x = 2 m,
    command (v, 0) held 0.6 s ends with the capsule's front at 0.6 v + half length + radius, so
    its clearance is 2 - 0.6 v - (half length + radius) (the wall's nearest point is ray 0's, at
    (2, 0)). And the filter given those clearances chooses as it does computing them itself."""
    grid_fn = jax.jit(shield.grid_clearance_m, static_argnums=(1, 2))
    filter_command = jax.jit(shield.filter_command, static_argnums=(2, 3))
    front = model.CHASSIS_HALF_LEN_M + model.CHASSIS_RADIUS_M
    clear = np.asarray(grid_fn(_wall_ahead(2.0), 2.0, 1.0)).reshape(shield.NV, shield.NW)
    v = np.linspace(0.0, 2.0, shield.NV)
    straight = clear[:, shield.NW // 2]  # w = 0
    np.testing.assert_allclose(straight, 2.0 - 0.6 * v - front, atol=2e-3)
    # turning towards the wall on an arc gets no closer than driving straight at it
    assert np.all(clear[1:] >= straight[1:, None] - 2e-3)
    # nothing in reach: every clearance is huge (the null rays' points are FAR_M away)
    assert np.all(np.asarray(grid_fn(jnp.full((720,), -1.0), 2.0, 1.0)) > 100.0)
    rng = np.random.default_rng(4)
    for x_m in (0.6, 0.9, 1.4, 3.0):
        scan = _wall_ahead(x_m)
        g = grid_fn(scan, 2.0, 1.0)
        for cmd in rng.uniform([0.0, -1.0], [2.0, 1.0], (6, 2)).astype(np.float32):
            np.testing.assert_array_equal(np.asarray(filter_command(scan, jnp.asarray(cmd), 2.0, 1.0, g)),
                                          np.asarray(filter_command(scan, jnp.asarray(cmd), 2.0, 1.0)))


def test_shield_needs_fusion():
    with pytest.raises(ConfigError, match="scan_fusion"):
        paper_config(["agent.shield=true", "agent.scan_fusion_scans=0"])


def test_closed_loop_stops_short_of_a_wall():
    """Drive at full speed at the nearest obstacle on the clean scan: without the shield the env
    reports a collision, with it none, and the robot ends close to the obstacle."""
    from qsne_jax.env.nav import NavEnv

    cfg = paper_config(["world.name=lab", "world.num_layouts=1", "degrade.condition=clean"])
    env = NavEnv(cfg)
    s = jax.jit(env.reset)(jax.random.PRNGKey(3))  # eager, its hundreds of ops cost seconds
    # turn the start to face its nearest obstacle
    ray = int(jnp.argmin(s.info["clean_scan"]))
    pose = s.info["pose"]
    start = pose.at[2].add(2 * np.pi * ray / 720)
    state0 = jax.jit(env.reset_to)(jax.random.PRNGKey(0), start, s.info["goal"], 0)
    assert float(state0.info["clean_scan"][0]) < 4.0
    step = jax.jit(env.step)
    filt = jax.jit(lambda s, c: shield.filter_command(s, c, cfg.sim.max_v_mps, cfg.sim.max_w_radps))
    for use in (False, True):
        s, hit = state0, False
        for _ in range(60):
            cmd = jnp.array([2.0, 0.0])
            if use:
                cmd = filt(s.info["clean_scan"], cmd)
            s = step(s, cmd)
            hit |= bool(s.info["collision"])
            if hit:
                break
        assert hit == (not use)
    assert float(s.info["clean_scan"][0]) < 1.0  # it got near, then stopped
