"""The trainer base: seeds init as their one-seed runs do, and a state from anywhere (init, a
loaded checkpoint) is placed where the chunk program takes it. The placement's point, one
compile on two devices, is checked in test_sharding.py (it needs its own process)."""

import jax
import numpy as np

from qsne_jax.train import checkpoint
from qsne_jax.train.loop import Trainer
from conftest import paper_config


def test_each_seed_inits_as_its_own_run(tiny_train):
    cfg = paper_config(tiny_train)
    both = Trainer(cfg, [3, 5]).init()
    alone = Trainer(cfg, [5]).init()
    for x, y in zip(jax.tree.leaves(both), jax.tree.leaves(alone)):
        np.testing.assert_array_equal(np.asarray(x)[1], np.asarray(y)[0])


def test_a_loaded_state_is_placed_like_the_chunk_output(tmp_path, tiny_train):
    tr = Trainer(paper_config(tiny_train), [0, 1])  # the seeds of test_ppo / test_loop: their compiled chunk
    ts, _ = tr.run_updates(tr.init(), 1)
    checkpoint.save(tmp_path / "ckpt_1.npz", ts, meta=dict(update=1))
    loaded, _ = checkpoint.load(tmp_path / "ckpt_1.npz", tr.state_template())
    placed = tr.place(jax.tree.map(np.asarray, loaded))
    for a, b in zip(jax.tree.leaves(placed), jax.tree.leaves(ts)):
        assert a.sharding == b.sharding
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
