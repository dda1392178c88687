"""Evaluation trials: fixed scripts shared by every policy (paired), deterministic, metrics."""

import jax
import numpy as np

from qsne_jax.agent import policy
from qsne_jax.agent.semantic_cache import load_tables
from qsne_jax.env.nav import NavEnv
from qsne_jax.evaluate.stats import summarize
from qsne_jax.evaluate.trials import run_trials, trial_metrics, trial_runner
from conftest import paper_config


def test_trials_are_paired_deterministic_and_scored():
    cfg = paper_config(["world.name=lab", "env.horizon=30", "semantic.mode=off", "agent.encoder=mlp"])
    env = NavEnv(cfg)
    tables = load_tables(cfg)
    p1 = policy.init(jax.random.PRNGKey(1), cfg, tables.embeddings.shape[1])
    p2 = policy.init(jax.random.PRNGKey(2), cfg, tables.embeddings.shape[1])
    det = trial_runner(cfg, env, tables, trials=3)  # one traced program for every params pytree
    a, b, c = det(p1), det(p1), det(p2)
    # same policy twice: identical; another policy meets the same starts and goals
    np.testing.assert_array_equal(a.pose, b.pose)
    np.testing.assert_array_equal(a.goal, c.goal)
    np.testing.assert_array_equal(a.pose[0], c.pose[0])
    assert a.active.shape == (30, 3) and a.noisy_m.shape == (30, 3, 720)
    rows = trial_metrics(a, cfg.sim.ctrl_dt_s)
    for r, n in zip(rows, a.steps):
        assert r["steps"] == n and 1 <= n <= 30
        assert r["collisions"] in (0, 1)
        # an episode that neither reached the goal nor collided ran to the horizon
        if not r["success"] and not r["collisions"]:
            assert n == 30
    # the shield's share of a trial's steps is that of its recorded flags (none without a shield)
    assert a.shielded.shape == (30, 3)
    if not cfg.agent.shield:
        assert not a.shielded.any()
    for i, (r, n) in enumerate(zip(rows, a.steps)):
        assert r["shield_rate"] == float(a.shielded[:n, i].mean())
    # path length equals the summed displacement of the recorded poses
    i = 0
    n = int(a.steps[i])
    moved = np.linalg.norm(np.diff(np.concatenate([a.pose[:n, i, :2], a.pose[n - 1 : n, i, :2]]), axis=0), axis=1).sum()
    assert abs(rows[i]["path_length_m"] - moved) < 0.5
    s = summarize(rows)
    assert s["success"]["mean"] == np.mean([r["success"] for r in rows]) and s["success"]["n"] == 3
    assert s["path_length_m"]["n"] == sum(r["success"] for r in rows)  # over the successful trials only
    for r, start in zip(rows, a.pose[0]):
        assert r["timeout"] == (not r["success"] and not r["collisions"])
        assert (r["start_x_m"], r["start_y_m"]) == (float(start[0]), float(start[1]))
    # the sampled policy: repeatable (fixed noise stream), and it executes mean + std * noise
    d1 = run_trials(cfg, env, p1, tables, trials=3, deterministic=False)
    d2 = trial_runner(cfg, env, tables, trials=3, deterministic=False)(p1)
    np.testing.assert_array_equal(d1.cmd_vel, d2.cmd_vel)
    np.testing.assert_array_equal(d1.pose[0], a.pose[0])
    assert np.abs(d1.cmd_vel[0] - a.cmd_vel[0]).max() > 1e-3


def test_episode_movers_follow_the_simulators_lanes():
    from qsne_jax.config import load_config
    from qsne_jax.env.nav import NavEnv, mover_poses
    from qsne_jax.evaluate.run import episode_movers

    env = NavEnv(paper_config(["world.name=parking", "world.num_layouts=1"]))
    m = episode_movers(env, 0, 12)
    world = env.worlds[0].movers
    assert m["movers_xy"].shape == (12, len(world), 2)
    # step t is at t * ctrl_dt_s on the same lanes the env moves them on
    want = np.asarray(mover_poses(env.arrays, 0, 11 * env.cfg.sim.ctrl_dt_s))[:, :2]
    np.testing.assert_allclose(m["movers_xy"][11], want, rtol=1e-6)
    assert np.ptp(m["movers_xy"][:, world.kind == 1, 0], axis=0).max() > 1.0  # cars drive 5-10 m/s
    car = world.kind == 1
    np.testing.assert_allclose(m["mover_radius_m"][car], np.hypot(world.size_m[car, 0], world.size_m[car, 1]))
    assert episode_movers(NavEnv(paper_config(["world.name=lab"])), 0, 5) == {}
