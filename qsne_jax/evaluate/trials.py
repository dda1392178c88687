"""Evaluation trials (paper 3.2): deterministic policy, fixed start/goal scripts, the paper's
metrics.

Trial ``i`` of a world starts from ``env.reset(PRNGKey(TRIAL_KEY_BASE + i))``: the layout,
start, goal and the degradation noise stream depend only on (world config, i), so every
variant and seed meets the same trials and comparisons are paired. The policy acts with its
mean. Episodes end at the goal, at the first collision, or at the horizon, so "collisions per
trial" is 0 or 1 here (the paper's count would need episodes that continue through contacts).

Metrics per trial: success, path length (m), time to goal (s; successful trials), collision,
steps, semantic trigger rate and the mean staleness of the embedding in use (s since its query
was issued; cold-start and timed-out steps excluded).
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from qsne_jax import obs_layout
from qsne_jax.agent import policy
from qsne_jax.agent.semantic import SemanticTables
from qsne_jax.config import Config
from qsne_jax.env.nav import NavEnv

TRIAL_KEY_BASE = 10_000
# Trials for choosing settings (experiments/tune_office.py): keys disjoint from the reported
# trials above, so no reported number was picked on its own trials.
VALIDATION_KEY_BASE = 20_000


class Episodes(NamedTuple):
    """(T, N) per-step records of N trials (steps after an episode ended are masked out)."""

    active: np.ndarray  # (T, N) bool, the step belongs to the episode
    noisy_m: np.ndarray  # (T, N, 720)
    valid: np.ndarray  # (T, N, 720)
    corrected_m: np.ndarray  # (T, N, 720)
    clean_m: np.ndarray  # (T, N, 720)
    pose: np.ndarray  # (T, N, 3)
    cmd_vel: np.ndarray  # (T, N, 2) executed (clipped) command
    triggered: np.ndarray  # (T, N)
    goal: np.ndarray  # (N, 2)
    layout: np.ndarray  # (N,)
    success: np.ndarray  # (N,)
    collision: np.ndarray  # (N,)
    steps: np.ndarray  # (N,)
    path_length_m: np.ndarray  # (N,)
    staleness_s: np.ndarray  # (N,) mean embedding age, NaN when none was ever in use


def run_trials(
    cfg: Config,
    env: NavEnv,
    params: dict,
    tables: SemanticTables,
    trials: int,
    record: bool = True,
    deterministic: bool = True,
    key_base: int = TRIAL_KEY_BASE,
) -> Episodes:
    """Run ``trials`` episodes in parallel for one params pytree: the paper's deterministic
    policy (the Gaussian's mean as the command), or with ``deterministic=False`` the sampled
    policy the agent trains with (the action noise stream is fixed, PRNGKey(0), so it is
    repeatable). Trial i starts from ``env.reset(PRNGKey(key_base + i))``."""
    horizon = cfg.env.horizon
    keys = jnp.stack([jax.random.PRNGKey(key_base + i) for i in range(trials)])
    lo = jnp.array([0.0, -cfg.sim.max_w_radps])
    hi = jnp.array([cfg.sim.max_v_mps, cfg.sim.max_w_radps])
    dt = cfg.sim.ctrl_dt_s

    @jax.jit
    def run(params):
        state = jax.vmap(env.reset)(keys)
        carry = policy.init_carry(cfg, (trials,))
        first = jnp.ones((trials,), bool)

        def step(c, k):
            state, carry, active, first, age_sum, age_n = c
            carry, out = policy.act_batch(params, tables, carry, state.obs, first, k, cfg, deterministic=deterministic)
            cmd = jnp.clip(out.action_exec, lo, hi)
            nxt = jax.vmap(env.step)(state, cmd)
            # staleness: steps since the embedding in use was issued
            sem = carry.sem
            age_s = (sem.t_step - sem.last_issue_step).astype(jnp.float32) * dt
            use = active & out.sem.emb_valid
            age_sum = age_sum + jnp.where(use, age_s, 0.0)
            age_n = age_n + use
            rec = (
                active,
                obs_layout.scan(state.obs) if record else jnp.zeros((trials, 0)),
                state.info["valid"] if record else jnp.zeros((trials, 0), bool),
                out.decoded_m if record else jnp.zeros((trials, 0)),
                state.info["clean_scan"] if record else jnp.zeros((trials, 0)),
                state.info["pose"],
                cmd,
                out.sem.triggered,
                nxt.info["success"],
                nxt.info["collision"],
                nxt.info["path_length_m"],
            )
            # freeze finished episodes: keep their last state
            still = active & ~(nxt.done > 0)
            state = jax.tree.map(lambda a, b: jnp.where(active.reshape(active.shape + (1,) * (a.ndim - 1)), a, b), nxt, state)
            return (state, carry, still, jnp.zeros_like(first), age_sum, age_n), rec

        init = (state, carry, jnp.ones((trials,), bool), first, jnp.zeros(trials), jnp.zeros(trials))
        (_, _, _, _, age_sum, age_n), rec = jax.lax.scan(step, init, jax.random.split(jax.random.PRNGKey(0), horizon))
        return state.info["goal"], state.pipeline_state.layout, rec, age_sum, age_n

    goal, layout, rec, age_sum, age_n = jax.tree.map(np.asarray, run(params))
    active, noisy, valid, dec, clean, pose, cmd, trig, succ, coll, plen = rec
    steps = active.sum(0)
    last = np.maximum(steps - 1, 0)
    idx = np.arange(trials)
    return Episodes(
        active=active,
        noisy_m=noisy,
        valid=valid,
        corrected_m=dec,
        clean_m=clean,
        pose=pose,
        cmd_vel=cmd,
        triggered=trig,
        goal=goal,
        layout=layout,
        success=succ[last, idx],
        collision=coll[last, idx],
        steps=steps,
        path_length_m=plen[last, idx],
        staleness_s=np.where(age_n > 0, age_sum / np.maximum(age_n, 1), np.nan),
    )


class CommandOutcome(NamedTuple):
    """(N,) outcomes of N trials driven by a param-free command function."""

    success: np.ndarray
    collision: np.ndarray
    steps: np.ndarray


def run_commands(cfg: Config, env: NavEnv, command_fn, trials: int, key_base: int = TRIAL_KEY_BASE) -> CommandOutcome:
    """The trials of ``run_trials`` driven by ``command_fn(state, key) -> (N, 2)`` commands for
    the batch of N env states (random and scripted controllers: no params, no carry). Episodes
    end at the goal, the first collision or the horizon; finished episodes are frozen."""
    keys = jnp.stack([jax.random.PRNGKey(key_base + i) for i in range(trials)])

    @jax.jit
    def run():
        s = jax.vmap(env.reset)(keys)

        def step(c, k):
            s, active, succ, coll, steps = c
            n = jax.vmap(env.step)(s, command_fn(s, k))
            succ = succ | (active & n.info["success"])
            coll = coll | (active & n.info["collision"])
            steps = steps + active
            s = jax.tree.map(lambda a, b: jnp.where(active.reshape(active.shape + (1,) * (a.ndim - 1)), a, b), n, s)
            return (s, active & ~(n.done > 0), succ, coll, steps), None

        z = jnp.zeros(trials, bool)
        init = (s, ~z, z, z, jnp.zeros(trials, jnp.int32))
        (_, _, succ, coll, steps), _ = jax.lax.scan(step, init, jax.random.split(jax.random.PRNGKey(0), cfg.env.horizon))
        return succ, coll, steps

    return CommandOutcome(*map(np.asarray, run()))


def random_commands(cfg: Config):
    """``command_fn`` of the uniform random policy over the command box."""
    lo = jnp.array([0.0, -cfg.sim.max_w_radps])
    hi = jnp.array([cfg.sim.max_v_mps, cfg.sim.max_w_radps])
    return lambda s, k: jax.random.uniform(k, (s.obs.shape[0], 2), minval=lo, maxval=hi)


def trial_metrics(ep: Episodes, ctrl_dt_s: float) -> list[dict]:
    """One dict per trial with the paper's metrics."""
    rows = []
    for i in range(len(ep.steps)):
        n = int(ep.steps[i])
        rows.append(
            dict(
                trial=i,
                success=bool(ep.success[i]),
                path_length_m=float(ep.path_length_m[i]),
                time_to_goal_s=float(n * ctrl_dt_s) if ep.success[i] else float("nan"),
                collisions=int(ep.collision[i]),
                steps=n,
                trigger_rate=float(ep.triggered[:n, i].mean()) if n else 0.0,
                staleness_s=float(ep.staleness_s[i]),
            )
        )
    return rows


def summarize(rows: list[dict]) -> dict:
    """mean and std over trials (and seeds) of each metric; path length and time over successes."""
    out = {}
    succ = [r for r in rows if r["success"]]
    for key, src in [("success_rate", rows), ("collisions", rows), ("trigger_rate", rows), ("staleness_s", rows),
                     ("path_length_m", succ), ("time_to_goal_s", succ)]:
        vals = np.array([float(r[key] if key != "success_rate" else r["success"]) for r in src], float)
        vals = vals[np.isfinite(vals)]
        out[key] = dict(mean=float(vals.mean()) if len(vals) else float("nan"),
                        std=float(vals.std(ddof=1)) if len(vals) > 1 else 0.0, n=int(len(vals)))
    return out
