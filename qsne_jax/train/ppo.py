"""Recurrent PPO for the QSNE agent: rollout, GAE, and the composite update, all jittable.

Rollout: T control steps of B envs (``BatchedAutoReset``) through the env rollout kernel
(``env/rollout.py``), the agent carry threaded through. Per step it stores the observation, the pre-step reset flag (this obs starts
an episode; the network zeroes its carry there), the param-free semantic outputs, the raw
action sample and its log-prob, the value, the reward, and ``terminated`` / ``truncated`` of
the step apart. Episodes run on across rollouts.

GAE (gamma, lambda) bootstraps through truncation and not through termination: on a truncated
step the next value is the value of the final observation (an extra network step on
``info["final_obs"]``, computed only on steps where some env truncated); the recursion stops at
every episode boundary.

Update: ``epochs`` x ``num_minibatches`` minibatches of whole sequences, split along the env
axis (a minibatch is B / num_minibatches envs x T steps). Each replays the LSTM over the whole
sequence from the carry saved at the start of the rollout (``policy.network_unroll``), so before
the first gradient step the ratio is exactly 1. One composite objective and one backward pass:

    loss = clipped surrogate + vf_coef * 0.5 (V - R)^2 - ent_coef * entropy
           + recon_coef * mean(((scan_decoded - scan_clean) / r_max)^2)
           + shield_teacher_coef * mean(teacher_mask * |(command(mean) - teacher_cmd) / (hi - lo)|^2)

The teacher term (not in the paper): ``teacher_cmd`` is what the safety shield would execute in
place of the deterministic command on the rollout's fused scan, ``teacher_mask`` where that
differs from the command (``teacher_targets``); the env need not run the shield.

The reconstruction term is in r_max units (the authors' m^2 MSE was ~100x the policy loss at
init). Its mask, like the policy terms', drops steps where the network did not run (sync
semantic mode: the loop is blocked and the held command is not the sample); every ray of the
clean scan is a target, "no return" (r_max) included, since a map needs free space too (with
``ppo.recon_rays`` < 720, a random subset of them per minibatch, an unbiased estimate).
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

from qsne_jax import obs_layout
from qsne_jax.agent import policy, shield
from qsne_jax.agent.semantic import SemanticOut, SemanticTables, semantic_step
from qsne_jax.config import Config
from qsne_jax.env.nav import State
from qsne_jax.env.rollout import rollout as env_rollout
from qsne_jax.env.wrappers import BatchedAutoReset
from qsne_jax.train import optim


class Transition(NamedTuple):
    """One rollout step of B envs (stacked to (T, B, ...) by the scan)."""

    obs: jax.Array  # (B, 725) as the network read it (policy.ActOut.obs_net: scan fused or raw)
    reset: jax.Array  # (B,) bool, obs is the first of an episode
    sem: SemanticOut  # (B,) each
    action: jax.Array  # (B, 2) raw sample (the env clips)
    log_prob: jax.Array  # (B,)
    value: jax.Array  # (B,)
    reward: jax.Array  # (B,)
    terminated: jax.Array  # (B,) bool
    truncated: jax.Array  # (B,) bool
    final_value: jax.Array  # (B,) V(final obs) where truncated, else 0
    clean_scan: jax.Array  # (B, 720) reconstruction target for obs
    shielded: jax.Array  # (B,) bool, the shield replaced the policy's command (not replayed)
    # (B, 2) the shield's replacement for the deterministic command, and (B,) bool whether it
    # replaced it (ppo.shield_teacher_coef > 0; zeros otherwise)
    teacher_cmd: jax.Array
    teacher_mask: jax.Array


class EpisodeStats(NamedTuple):
    """Running per-env sums of the unfinished episode, (B,) each."""

    ret: jax.Array
    length: jax.Array


class RunnerState(NamedTuple):
    """Everything a rollout continues from: a pytree, saved whole in checkpoints."""

    env: State
    agent: policy.AgentCarry
    reset: jax.Array  # (B,) bool pre-step flag of env.obs
    stats: EpisodeStats
    key: jax.Array
    # (2,) episodes finished and goals reached since the curriculum cap last rose
    curriculum_counts: jax.Array


class TrainState(NamedTuple):
    params: dict
    opt: optim.AdamState
    runner: RunnerState
    update: jax.Array  # () int32 updates done
    env_steps: jax.Array  # () int32 env steps done (summed over envs)


def samples_per_update(cfg: Config) -> int:
    return cfg.ppo.num_envs * cfg.ppo.rollout_steps


def num_updates(cfg: Config) -> int:
    """Updates for ``ppo.total_steps`` env steps (rounded up to whole updates)."""
    return max(1, -(-cfg.ppo.total_steps // samples_per_update(cfg)))


def init_params(key: jax.Array, cfg: Config, tables: SemanticTables) -> dict:
    return policy.init(jax.random.fold_in(key, 0), cfg, tables.embeddings.shape[1])


def init_train_state(key: jax.Array, params: dict, cfg: Config, auto: BatchedAutoReset) -> TrainState:
    """``params`` from ``init_params(key, ...)`` (kept apart: the orthogonal init's QR hangs
    under ``vmap`` on the CPU backend, so seeds get their params one by one)."""
    k_env, k_run = jax.random.split(key)
    env_state = auto.reset(k_env, curriculum_start_m(cfg))
    b = cfg.ppo.num_envs
    zeros = jnp.zeros((b,), jnp.float32)
    runner = RunnerState(
        env=env_state,
        agent=policy.init_carry(cfg, (b,)),
        reset=jnp.ones((b,), bool),
        stats=EpisodeStats(zeros, zeros),
        key=k_run,
        curriculum_counts=jnp.zeros((2,), jnp.float32),
    )
    return TrainState(params, optim.init(params), runner, jnp.int32(0), jnp.int32(0))


def curriculum_start_m(cfg: Config) -> float | None:
    """The first curriculum cap on goal distances (None: no curriculum)."""
    return cfg.curriculum.start_max_m if cfg.curriculum.enabled else None


def advance_curriculum(runner: RunnerState, success_rate: jax.Array, episodes: jax.Array, cfg: Config) -> RunnerState:
    """Count the rollout's finished episodes (``episodes`` (S,), ``success_rate`` (S,), NaN when
    none) into each seed's tally of its latest ``min_episodes`` episodes at the current cap; where
    that window is full and at ``advance_success`` or better, raise the cap (S,) by ``step_m``
    and start a new tally. (Counted over updates: when episodes grow long a single rollout may
    finish only a few.) The window slides: the older part of the tally is scaled down, keeping
    its rate, to make room for the new episodes. A tally of every episode since the last rise
    never forgot the hundreds of early crashes and so never reached 50 % (the cap stayed at its
    first level for 2e6 steps)."""
    c = cfg.curriculum
    sim = runner.env.pipeline_state
    level = sim.goal_max_m  # (S, B), one value per seed
    window = float(max(c.min_episodes, 1))
    old = runner.curriculum_counts
    room = jnp.maximum(window - episodes, 0.0)
    keep = jnp.where(old[:, 0] + episodes > window, room / jnp.maximum(old[:, 0], 1e-9), 1.0)
    counts = old * keep[:, None] + jnp.stack([episodes, episodes * jnp.nan_to_num(success_rate)], -1)
    ok = (counts[:, 0] >= window - 1e-4) & (counts[:, 1] >= c.advance_success * counts[:, 0] - 1e-4)
    ok = ok & (level[:, 0] < cfg.world.start_goal_max_m)
    new = jnp.where(ok[:, None], jnp.minimum(level + c.step_m, cfg.world.start_goal_max_m), level)
    counts = jnp.where(ok[:, None], 0.0, counts)
    return runner._replace(env=runner.env.replace(pipeline_state=sim.replace(goal_max_m=new)), curriculum_counts=counts)


def _flat(tree):
    """(S, B, ...) -> (S*B, ...): the env does not care which seed an env belongs to."""
    return jax.tree.map(lambda x: x.reshape((x.shape[0] * x.shape[1],) + x.shape[2:]), tree)


def _unflat(tree, n_seeds: int):
    return jax.tree.map(lambda x: x.reshape((n_seeds, x.shape[0] // n_seeds) + x.shape[1:]), tree)


def rollout(
    params: dict,
    runner: RunnerState,
    cfg: Config,
    auto: BatchedAutoReset,
    tables: SemanticTables,
    axis_name: str | None = None,
) -> tuple[RunnerState, Transition, jax.Array, dict]:
    """T steps of B envs for each of S seeds (``params`` and ``runner`` stacked over S).

    The agent acts per seed (vmap); the envs of all seeds step as one (S*B) batch, so the
    auto-reset and the truncation bootstrap stay batch-level ``lax.cond``s that run only on
    steps where some env finished (under a vmap over seeds they would run every step).
    Returns the new runner, transitions of (T, S, B, ...), the bootstrap value V(obs_T) (S, B),
    and metrics (S,) of the episodes that ended in this rollout.

    Under ``shard_map`` over ``axis_name`` each device holds a slice of the envs: the agent's
    sampling keys get the device index folded in (the envs' own keys differ already) and the
    episode sums are added over devices.
    """
    n_seeds = runner.reset.shape[0]
    act = jax.vmap(policy.act_batch, (0, None, 0, 0, 0, 0, None))
    net_step = jax.vmap(policy.network_step_batch, (0, None, 0, 0, 0, 0, None))

    def act_step(u, env, _):
        r, sums = u
        keys = jax.vmap(jax.random.split)(r.key)
        k_act = keys[:, 1]
        if axis_name is not None:
            k_act = jax.vmap(jax.random.fold_in, (0, None))(k_act, jax.lax.axis_index(axis_name))
        agent, out = act(params, tables, r.agent, env.obs, r.reset, k_act, cfg)
        return (r._replace(agent=agent, key=keys[:, 0]), sums), out.action_exec, out

    def env_step(env, action):
        return _unflat(auto.step(_flat(env), action.reshape(-1, action.shape[-1])), n_seeds)

    def record(u, prev, action, out, env):
        r, sums = u
        reset, agent = r.reset, r.agent
        term = env.info["terminated"]
        trunc = env.info["truncated"]

        def final_values(_):
            # V of the final observation of truncated episodes, from the carry after this step
            no_reset = jnp.zeros_like(reset)
            _, final_obs = jax.vmap(policy.fuse_batch, (0, 0, 0, None))(agent.fusion, env.info["final_obs"], no_reset, cfg)
            net_out, _ = net_step(params, tables, final_obs, out.sem, no_reset, agent.net, cfg)
            return jnp.where(trunc, net_out.value, 0.0)

        v_final = jax.lax.cond(jnp.any(trunc), final_values, lambda _: jnp.zeros_like(out.value), None)
        done = term | trunc
        sums, stats = count_episodes(sums, r.stats, env.reward, done, env.info["success"], env.info["collision"])
        tr = Transition(
            obs=out.obs_net,
            reset=reset,
            sem=out.sem,
            action=out.action,
            log_prob=out.log_prob,
            value=out.value,
            reward=env.reward,
            terminated=term,
            truncated=trunc,
            final_value=v_final,
            clean_scan=prev.info["clean_scan"],
            shielded=out.shielded,
            **teacher_targets(out, cfg),
        )
        return env, (r._replace(reset=done, stats=stats), sums), tr

    # the env state is the kernel's own carry; the runner rides along without it
    (env, (runner, sums)), traj = env_rollout(act_step, env_step, record, runner.env,
                                              (runner._replace(env=None), episode_sums(n_seeds)), length=cfg.ppo.rollout_steps)
    runner = runner._replace(env=env)
    last_value = jax.vmap(_bootstrap_value, (0, None, 0, None))(params, tables, runner, cfg)
    if axis_name is not None:
        sums = jax.lax.psum(sums, axis_name)
    return runner, traj, last_value, episode_metrics(sums)


def episode_sums(n_seeds: int) -> dict:
    """Zeroed per-seed (S,) sums over the episodes that end in a rollout (``count_episodes``)."""
    zero = jnp.zeros((n_seeds,), jnp.float32)
    return dict(episodes=zero, ret=zero, length=zero, success=zero, goal_steps=zero, collision=zero)


def count_episodes(sums: dict, stats: EpisodeStats, reward: jax.Array, done: jax.Array, success: jax.Array,
                   collision: jax.Array) -> tuple[dict, EpisodeStats]:
    """One step of (S, B) envs: the running return and length of each env's episode (``stats``),
    and the episodes that ``done`` ended added into the per-seed ``sums`` (other keys kept)."""
    ret, length = stats.ret + reward, stats.length + 1.0
    sums = dict(
        sums,
        episodes=sums["episodes"] + done.sum(-1),
        ret=sums["ret"] + jnp.where(done, ret, 0.0).sum(-1),
        length=sums["length"] + jnp.where(done, length, 0.0).sum(-1),
        success=sums["success"] + (done & success).sum(-1),
        goal_steps=sums["goal_steps"] + jnp.where(done & success, length, 0.0).sum(-1),
        collision=sums["collision"] + (done & collision).sum(-1),
    )
    return sums, EpisodeStats(jnp.where(done, 0.0, ret), jnp.where(done, 0.0, length))


def episode_metrics(sums: dict) -> dict:
    """The episode metrics (S,) of ``logs/metrics.EPISODE_METRICS`` from the sums; NaN where no
    episode ended."""
    n = jnp.maximum(sums["episodes"], 1.0)
    some = sums["episodes"] > 0
    return dict(
        episodes=sums["episodes"],
        episodic_return=jnp.where(some, sums["ret"] / n, jnp.nan),
        episode_length=jnp.where(some, sums["length"] / n, jnp.nan),
        success_rate=jnp.where(some, sums["success"] / n, jnp.nan),
        collision_rate=jnp.where(some, sums["collision"] / n, jnp.nan),
        steps_to_goal=jnp.where(sums["success"] > 0, sums["goal_steps"] / jnp.maximum(sums["success"], 1.0), jnp.nan),
    )


def _bootstrap_value(params: dict, tables: SemanticTables, runner: RunnerState, cfg: Config) -> jax.Array:
    """V of the observation after the last rollout step (B,), one seed; the semantic state of
    this look-ahead is thrown away (the next rollout redoes the step)."""
    b = runner.reset.shape[0]
    k_sem = jax.random.fold_in(runner.key, 1)
    _, sem_out = jax.vmap(semantic_step, (0, 0, 0, 0, None, None))(
        runner.agent.sem, runner.env.obs, runner.reset, jax.random.split(k_sem, b), tables, cfg
    )
    _, obs = policy.fuse_batch(runner.agent.fusion, runner.env.obs, runner.reset, cfg)
    out, _ = policy.network_step_batch(params, tables, obs, sem_out, runner.reset, runner.agent.net, cfg)
    return out.value


def gae(
    reward: jax.Array,
    value: jax.Array,
    terminated: jax.Array,
    truncated: jax.Array,
    final_value: jax.Array,
    last_value: jax.Array,
    gamma: float,
    lam: float,
) -> tuple[jax.Array, jax.Array]:
    """Generalised advantage estimation over (T, B) arrays.

    next value of step t: ``final_value[t]`` if truncated, 0 if terminated, else value[t+1]
    (``last_value`` after the last step). The recursion is cut at every episode end.
    Returns (advantages, returns = advantages + value), (T, B) each.
    """
    next_value = jnp.concatenate([value[1:], last_value[None]], axis=0)
    next_value = jnp.where(truncated, final_value, next_value)
    next_value = jnp.where(terminated, 0.0, next_value)
    delta = reward + gamma * next_value - value
    cont = 1.0 - (terminated | truncated).astype(jnp.float32)

    def back(adv_next, xs):
        d, c = xs
        adv = d + gamma * lam * c * adv_next
        return adv, adv

    _, adv = jax.lax.scan(back, jnp.zeros_like(last_value), (delta, cont), reverse=True)
    return adv, adv + value


def loss_fn(
    params: dict,
    tables: SemanticTables,
    carry0: policy.NetCarry,
    traj: Transition,
    adv: jax.Array,
    ret: jax.Array,
    cfg: Config,
    key: jax.Array | None = None,
    agg_u: jax.Array | None = None,
) -> tuple[jax.Array, dict]:
    """Composite PPO loss over a (T, b) minibatch of whole sequences. ``key`` draws the
    ``ppo.recon_rays`` rays of the reconstruction term (all 720 when it is 720 or no key);
    ``agg_u`` (T, b, 6) is the observations' precomputed aggregate (``policy.replay_aggregate``)."""
    p = cfg.ppo
    n_rays = traj.clean_scan.shape[-1]
    rays = None
    if key is not None and p.recon_rays < n_rays:
        rays = jax.random.choice(key, n_rays, (p.recon_rays,), replace=False)
    out, _ = policy.network_unroll(params, tables, traj.obs, traj.sem, traj.reset, carry0, cfg, rays, agg_u)
    clean = traj.clean_scan if rays is None else traj.clean_scan[..., rays]
    mask = 1.0 - traj.sem.held.astype(jnp.float32)
    n = jnp.maximum(mask.sum(), 1.0)

    def mmean(x):
        return (x * mask).sum() / n

    lp = policy.action_log_prob(out.mean, out.log_std, traj.action, cfg)
    log_ratio = lp - traj.log_prob
    ratio = jnp.exp(log_ratio)
    a_mean = mmean(adv)
    a_std = jnp.sqrt(mmean((adv - a_mean) ** 2) + 1e-8)
    a = (adv - a_mean) / a_std
    pg = -mmean(jnp.minimum(ratio * a, jnp.clip(ratio, 1 - p.clip_eps, 1 + p.clip_eps) * a))
    v_loss = 0.5 * mmean((out.value - ret) ** 2)
    ent = mmean(policy.entropy(out.log_std))
    err = (out.decoded_m - clean) / cfg.lidar.range_max_m
    recon = mmean(jnp.mean(err**2, axis=-1))
    total = pg + p.vf_coef * v_loss - p.ent_coef * ent + p.recon_coef * recon
    teacher = jnp.float32(0.0)
    if p.shield_teacher_coef > 0:
        teacher = mmean(traj.teacher_mask * shield_teacher_error(out.mean, traj.teacher_cmd, cfg))
        total = total + p.shield_teacher_coef * teacher
    stats = dict(
        loss_total=total,
        loss_policy=pg,
        loss_value=v_loss,
        loss_recon=recon,
        loss_teacher=teacher,
        entropy=ent,
        approx_kl=mmean((ratio - 1.0) - log_ratio),
        clip_frac=mmean((jnp.abs(ratio - 1.0) > p.clip_eps).astype(jnp.float32)),
        ratio_mean=mmean(ratio),
        ratio_max_dev=jnp.max(jnp.abs(ratio - 1.0) * mask),
    )
    return total, stats


def teacher_targets(out: policy.ActOut, cfg: Config) -> dict:
    """The shield's replacement for each env's deterministic command and whether it replaced it,
    (S, B, 2) and (S, B), from one rollout step's ``out`` (S seeds); zeros without the teacher."""
    if cfg.ppo.shield_teacher_coef == 0:
        return dict(teacher_cmd=jnp.zeros_like(out.mean), teacher_mask=jnp.zeros(out.mean.shape[:-1], bool))
    det = policy.command(out.mean, cfg)
    grid = obs_layout.extra(out.obs_net) if cfg.agent.clearance_input else None
    s = cfg.sim
    flat = lambda x: None if x is None else x.reshape((-1,) + x.shape[2:])
    safe = shield.filter_batch(flat(obs_layout.scan(out.obs_net)), flat(det), s.max_v_mps, s.max_w_radps, flat(grid),
                               cfg.ppo.shield_teacher_margin_m)
    safe = safe.reshape(det.shape)
    return dict(teacher_cmd=safe, teacher_mask=jnp.any(safe != det, axis=-1))


def shield_teacher_error(mean: jax.Array, target: jax.Array, cfg: Config) -> jax.Array:
    """(..., 2) raw policy means, (..., 2) target commands -> (...) the squared distance
    between the deterministic command ``policy.command(mean)`` and the target, each axis over
    the command box's width (so v and w weigh alike)."""
    lo, hi = policy.action_bounds(cfg)
    return jnp.sum(((policy.command(mean, cfg) - target) / (hi - lo)) ** 2, axis=-1)


def learn(
    params: dict,
    opt: optim.AdamState,
    carry0: policy.NetCarry,
    traj: Transition,
    last_value: jax.Array,
    key: jax.Array,
    cfg: Config,
    tables: SemanticTables,
    axis_name: str | None = None,
) -> tuple[dict, optim.AdamState, dict]:
    """GAE and epochs x minibatches for one seed: traj (T, B, ...), carry0 the network carry
    the rollout started from. Returns params, optimizer state and loss metrics (scalars).
    Under ``shard_map`` B is this device's slice; gradients and metrics are averaged over
    ``axis_name`` so the replicated params stay identical."""
    p = cfg.ppo
    adv, ret = gae(traj.reward, traj.value, traj.terminated, traj.truncated, traj.final_value, last_value, p.gamma, p.gae_lambda)
    b = traj.reward.shape[1]
    mb = b // p.num_minibatches
    total_steps = num_updates(cfg) * p.epochs * p.num_minibatches
    grad_fn = jax.value_and_grad(loss_fn, has_aux=True)
    agg_u = policy.replay_aggregate(traj.obs, cfg)  # once per update, not per minibatch

    def epoch(carry, k):
        perm = jax.random.permutation(k, b).reshape(p.num_minibatches, mb)

        def minibatch(carry, xs):
            idx, k_rays = xs
            params, opt = carry
            c0 = jax.tree.map(lambda x: jnp.take(x, idx, axis=0), carry0)
            tr = jax.tree.map(lambda x: jnp.take(x, idx, axis=1), traj)
            u = None if agg_u is None else jnp.take(agg_u, idx, 1)
            (_, stats), grads = grad_fn(params, tables, c0, tr, jnp.take(adv, idx, 1), jnp.take(ret, idx, 1), cfg, k_rays, u)
            if axis_name is not None:
                grads = jax.lax.pmean(grads, axis_name)
                dev = jax.lax.pmax(stats.pop("ratio_max_dev"), axis_name)
                stats = dict(jax.lax.pmean(stats, axis_name), ratio_max_dev=dev)
            lr = optim.linear_schedule(p.lr, opt.step, total_steps) if p.lr_decay else p.lr
            stats["grad_norm"] = optim.global_norm(grads)
            params, opt = optim.update(grads, opt, params, lr, max_grad_norm=p.max_grad_norm)
            return (params, opt), stats

        k_rays = jax.random.split(jax.random.fold_in(k, 1), p.num_minibatches)
        return jax.lax.scan(minibatch, carry, (perm, k_rays))

    (params, opt), stats = jax.lax.scan(epoch, (params, opt), jax.random.split(key, p.epochs))
    # before the first gradient step the replay must reproduce the rollout: ratio == 1
    metrics = {k: v.mean() for k, v in stats.items() if k != "ratio_max_dev"}
    metrics["first_minibatch_ratio_max_dev"] = stats["ratio_max_dev"][0, 0]
    return params, opt, metrics


def update(
    ts: TrainState, cfg: Config, auto: BatchedAutoReset, tables: SemanticTables, axis_name: str | None = None
) -> tuple[TrainState, dict]:
    """One PPO update of S seeds (``ts`` stacked over S): a joint rollout, then each seed's
    learner. Returns the new state and per-seed metrics (S,). ``axis_name``: the device axis
    when the env batch is sharded with ``shard_map`` (``train/loop.py``)."""
    carry0 = ts.runner.agent.net
    runner, traj, last_value, ep_metrics = rollout(ts.params, ts.runner, cfg, auto, tables, axis_name)
    # the cap the rollout trained under (the next rollout's may be higher)
    ep_metrics["curriculum_goal_max_m"] = runner.env.pipeline_state.goal_max_m[:, 0]
    if cfg.curriculum.enabled:
        runner = advance_curriculum(runner, ep_metrics["success_rate"], ep_metrics["episodes"], cfg)
    keys = jax.vmap(jax.random.split)(runner.key)
    runner = runner._replace(key=keys[:, 0])
    params, opt, metrics = jax.vmap(learn, (0, 0, 0, 1, 0, 0, None, None, None))(
        ts.params, ts.opt, carry0, traj, last_value, keys[:, 1], cfg, tables, axis_name
    )
    metrics.update(ep_metrics)
    rates = dict(
        semantic_trigger_rate=traj.sem.triggered.mean(axis=(0, 2)),
        shield_rate=traj.shielded.mean(axis=(0, 2)),
        teacher_rate=traj.teacher_mask.mean(axis=(0, 2)),
        semantic_query_rate=traj.sem.issued.mean(axis=(0, 2)),
        reward_mean=traj.reward.mean(axis=(0, 2)),
        scan_null_rate=(obs_layout.scan(traj.obs) < 0).mean(axis=(0, 2, 3)),
    )
    if axis_name is not None:
        rates = jax.lax.pmean(rates, axis_name)
    metrics.update(rates)
    env_steps = ts.env_steps + samples_per_update(cfg)
    metrics["step"] = env_steps
    metrics["update"] = ts.update + 1
    return TrainState(params, opt, runner, ts.update + 1, env_steps), metrics
