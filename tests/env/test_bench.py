"""qsne_jax/env/bench.py: the timed random rollout computes what the env step returns, the
observation included (without it XLA drops the LiDAR and the timing overstates the env)."""

import jax
import numpy as np

from qsne_jax.env.bench import random_rollout_fn
from qsne_jax.env.episodes import command_box
from qsne_jax.env.nav import NavEnv
from qsne_jax.env.wrappers import BatchedAutoReset
from conftest import paper_config


def test_random_rollout_sums_match_a_step_by_step_rollout():
    cfg = paper_config(["world.name=lab", "env.horizon=4"])  # episodes end inside the run
    env, batch, steps = NavEnv(cfg), 3, 6
    got = random_rollout_fn(env, batch, steps)(jax.random.PRNGKey(5))

    auto = BatchedAutoReset(env, batch)
    lo, hi = command_box(cfg.sim)
    k_reset, k_act = jax.random.split(jax.random.PRNGKey(5))
    state, step = jax.jit(auto.reset)(k_reset), jax.jit(auto.step)  # eager vmap of reset: seconds
    ret = done = obs = 0.0
    for k in jax.random.split(k_act, steps):
        state = step(state, jax.random.uniform(k, (batch, 2), minval=lo, maxval=hi))
        ret, done, obs = ret + float(state.reward.sum()), done + float(state.done.sum()), obs + float(state.obs.sum())
    assert done >= batch  # every env reached the horizon once
    np.testing.assert_allclose([float(x) for x in got], [ret, done, obs], rtol=1e-4)
    assert abs(obs) > 1.0  # the scans are in it, not a zero placeholder


def test_bench_env_command_writes_its_rows(tmp_path):
    import json

    from qsne_jax.cli import main

    out = tmp_path / "bench.json"
    assert main(["bench-env", "--worlds", "lab", "--batches", "2", "--steps", "3", "--out", str(out)]) == 0
    doc = json.loads(out.read_text())
    (row,) = doc["rows"]
    assert (row["world"], row["batch"], row["steps"]) == ("lab", 2, 3) and row["steps_per_s"] > 0
    assert doc["breakdown"]["world"] == "lab" and all(v >= 0 for k, v in doc["breakdown"].items() if k.endswith("_ms"))
    assert doc["machine"]["cores"] >= 1
