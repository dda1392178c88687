"""Run folders: written by a run, read back to the same config, seeds and params."""

import jax
import numpy as np
import pytest

from qsne_jax.train import checkpoint, run_folder
from qsne_jax.train.loop import Trainer, train
from qsne_jax.config import replace
from qsne_jax.errors import QsneError
from conftest import paper_config


def test_params_read_back_are_the_checkpointed_ones(tmp_path, tiny_train):
    cfg = paper_config(tiny_train)
    run = train(cfg, [3, 5], tmp_path / "run", max_updates=1, quiet=True)
    got_cfg, seeds, params, update = run_folder.load_params(run)
    assert got_cfg == cfg and seeds == [3, 5] and update == 1
    # the params template is built from the config alone; the values must be the trained state's
    ts, _ = checkpoint.load(checkpoint.latest(run), Trainer(cfg, [3, 5]).state_template())
    want, got = jax.tree_util.tree_flatten_with_path(ts.params)[0], jax.tree_util.tree_flatten_with_path(params)[0]
    assert [p for p, _ in want] == [p for p, _ in got]
    for (_, a), (_, b) in zip(want, got):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    assert run_folder.train_log_path(run).is_file()
    assert run_folder.train_log_path(run, 1).name == "train_resumed_1.mcap"
    # a second run into the same folder would mix its checkpoints with these
    with pytest.raises(FileExistsError, match="--resume"):
        run_folder.create(run, cfg, [0])


def test_not_a_run_folder_names_the_missing_file(tmp_path):
    with pytest.raises(FileNotFoundError, match="config.json"):
        run_folder.load_run(tmp_path)
    run_folder.create(tmp_path / "fresh", paper_config(), [0])
    with pytest.raises(FileNotFoundError, match="no checkpoint"):
        run_folder.load_params(tmp_path / "fresh")


def test_runs_of_one_experiment_pool_their_seeds_and_others_are_refused(tmp_path, tiny_train):
    cfg = paper_config(tiny_train)
    a = train(cfg, [3], tmp_path / "a", max_updates=1, quiet=True)
    # log settings do not touch the params: a run that only logs differently pools
    b = train(replace(cfg, log={"eval_trials": cfg.log.eval_trials + 1}), [5, 6], tmp_path / "b", max_updates=1, quiet=True)
    got_cfg, seeds, params, update = run_folder.load_runs([a, b])
    assert got_cfg == cfg and seeds == [3, 5, 6] and update == 1
    pa, pb = run_folder.load_params(a)[2], run_folder.load_params(b)[2]
    for x, y, z in zip(jax.tree.leaves(params), jax.tree.leaves(pa), jax.tree.leaves(pb)):
        np.testing.assert_array_equal(np.asarray(x), np.concatenate([np.asarray(y), np.asarray(z)]))
    with pytest.raises(QsneError, match="seeds repeat"):
        run_folder.load_runs([a, a])
    c = train(replace(cfg, ppo={"lr": cfg.ppo.lr * 2}), [7], tmp_path / "c", max_updates=1, quiet=True)
    with pytest.raises(QsneError, match="another config"):
        run_folder.load_runs([a, c])
