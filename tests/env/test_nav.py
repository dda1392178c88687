"""The POMDP: odometry, reward and termination on scripted trajectories, truncation, sampling,
auto-reset, Brax wrapper compatibility."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from qsne_jax.config import ConfigError, EnvSections, env_sections
from qsne_jax.env.nav import NavEnv, goal_in_body, step_reward
from qsne_jax.env.wrappers import BatchedAutoReset
from qsne_jax.sim import geodesic
from qsne_jax.sim.degrade import NULL_RANGE_M
from qsne_jax.sim.model import HUSKY_LENGTH_M
from conftest import paper_config

HORIZON = 20


@pytest.fixture(scope="module")
def env():
    cfg = paper_config(["world.name=lab", f"env.horizon={HORIZON}", "sim.slip_std=0.0"])
    return NavEnv(cfg)


@pytest.fixture(scope="module")
def fns(env):
    return jax.jit(env.reset_to), jax.jit(env.step)


def _rollout(fns, start, goal, action, steps=HORIZON):
    reset_to, step = fns
    s = reset_to(jax.random.PRNGKey(0), jnp.asarray(start, jnp.float32), jnp.asarray(goal, jnp.float32))
    out = [s]
    for _ in range(steps):
        s = step(s, jnp.asarray(action, jnp.float32))
        out.append(s)
        if bool(s.done):
            break
    return out


def _find_pose(env, fns, want):
    """A free start pose whose clean scan satisfies ``want(scan)``, searching cells and headings."""
    reset_to, _ = fns
    cells = env.worlds[0].free_cells_m
    for i in range(0, len(cells), 7):
        for yaw in np.arange(8) * np.pi / 4:
            start = np.array([*cells[i], yaw], np.float32)
            s = reset_to(jax.random.PRNGKey(1), start, cells[i])
            scan = np.asarray(s.info["clean_scan"])
            if want(scan):
                return start, scan
    raise AssertionError("no pose found")


def test_env_keeps_only_its_config_sections(env):
    assert isinstance(env.cfg, EnvSections)
    assert not any(hasattr(env.cfg, k) for k in ("agent", "ppo", "semantic", "curriculum", "td3", "baseline"))
    cfg = paper_config(["world.name=lab", f"env.horizon={HORIZON}", "sim.slip_std=0.0", "ppo.lr=1e-3", "agent.head_hidden=32"])
    assert env_sections(cfg) == env.cfg  # agent and learner settings are not the env's
    assert env_sections(env.cfg) is env.cfg


def test_goal_in_body_frame_hand_poses():
    cases = [((1, 2, np.pi / 2), (1, 5), (3, 0, 0)),
             ((0, 0, 0), (0, -2), (0, -2, -np.pi / 2)),
             ((2, 2, np.pi), (1, 1), (1, 1, np.pi / 4))]
    for pose, goal, want in cases:
        got = goal_in_body(jnp.array(pose, jnp.float32), jnp.array(goal, jnp.float32))
        np.testing.assert_allclose(np.asarray(got), want, atol=1e-5)


def test_observation_layout(env, fns):
    start, _ = _find_pose(env, fns, lambda s: s[0] > 3)
    goal = start[:2] + 2.0 * np.array([np.cos(start[2] + 0.3), np.sin(start[2] + 0.3)])
    s = fns[0](jax.random.PRNGKey(2), start, goal.astype(np.float32))
    obs = np.asarray(s.obs)
    assert obs.shape == (725,)
    np.testing.assert_allclose(obs[720:725], [2 * np.cos(0.3), 2 * np.sin(0.3), 0.3, 0, 0], atol=1e-4)
    valid = np.asarray(s.info["valid"])
    assert np.all(obs[:720][~valid] == NULL_RANGE_M) and np.all(obs[:720][valid] >= 0)


def test_drive_into_wall_collides_with_minus_10(env, fns):
    # heading straight at a flat obstacle 1.2-2 m ahead, nothing nearer in a +-50 degree cone
    cone = np.r_[0:101, 620:720]

    def want(scan):
        return 1.2 < scan[0] < 2.0 and np.all(scan[cone] >= scan[0] - 1e-3) and np.all(scan[cone] < scan[0] / np.cos(np.radians(50)) + 0.05)

    start, scan = _find_pose(env, fns, want)
    behind = start[:2] - 5 * np.array([np.cos(start[2]), np.sin(start[2])])
    traj = _rollout(fns, start, behind.astype(np.float32), [1.0, 0.0])
    rewards = [float(s.reward) for s in traj[1:]]
    assert bool(traj[-1].info["collision"]) and bool(traj[-1].info["terminated"])
    assert rewards[-1] == -10.0 and all(r == pytest.approx(-0.51) for r in rewards[:-1])
    # the chassis tip (0.495 m ahead) reaches the wall after scan[0] - 0.495 m at 0.1 m per step;
    # contacts are evaluated at the start of each 0.05 m substep
    gap = scan[0] - HUSKY_LENGTH_M / 2
    expected = int(np.floor((gap - 0.05) / 0.1)) + 2
    assert abs(len(rewards) - expected) <= 1, (len(rewards), expected)


def test_drive_to_goal_gives_plus_10(env, fns):
    cone = np.r_[0:41, 680:720]
    start, _ = _find_pose(env, fns, lambda s: np.all(s[cone] > 4.0))
    goal = start[:2] + 2.5 * np.array([np.cos(start[2]), np.sin(start[2])])
    traj = _rollout(fns, start, goal.astype(np.float32), [1.5, 0.0])
    rewards = [float(s.reward) for s in traj[1:]]
    assert rewards[-1] == 10.0 and bool(traj[-1].info["success"]) and bool(traj[-1].info["terminated"])
    assert not bool(traj[-1].info["truncated"])
    assert all(r == pytest.approx(-0.01) for r in rewards[:-1])  # progress every step
    # within 0.5 m after travelling 2.0 m at 0.15 m per step
    assert len(rewards) == 14
    np.testing.assert_allclose(float(traj[-1].info["path_length_m"]), 14 * 0.15, atol=1e-3)


def test_step_reward_hand_values():
    paper = paper_config().env
    shaped = paper_config(["env.reward_no_progress=0.0", "env.reward_progress_per_m=2.0"]).env
    f = jnp.bool_(False)
    t = jnp.bool_(True)
    # paper: approach -0.01, no approach (equal counts) -0.51, goal beats collision
    assert float(step_reward(paper, 4.9, 5.0, f, f)) == pytest.approx(-0.01)
    assert float(step_reward(paper, 5.0, 5.0, f, f)) == pytest.approx(-0.51)
    assert float(step_reward(paper, 0.4, 0.5, t, t)) == 10.0
    assert float(step_reward(paper, 3.0, 3.1, f, t)) == -10.0
    # shaped: -0.01 + 2 * (d_prev - d); turning on the spot costs only the step penalty
    assert float(step_reward(shaped, 4.9, 5.0, f, f)) == pytest.approx(-0.01 + 0.2)
    assert float(step_reward(shaped, 5.1, 5.0, f, f)) == pytest.approx(-0.01 - 0.2)
    assert float(step_reward(shaped, 5.0, 5.0, f, f)) == pytest.approx(-0.01)
    # the approach terms telescope: an episode's sum is 2 * (d_0 - d_T) whatever the path
    d = jnp.array([5.0, 4.0, 4.5, 3.0, 3.2, 2.0])
    total = step_reward(shaped, d[1:], d[:-1], jnp.zeros(5, bool), jnp.zeros(5, bool)).sum()
    assert float(total) == pytest.approx(5 * -0.01 + 2.0 * (5.0 - 2.0))


def test_stand_still_then_truncate(env, fns):
    start, _ = _find_pose(env, fns, lambda s: s.min() > 0.8)
    goal = start[:2] + np.array([3.0, 0.0], np.float32)
    traj = _rollout(fns, start, goal, [0.0, 0.0])
    rewards = [float(s.reward) for s in traj[1:]]
    assert len(rewards) == HORIZON
    assert all(r == pytest.approx(-0.51) for r in rewards)
    last = traj[-1].info
    assert bool(last["truncated"]) and not bool(last["terminated"]) and float(traj[-1].done) == 1.0
    assert not any(bool(s.info["truncated"]) for s in traj[:-1])


def test_exact_tracking_without_slip(env, fns):
    start, _ = _find_pose(env, fns, lambda s: s.min() > 1.5)
    traj = _rollout(fns, start, start[:2] + np.float32(10.0), [0.0, 0.5], steps=10)
    assert len(traj) == 11
    np.testing.assert_allclose(float(traj[-1].info["pose"][2]), np.arctan2(np.sin(start[2] + 0.5), np.cos(start[2] + 0.5)), atol=1e-4)
    np.testing.assert_allclose(np.asarray(traj[-1].info["pose"][:2]), start[:2], atol=1e-5)
    np.testing.assert_allclose(np.asarray(traj[-1].obs[723:725]), [0.0, 0.5], atol=1e-6)


def test_start_goal_sampling(env):
    states = jax.jit(jax.vmap(env.reset))(jax.random.split(jax.random.PRNGKey(3), 256))
    w = env.worlds[0]
    from scipy import ndimage

    dist_m = ndimage.distance_transform_edt(~w.occupancy) * w.cell_m
    for xy in (np.asarray(states.info["pose"][:, :2]), np.asarray(states.info["goal"])):
        ij = np.floor(xy[:, ::-1] / w.cell_m).astype(int)
        assert dist_m[ij[:, 0], ij[:, 1]].min() > env.cfg.world.clearance_m
    d = np.linalg.norm(np.asarray(states.info["goal"]) - np.asarray(states.info["pose"][:, :2]), axis=1)
    lo, hi = env.cfg.world.start_goal_min_m, env.cfg.world.start_goal_max_m
    assert ((d >= lo) & (d <= hi)).mean() > 0.95
    assert np.isfinite(np.asarray(states.obs)).all()
    # goals are the layout's GOAL_CELLS (256) goal cells, with their index kept for the reward
    gi = np.asarray(states.pipeline_state.goal_index)
    np.testing.assert_array_equal(np.asarray(states.info["goal"]), env.arrays.goal_cells_np[0][gi])
    assert len(np.unique(gi)) > 120  # 256 draws from 256 cells: ~160 distinct when uniform
    # spread over the map, not the bottom rows of the row-major free cells
    goals = env.arrays.goal_cells_np[0]
    assert goals[:, 1].max() - goals[:, 1].min() > 0.8 * (w.free_cells_m[:, 1].max() - w.free_cells_m[:, 1].min())


@pytest.fixture(scope="module")
def geo_env():
    cfg = paper_config(["world.name=office", "env.progress_distance=geodesic", "env.reward_no_progress=0.0",
                             "env.reward_progress_per_m=1.0", f"env.horizon={HORIZON}", "sim.slip_std=0.0"])
    return NavEnv(cfg)


def test_geodesic_progress_pays_for_the_door_not_the_wall(geo_env):
    """Office: a start in the room next to a goal cell, the wall between them and the route
    through a door behind the robot. One 0.1 m step straight at the goal (at the wall) costs,
    one along the route pays; the straight-line potential would pay for the wall."""
    env = geo_env
    with pytest.raises(ConfigError, match="env.progress_distance = 'manhattan'.*'euclidean', 'geodesic'"):
        paper_config(["env.progress_distance=manhattan"])
    goals = env.arrays.goal_cells_np[0]
    step_m = 0.1  # 1 m/s for one 0.1 s control step

    @jax.jit
    def potential(gi, xy):  # (P,) geodesic distance of goal cell gi at points xy (P, 2)
        field = env.geo_fields[0, gi]
        return jax.vmap(lambda p: geodesic.bilinear(field, p, geodesic.COARSE_CELL_M, env.geo_step_m))(xy)

    # the (start, goal cell) pair 2-6 m apart where a step straight at the goal adds the most
    starts = env.worlds[0].free_cells_m
    best = (-np.inf, None, None)
    for gi in range(0, len(goals), 4):
        d = np.linalg.norm(starts - goals[gi], axis=1)
        u = (goals[gi] - starts) / np.maximum(d, 1e-6)[:, None]
        gain = np.asarray(potential(gi, jnp.asarray(starts + step_m * u))) - np.asarray(potential(gi, jnp.asarray(starts)))
        gain = np.where((d > 2.0) & (d < 6.0), gain, -np.inf)  # fixed shapes: one compile
        k = int(np.argmax(gain))
        if gain[k] > best[0]:
            best = (gain[k], gi, starts[k])
    _, gi, start = best
    goal = goals[gi]
    straight = float(np.linalg.norm(goal - start))
    assert float(potential(gi, jnp.asarray(start[None]))[0]) > 2 * straight
    # a wall between them: the segment crosses occupied cells
    w = env.worlds[0]
    seg = start + np.linspace(0, 1, 200)[:, None] * (goal - start)
    assert w.occupancy[(seg[:, 1] / w.cell_m).astype(int), (seg[:, 0] / w.cell_m).astype(int)].any()
    # the heading that descends the field fastest: toward the door
    yaws = np.linspace(-np.pi, np.pi, 64, endpoint=False)
    ahead = start + step_m * np.stack([np.cos(yaws), np.sin(yaws)], 1)
    door_yaw = yaws[int(np.argmin(np.asarray(potential(gi, jnp.asarray(ahead)))))]
    goal_yaw = float(np.arctan2(*(goal - start)[::-1]))

    reset_to, step = jax.jit(env.reset_to), jax.jit(env.step)
    rewards = {}
    for name, yaw in (("wall", goal_yaw), ("door", door_yaw)):
        s0 = reset_to(jax.random.PRNGKey(0), jnp.asarray([*start, yaw], jnp.float32), jnp.asarray(goal))
        assert int(s0.pipeline_state.goal_index) == gi
        s1 = step(s0, jnp.asarray([1.0, 0.0]))
        assert not bool(s1.info["collision"])
        p0, p1 = start, np.asarray(s1.info["pose"][:2])
        np.testing.assert_allclose(np.linalg.norm(p1 - p0), step_m, atol=1e-4)
        want = -0.01 + float(potential(gi, jnp.asarray(p0[None]))[0] - potential(gi, jnp.asarray(p1[None]))[0])
        assert float(s1.reward) == pytest.approx(want, abs=1e-4)
        rewards[name] = (float(s1.reward), -0.01 + np.linalg.norm(goal - p0) - np.linalg.norm(goal - p1))
    (wall_geo, wall_euclid), (door_geo, _) = rewards["wall"], rewards["door"]
    assert wall_geo < -0.05 and door_geo > 0.05
    assert wall_euclid > 0.05  # the straight-line potential pays for driving at the wall

    # a goal farther than GOAL_SNAP_M from every goal cell: the straight line, goal_index -1
    far = np.min(np.linalg.norm(starts[:, None] - goals[None], axis=-1), axis=1)
    odd = starts[int(np.argmax(far))]
    assert far.max() > geodesic.COARSE_CELL_M
    s0 = reset_to(jax.random.PRNGKey(0), jnp.asarray([*start, goal_yaw], jnp.float32), jnp.asarray(odd))
    assert int(s0.pipeline_state.goal_index) == -1
    s1 = step(s0, jnp.asarray([1.0, 0.0]))
    p1 = np.asarray(s1.info["pose"][:2])
    assert float(s1.reward) == pytest.approx(-0.01 + np.linalg.norm(odd - start) - np.linalg.norm(odd - p1), abs=1e-4)


def test_batched_auto_reset_draws_fresh_episodes(env):
    auto = BatchedAutoReset(env, 4)
    reset, step = jax.jit(auto.reset), jax.jit(auto.step)
    s = reset(jax.random.PRNGKey(4))
    first_goals = np.asarray(s.info["goal"])
    still = jnp.zeros((4, 2))
    for t in range(HORIZON):
        prev_obs = s.obs
        s = step(s, still)
        if t < HORIZON - 1:
            np.testing.assert_array_equal(np.asarray(s.info["final_obs"]), np.asarray(s.obs))
    assert np.all(np.asarray(s.done) == 1) and np.all(np.asarray(s.info["truncated"]))
    # a fresh start and goal, not the cached first ones; the final observation kept
    assert not np.allclose(np.asarray(s.info["goal"]), first_goals)
    assert np.all(np.asarray(s.pipeline_state.t) == 0)
    assert not np.allclose(np.asarray(s.info["final_obs"]), np.asarray(s.obs))
    np.testing.assert_array_equal(np.asarray(s.info["goal"]), np.asarray(s.pipeline_state.goal_xy))
    del prev_obs


def test_no_nan_when_every_ray_drops():
    cfg = paper_config(["world.name=lab", "degrade.p_drop=1.0", "env.horizon=5"])
    env = NavEnv(cfg)
    s = jax.jit(env.reset)(jax.random.PRNGKey(0))
    s = jax.jit(env.step)(s, jnp.array([1.0, 0.2]))
    obs = np.asarray(s.obs)
    assert np.isfinite(obs).all() and np.all(obs[:720] == NULL_RANGE_M) and not np.asarray(s.info["valid"]).any()


def test_world_frame_odometry_variant():
    cfg = paper_config(["world.name=lab", "env.odom_frame=world"])
    env = NavEnv(cfg)
    s = jax.jit(env.reset)(jax.random.PRNGKey(5))
    np.testing.assert_allclose(np.asarray(s.obs[720:723]), np.asarray(s.info["pose"]), atol=1e-6)


def test_registered_brax_env_runs_in_brax_training_wrappers():
    from brax import envs
    from brax.envs.base import Env, State
    from brax.envs.wrappers import training

    cfg = paper_config(["world.name=office", "env.horizon=1500"])
    # the registry builds the world it is named after, from the given config and overrides
    raw = envs.get_environment("qsne_lab", cfg=cfg, overrides=["world.seed=7"])
    assert isinstance(raw, Env) and isinstance(raw, NavEnv)
    assert (raw.cfg.world.name, raw.cfg.world.seed, raw.cfg.env.horizon) == ("lab", 7, 1500)
    assert (raw.observation_size, raw.action_size, raw.backend, raw.unwrapped) == (725, 2, "mjx", raw)
    assert isinstance(jax.jit(raw.reset)(jax.random.PRNGKey(1)), State)
    env = training.wrap(raw, episode_length=3, action_repeat=1)
    s = jax.jit(env.reset)(jax.random.split(jax.random.PRNGKey(0), 3))
    step = jax.jit(env.step)
    for _ in range(3):
        s = step(s, jnp.zeros((3, 2)))
    assert s.obs.shape == (3, 725)
    assert np.all(np.asarray(s.info["truncation"]) == 1) and np.all(np.asarray(s.info["steps"]) == 3)


def test_step_keeps_metrics_a_wrapper_added(env, fns):
    # Brax's EpisodeWrapper adds metrics["reward"] and reads it back after every step
    reset_to, step = fns
    cell = env.worlds[0].free_cells_m[0]
    s = reset_to(jax.random.PRNGKey(0), jnp.array([*cell, 0.0], jnp.float32), jnp.asarray(cell, jnp.float32))
    s = s.replace(metrics=dict(s.metrics, reward=jnp.float32(3.0)))
    n = step(s, jnp.zeros(2))  # standing on the goal: success, no contact
    assert set(n.metrics) == {"reward", "success", "collision"} and float(n.metrics["reward"]) == 3.0
    assert float(n.metrics["success"]) == 1.0 and float(n.metrics["collision"]) == 0.0


def test_bad_config_value_is_a_clear_error():
    with pytest.raises(ConfigError, match="degrade.condition = 'fog'.*'both'"):
        paper_config(["degrade.condition=fog"])
    with pytest.raises(ValueError, match="unknown world"):
        NavEnv(paper_config(["world.name=moon"]))
    with pytest.raises(ValueError, match="whole multiple"):
        NavEnv(paper_config(["sim.sim_dt_s=0.03"]))


def test_waypoint_goal_input_leads_along_the_path(geo_env):
    """``env.goal_input = "waypoint"``: d_t's offset points at a cell a few metres down the
    goal's field (lower than the robot's by about that much), the goal itself near the goal;
    hopping from waypoint to waypoint reaches every goal of a few evaluation-like episodes."""
    cfg = dataclasses.replace(geo_env.cfg, env=dataclasses.replace(geo_env.cfg.env, goal_input="waypoint"))
    env = NavEnv(cfg)
    target, reset, dist = jax.jit(env.target_xy), jax.jit(env.reset), jax.jit(env.progress_distance)  # eager: seconds
    for trial in range(6):
        s = reset(jax.random.PRNGKey(10_000 + trial))
        ps = s.pipeline_state
        goal = np.asarray(ps.goal_xy)
        pose = np.asarray(s.info["pose"])
        way = np.asarray(target(ps.layout, ps.goal_index, ps.goal_xy, jnp.asarray(pose[:2])))
        # the observation is the waypoint in the body frame
        np.testing.assert_allclose(np.asarray(s.obs[720:723]), np.asarray(goal_in_body(jnp.asarray(pose), jnp.asarray(way))),
                                   atol=1e-5)
        xy = pose[:2]
        for hop in range(40):
            way = np.asarray(target(ps.layout, ps.goal_index, ps.goal_xy, jnp.asarray(xy, jnp.float32)))
            if np.array_equal(way, goal):
                break
            gain = float(dist(ps.layout, ps.goal_index, ps.goal_xy, jnp.asarray(xy, jnp.float32))
                         - dist(ps.layout, ps.goal_index, ps.goal_xy, jnp.asarray(way)))
            assert 1.5 < gain < 3.0  # 8 moves of 0.25-0.35 m down the field
            xy = way
        assert np.array_equal(way, goal), trial
    with pytest.raises(ConfigError, match='goal_input = "waypoint" needs env.odom_frame = "body"'):
        paper_config(["env.goal_input=waypoint", "env.odom_frame=world"])


def test_chassis_clearance_hand_values():
    """A straight wall seen by the clean scan: in front at x = 1 m the capsule's tip (0.16 m
    segment + 0.335 m radius) is 0.505 m away; at the side, y = 0.6 m, its flank is 0.265 m away."""
    from qsne_jax.env.nav import chassis_clearance_m

    theta = 2 * np.pi * np.arange(720) / 720
    with np.errstate(divide="ignore"):
        front = np.where(np.cos(theta) > 1e-6, 1.0 / np.cos(theta), np.inf)
        left = np.where(np.sin(theta) > 1e-6, 0.6 / np.sin(theta), np.inf)
    front, left = np.minimum(front, 30.0), np.minimum(left, 30.0)
    assert float(chassis_clearance_m(jnp.asarray(front, jnp.float32))) == pytest.approx(1.0 - 0.16 - 0.335, abs=1e-3)
    assert float(chassis_clearance_m(jnp.asarray(left, jnp.float32))) == pytest.approx(0.6 - 0.335, abs=1e-3)
    both = np.minimum(front, left)
    assert float(chassis_clearance_m(jnp.asarray(both, jnp.float32))) == pytest.approx(0.265, abs=1e-3)


def test_clearance_charge_near_a_wall(env, fns):
    """reward_clearance charges a step that ends near a wall and nothing far from walls."""
    cfg = dataclasses.replace(env.cfg, env=dataclasses.replace(env.cfg.env, reward_clearance=-0.1))
    near_env = NavEnv(cfg)
    reset_to, step = jax.jit(near_env.reset_to), jax.jit(near_env.step)
    from qsne_jax.env.nav import CLEARANCE_SAFE_M, chassis_clearance_m

    cells = near_env.worlds[0].free_cells_m
    charged = 0
    for xy in cells[:: max(1, len(cells) // 40)]:
        s0 = reset_to(jax.random.PRNGKey(0), jnp.asarray([*xy, 0.0], jnp.float32), jnp.asarray(xy + 5.0))
        s1 = step(s0, jnp.zeros(2))
        if bool(s1.info["collision"]):
            continue
        c = float(chassis_clearance_m(s1.info["clean_scan"]))
        charged += c < CLEARANCE_SAFE_M
        # standing still: no approach, so the step and no-progress terms, plus the charge
        want = env.cfg.env.reward_step + env.cfg.env.reward_no_progress - 0.1 * max(0.0, 1.0 - c / CLEARANCE_SAFE_M)
        assert float(s1.reward) == pytest.approx(want, abs=1e-5), (xy, c)
    assert charged >= 2


def test_training_time_limit_scales_with_the_start_distance(env):
    """env.train_horizon_per_m: an episode reset under a curriculum cap truncates after
    100 + k * d0 steps (d0 the start's progress distance), one reset without a cap (evaluation)
    after env.horizon; truncation happens on the step that reaches the limit."""
    cfg = dataclasses.replace(env.cfg, env=dataclasses.replace(env.cfg.env, horizon=2000, train_horizon_per_m=10.0))
    tenv = NavEnv(cfg)
    reset, step = jax.jit(tenv.reset), jax.jit(tenv.step)
    key = jax.random.PRNGKey(7)
    train = reset(key, jnp.float32(4.0))
    ps = train.pipeline_state
    d0 = float(tenv.progress_distance(ps.layout, ps.goal_index, ps.goal_xy, train.info["pose"][:2]))
    assert int(ps.t_limit) == int(np.ceil(100 + 10.0 * d0)) < 2000
    assert int(reset(key).pipeline_state.t_limit) == 2000
    for t, want in ((int(ps.t_limit) - 2, False), (int(ps.t_limit) - 1, True)):
        s = train.replace(pipeline_state=ps.replace(t=jnp.int32(t)))
        nxt = step(s, jnp.zeros(2))
        assert bool(nxt.info["truncated"]) is want and bool(nxt.done) is want
    # off (0): the horizon for every episode
    assert int(jax.jit(env.reset)(key, jnp.float32(4.0)).pipeline_state.t_limit) == env.cfg.env.horizon


def _drive(env, steps, key=3):
    """A reset and ``steps`` steps of a fixed arc: (states) with slip noise on."""
    reset, step = jax.jit(env.reset), jax.jit(env.step)
    s = reset(jax.random.PRNGKey(key))
    out = [s]
    for _ in range(steps):
        s = step(s, jnp.array([0.6, 0.3]))
        out.append(s)
    return out


def test_odometry_localisation_without_drift_is_the_true_pose():
    base = ["world.name=lab", "env.horizon=50", "env.goal_input=goal"]
    true_run = _drive(NavEnv(paper_config(base)), 12)
    odo_run = _drive(NavEnv(paper_config(base + ["env.localisation=odometry", "env.odom_drift_scale=0"])), 12)
    for a, b in zip(true_run, odo_run):
        # the same physics, scans and noise: only the pose source differs, and here it is exact
        np.testing.assert_array_equal(np.asarray(a.info["pose"]), np.asarray(b.info["pose"]))
        np.testing.assert_array_equal(np.asarray(a.obs[:720]), np.asarray(b.obs[:720]))
        np.testing.assert_allclose(np.asarray(b.info["pose_estimate"]), np.asarray(a.info["pose"]), atol=1e-4)
        np.testing.assert_allclose(np.asarray(b.obs[720:]), np.asarray(a.obs[720:]), atol=1e-3)
    assert "pose_estimate" not in true_run[0].info and true_run[0].pipeline_state.odom_pose is None


def test_goal_input_comes_from_the_estimate_not_the_true_pose(geo_env):
    """With drift, d_t's goal part is the hand-computed offset of the waypoint read at the
    dead-reckoned pose, seen from it; the true pose would give something else."""
    cfg = dataclasses.replace(geo_env.cfg, env=dataclasses.replace(geo_env.cfg.env, goal_input="waypoint",
                                                                    localisation="odometry", odom_drift_scale=30.0))
    env = NavEnv(cfg)
    s = _drive(env, 15, key=10_000)[-1]
    ps, est, pose = s.pipeline_state, s.info["pose_estimate"], s.info["pose"]
    assert float(jnp.linalg.norm(est[:2] - pose[:2])) > 0.05  # it has drifted
    want = goal_in_body(est, env.target_xy(ps.layout, ps.goal_index, ps.goal_xy, est[:2]))
    leak = goal_in_body(pose, env.target_xy(ps.layout, ps.goal_index, ps.goal_xy, pose[:2]))
    np.testing.assert_allclose(np.asarray(s.obs[720:723]), np.asarray(want), atol=1e-5)
    assert np.abs(np.asarray(s.obs[720:722]) - np.asarray(leak[:2])).max() > 0.02


def test_dead_reckoning_matches_the_numpy_odometry_model():
    """The env's jitted step against sim/odometry.py on the same true motions and normals: the
    estimate is the start composed with each measured motion."""
    from qsne_jax.sim import odometry

    env = NavEnv(paper_config(["world.name=lab", "env.horizon=50", "env.goal_input=goal", "env.localisation=odometry",
                               "env.odom_drift_scale=5"]))
    run = _drive(env, 10)
    drift = odometry.scaled(odometry.DEFAULT_DRIFT, 5.0)
    est = np.asarray(run[0].info["pose"], np.float64)
    for a, b in zip(run[:-1], run[1:]):
        z = np.asarray(jax.random.normal(jax.random.fold_in(a.pipeline_state.rng, 1), (4,)), np.float64)
        d = odometry.relative(np.asarray(a.info["pose"], np.float64), np.asarray(b.info["pose"], np.float64))
        est = odometry.compose(est, odometry.measured_motion(d, drift, z))
        np.testing.assert_allclose(np.asarray(b.info["pose_estimate"]), est, atol=2e-4)
    assert np.abs(est - np.asarray(run[-1].info["pose"])).max() > 1e-3  # and it is not the truth


def test_bad_localisation_settings_name_the_key():
    with pytest.raises(ConfigError, match="env.localisation = 'gps' is not valid"):
        paper_config(["env.localisation=gps"])
    with pytest.raises(ConfigError, match=r"env.odom_drift_scale \(-1.0\) must be"):
        paper_config(["env.odom_drift_scale=-1.0"])
