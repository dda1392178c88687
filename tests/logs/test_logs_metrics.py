"""logs/metrics.py's evaluation-metrics contract (not test_metrics.py: pytest needs unique basenames, and
tests/mapping/test_metrics.py has it): a trial row carries exactly the registered metrics plus the
trial's script, and the summaries read the registry's kinds."""

import numpy as np

from qsne_jax.evaluate import stats
from qsne_jax.evaluate.trials import Episodes, trial_metrics
from qsne_jax.logs.metrics import EVAL_METRICS, EVAL_NAMES

SCRIPT = {"trial", "layout", "start_x_m", "start_y_m", "goal_x_m", "goal_y_m"}


def _episodes(n=2, t=5):
    z = np.zeros((t, n))
    pose = np.zeros((t, n, 3))
    pose[:, :, 0] = np.arange(t)[:, None] * 0.1
    est = pose.copy()
    est[:, 1, 1] = 0.2  # trial 1's estimate is 0.2 m off
    return Episodes(active=z > -1, noisy_m=np.zeros((t, n, 0)), valid=np.zeros((t, n, 0), bool),
                    corrected_m=np.zeros((t, n, 0)), clean_m=np.zeros((t, n, 0)), pose=pose, pose_estimate=est,
                    cmd_vel=np.zeros((t, n, 2)), triggered=z > 0, shielded=np.stack([[0, 1]] * t) > 0,
                    goal=np.ones((n, 2)), layout=np.zeros(n, int), success=np.array([True, False]),
                    collision=np.array([False, True]), collisions=np.array([0, 1]), steps=np.array([5, 3]), path_length_m=np.array([0.4, 0.2]),
                    staleness_s=np.full(n, np.nan))


def test_trial_rows_carry_the_registered_metrics_and_the_script_only():
    rows = trial_metrics(_episodes(), 0.1)
    assert all(set(r) == set(EVAL_NAMES) | SCRIPT for r in rows)
    a, b = rows
    assert (a["success"], a["collisions"], a["timeout"], a["time_to_goal_s"]) == (True, 0, False, 0.5)
    assert b["collisions"] == 1 and np.isnan(b["time_to_goal_s"]) and b["shield_rate"] == 1.0
    assert a["loc_error_max_m"] == 0.0 and abs(b["loc_error_final_m"] - 0.2) < 1e-12


def test_summaries_read_the_registry():
    for m in EVAL_METRICS:
        higher, binary, successes_only = stats.METRICS[m.name]
        assert higher == {1: True, -1: False, 0: None}[m.better]
        assert (binary, successes_only) == (m.binary, m.successes_only) and m.doc and m.unit
    assert stats.METRICS["success"][1] and stats.METRICS["path_length_m"][2]
