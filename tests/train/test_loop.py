"""The training job: run folder, checkpoints, resume == uninterrupted, MCAP readable."""

import itertools
import json

import jax
import numpy as np
import pytest

from qsne_jax.config import ConfigError
from qsne_jax.logs import metrics as train_metrics
from qsne_jax.logs.mcap_log import TrainLogWriter
from qsne_jax.logs.mcap_read import McapLogReader, run_train_metrics, train_log_parts
from qsne_jax.train import checkpoint, loop
from qsne_jax.train.loop import Trainer, env_split, make_trainer, train
from qsne_jax.train.run_folder import load_run
from conftest import paper_config


def test_resume_matches_uninterrupted_run(tmp_path, tiny_train, monkeypatch):
    cfg = paper_config(tiny_train)
    full = train(cfg, [0, 1], tmp_path / "full", quiet=True)
    # each part's clock reads 0 s (or 1000 s) at its start and 100 s more at every later reading
    monkeypatch.setattr(loop, "_clock", itertools.count(0.0, 100.0).__next__)
    part = train(cfg, [0, 1], tmp_path / "part", max_updates=1, quiet=True)
    assert checkpoint.latest(part).name == "ckpt_1.npz"
    assert checkpoint.read_meta(checkpoint.latest(part))["devices"] == 1
    assert checkpoint.read_meta(checkpoint.latest(part))["train_wall_s"] == 100.0
    # a fresh run into a folder with another run's checkpoints is refused (it would mix them)
    with pytest.raises(FileExistsError, match="--resume"):
        train(cfg, [0, 1], part, max_updates=1, quiet=True)
    monkeypatch.setattr(loop, "_clock", itertools.count(1000.0, 100.0).__next__)
    train(*load_run(part), part, resume=True, quiet=True)
    assert checkpoint.latest(part).name == "ckpt_3.npz"
    # the resumed part's one checkpoint (its chunk of 2 updates) adds its 100 s to the first's
    assert checkpoint.read_meta(checkpoint.latest(part))["train_wall_s"] == 200.0
    assert checkpoint.read_meta(checkpoint.latest(full))["train_wall_s"] > 0.0
    template = Trainer(cfg, [0, 1]).state_template()
    a, meta_a = checkpoint.load(checkpoint.latest(full), template)
    b, meta_b = checkpoint.load(checkpoint.latest(part), template)
    assert meta_a["update"] == meta_b["update"] == 3
    for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b)):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))
    # the run folder: config round trip and a readable MCAP with one message per update and seed
    assert json.loads((full / "seeds.json").read_text()) == [0, 1]
    assert load_run(full)[0] == cfg
    metrics = McapLogReader(full / "train.mcap").train_metrics()
    assert set(metrics) == {"/train/seed0/metrics", "/train/seed1/metrics"}
    assert list(metrics["/train/seed0/metrics"]["update"]) == [1, 2, 3]
    assert np.isfinite(metrics["/train/seed1/metrics"]["loss_total"]).all()
    # the metrics contract: training logs exactly the declared keys
    assert set(metrics["/train/seed0/metrics"]) == set(train_metrics.NAMES)
    # the resumed run reads as one log: its two parts merged, every update once, equal to the
    # uninterrupted run's (the resumed chunk redoes nothing here: it resumed at a chunk end)
    assert [p.name for p in train_log_parts(part)] == ["train.mcap", "train_resumed_1.mcap"]
    merged = run_train_metrics(part / "train.mcap")["/train/seed1/metrics"]
    whole = metrics["/train/seed1/metrics"]
    np.testing.assert_array_equal(merged["update"], [1, 2, 3])
    for k in ("step", "loss_total", "success_rate", "curriculum_goal_max_m"):
        np.testing.assert_array_equal(merged[k], whole[k])


def test_resuming_on_another_device_count_says_so(tmp_path, tiny_train, capsys):
    cfg = paper_config(tiny_train)
    run = train(cfg, [0, 1], tmp_path / "run", max_updates=1, quiet=True)
    template = make_trainer(cfg, [0, 1]).state_template()  # the trainer train() built
    last = checkpoint.latest(run)
    ts, meta = checkpoint.load(last, template)
    checkpoint.save(last, ts, meta=dict(meta, devices=2))  # as if trained on two devices
    train(cfg, [0, 1], run, resume=True, max_updates=1)
    assert "resuming a run trained on 2 device(s) on 1: it continues correctly, but not bit for bit" in capsys.readouterr().out
    # a checkpoint from before the count was recorded says nothing
    last = checkpoint.latest(run)
    ts, meta = checkpoint.load(last, template)
    checkpoint.save(last, ts, meta={k: v for k, v in meta.items() if k != "devices"})
    train(cfg, [0, 1], run, resume=True, max_updates=1)
    assert "device(s)" not in capsys.readouterr().out


def test_bad_checkpoints_fail_clearly(tmp_path, tiny_train):
    cfg = paper_config(tiny_train)
    tr = Trainer(cfg, [0])
    template = tr.state_template()
    params = jax.tree.map(lambda s: np.zeros(s.shape, s.dtype), template)
    path = checkpoint.save(tmp_path / "ckpt_1.npz", params, meta=dict(update=1))
    data = path.read_bytes()
    (tmp_path / "cut.npz").write_bytes(data[: len(data) // 2])
    with pytest.raises(checkpoint.CheckpointError, match="truncated or corrupt"):
        checkpoint.load(tmp_path / "cut.npz", template)
    other = Trainer(paper_config(tiny_train + ["agent.lstm_size=64"]), [0]).state_template()
    with pytest.raises(checkpoint.CheckpointError, match=r"has shape \(1, 128, 256\).*this config needs \(1, 64, 256\)"):
        checkpoint.load(path, other)
    with pytest.raises(checkpoint.CheckpointError, match="not found"):
        checkpoint.load(tmp_path / "nope.npz", template)


def test_ctrl_c_while_logging_keeps_rows_and_checkpoint_in_step(tmp_path, tiny_train, monkeypatch):
    """Ctrl-C after a chunk ran but before its rows were written: the checkpoint is the state
    before that chunk, so the log and the checkpoint agree and a resume redoes the chunk."""
    cfg = paper_config(tiny_train)
    real, calls = TrainLogWriter.log_train_metrics_per_seed, []

    def interrupted_second(self, *a, **kw):
        calls.append(1)
        if len(calls) == 2:
            raise KeyboardInterrupt
        return real(self, *a, **kw)

    monkeypatch.setattr(TrainLogWriter, "log_train_metrics_per_seed", interrupted_second)
    run = train(cfg, [0, 1], tmp_path / "run", quiet=True)
    monkeypatch.undo()
    assert [p.name for p in (run / "checkpoints").iterdir()] == ["ckpt_2.npz"]  # the first chunk, of 2 updates
    np.testing.assert_array_equal(McapLogReader(run / "train.mcap").train_metrics()["/train/seed0/metrics"]["step"], [32, 64])
    train(*load_run(run), run, resume=True, quiet=True)
    np.testing.assert_array_equal(run_train_metrics(run)["/train/seed0/metrics"]["step"], [32, 64, 96])


@pytest.mark.parametrize("devices,envs,minibatches,split", [(2, 32, 8, 2), (16, 32, 8, 4), (2, 6, 3, 2), (2, 6, 2, 1),
                                                            (4, 12, 2, 3), (1, 32, 8, 1)])
def test_the_env_batch_splits_over_the_most_devices_that_divide_it(monkeypatch, devices, envs, minibatches, split):
    # every seed's envs in equal slices, each slice a whole number of minibatches
    cfg = paper_config([f"ppo.num_envs={envs}", f"ppo.num_minibatches={minibatches}"])
    assert env_split(cfg, devices) == split
    monkeypatch.setattr(jax, "devices", lambda: [object()] * devices)
    trainer = type("T", (), {"cfg": cfg})()
    assert Trainer.n_devices.fget(trainer) == split
    # over several hosts a subset of the devices would leave hosts out: only all of them will do
    monkeypatch.setattr(jax, "process_count", lambda: 2)
    if split == devices:
        assert Trainer.n_devices.fget(trainer) == split
    else:
        with pytest.raises(ConfigError, match="must split into"):
            Trainer.n_devices.fget(trainer)
