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

from typing import Any, Callable, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from qsne_jax import obs_layout
from qsne_jax.agent import policy
from qsne_jax.agent.semantic import SemanticTables
from qsne_jax.config import Config
from qsne_jax.env import episodes
from qsne_jax.env.episodes import Controller
from qsne_jax.env.nav import NavEnv, State
from qsne_jax.train import td3_loop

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
    pose_estimate: np.ndarray  # (T, N, 3) the pose the goal input came from (the true one under env.localisation "true")
    cmd_vel: np.ndarray  # (T, N, 2) executed (clipped) command
    triggered: np.ndarray  # (T, N)
    shielded: np.ndarray  # (T, N) the safety shield replaced the policy's command
    goal: np.ndarray  # (N, 2)
    layout: np.ndarray  # (N,)
    success: np.ndarray  # (N,)
    collision: np.ndarray  # (N,)
    collisions: np.ndarray  # (N,) steps in contact: at most 1 where a collision ends the trial
    steps: np.ndarray  # (N,)
    path_length_m: np.ndarray  # (N,)
    staleness_s: np.ndarray  # (N,) mean embedding age, NaN when none was ever in use
    extra: dict = {}  # (T, N, ...) each: the controller's other aux entries (a stack's loop time, mode)


def policy_controller(cfg: Config, params: dict, tables: SemanticTables, deterministic: bool = True) -> Controller:
    """The agent as an ``env.episodes`` controller: the paper's deterministic policy (the
    Gaussian's mean as the command) or, with ``deterministic=False``, the sampled policy it trains
    with. aux: the decoder's corrected scan (N, 720), the semantic trigger (N,), the age (s)
    of the embedding in use with whether one is, and whether the shield replaced the command
    (N,) each."""

    def act(params, carry, state, first, key):
        carry, out = policy.act_batch(params, tables, carry, state.obs, first, key, cfg, deterministic=deterministic)
        sem = carry.sem
        aux = dict(decoded_m=out.decoded_m, triggered=out.sem.triggered, emb_used=out.sem.emb_valid,
                   emb_age_s=(sem.t_step - sem.last_issue_step).astype(jnp.float32) * cfg.sim.ctrl_dt_s,
                   shielded=out.shielded)
        return carry, out.action_exec, aux

    return Controller(lambda n: policy.init_carry(cfg, (n,)), act, params)


def trial_controller(cfg: Config, params: dict, tables: SemanticTables, deterministic: bool = True) -> Controller:
    """The trained agent of ``cfg.algorithm`` as a controller: the QSNE policy
    (``policy_controller``) or a TD3 baseline's actor (``train/td3_loop.controller``)."""
    if cfg.algorithm == "ppo":
        return policy_controller(cfg, params, tables, deterministic)
    return td3_loop.controller(cfg, params, deterministic)


# the aux entries ``evaluate`` reads into the fields of ``Episodes``; any other is kept in ``extra``
_AUX_FIELDS = ("decoded_m", "triggered", "emb_used", "emb_age_s", "shielded", "estimate")


def evaluate(env: NavEnv, controller: Controller, trials: int, key_base: int = TRIAL_KEY_BASE,
             record_scans: bool = False, starts: State | None = None, steps: int | None = None,
             on_done: episodes.OnDone = "freeze") -> Episodes:
    """The one evaluation: ``controller`` (a policy, a classical stack, a Brax policy, random or
    scripted commands, a route follower) on ``trials`` fixed trials of ``env`` (trial i from
    ``env.reset(PRNGKey(key_base + i))``), each to its goal, first collision or the horizon.

    The controller's aux may hold (N, ...) ``decoded_m`` (its corrected scan), ``triggered``,
    ``emb_used``, ``emb_age_s`` (the semantic module), ``shielded`` (the shield replaced the
    command) and ``estimate`` (its own pose estimate; else the env's, ``info["pose_estimate"]``);
    what it lacks reads as zeros, and anything else lands in ``Episodes.extra``. ``record_scans``
    keeps the (T, N, 720) scans. A recorder that picks its own trials passes their ``starts`` (a
    batch of ``trials`` states), ``steps`` (else the env's horizon) and ``on_done="ignore"``
    (drive on through goal and contacts: the controller decides when a route ends)."""
    return evaluator(env, controller, trials, key_base, record_scans, steps, on_done)(controller.params, starts)


def evaluator(env: NavEnv, controller: Controller, trials: int, key_base: int = TRIAL_KEY_BASE,
              record_scans: bool = False, steps: int | None = None, on_done: episodes.OnDone = "freeze"
              ) -> Callable[..., Episodes]:
    """``evaluate`` as ``f(params, starts=None) -> Episodes``, traced once for every params pytree
    of the same shapes (the seeds of a run; ``controller.params`` is not read)."""
    n = trials

    def rec(state, cmd, aux, nxt):
        aux = aux if isinstance(aux, dict) else {}
        no = jnp.zeros((n,), bool)
        scans = (obs_layout.scan(state.obs), state.info["valid"], aux.get("decoded_m", jnp.zeros((n, 0))),
                 state.info["clean_scan"]) if record_scans else ()
        est = aux["estimate"] if "estimate" in aux else state.info.get("pose_estimate", state.info["pose"])
        return dict(scans=scans, pose=state.info["pose"], pose_estimate=est, cmd=cmd, triggered=aux.get("triggered", no),
                    emb_used=aux.get("emb_used", no), emb_age_s=aux.get("emb_age_s", jnp.zeros((n,))),
                    shielded=aux.get("shielded", no), extra={k: v for k, v in aux.items() if k not in _AUX_FIELDS})

    go = episodes.runner(env, controller, trials, steps or env.cfg.env.horizon, on_done, rec)
    fixed = None

    def call(params, starts: State | None = None) -> Episodes:
        nonlocal fixed
        if starts is None:
            fixed = episodes.trial_states(env, trials, key_base) if fixed is None else fixed
            starts = fixed
        r = go(params, starts, jax.random.PRNGKey(0))
        active, x = r.active, r.records
        noisy, valid, dec, clean = x["scans"] if record_scans else (np.zeros((active.shape[0], trials, 0)),) * 4
        use = active & x["emb_used"]
        age_n = use.sum(0)
        return Episodes(
            active=active,
            noisy_m=noisy,
            valid=valid.astype(bool),
            corrected_m=dec,
            clean_m=clean,
            pose=x["pose"],
            pose_estimate=x["pose_estimate"],
            cmd_vel=x["cmd"],
            triggered=x["triggered"],
            shielded=x["shielded"],
            goal=np.asarray(r.final.info["goal"]),
            layout=np.asarray(r.final.pipeline_state.layout),
            success=r.successes > 0,
            collision=r.collisions > 0,
            collisions=np.asarray(r.collisions),
            steps=r.steps,
            path_length_m=np.asarray(r.final.info["path_length_m"]),
            staleness_s=np.where(age_n > 0, (x["emb_age_s"] * use).sum(0) / np.maximum(age_n, 1), np.nan),
            extra=x["extra"],
        )

    return call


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
    """``evaluate`` of the trained agent (``trial_controller``; the sampled policy's action noise
    stream is fixed, PRNGKey(0), so it is repeatable). ``record=False`` keeps no scans."""
    return trial_runner(cfg, env, tables, trials, record, deterministic, key_base)(params)


def trial_runner(
    cfg: Config,
    env: NavEnv,
    tables: SemanticTables,
    trials: int,
    record: bool = True,
    deterministic: bool = True,
    key_base: int = TRIAL_KEY_BASE,
) -> Callable[[dict], Episodes]:
    """``run_trials`` as ``f(params) -> Episodes`` (``evaluator``)."""
    return evaluator(env, trial_controller(cfg, None, tables, deterministic), trials, key_base, record)


class CommandOutcome(NamedTuple):
    """(N,) outcomes of N trials driven by a param-free command function."""

    success: np.ndarray
    collision: np.ndarray
    steps: np.ndarray


def run_commands(cfg: Config, env: NavEnv, command_fn, trials: int, key_base: int = TRIAL_KEY_BASE) -> CommandOutcome:
    """``evaluate`` of ``command_fn(state, key) -> (N, 2)`` commands for the batch of N env
    states (random and scripted controllers: no params, no carry)."""
    ep = evaluate(env, episodes.command_controller(command_fn), trials, key_base)
    return CommandOutcome(ep.success, ep.collision, ep.steps)


def trial_metrics(ep: Episodes, ctrl_dt_s: float) -> list[dict]:
    """One dict per trial: the paper's metrics, whether it timed out (neither goal nor
    collision), the pose estimate's position error (m: mean and max over the trial's steps, and
    at its last; 0 with the true pose), and its script (layout, start, goal), so anyone can check
    the pairing."""
    rows = []
    for i in range(len(ep.steps)):
        n = int(ep.steps[i])
        err = np.hypot(*(ep.pose_estimate[:max(n, 1), i, :2] - ep.pose[:max(n, 1), i, :2]).T)
        rows.append(
            dict(
                trial=i,
                success=bool(ep.success[i]),
                path_length_m=float(ep.path_length_m[i]),
                time_to_goal_s=float(n * ctrl_dt_s) if ep.success[i] else float("nan"),
                collisions=int(ep.collision[i]),
                timeout=bool(not ep.success[i] and not ep.collision[i]),
                steps=n,
                trigger_rate=float(ep.triggered[:n, i].mean()) if n else 0.0,
                shield_rate=float(ep.shielded[:n, i].mean()) if n else 0.0,
                staleness_s=float(ep.staleness_s[i]),
                loc_error_mean_m=float(err.mean()),
                loc_error_max_m=float(err.max()),
                loc_error_final_m=float(err[-1]),
                layout=int(ep.layout[i]),
                start_x_m=float(ep.pose[0, i, 0]),
                start_y_m=float(ep.pose[0, i, 1]),
                goal_x_m=float(ep.goal[i, 0]),
                goal_y_m=float(ep.goal[i, 1]),
            )
        )
    return rows
