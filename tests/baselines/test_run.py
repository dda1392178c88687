"""One end-to-end trial per localisation source through the one episode runner and the CLI."""

import json

import numpy as np
import pytest

from qsne_jax.baselines.run import run_baseline
from qsne_jax.cli import main
from qsne_jax.config import ConfigError
from qsne_jax.env import episodes
from qsne_jax.env.nav import NavEnv
from qsne_jax.evaluate.trials import TRIAL_KEY_BASE
from conftest import paper_config

SHORT = ["world.num_layouts=1", "world.start_goal_min_m=3.0", "world.start_goal_max_m=4.0", "env.horizon=120"]


def test_oracle_trials_are_the_eval_trials_and_drive(tmp_path):
    cfg = paper_config(SHORT + ["baseline.localisation=oracle", "degrade.condition=clean"])
    run = run_baseline(cfg, 2)
    start = np.asarray(episodes.trial_states(NavEnv(cfg), 2, TRIAL_KEY_BASE).info["pose"])
    for i, r in enumerate(run.rows):
        # paired with qsne eval: the same start and goal as the agent's trial i
        assert np.allclose([r["start_x_m"], r["start_y_m"]], start[i, :2], atol=1e-5)
        assert r["loc_error_mean_m"] == 0.0 and r["localisation"] == "oracle"
        assert r["path_length_m"] > 1.0  # it drove
        assert r["final_mode"] in ("navigate", "arrived", "aborted") and not r["unreachable"]
        assert r["loop_ms_median"] > 0.0 and np.isfinite(r["loop_ms_p95"])
    assert any(r["success"] for r in run.rows)  # 3-4 m on clean scans with the true pose


def test_env_source_is_the_envs_estimate_and_pairs_with_the_oracle():
    """baseline.localisation "env": the stack drives on the env's own pose source. Under the
    true pose that is the oracle, trial for trial; under heavy odometry drift the stack's
    estimate is the env's dead-reckoned pose, off the truth."""
    base = SHORT + ["degrade.condition=clean"]
    oracle = run_baseline(paper_config(base + ["baseline.localisation=oracle"]), 2)
    same = run_baseline(paper_config(base + ["baseline.localisation=env"]), 2)
    for a, b in zip(oracle.rows, same.rows):
        assert (a["success"], a["steps"], a["path_length_m"]) == (b["success"], b["steps"], b["path_length_m"])
    drift = run_baseline(paper_config(base + ["baseline.localisation=env", "env.localisation=odometry",
                                              "env.odom_drift_scale=30"]), 2)
    assert all(r["loc_error_final_m"] > 0.0 for r in drift.rows if r["path_length_m"] > 0.5)
    assert any(r["path_length_m"] > 0.5 for r in drift.rows)


def test_amcl_through_the_cli(tmp_path):
    pytest.importorskip("amcl", reason="optional extra 'baselines' (Nav2's AMCL bindings) not installed")
    sets = sum((["--set", s] for s in SHORT), [])
    assert main(["baseline", "amcl", "--trials", "1", "--record", "1", "--out", str(tmp_path)] + sets) == 0
    res = json.loads((tmp_path / "baseline_amcl_office_both.json").read_text())
    row = res["rows"][0]
    assert res["amcl"] == "paper" and row["condition"] == "both"
    assert row["amcl_updates"] >= 1 and np.isfinite(row["loc_error_mean_m"])
    assert (tmp_path / "baseline_amcl_office_both.mcap").stat().st_size > 0


def test_slam_through_the_cli(tmp_path):
    pytest.importorskip("gtsam", reason="optional extra 'baselines' (gtsam) not installed")
    pytest.importorskip("karto_scanmatcher", reason="optional extra 'mapping' (karto-scanmatcher) not installed")
    sets = sum((["--set", s] for s in SHORT), [])
    assert main(["baseline", "slam", "--trials", "1", "--record", "1", "--out", str(tmp_path)] + sets) == 0
    row = json.loads((tmp_path / "baseline_slam_office_both.json").read_text())["rows"][0]
    assert row["localisation"] == "slam" and row["amcl_updates"] == 0
    assert row["path_length_m"] > 1.0 and row["slam_keyframes"] >= 2  # it drove, keyframing as it went
    assert row["loc_error_max_m"] < 1.0  # scan matching holds the pose over a 3-4 m trial
    assert (tmp_path / "baseline_slam_office_both.mcap").stat().st_size > 0


def test_bad_source_key():
    with pytest.raises(ConfigError):
        paper_config(["baseline.localisation=gps"])
