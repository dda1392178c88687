"""Situation collection: the policies, and the fan-out of each clean scan over the three
degradation conditions (the env rollout itself is replaced by synthetic scans here: an MJX
compile per world costs ~30-50 s on 2 cores; `qsne build-cache` runs the real one)."""

import jax
import jax.numpy as jnp
import numpy as np

from qsne_jax.llm_cache import collect
from qsne_jax.llm_cache.situations import synthetic_clean_scans


def test_policies_respect_limits_and_avoid():
    clean = jnp.full((720,), 10.0)
    odom = jnp.array([5.0, 5.0, 0.785, 0.0, 0.0])
    # Wall 0.5 m ahead, open on the left (right side at 1 m), goal straight ahead.
    wall = clean.at[:40].set(0.5).at[-40:].set(0.5).at[580:680].set(1.0)

    @jax.jit
    def actions(keys):
        one = lambda fn, scan, od: jax.vmap(lambda k: fn(k, scan, od, 2.0, 1.0))(keys)
        return (one(collect.scripted_action, clean, odom), one(collect.random_action, clean, odom),
                one(collect.scripted_action, wall, odom.at[2].set(0.0)))

    free, rand, blocked = (np.asarray(a) for a in actions(jax.random.split(jax.random.key(0), 200)))
    for a in (free, rand, blocked):
        assert a.shape == (200, 2)
        assert (a[:, 0] >= 0).all() and (a[:, 0] <= 2.0).all() and (np.abs(a[:, 1]) <= 1.0).all()
    scripted = blocked[:, 0] == 0.0  # the random 20 % rarely draws v = 0 exactly
    assert scripted.mean() > 0.6 and (blocked[scripted, 1] > 0).mean() > 0.9


def test_each_scan_is_degraded_under_three_conditions(monkeypatch):
    def fake_rollout(world, seed, n, batch, stride, policy, num_layouts):
        rng = np.random.default_rng(seed)
        odom = np.tile(np.array([3.0, 0.0, 0.0, 0.5, 0.0], np.float32), (n, 1))
        return synthetic_clean_scans(rng, n), odom, {"episodes_ended": 0, "collisions": 0, "steps": n}

    monkeypatch.setattr(collect, "rollout_world", fake_rollout)
    s, desc, details = collect.collect_env_situations(60, worlds=["office", "lab"], log=lambda *a: None)
    assert len(s) == 60 and s.keys.shape == (60, 38)
    conds, counts = np.unique(s.condition, return_counts=True)
    assert list(conds) == ["both", "flicker", "noise"] and list(counts) == [20, 20, 20]
    null = s.summary[:, 24:]
    var = s.summary[:, 12:24]
    assert np.abs(null[s.condition == "noise"]).max() < 1e-6  # noise drops nothing
    assert null[s.condition == "flicker"].mean() > 0.4  # p_drop 0.5
    assert null[s.condition == "both"].mean() > 0.4
    assert var[s.condition == "noise"].mean() > var[s.condition == "flicker"].mean()
    assert "office, lab" in desc and details["source"] == "env"
