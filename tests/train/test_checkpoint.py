"""Checkpoints: a whole state round-trips exactly; a subtree loads on its own; wrong layouts and
damaged files are CheckpointErrors."""

from typing import NamedTuple

import jax
import numpy as np
import pytest

from qsne_jax.train import checkpoint


class State(NamedTuple):
    params: dict
    opt: dict


def _state(seed=0):
    rng = np.random.default_rng(seed)
    params = {"lstm": {"wi": rng.standard_normal((2, 5, 8)).astype(np.float32)},
              "log_std": rng.standard_normal((2, 2)).astype(np.float32)}
    opt = {"step": np.array([3, 3], np.int32), "mu": rng.standard_normal((2, 4)).astype(np.float32)}
    return State(params, opt)


def _shapes(tree):
    return jax.tree.map(lambda x: jax.ShapeDtypeStruct(np.shape(x), np.asarray(x).dtype), tree)


def test_round_trip_and_params_alone(tmp_path):
    s = _state()
    path = checkpoint.save(tmp_path / "ckpt_3.npz", s, {"update": 3})
    back, meta = checkpoint.load(path, _shapes(s))
    assert meta == {"update": 3}
    for a, b in zip(jax.tree.leaves(back), jax.tree.leaves(s)):
        np.testing.assert_array_equal(a, b)
    params, meta = checkpoint.load_subtree(path, ".params", _shapes(s.params))
    assert meta["update"] == 3 and set(params) == {"lstm", "log_std"}
    np.testing.assert_array_equal(params["lstm"]["wi"], s.params["lstm"]["wi"])
    np.testing.assert_array_equal(params["log_std"], s.params["log_std"])
    assert checkpoint.stored_shape(path, ".params['lstm']['wi']") == (2, 5, 8)
    assert checkpoint.stored_shape(path, ".params['nope']") is None


def test_subtree_layout_mismatch_is_a_checkpoint_error(tmp_path):
    s = _state()
    path = checkpoint.save(tmp_path / "ckpt_1.npz", s)
    wider = dict(s.params, lstm={"wi": np.zeros((2, 5, 9), np.float32)})
    with pytest.raises(checkpoint.CheckpointError, match=r"\.params\['lstm'\]\['wi'\] has shape \(2, 5, 8\)"):
        checkpoint.load_subtree(path, ".params", _shapes(wider))
    extra = dict(s.params, pi={"b": np.zeros((2, 2), np.float32)})
    with pytest.raises(checkpoint.CheckpointError, match="holds 2 arrays unlike this config's 3"):
        checkpoint.load_subtree(path, ".params", _shapes(extra))
    (tmp_path / "ckpt_2.npz").write_bytes(path.read_bytes()[:100])
    with pytest.raises(checkpoint.CheckpointError, match="not a readable checkpoint"):
        checkpoint.load_subtree(tmp_path / "ckpt_2.npz", ".params", _shapes(s.params))
