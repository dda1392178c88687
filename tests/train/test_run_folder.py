"""Run folders: written by a run, read back to the same config, seeds and params."""

import jax
import numpy as np
import pytest

from qsne_jax.train import checkpoint, run_folder
from qsne_jax.train.loop import Trainer, train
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
