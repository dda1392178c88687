"""The jitted particle filter: the likelihood field against a brute-force computation, the motion
model's mean, convergence on a world's saved map with the clean scan and a bound under the
standard degradation, and the env computing the goal input from it."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from qsne_jax.env.nav import NavEnv
from qsne_jax.sim import localiser, odometry
from qsne_jax.sim.degrade import degrade
from conftest import paper_config


def test_likelihood_field_against_brute_force():
    rng = np.random.default_rng(0)
    occ = np.zeros((20, 30), bool)
    occ[5, 3:25] = True
    occ[12:18, 20] = True
    cell = 0.1
    s = localiser.AMCL_SETTINGS["nav2"]
    field = localiser.log_likelihood_field(occ, cell, s, 30.0)
    centres = np.stack(np.nonzero(occ)[::-1], 1) * cell + cell / 2  # (x, y) of occupied cells
    particles = np.column_stack([rng.uniform(0.5, 2.5, 7), rng.uniform(0.3, 1.7, 7), rng.uniform(-3, 3, 7)])
    angles = np.linspace(0, 2 * np.pi, 12, endpoint=False)
    ranges = rng.uniform(0.1, 1.5, 12)
    ranges[[2, 7]] = -1.0  # null rays are skipped
    ranges[4] = 30.0  # and so are max-range readings
    got = np.asarray(localiser.sensor_log_weights(jnp.asarray(field), cell, jnp.asarray(particles, jnp.float32),
                                              jnp.asarray(ranges, jnp.float32), jnp.asarray(angles, jnp.float32), s, 30.0))
    want = []
    for x, y, th in particles:
        p = 1.0  # the product of pz over the used beams
        for r, a in zip(ranges, angles):
            if r < localiser.RANGE_MIN_M or r >= 30.0:  # null, inside the chassis, or max range
                continue
            ex, ey = x + r * np.cos(th + a), y + r * np.sin(th + a)
            i, j = int(np.floor(ey / cell)), int(np.floor(ex / cell))
            if 0 <= i < occ.shape[0] and 0 <= j < occ.shape[1]:
                c = np.array([j, i]) * cell + cell / 2
                d = min(np.hypot(*(centres - c).T).min(), localiser.DIST_MAX_M)
            else:
                d = localiser.DIST_MAX_M
            pz = s.z_hit * np.exp(-d * d / (2 * s.sigma_hit ** 2)) + s.z_rand / 30.0
            p *= pz
        want.append(np.log(p))
    np.testing.assert_allclose(got, want, rtol=1e-5)
    # no usable beam: no evidence, every particle weighs the same
    none = localiser.sensor_log_weights(jnp.asarray(field), cell, jnp.asarray(particles, jnp.float32),
                                        jnp.full(12, -1.0), jnp.asarray(angles, jnp.float32), s, 30.0)
    np.testing.assert_array_equal(np.asarray(none), 0.0)


def test_motion_model_moves_the_cloud_by_the_odometry_on_average():
    parts = jnp.tile(jnp.array([[1.0, 2.0, 0.5]]), (4000, 1))
    moved = jnp.array([0.4, 0.1, 0.3])
    out = np.asarray(localiser.sample_motion(jax.random.PRNGKey(0), parts, moved, (0.2, 0.2, 0.2, 0.2, 0.2)))
    want = odometry.compose(np.array([1.0, 2.0, 0.5]), np.asarray(moved, np.float64))
    np.testing.assert_allclose(out.mean(0), want, atol=0.02)
    assert 0.02 < out[:, 0].std() < 0.3  # noisy, but not lost
    still = np.asarray(localiser.sample_motion(jax.random.PRNGKey(1), parts, jnp.zeros(3), (0.2,) * 5))
    np.testing.assert_allclose(still, np.asarray(parts), atol=1e-6)  # no motion, no noise


@pytest.fixture(scope="module")
def lab_route():
    """A straight 3.6 m drive through the lab's free space: true poses and clean scans."""
    env = NavEnv(paper_config(["world.name=lab", "degrade.condition=clean"]))
    scan = jax.jit(lambda p: env.scan(p, jnp.int32(0), jnp.float32(0.0)))
    for cell in env.worlds[0].free_cells_m[::5]:
        for yaw in np.arange(8) * np.pi / 4:
            start = np.array([*cell, yaw], np.float32)
            if np.asarray(scan(jnp.asarray(start)))[[0, 10, 710]].min() > 5.0:
                poses = np.array([start + [0.1 * t * np.cos(yaw), 0.1 * t * np.sin(yaw), 0.0] for t in range(37)], np.float32)
                return env, poses, np.stack([np.asarray(scan(jnp.asarray(p))) for p in poses])
    raise AssertionError("no straight route found")


def _track(env, poses, scans, settings, init_offset, key=0):
    """The filter along ``poses`` with exact odometry and ``scans``: position error per step."""
    cell = env.worlds[0].cell_m
    field = jnp.asarray(localiser.log_likelihood_field(env.worlds[0].occupancy, cell, settings, 30.0))
    f = localiser.init(jax.random.PRNGKey(key), jnp.asarray(poses[0] + init_offset), settings)
    step = jax.jit(lambda k, f, odo, r: localiser.update(k, f, odo, r, field, cell, settings, 30.0, 720))
    errs = []
    for t, (p, r) in enumerate(zip(poses, scans)):
        f = step(jax.random.PRNGKey(100 + t), f, jnp.asarray(p), jnp.asarray(r))
        errs.append(float(np.hypot(*(np.asarray(f.estimate[:2]) - p[:2]))))
    return np.array(errs), f


@pytest.mark.parametrize("settings", ["nav2", "paper"])
def test_filter_converges_from_a_wrong_start_with_the_clean_scan(lab_route, settings):
    env, poses, scans = lab_route
    errs, f = _track(env, poses, scans, localiser.AMCL_SETTINGS[settings], np.array([0.3, 0.0, 0.2], np.float32))
    assert int(f.updates) >= 10  # gated: about one update per 0.25 m
    assert errs[0] > 0.0 and errs[-5:].max() < 0.1  # 0.04-0.07 m measured over three keys


@pytest.mark.parametrize("settings", ["nav2", "paper"])
def test_filter_stays_within_a_bound_under_the_standard_degradation(lab_route, settings):
    env, poses, scans = lab_route
    cfg = paper_config(["world.name=lab"])
    noisy = np.stack([np.asarray(degrade(jax.random.PRNGKey(t), jnp.asarray(s), cfg.degrade, 30.0)[0])
                      for t, s in enumerate(scans)])
    errs, _ = _track(env, poses, noisy, localiser.AMCL_SETTINGS[settings], np.array([0.3, 0.0, 0.2], np.float32))
    assert errs[-10:].max() < 0.2  # 0.07-0.10 m measured over three keys (1 + sum pz^3 gave up to 0.4 m)


def test_env_goal_input_comes_from_the_filter():
    cfg = paper_config(["world.name=lab", "env.horizon=30", "env.goal_input=goal", "env.localisation=amcl"])
    env = NavEnv(cfg)
    s = jax.jit(env.reset)(jax.random.PRNGKey(4))
    step = jax.jit(env.step)
    for _ in range(8):
        s = step(s, jnp.array([0.5, 0.2]))
    f = s.pipeline_state.filter
    assert int(f.updates) >= 2 and f.particles.shape == (100, 3)
    np.testing.assert_array_equal(np.asarray(s.info["pose_estimate"]), np.asarray(f.estimate))
    est, goal = s.info["pose_estimate"], s.info["goal"]
    from qsne_jax.env.nav import goal_in_body

    np.testing.assert_allclose(np.asarray(s.obs[720:723]), np.asarray(goal_in_body(est, goal)), atol=1e-5)
    assert float(jnp.linalg.norm(est[:2] - s.info["pose"][:2])) < 0.5
