"""The TD3 trainer: acting windows equal the replay's, the perceived-risk reward by hand, a tiny
LSTM-TD3 run (interrupted by Ctrl-C, then resumed == uninterrupted, the metrics contract, pruned checkpoints, evaluation
through the one path) and a tiny perceived-risk iteration."""

import types

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from qsne_jax.agent import policy, td3_features
from qsne_jax.config import ConfigError, load_config, replace
from qsne_jax.evaluate.run import evaluate_run
from qsne_jax.logs import metrics as train_metrics
from qsne_jax.logs.mcap_read import McapLogReader, format_inspect
from qsne_jax.train import checkpoint, replay, td3_loop
from qsne_jax.train.loop import train
from qsne_jax.train.run_folder import load_run

from test_replay import ENDED, ENVS, FIRST, H, STEPS, _obs  # same folder: pytest puts it on sys.path
from conftest import paper_config

TINY = ["world.name=lab", "td3.num_envs=2", "td3.update_every=4", "td3.batch_size=8", "td3.buffer_size=64",
        "td3.start_steps=8", "td3.update_after=9", "td3.updates_per_step=0.5", "td3.total_steps=32",
        "td3.hist_len=3", "env.horizon=30", "log.updates_per_chunk=1", "log.checkpoint_every_updates=1",
        "semantic.mode=off"]


def test_acting_windows_are_the_replays():
    """The window the actor reads at step t (push/clear as the trainer calls them) equals the
    history the replay rebuilds for o_t, episode starts included."""
    cfg = paper_config(["algorithm=lstm_td3", f"td3.hist_len={H}"])
    carry = td3_loop.init_act_carry(cfg, ENVS)._replace(hist_obs=jnp.zeros((ENVS, H, 1)), hist_act=jnp.zeros((ENVS, H, 1)))
    buf = replay.init(16, ENVS, 1, 1)
    acting = []
    for t in range(STEPS):
        o = jnp.array([[_obs(t, e)] for e in range(ENVS)])
        acting.append(carry)
        buf = replay.insert(buf, o, o + 0.5, jnp.zeros(ENVS), jnp.asarray(ENDED[t]), jnp.asarray(FIRST[t]),
                            jnp.asarray(ENDED[t]), o)
        carry = td3_loop.push(carry, o, o + 0.5, jnp.asarray(ENDED[t]))
    for t in range(STEPS):
        for e in range(ENVS):
            h_obs, h_act, mask = replay._window(buf, jnp.int32(t), jnp.int32(e), H, jnp.int32(t), False)
            np.testing.assert_array_equal(np.asarray(acting[t].hist_mask[e]), np.asarray(mask))
            np.testing.assert_array_equal(np.asarray(acting[t].hist_obs[e]), np.asarray(h_obs))
            np.testing.assert_array_equal(np.asarray(acting[t].hist_act[e]), np.asarray(h_act))


def _state(progress_m, bearing_rad, success=False, collision=False, done=False):
    obs = jnp.zeros((1, 725)).at[0, 722].set(bearing_rad)
    return types.SimpleNamespace(obs=obs, done=jnp.array([float(done)]),
                                 pipeline_state=types.SimpleNamespace(prev_progress_m=jnp.array([progress_m])),
                                 info=dict(success=jnp.array([success]), collision=jnp.array([collision])))


@pytest.mark.parametrize("progress, bearing, cp, flags, want", [
    (4.9, 0.1, 0.0, {}, 0.0),                       # -2 + 1 closer + 1 turned towards the goal
    (5.1, 0.3, 0.0, {}, -0.1),                      # -2 per step, nothing gained
    (5.1, 0.3, 0.6, {}, -0.15),                     # ... and the risk charge above CP 0.4
    (4.9, 0.3, 0.4, {}, -0.05),                     # CP 0.4 is not above the threshold
    (4.9, 0.1, 0.9, dict(success=True, done=True), 10.0),
    (5.1, 0.3, 0.0, dict(collision=True, done=True), -10.0),
])
def test_risk_reward_by_hand(progress, bearing, cp, flags, want):
    cfg = paper_config(["algorithm=risk_td3"])
    prev = _state(5.0, 0.2)
    nxt = _state(progress, bearing, **flags)
    r = td3_loop.risk_reward(cfg, prev, nxt.obs, nxt, jnp.array([cp]))
    np.testing.assert_allclose(np.asarray(r), [want], atol=1e-6)


@pytest.mark.parametrize("override, match", [
    ("td3.buffer_size=100", "must exceed td3.batch_size"),
    ("td3.hist_len=0", "td3.hist_len = 0 is out of range"),
    ("td3.policy_delay=0", "td3.policy_delay = 0 is out of range"),
    ("td3.update_every=0", "td3.update_every = 0 is out of range"),
    ("td3.scan_beams=7", "must divide the 720 rays"),
    ("algorithm=sac", "algorithm = 'sac' is not valid"),
])
def test_bad_td3_config(override, match):
    with pytest.raises(ConfigError, match=match):
        load_config("lstm_td3.toml", [override])


def test_shielded_command_is_executed_and_remembered(monkeypatch):
    """With agent.shield the controller drives the shield's command, flags it, and the history
    window holds that executed command (normalised), not the actor's."""
    cfg = load_config("lstm_td3.toml", TINY + ["agent.shield=true"])
    ctl = td3_loop.controller(cfg, None)
    monkeypatch.setattr(td3_loop, "act", lambda p, c, f, cfg: jnp.array([[1.0, 0.0]]))  # full speed ahead
    obs = jnp.concatenate([jnp.full(720, 0.4), jnp.array([5.0, 0.0, 0.0, 0.0, 0.0])])[None]  # walls at 0.4 m
    carry, cmd, aux = ctl.act(None, ctl.init(1), types.SimpleNamespace(obs=obs), jnp.array([True]), jax.random.key(0))
    lo, hi = td3_loop.command_box(cfg.sim)
    assert bool(aux["shielded"][0]) and float(cmd[0, 0]) < float(hi[0])  # the shield slowed it
    np.testing.assert_allclose(np.asarray(carry.hist_act[0, -1]), np.asarray(2 * (cmd[0] - lo) / (hi - lo) - 1), atol=1e-6)


def test_features_restart_with_each_episode():
    """Episodes of 2 steps, iterations of 4: every env has just restarted when collect ends, so
    its features and fusion history are those of a first step on the new episode's observation
    (a fusion history carried over the reset would fuse the old episode's scans into it)."""
    cfg = load_config("lstm_td3.toml", TINY + ["env.horizon=2", "td3.update_every=4"])
    tr = td3_loop.TD3Trainer(cfg, [0])
    ts, _ = tr.run_updates(tr.init(), 1)
    r = ts.runner
    assert bool(r.first.all())
    fresh_carry, fresh, _, _ = td3_features.features(td3_features.init_carry(cfg, r.first.shape[1]), r.env.obs[0],
                                                     r.first[0], cfg)
    np.testing.assert_allclose(np.asarray(r.feat[0]), np.asarray(fresh), atol=1e-6)
    for x, y in zip(jax.tree.leaves(r.act.feat), jax.tree.leaves(fresh_carry)):
        np.testing.assert_allclose(np.asarray(x[0]), np.asarray(y), atol=1e-6)


def test_td3_does_not_train_with_the_shield():
    with pytest.raises(ConfigError, match="agent.shield = true"):
        td3_loop.TD3Trainer(load_config("lstm_td3.toml", TINY + ["agent.shield=true"]), [0])


def test_tiny_lstm_td3_run_interrupted_resumes_exactly_and_evaluates(tmp_path, monkeypatch, capsys):
    cfg = load_config("lstm_td3.toml", TINY)
    assert td3_loop.learner_steps(cfg) == 4 and td3_loop.num_iterations(cfg) == 4
    full = train(cfg, [0, 1], tmp_path / "full", quiet=True)
    # Ctrl-C (SIGTERM arrives the same way) during the third chunk of a run that checkpoints
    # every 3 updates: the interruption itself must write update 2 and close the MCAP file
    real, calls = td3_loop.TD3Trainer.run_updates, []

    def interrupted_third(self, ts, n):
        calls.append(n)
        if len(calls) == 3:
            raise KeyboardInterrupt
        return real(self, ts, n)

    monkeypatch.setattr(td3_loop.TD3Trainer, "run_updates", interrupted_third)
    part = train(replace(cfg, log={"checkpoint_every_updates": 3}), [0, 1], tmp_path / "part")
    assert "interrupted: checkpointing update 2" in capsys.readouterr().out
    assert [p.name for p in (part / "checkpoints").iterdir()] == ["ckpt_2.npz"]
    assert "RECOVERED" not in format_inspect(part / "train.mcap")
    monkeypatch.undo()
    train(*load_run(part), part, resume=True, quiet=True)
    # the replay makes TD3 checkpoints big: only the newest two are kept
    assert sorted(p.name for p in (full / "checkpoints").iterdir()) == ["ckpt_3.npz", "ckpt_4.npz"]
    template = td3_loop.TD3Trainer(cfg, [0, 1]).state_template()
    a, _ = checkpoint.load(checkpoint.latest(full), template)
    b, _ = checkpoint.load(checkpoint.latest(part), template)
    for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b)):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))
    assert int(a.replay.written[0]) == 16 and int(a.learner.step[0]) == 12  # learning from iteration 2 on
    m = McapLogReader(full / "train.mcap").train_metrics()["/train/seed1/metrics"]
    assert set(m) == set(train_metrics.TD3_NAMES)
    np.testing.assert_array_equal(m["step"], [8, 16, 24, 32])
    np.testing.assert_array_equal(m["explore_random"], [1, 0, 0, 0])
    assert np.isnan(m["critic_loss"][:1]).all() and np.isfinite(m["critic_loss"][1:]).all()
    assert np.isfinite(m["actor_loss"][1:]).all()
    # the one evaluation path: the trained actor on the fixed trials, rows like QSNE's
    res = evaluate_run(full, trials=2, record=2)
    # both columns on the same trials: the actor reads the fused scan, which the shield filters on
    for on in (False, True):
        assert [(r["seed"], r["trial"]) for r in res["rows"] if r["shield"] == on] == [(0, 0), (0, 1), (1, 0), (1, 1)]
    assert all(0.0 <= r["shield_rate"] <= 1.0 for r in res["rows"])
    assert all(isinstance(r["success"], bool) and r["steps"] <= 30 for r in res["rows"])
    assert (full / "eval_lab.mcap").stat().st_size > 0


def test_tiny_risk_td3_iteration_is_finite():
    cfg = load_config("risk_td3.toml", TINY + ["td3.start_steps=0", "td3.update_after=0"])
    tr = td3_loop.TD3Trainer(cfg, [0])
    ts, m = tr.run_updates(tr.init(), 2)
    assert int(ts.learner.step[0]) == 8
    for k in ("critic_loss", "actor_loss", "reward_mean", "risk_cp_mean"):
        assert np.isfinite(np.asarray(m[k])).all(), k
    assert ts.replay.obs.shape[-1] == 72 + 6 + policy.CLEARANCE_DIM + 32  # scan, odometry, clearances, risk
    assert float(jnp.abs(ts.replay.obs).max()) <= 3.0  # every feature is normalised
