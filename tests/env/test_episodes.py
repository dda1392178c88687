"""The one episode runner against a plain Python loop over ``env.step``."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from qsne_jax.env import episodes
from qsne_jax.env.nav import NavEnv
from conftest import paper_config

T = 24


@pytest.fixture(scope="module")
def env():
    return NavEnv(paper_config(["world.name=lab", "world.num_layouts=1", "env.horizon=12"]))


def drive(state, key):
    """Full speed, a per-env turn rate: some envs hit a wall or time out within T steps."""
    n = state.obs.shape[0]
    return jnp.stack([jnp.full((n,), 3.0), jnp.linspace(-0.6, 0.6, n)], axis=1)  # 3 m/s: clipped to max_v


def counting_controller():
    """Memoryless ``drive`` that reports the ``first`` flags it was given, and counts its steps."""
    def act(params, carry, state, first, key):
        return carry + 1, drive(state, key), dict(first=first, count=carry)

    return episodes.Controller(lambda n: jnp.zeros((n,), jnp.int32), act)


def record(state, cmd, aux, nxt):
    return dict(pose=state.info["pose"], cmd=cmd, done=nxt.done > 0, success=nxt.info["success"],
                collision=nxt.info["collision"], first=aux["first"], count=aux["count"])


def test_freeze_matches_a_python_loop(env):
    start = episodes.trial_states(env, 5, 10_000)
    r = episodes.run(env, counting_controller(), start, T, jax.random.PRNGKey(0), "freeze", record)
    # reference: step each env by hand until its first done
    step = jax.jit(jax.vmap(env.step))
    s, lo, hi = start, *episodes.command_box(env.cfg.sim)
    ended = np.full(5, -1)
    outcome = {}
    for t in range(T):
        nxt = step(s, jnp.clip(drive(s, None), lo, hi))
        np.testing.assert_allclose(r.records["pose"][t][ended < 0], np.asarray(s.info["pose"])[ended < 0], atol=1e-5)
        for i in np.where((np.asarray(nxt.done) > 0) & (ended < 0))[0]:
            ended[i] = t
            outcome[i] = (bool(nxt.info["success"][i]), bool(nxt.info["collision"][i]),
                          float(nxt.info["path_length_m"][i]))
        s = nxt
    assert (ended >= 0).all()  # horizon 12 < T: every trial ended
    np.testing.assert_array_equal(r.steps, ended + 1)
    np.testing.assert_array_equal(r.active, np.arange(T)[:, None] <= ended[None])
    np.testing.assert_array_equal(r.episodes, np.ones(5))
    for i, (succ, coll, path_m) in outcome.items():
        assert r.successes[i] == succ and r.collisions[i] == coll
        assert abs(float(r.final.info["path_length_m"][i]) - path_m) < 1e-5  # frozen at its end
    assert r.collisions.sum() >= 1 and (r.steps == 12).any()  # both endings occur
    np.testing.assert_array_equal(r.records["first"][:, 0], np.arange(T) == 0)
    assert np.abs(r.records["cmd"][..., 0]).max() == env.cfg.sim.max_v_mps  # clipped to the box


def test_reset_restarts_ended_episodes_and_ignore_keeps_going(env):
    start = episodes.trial_states(env, 4, 10_000)
    r = episodes.run(env, counting_controller(), start, T, jax.random.PRNGKey(0), "reset", record)
    x = r.records
    assert r.active.all() and (r.steps == T).all()
    # the controller is told of a new episode exactly after a step that ended one
    np.testing.assert_array_equal(x["first"][1:], x["done"][:-1])
    np.testing.assert_array_equal(r.episodes, x["done"].sum(0))
    np.testing.assert_array_equal(r.collisions, (x["done"] & x["collision"]).sum(0))
    assert (r.episodes >= 2).all()  # horizon 12, T 24
    # a restart starts elsewhere: the pose jumps by more than one step of driving can move it
    t, i = np.argwhere(x["done"][:-1])[0]
    assert np.linalg.norm(x["pose"][t + 1, i, :2] - x["pose"][t, i, :2]) > 0.5 or x["pose"][t + 1, i, 2] != x["pose"][t, i, 2]
    np.testing.assert_array_equal(x["count"][:, 0], np.arange(T))  # the carry runs on across resets

    g = episodes.run(env, counting_controller(), start, T, jax.random.PRNGKey(0), "ignore", record, record_every=4)
    assert g.active.shape == (T, 4) and g.active.all() and (g.episodes == 0).all()
    np.testing.assert_array_equal(g.records["count"][:, 0], np.arange(3, T, 4))  # every 4th step, the last of each 4
    assert not g.records["first"].any()  # step 0 is not among the recorded ones


def test_bad_arguments_are_refused(env):
    start = episodes.trial_states(env, 2, 10_000)
    ctrl = episodes.command_controller(drive)
    with pytest.raises(ValueError, match="on_done"):
        episodes.run(env, ctrl, start, 4, jax.random.PRNGKey(0), "restart")
    with pytest.raises(ValueError, match="multiple"):
        episodes.run(env, ctrl, start, 5, jax.random.PRNGKey(0), record_every=2)
