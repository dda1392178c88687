"""experiments/peer_brax_ppo.py: Brax's own PPO trainer runs on our env through the script's
functions and our observation stack (fused scan, clearance input, optional shield), and the
fresh auto-reset it trains with starts a new start/goal after an episode."""

import importlib.util
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from qsne_jax import obs_layout
from qsne_jax.agent import policy, scan_fusion, shield
from qsne_jax.env.nav import NavEnv
from conftest import paper_config

_SCRIPT = Path(__file__).resolve().parents[2] / "experiments" / "peer_brax_ppo.py"
_spec = importlib.util.spec_from_file_location("peer_brax_ppo", _SCRIPT)
peer = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(peer)

# 4 envs x 4 steps per update (16 env steps), minibatches of 2 sequences, 6-step episodes
TINY = ["world.name=lab", "env.horizon=6", "ppo.num_envs=4", "ppo.rollout_steps=4", "ppo.num_minibatches=2",
        "ppo.epochs=1", "agent.scan_fusion_scans=3", "agent.clearance_input=true"]


def test_brax_ppo_two_iterations_on_our_env():
    cfg = paper_config(TINY)
    b = peer.budget(cfg, steps=32, evals=2)
    assert (b["updates"], b["intervals"], b["env_steps"]) == (2, 2, 32)
    kwargs = peer.brax_kwargs(cfg, b["env_steps"], b["intervals"], seed=0)
    make_policy, points, metrics = peer.train_brax(cfg, kwargs, quiet=True)
    assert [p["env_steps"] for p in points] == [0, 16, 32]
    assert points[0]["wall_s"] == 0.0 and 0 < points[1]["wall_s"] < points[2]["wall_s"]
    assert [m["env_steps"] for m in metrics] == [16, 32]
    assert all(np.isfinite(v) for m in metrics for v in m.values()) and "training/total_loss" in metrics[0]
    # trained params moved; the masked trial rollout scores them
    moved = jax.tree.map(lambda a, b: np.abs(np.asarray(a) - np.asarray(b)).max(), points[0]["params"][1], points[2]["params"][1])
    assert max(jax.tree.leaves(moved)) > 0
    # Brax's policy reads our network observation: 725 + 63 clearance inputs
    assert points[0]["params"][0].mean.shape[-1] == obs_layout.OBS_SIZE + shield.NV * shield.NW
    succ, coll, shield_rate = peer.brax_trials(cfg, make_policy, 3)(points[-1]["params"])
    r = peer.rates(succ, coll, shield_rate)
    assert r["trials"] == 3 and abs(r["success_rate"] + r["collision_rate"] + r["timeout_rate"] - 1) < 1e-9
    assert r["shield_rate"] == 0.0  # shield off
    # evaluate's controller is the stack Brax trained on: the same outcomes as stepping the
    # OurObservation wrapper (its training stack) with the policy, counting until each trial's
    # first done, with the shield off and on
    from qsne_jax.config import with_overrides
    from qsne_jax.env.episodes import trial_keys
    from qsne_jax.evaluate.trials import TRIAL_KEY_BASE

    act = make_policy(points[-1]["params"], deterministic=True)
    for c in (cfg, with_overrides(cfg, ["agent.shield=true"])):
        env = peer.OurObservation(peer.brax_wrappers.VmapWrapper(NavEnv(c)), c)
        s = jax.jit(env.reset)(trial_keys(3, TRIAL_KEY_BASE))
        step = jax.jit(env.step)
        active, succ_ref, coll_ref, shielded, steps = np.ones(3, bool), np.zeros(3, bool), np.zeros(3, bool), np.zeros(3), np.zeros(3)
        for _ in range(c.env.horizon):
            a, _ = act(s.obs, jax.random.PRNGKey(0))
            s = step(s, peer.unit_to_command(a, c.sim))
            succ_ref |= active & np.asarray(s.info["success"])
            coll_ref |= active & np.asarray(s.info["collision"])
            shielded += active & np.asarray(s.info["shielded"])
            steps += active
            active &= ~(np.asarray(s.done) > 0)
        got = peer.brax_trials(c, make_policy, 3)(points[-1]["params"])
        np.testing.assert_array_equal(got[0], succ_ref)
        np.testing.assert_array_equal(got[1], coll_ref)
        np.testing.assert_allclose(got[2], shielded / np.maximum(steps, 1), atol=1e-6)


def test_our_observation_stack_is_our_agents():
    """The wrapper's observation is policy.fuse_batch of the env's raw observations, step by step
    with the history carried (the same fused scan and clearances our agent reads), and with the
    shield on the flag marks the steps whose command the shield changed."""
    cfg = paper_config(["world.name=lab", "agent.scan_fusion_scans=3", "agent.clearance_input=true",
                             "agent.shield=true", "sim.slip_std=0.0"])
    env = peer.OurObservation(peer.brax_wrappers.VmapWrapper(NavEnv(cfg)), cfg)
    reset, step = jax.jit(env.reset), jax.jit(env.step)
    fuse = jax.jit(policy.fuse_batch, static_argnames="cfg")
    filt = jax.jit(shield.filter_batch, static_argnums=(2, 3))
    s = reset(jax.random.split(jax.random.PRNGKey(1), 3))
    fusion = scan_fusion.init_state(3, (3,))
    fusion, want = fuse(fusion, s.info["raw_obs"], jnp.ones(3, bool), cfg=cfg)
    np.testing.assert_allclose(np.asarray(s.obs), np.asarray(want), atol=1e-6)
    assert s.obs.shape == (3, env.observation_size)
    cmd = jnp.array([[2.0, 0.0], [0.3, 0.5], [1.0, -1.0]])
    for _ in range(4):
        safe = filt(obs_layout.scan(s.obs), cmd, cfg.sim.max_v_mps, cfg.sim.max_w_radps)
        s = step(s, cmd)
        np.testing.assert_array_equal(np.asarray(s.info["shielded"]), np.asarray(jnp.any(safe != cmd, axis=-1)))
        fusion, want = fuse(fusion, s.info["raw_obs"], s.done > 0, cfg=cfg)
        np.testing.assert_allclose(np.asarray(s.obs), np.asarray(want), atol=1e-5)


def test_fresh_reset_after_an_episode_ends():
    cfg = paper_config(["world.name=lab", "env.horizon=3", "sim.slip_std=0.0"])
    env = peer.wrap_for_brax(cfg)(NavEnv(cfg), episode_length=cfg.env.horizon)
    reset, step = jax.jit(env.reset), jax.jit(env.step)
    s = reset(jax.random.split(jax.random.PRNGKey(3), 4))
    first_goal = np.asarray(s.pipeline_state.goal_xy)
    still = jnp.array([[-1.0, 0.0]] * 4)  # unit action -> v = 0, w = 0
    np.testing.assert_allclose(np.asarray(peer.unit_to_command(still, cfg.sim)), 0.0, atol=1e-7)
    for _ in range(3):
        s = step(s, still)
    # the horizon ended every episode: a truncation (not a termination) for Brax's GAE ...
    assert np.all(np.asarray(s.done) == 1) and np.all(np.asarray(s.info["truncation"]) == 1)
    # ... and each env starts over with a new goal, not Brax's cached first one
    new_goal = np.asarray(s.pipeline_state.goal_xy)
    assert np.all(np.linalg.norm(new_goal - first_goal, axis=1) > 1e-3)
    np.testing.assert_array_equal(np.asarray(s.info["goal"]), new_goal)
    assert np.all(np.asarray(s.pipeline_state.t) == 0)
    s = step(s, still)
    assert np.all(np.asarray(s.done) == 0) and np.all(np.asarray(s.info["steps"]) == 1)
    np.testing.assert_array_equal(np.asarray(s.pipeline_state.goal_xy), new_goal)


def test_equal_wall_clock_uses_the_latest_snapshot_trained_by_then():
    def curve(points):
        return [dict(env_steps=i * 10, wall_s=w, success_rate=s, collision_rate=1 - s, timeout_rate=0.0)
                for i, (w, s) in enumerate(points)]

    # seed 0: brax fast and weak, ours slow and strong; seed 1 the same shape, other numbers
    runs = [dict(brax_ppo=dict(curve=curve([(0, 0.0), (10, 0.2), (20, 0.3), (30, 0.3)])),
                 qsne=dict(curve=curve([(0, 0.1), (25, 0.8), (50, 0.9), (75, 1.0)]))),
            dict(brax_ppo=dict(curve=curve([(0, 0.0), (12, 0.1), (24, 0.2), (36, 0.4)])),
                 qsne=dict(curve=curve([(0, 0.0), (20, 0.6), (40, 0.7), (60, 0.9)])))]
    rows = peer.equal_wall_clock(runs, every_s=10.0)
    # up to the shorter run's end over both seeds: brax seed 0 ends at 30 s
    assert [r["wall_s"] for r in rows] == [0.0, 10.0, 20.0, 30.0]
    assert [r["brax_ppo"] for r in rows] == [[0.0, 0.0], [0.2, 0.0], [0.3, 0.1], [0.3, 0.2]]
    assert [r["qsne"] for r in rows] == [[0.1, 0.0], [0.1, 0.0], [0.1, 0.6], [0.8, 0.6]]
    np.testing.assert_allclose([r["qsne_mean"] for r in rows], [0.05, 0.05, 0.35, 0.7])
    m = peer.mean_curve([runs[0]["qsne"]["curve"], runs[1]["qsne"]["curve"]])
    assert [p["env_steps"] for p in m] == [0, 10, 20, 30] and m[1]["wall_s"] == 22.5
    np.testing.assert_allclose([p["success_rate"] for p in m], [0.05, 0.7, 0.8, 0.95])


def test_segments_compare_the_seed_means_exactly_between_snapshots():
    def curve(points):
        return [dict(env_steps=i * 10, wall_s=w, success_rate=s, collision_rate=1 - s, timeout_rate=0.0)
                for i, (w, s) in enumerate(points)]

    # brax leads only on [5, 8) s, shorter than any grid step one would pick
    runs = [dict(brax_ppo=dict(curve=curve([(0, 0.0), (5, 0.4), (20, 0.5)])),
                 qsne=dict(curve=curve([(0, 0.2), (8, 0.9), (30, 1.0)]))),
            dict(brax_ppo=dict(curve=curve([(0, 0.2), (6, 0.2), (25, 0.3)])),
                 qsne=dict(curve=curve([(0, 0.2), (8, 0.5), (40, 0.7)])))]
    rows = peer.segments(runs)
    # breakpoints 0, 5, 6, 8 up to the shorter end (20 s); brax's mean does not change at 6 s
    # (seed 1: 0.2 -> 0.2), so [5, 8) is one row
    got = [(r["t0_s"], r["t1_s"], round(r["brax_ppo_mean"], 6), round(r["qsne_mean"], 6)) for r in rows]
    assert got == [(0, 5, 0.1, 0.2), (5, 8, 0.3, 0.2), (8, 20, 0.3, 0.7)]
