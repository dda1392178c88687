"""evaluate/run.py, the one evaluation path: the policy alone and the policy + shield on the
same trials, the distance bands, and the two-column summary. (Not test_run.py: pytest needs
unique basenames, and tests/baselines/test_run.py has it.)"""

import jax
import numpy as np
import pytest

from qsne_jax.agent import policy
from qsne_jax.agent.semantic_cache import load_tables
from qsne_jax.evaluate import run
from conftest import paper_config


def _params(cfg, seeds):
    tables = load_tables(cfg)
    ps = [policy.init(jax.random.PRNGKey(s), cfg, tables.embeddings.shape[1]) for s in seeds]
    return jax.tree.map(lambda *x: np.stack(x), *ps)


def test_both_columns_on_the_same_trials_and_the_summary():
    # obstacles close all round in the small lab, a fast initial command: the shield has work
    cfg = paper_config(["world.name=lab", "env.horizon=25", "semantic.mode=off", "agent.encoder=mlp",
                             "agent.scan_fusion_scans=3", "agent.action_dist=tanh", "agent.init_action_mean=[1.8, 0.0]",
                             "agent.clearance_input=true"])
    assert not cfg.agent.shield  # the shield column comes from the evaluation, not the config
    rows = run.evaluate_columns(cfg, [0, 1], _params(cfg, [0, 1]), trials=4)
    alone = [r for r in rows if not r["shield"]]
    shielded = [r for r in rows if r["shield"]]
    assert len(alone) == len(shielded) == 2 * 4
    assert run.split_columns(rows) == {"alone": alone, "shield": shielded}
    # the same scripts in both columns: trial i starts from the same pose towards the same goal
    key = lambda r: (r["seed"], r["trial"])
    for a, s in zip(sorted(alone, key=key), sorted(shielded, key=key)):
        assert key(a) == key(s) and (a["start_x_m"], a["goal_x_m"]) == (s["start_x_m"], s["goal_x_m"])
    assert all(r["shield_rate"] == 0.0 for r in alone)
    assert any(r["shield_rate"] > 0.0 for r in shielded)
    # driving at 1.8 m/s into the lab the network alone collides where the shield never lets it
    assert sum(r["collisions"] for r in shielded) <= sum(r["collisions"] for r in alone)
    assert sum(r["collisions"] for r in alone) > 0
    cols = run.column_summaries(rows)
    assert set(cols) == {"alone", "shield"}
    k = sum(r["success"] for r in alone)
    assert cols["alone"]["rates"]["success"]["k"] == k and cols["alone"]["rates"]["success"]["n"] == 8
    assert cols["alone"]["success"]["mean"] == pytest.approx(k / 8)
    text = run.format_summary(dict(world="lab", trials=4, seeds=[0, 1], update=0, start_goal_m=[3.0, 15.0],
                                   summary=cols["alone"], summary_shield=cols["shield"]))
    assert "policy alone" in text and "policy + shield" in text and "lab 3-15 m" in text
    assert "nan" not in text.lower()  # an average over no trial prints "-"


def test_columns_and_bands():
    cfg = paper_config(["world.name=lab", "agent.scan_fusion_scans=3"])
    assert set(run.shield_columns(cfg)) == {"alone", "shield"}
    assert [c.agent.shield for c in run.shield_columns(cfg).values()] == [False, True]
    # without scan fusion there is no shield to evaluate (it reads the fused scan): one column
    assert set(run.shield_columns(paper_config(["world.name=lab"]))) == {"alone"}
    long = run.band_config(cfg, "long")
    assert (long.world.start_goal_min_m, long.world.start_goal_max_m) == (15.0, 40.0)
    short = run.band_config(long, "short")
    assert (short.world.start_goal_min_m, short.world.start_goal_max_m) == (3.0, 15.0)
    with pytest.raises(ValueError, match="band"):
        run.band_config(cfg, "medium")


def test_evaluation_overrides_change_the_test_not_the_network():
    from qsne_jax.config import ConfigError

    cfg = paper_config(["world.name=lab"])
    c = run.evaluation_config(cfg, ["env.localisation=odometry", "env.odom_drift_scale=2", "degrade.condition=clean"])
    assert (c.env.localisation, c.env.odom_drift_scale, c.degrade.condition) == ("odometry", 2.0, "clean")
    assert c.agent == cfg.agent and c.ppo == cfg.ppo
    with pytest.raises(ConfigError, match="an evaluation may only change world, degrade, env, sim.*'agent'"):
        run.evaluation_config(cfg, ["agent.encoder=mlp"])
    with pytest.raises(ConfigError, match="env.localisation = 'gps' is not valid"):
        run.evaluation_config(cfg, ["env.localisation=gps"])


def test_odometry_pose_source_records_its_error_and_the_true_pose_none():
    """The same trials under the true pose and under heavy odometry drift: the true pose's
    estimate error is 0 in every trial, the drifting one's grows to its end (the trial script,
    starts and goals, is the same)."""
    cfg = paper_config(["world.name=lab", "env.horizon=30", "semantic.mode=off", "agent.encoder=mlp",
                        "agent.init_action_mean=[1.0, 0.2]"])  # untrained, but it drives
    params = _params(cfg, [0])
    true_rows = run.evaluate_seeds(cfg, [0], params, trials=3)
    odo = run.evaluation_config(cfg, ["env.localisation=odometry", "env.odom_drift_scale=20"])
    odo_rows = run.evaluate_seeds(odo, [0], params, trials=3)
    assert all(r["loc_error_mean_m"] == r["loc_error_final_m"] == 0.0 for r in true_rows)
    assert [(r["start_x_m"], r["goal_x_m"]) for r in true_rows] == [(r["start_x_m"], r["goal_x_m"]) for r in odo_rows]
    moved = [r for r in odo_rows if r["path_length_m"] > 0.5]
    assert moved and all(r["loc_error_final_m"] > 0.0 and r["loc_error_max_m"] >= r["loc_error_final_m"] for r in moved)
