"""experiments/learn_office.py's training curves: wall seconds run on across a resumed run's
parts (each part's first chunk, compile included, counted from its steps_per_s), and the updates
a resumed part redoes replace the earlier rows; the seed mean of its figure (logs/plot.py)."""

import importlib.util
from pathlib import Path

import numpy as np

from qsne_jax.logs.mcap_log import TrainLogWriter
from qsne_jax.logs.plot import seed_mean

_SCRIPT = Path(__file__).resolve().parents[2] / "experiments" / "learn_office.py"
_spec = importlib.util.spec_from_file_location("learn_office", _SCRIPT)
learn = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(learn)

PER_UPDATE = 100  # env steps per update and seed


def _part(path, updates, t_s, sps):
    """Chunks of 2 updates, chunk j logged at t_s[j] (Unix s) at sps env steps/s per seed."""
    with TrainLogWriter(path) as log:
        for j, t in enumerate(t_s):
            u = np.array(updates[2 * j: 2 * j + 2], float)
            m = dict(step=np.stack([u * PER_UPDATE] * 2), success_rate=np.stack([u / 10, u / 20]),
                     collision_rate=np.full((2, 2), 0.1), episode_length=np.full((2, 2), 50.0),
                     curriculum_goal_max_m=np.full((2, 2), 4.0), steps_per_s=np.full((2, 2), sps))
            log.log_train_metrics_per_seed(m, [0, 1], log_time_ns=int(t * 1e9))


def test_wall_seconds_continue_across_a_resume_and_redone_updates_win(tmp_path):
    # part 1: updates 1-4 in chunks logged at t = 1000 and 1002 s; a chunk of 2 updates at
    # 100 steps/s takes 2 s, so the part started at 998 s. It was stopped after checkpointing
    # update 2; part 2 redoes 3-4 and goes on to 6, its first chunk taking 4 s (50 steps/s).
    _part(tmp_path / "train.mcap", [1, 2, 3, 4], [1000.0, 1002.0], 100.0)
    _part(tmp_path / "train_resumed_2.mcap", [3, 4, 5, 6], [5000.0, 5001.0], 50.0)
    c = learn.curves(tmp_path, [0, 1], PER_UPDATE)
    assert set(c) == {"0", "1"}
    s0 = c["0"]
    assert s0["step"] == [100.0, 200.0, 300.0, 400.0, 500.0, 600.0]
    # part 1 ran 4 s (998 -> 1002), so part 2 starts at 4 s: its first chunk's rows at 4 + 4 s;
    # the writer spreads a later chunk's rows between the previous chunk's time and its own
    # (5000.5 and 5001 s)
    np.testing.assert_allclose(s0["wall_s"], [2.0, 2.0, 8.0, 8.0, 8.5, 9.0])
    np.testing.assert_allclose(c["1"]["success_rate"], [0.05, 0.1, 0.15, 0.2, 0.25, 0.3])


def test_seed_mean_skips_missing_values_and_leaves_an_all_missing_update_nan_without_a_warning():
    import warnings

    rows = [np.array([np.nan, 1.0, 2.0, np.nan]), np.array([np.nan, 3.0, np.nan, 0.5])]
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # np.nanmean raised "Mean of empty slice" at index 0
        m = seed_mean(rows)
    assert np.isnan(m[0])
    np.testing.assert_allclose(m[1:], [2.0, 2.0, 0.5])
