"""Env throughput: steps/s of physics + LiDAR + degradation + observation, per world and batch.

Each timing runs ``steps`` control steps of a random policy as one jitted rollout
(``env/rollout.py``, the kernel training runs), with auto-reset, after a first call that compiles; compile time is
reported apart. A breakdown for one (world, batch) times the parts alone.
"""

from __future__ import annotations

import json
import os
import platform
import time
from pathlib import Path

import jax
import jax.numpy as jnp

from qsne_jax.config import Config, replace
from qsne_jax.env.episodes import command_box
from qsne_jax.env.nav import NavEnv, robot_pose
from qsne_jax.env.rollout import rollout
from qsne_jax.env.wrappers import BatchedAutoReset
from qsne_jax.sim import model
from qsne_jax.sim.degrade import degrade
from qsne_jax.sim.worlds import WORLD_NAMES


def _timed(fn, *args, repeats: int = 3) -> tuple[float, float]:
    """(first-call seconds incl. compile, best of ``repeats`` seconds)."""
    t0 = time.perf_counter()
    jax.block_until_ready(fn(*args))
    first = time.perf_counter() - t0
    best = float("inf")
    for _ in range(repeats):
        t0 = time.perf_counter()
        jax.block_until_ready(fn(*args))
        best = min(best, time.perf_counter() - t0)
    return first, best


def random_rollout_fn(env: NavEnv, batch: int, steps: int):
    """A jitted ``f(key) -> (returns, episodes_done, obs_sum)`` running a uniform random policy:
    the sums over all steps and envs of reward, done and every observation.

    The observation sum is what makes the timing count the LiDAR and the degradation: with only
    reward and done as outputs XLA drops the observation (nothing else reads it) and this
    rollout ran ~3x faster than one that keeps it (14-18k against 4.4-5.2k env steps/s, batch
    32, office, a 2-core AMD EPYC VM)."""
    auto = BatchedAutoReset(env, batch)
    lo, hi = command_box(env.cfg.sim)

    @jax.jit
    def run(key):
        k_reset, k_act = jax.random.split(key)
        state = auto.reset(k_reset)

        def act(user, s, k):
            return user, jax.random.uniform(k, (batch, 2), minval=lo, maxval=hi), ()

        def record(user, s, a, aux, nxt):
            return nxt, user, (nxt.reward.sum(), nxt.done.sum(), nxt.obs.sum())

        _, (r, d, o) = rollout(act, auto.step, record, state, (), jax.random.split(k_act, steps))
        return r.sum(), d.sum(), o.sum()

    return run


def breakdown(cfg: Config, batch: int, repeats: int = 20) -> dict[str, float]:
    """Milliseconds per batched control step spent in physics, LiDAR and degradation alone."""
    env = NavEnv(cfg)
    state = jax.jit(jax.vmap(env.reset))(jax.random.split(jax.random.PRNGKey(0), batch))
    sim = state.pipeline_state

    def physics(sim):
        m = model.with_layout(env.mx, env.layouts, sim.layout)
        d = sim.data
        for _ in range(env.n_substeps):
            d, _ = model.advance(m, d, jnp.array([0.5, 0.0, 0.1]))
        return d.qpos

    poses = jax.vmap(lambda s: robot_pose(s.data))(sim)
    scan = jax.jit(jax.vmap(lambda p, l: env.scan(p, l, jnp.float32(0.0))))
    clean = scan(poses, sim.layout)
    deg = jax.jit(lambda k, c: degrade(k, c, cfg.degrade, cfg.lidar.range_max_m))
    full = jax.jit(jax.vmap(env.step))
    act = jnp.tile(jnp.array([0.5, 0.1]), (batch, 1))
    out = {}
    for name, fn, args in [
        ("physics", jax.jit(jax.vmap(physics)), (sim,)),
        ("lidar", scan, (poses, sim.layout)),
        ("degrade", deg, (jax.random.PRNGKey(1), clean)),
        ("env_step", full, (state, act)),
    ]:
        _timed(fn, *args, repeats=1)
        t0 = time.perf_counter()
        for _ in range(repeats):
            jax.block_until_ready(fn(*args))
        out[f"{name}_ms"] = 1e3 * (time.perf_counter() - t0) / repeats
    return out


def run_bench(
    worlds: list[str] | None,
    batches: list[int],
    steps: int,
    out: str | None,
    cfg: Config,
) -> dict:
    worlds = list(worlds or WORLD_NAMES)
    rows = []
    print(f"{'world':<13}{'batch':>6}{'compile s':>11}{'steps/s':>11}")
    for name in worlds:
        wcfg = replace(cfg, world={"name": name})
        env = NavEnv(wcfg)
        for batch in batches:
            fn = random_rollout_fn(env, batch, steps)
            first, best = _timed(fn, jax.random.PRNGKey(0))
            sps = batch * steps / best
            rows.append(dict(world=name, batch=batch, steps=steps, compile_s=first - best, steps_per_s=sps))
            print(f"{name:<13}{batch:>6}{first - best:>11.1f}{sps:>11.0f}", flush=True)
    where = dict(world=worlds[0], batch=64, **breakdown(replace(cfg, world={"name": worlds[0]}), 64))
    print("where the time goes ({world}, batch {batch}, ms per batched step): ".format(**where)
          + ", ".join(f"{k[:-3]} {v:.2f}" for k, v in where.items() if k.endswith("_ms")))
    result = dict(
        machine=dict(
            cpu=platform.processor() or platform.machine(),
            cores=os.cpu_count(),
            jax=jax.__version__,
            devices=[str(d) for d in jax.devices()],
            load_avg_1_5_15min=list(os.getloadavg()),
        ),
        note="random uniform policy, auto-reset, one jitted lax.scan per timing, best of 3",
        sim=dict(ctrl_dt_s=cfg.sim.ctrl_dt_s, sim_dt_s=cfg.sim.sim_dt_s),
        rows=rows,
        breakdown=where,
    )
    if out:
        Path(out).parent.mkdir(parents=True, exist_ok=True)
        Path(out).write_text(json.dumps(result, indent=2))
        print(f"wrote {out}")
    return result
