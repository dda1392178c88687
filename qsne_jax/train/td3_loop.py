"""The TD3 trainer of the learned baselines (``algorithm`` lstm_td3 or risk_td3), jittable.

One iteration (what the run loop, ``train/loop.py``, counts as an "update"): every env takes
``td3.update_every`` control steps and each step goes into the replay (``train/replay.py``);
then ``learner_steps(cfg)`` TD3 steps (``train/td3.rounds``) on batches drawn from it, none
before ``td3.update_after`` env steps. A chunk of iterations is one jitted program; seeds are
vmapped, the envs of all seeds step as one batch (the auto-reset's batch-level cond stays one).

Acting (``act``, the same in training and evaluation, ``controller``): the step's features
(``agent/td3_features.py``) and the history window of the last ``td3.hist_len`` (features,
executed action) pairs of the episode, oldest first, masked before its start (what the replay
rebuilds for the learner) -> the actor's action in the normalised box [-1, 1]^2 -> the env's
command (``td3.to_command``). Training adds N(0, act_noise^2) and clips; for the first
``td3.start_steps`` env steps it acts uniformly at random instead. Time-outs are not terminal.

Rewards: lstm_td3 learns the env's reward. risk_td3 learns its code's reward, scaled by 1/20
(its +-200 at goal / collision to our +-10): -0.1 per step, +0.05 when the progress distance
(env.progress_distance) shrank, +0.05 when the bearing to the goal (waypoint) shrank, and, not
in its code (the issue asks for it), -0.05 when the largest collision probability of the new
observation's obstacles exceeds ``td3.risk_cp_threshold``.
"""

from __future__ import annotations

from typing import Any, NamedTuple

import jax
import jax.numpy as jnp

from qsne_jax import obs_layout
from qsne_jax.agent import lstm_td3, mlp_td3, policy, td3_features
from qsne_jax.config import Config, ConfigError
from qsne_jax.env.episodes import Controller, command_box
from qsne_jax.env.nav import NavEnv, State
from qsne_jax.env.rollout import rollout
from qsne_jax.env.wrappers import BatchedAutoReset
from qsne_jax.train import checkpoint, replay, td3
from qsne_jax.train.program import ChunkedTrainer
from qsne_jax.train.ppo import (EpisodeStats, advance_curriculum, count_episodes, curriculum_start_m, episode_metrics,
                                episode_sums)

ACT_DIM = 2
_NETS = {"lstm_td3": lstm_td3, "risk_td3": mlp_td3}
RISK_REWARD_SCALE = 1.0 / 20.0


def nets(cfg: Config):
    """The algorithm's network module (``init``, ``actor_apply``, ``actor_preact``, ``batch_actor``,
    ``batch_critic``)."""
    return _NETS[cfg.algorithm]


def hyper(cfg: Config) -> td3.TD3Hyper:
    t = cfg.td3
    return td3.TD3Hyper(t.gamma, t.polyak, t.actor_lr, t.critic_lr, t.target_noise, t.noise_clip, t.policy_delay)


def steps_per_iteration(cfg: Config) -> int:
    """Env steps of one iteration, summed over envs."""
    return cfg.td3.num_envs * cfg.td3.update_every


def num_iterations(cfg: Config) -> int:
    return max(1, -(-cfg.td3.total_steps // steps_per_iteration(cfg)))


def learner_rounds(cfg: Config) -> int:
    """Rounds of ``policy_delay`` learner steps per iteration: updates_per_step learner steps per
    env transition, rounded to whole rounds (at least one)."""
    t = cfg.td3
    return max(1, round(steps_per_iteration(cfg) * t.updates_per_step / t.policy_delay))


def learner_steps(cfg: Config) -> int:
    return learner_rounds(cfg) * cfg.td3.policy_delay


class ActCarry(NamedTuple):
    """Per env (B, ...): the feature carry and the history window."""

    feat: Any  # td3_features carry
    hist_obs: jax.Array  # (B, H, F)
    hist_act: jax.Array  # (B, H, A)
    hist_mask: jax.Array  # (B, H) bool


def init_act_carry(cfg: Config, n: int) -> ActCarry:
    h, f = cfg.td3.hist_len, td3_features.size(cfg)
    return ActCarry(td3_features.init_carry(cfg, n), jnp.zeros((n, h, f)), jnp.zeros((n, h, ACT_DIM)),
                    jnp.zeros((n, h), bool))


def clear(carry: ActCarry, where: jax.Array) -> ActCarry:
    """Empty the windows where ``where`` (N,) holds (an episode ended or starts)."""
    keep = ~where
    return carry._replace(hist_obs=carry.hist_obs * keep[:, None, None], hist_act=carry.hist_act * keep[:, None, None],
                          hist_mask=carry.hist_mask & keep[:, None])


def push(carry: ActCarry, feat: jax.Array, action: jax.Array, ended: jax.Array) -> ActCarry:
    """Append (feat, action) (N, F), (N, A) to each window (the oldest drops out); where
    ``ended`` (N,) the window empties instead."""
    roll = lambda w, x: jnp.concatenate([w[:, 1:], x[:, None]], 1)  # noqa: E731
    rolled = carry._replace(hist_obs=roll(carry.hist_obs, feat), hist_act=roll(carry.hist_act, action),
                            hist_mask=roll(carry.hist_mask, jnp.ones_like(ended)))
    return clear(rolled, ended)


def act(actor_params, carry: ActCarry, feat: jax.Array, cfg: Config) -> jax.Array:
    """(N, F) features of this step, the windows before it -> (N, A) the actor's action."""
    apply = nets(cfg).actor_apply
    return jax.vmap(apply, (None, 0, 0, 0, 0))(actor_params, feat, carry.hist_obs, carry.hist_act, carry.hist_mask)


def controller(cfg: Config, actor_params, deterministic: bool = True) -> Controller:
    """The trained actor as an ``env.episodes`` controller (the one evaluation path): the mean
    action, or with ``deterministic=False`` plus the training exploration noise; with
    ``agent.shield`` the safety shield filters the command on the fused scan the actor read, as
    for the QSNE policy (``policy.shield_batch``). aux matches
    ``evaluate.trials.policy_controller``'s (no decoder: a 0-ray corrected scan; no semantic
    stage)."""
    lo, hi = command_box(cfg.sim)

    def step(params, carry, state, first, key):
        n = first.shape[0]
        carry = clear(carry, first)
        fc, feat, _, obs_net = td3_features.features(carry.feat, state.obs, first, cfg)
        a = act(params, carry, feat, cfg)
        if not deterministic:
            a = jnp.clip(a + cfg.td3.act_noise * jax.random.normal(key, a.shape), -1.0, 1.0)
        cmd, shielded = td3.to_command(a, lo, hi), jnp.zeros(n, bool)
        if cfg.agent.shield:  # an evaluation layer: the window holds the executed action, as in training
            cmd, shielded = policy.shield_batch(obs_net, cmd, cfg)
            a = 2.0 * (cmd - lo) / (hi - lo) - 1.0
        carry = push(carry._replace(feat=fc), feat, a, jnp.zeros(n, bool))
        zeros = jnp.zeros(n)
        aux = dict(decoded_m=jnp.zeros((n, 0)), triggered=jnp.zeros(n, bool), emb_used=jnp.zeros(n, bool),
                   emb_age_s=zeros, shielded=shielded)
        return carry, cmd, aux

    return Controller(lambda n: init_act_carry(cfg, n), step, actor_params)


# --- training state ----------------------------------------------------------------------------


class Runner(NamedTuple):
    """(B,) envs of one seed (stacked to (S, B) over seeds) and their acting state."""

    env: State
    act: ActCarry
    feat: jax.Array  # (B, F) features of env.obs
    first: jax.Array  # (B,) bool, env.obs starts an episode
    stats: EpisodeStats
    key: jax.Array
    curriculum_counts: jax.Array  # (2,) as ppo.RunnerState's


class TD3TrainState(NamedTuple):
    learner: td3.TD3State
    replay: replay.Replay
    runner: Runner
    update: jax.Array  # () int32 iterations done
    env_steps: jax.Array  # () int32 env steps done (summed over envs)


def init_params(key: jax.Array, cfg: Config) -> tuple[dict, dict]:
    """(actor, critics) of one seed."""
    return nets(cfg).init(jax.random.fold_in(key, 0), td3_features.size(cfg), ACT_DIM)


def init_train_state(key: jax.Array, params: tuple[dict, dict], cfg: Config, auto: BatchedAutoReset) -> TD3TrainState:
    t = cfg.td3
    k_env, k_run = jax.random.split(key)
    env = auto.reset(k_env, curriculum_start_m(cfg))
    first = jnp.ones((t.num_envs,), bool)
    carry = init_act_carry(cfg, t.num_envs)
    fc, feat, _, _ = td3_features.features(carry.feat, env.obs, first, cfg)
    zeros = jnp.zeros((t.num_envs,))
    runner = Runner(env, carry._replace(feat=fc), feat, first, EpisodeStats(zeros, zeros), k_run, jnp.zeros((2,)))
    buf = replay.init(t.buffer_size // t.num_envs, t.num_envs, td3_features.size(cfg), ACT_DIM)
    return TD3TrainState(td3.init_state(*params), buf, runner, jnp.int32(0), jnp.int32(0))


def _flat(tree):
    return jax.tree.map(lambda x: x.reshape((x.shape[0] * x.shape[1],) + x.shape[2:]), tree)


def _unflat(tree, n_seeds: int):
    return jax.tree.map(lambda x: x.reshape((n_seeds, x.shape[0] // n_seeds) + x.shape[1:]), tree)


def risk_reward(cfg: Config, prev: State, nxt_final_obs: jax.Array, nxt: State, cp: jax.Array) -> jax.Array:
    """(B,) the perceived-risk reward of a step (module docstring) from the state before it, the
    observation it ended on, the state after it (auto-reset where done) and the new CP."""
    e, s = nxt.info, RISK_REWARD_SCALE
    closer = nxt.pipeline_state.prev_progress_m < prev.pipeline_state.prev_progress_m
    bearing = lambda o: jnp.abs(obs_layout.odometry(o)[..., 2])  # noqa: E731
    turned = bearing(nxt_final_obs) < bearing(prev.obs)
    done = nxt.done > 0
    shaping = s * (-2.0 + 1.0 * (closer & ~done) + 1.0 * turned - 1.0 * (cp > cfg.td3.risk_cp_threshold))
    return jnp.where(e["success"], s * 200.0, jnp.where(e["collision"], -s * 200.0, shaping))


def collect(ts: TD3TrainState, cfg: Config, auto: BatchedAutoReset) -> tuple[TD3TrainState, dict]:
    """``update_every`` steps of every env of S seeds into each seed's replay; per-seed metrics
    (S,) of the episodes that ended."""
    t = cfg.td3
    r0 = ts.runner
    n_seeds, b = r0.first.shape
    lo, hi = command_box(cfg.sim)
    actor_p = ts.learner.params.actor
    act_seeds = jax.vmap(lambda p, c, f: act(p, c, f, cfg))
    feats = jax.vmap(lambda c, o, f: td3_features.features(c, o, f, cfg))

    def act_step(u, env, _):
        r, buf, env_steps, sums = u
        keys = jax.vmap(lambda k: jax.random.split(k, 3))(r.key)
        mu = act_seeds(actor_p, r.act, r.feat)
        noisy = jnp.clip(mu + t.act_noise * jax.vmap(lambda k: jax.random.normal(k, mu.shape[1:]))(keys[:, 1]), -1, 1)
        rand = jax.vmap(lambda k: jax.random.uniform(k, mu.shape[1:], minval=-1.0, maxval=1.0))(keys[:, 2])
        a = jnp.where((env_steps < t.start_steps)[:, None, None], rand, noisy)
        return (r._replace(key=keys[:, 0]), buf, env_steps, sums), td3.to_command(a, lo, hi), a

    def env_step(env, cmd):
        return _unflat(auto.step(_flat(env), cmd.reshape(-1, ACT_DIM)), n_seeds)

    def record(u, prev, cmd, a, env):
        r, buf, env_steps, sums = u
        term, trunc = env.info["terminated"], env.info["truncated"]
        done = term | trunc
        # the observation the step ended on, seen from inside its episode (the replay's next obs)
        fc, final_feat, cp, _ = feats(r.act.feat, env.info["final_obs"], jnp.zeros_like(done))
        reward = env.reward if cfg.algorithm != "risk_td3" else jax.vmap(lambda p, o, n, q: risk_reward(cfg, p, o, n, q))(
            prev, env.info["final_obs"], env, cp)
        buf = jax.vmap(replay.insert)(buf, r.feat, a, reward, term, r.first, done, final_feat)

        def restarted(_):
            empty = jax.vmap(lambda _: td3_features.init_carry(cfg, b))(jnp.arange(n_seeds))
            fc0, feat0, _, _ = feats(empty, env.obs, done)
            pick = lambda x, y: jnp.where(done.reshape(done.shape + (1,) * (x.ndim - 2)), x, y)  # noqa: E731
            return jax.tree.map(pick, fc0, fc), pick(feat0, final_feat)

        fc, feat = jax.lax.cond(jnp.any(done), restarted, lambda _: (fc, final_feat), None)
        carry = jax.vmap(push)(r.act, r.feat, a, done)._replace(feat=fc)
        sums, stats = count_episodes(sums, r.stats, reward, done, env.info["success"], env.info["collision"])
        sums = dict(sums, reward=sums["reward"] + reward.mean(-1), cp=sums["cp"] + cp.mean(-1))
        r = r._replace(act=carry, feat=feat, first=done, stats=stats)
        return env, (r, buf, env_steps + b, sums), None

    zero = jnp.zeros((n_seeds,))
    sums0 = dict(episode_sums(n_seeds), reward=zero, cp=zero)
    # the env state is the kernel's own carry; the runner rides along without it
    (env, (runner, buf, env_steps, s)), _ = rollout(act_step, env_step, record, r0.env,
                                                    (r0._replace(env=None), ts.replay, ts.env_steps, sums0), length=t.update_every)
    runner = runner._replace(env=env)
    metrics = dict(
        episode_metrics(s),
        reward_mean=s["reward"] / t.update_every,
        risk_cp_mean=s["cp"] / t.update_every,
        curriculum_goal_max_m=runner.env.pipeline_state.goal_max_m[:, 0],
        explore_random=(ts.env_steps < t.start_steps).astype(jnp.float32),
    )
    if cfg.curriculum.enabled:
        runner = advance_curriculum(runner, metrics["success_rate"], metrics["episodes"], cfg)
    return ts._replace(replay=buf, runner=runner, env_steps=env_steps), metrics


def learn(learner: td3.TD3State, buf: replay.Replay, key: jax.Array, env_steps: jax.Array, cfg: Config):
    """One seed's learner burst (``learner_rounds`` rounds), skipped before ``update_after``."""
    t, m = cfg.td3, nets(cfg)
    h = hyper(cfg)

    def go(st):
        return td3.rounds(st, lambda k: replay.sample(buf, k, t.batch_size, t.hist_len), key, learner_rounds(cfg),
                          m.batch_actor, m.batch_critic, h)

    nan = jnp.float32(jnp.nan)
    skip = lambda st: (st, dict(critic_loss=nan, actor_loss=nan, q1_mean=nan, target_mean=nan))  # noqa: E731
    return jax.lax.cond(env_steps >= t.update_after, go, skip, learner)


def update(ts: TD3TrainState, cfg: Config, auto: BatchedAutoReset) -> tuple[TD3TrainState, dict]:
    """One iteration of S seeds (``ts`` stacked over S): collect, then each seed's learner."""
    ts, metrics = collect(ts, cfg, auto)
    keys = jax.vmap(jax.random.split)(ts.runner.key)
    learner, lm = jax.vmap(lambda st, buf, k, e: learn(st, buf, k, e, cfg))(ts.learner, ts.replay, keys[:, 1], ts.env_steps)
    metrics.update(lm)
    metrics["replay_transitions"] = jax.vmap(replay.size)(ts.replay) * cfg.td3.num_envs
    metrics["update"] = ts.update + 1
    metrics["step"] = ts.env_steps
    runner = ts.runner._replace(key=keys[:, 0])
    return ts._replace(learner=learner, runner=runner, update=ts.update + 1), metrics


# --- the trainer the run loop drives -------------------------------------------------------------


class TD3Trainer(ChunkedTrainer):
    """Compiled TD3 program for one config and a list of seeds (``train/program.py``), one
    device."""

    # the replay dominates a checkpoint (hundreds of MB per seed): keep the newest two
    keep_checkpoints = 2

    def __init__(self, cfg: Config, seeds: list[int]):
        if cfg.agent.shield:  # collect executes the actor's command: a shield there would go unseen by the replay
            raise ConfigError("agent.shield = true: the TD3 baselines train without the shield (evaluations "
                              "add it as their 'policy + shield' column)")
        super().__init__(cfg, seeds)
        self.env = NavEnv(cfg)
        self.auto = BatchedAutoReset(self.env, cfg.td3.num_envs)
        self.n_updates = num_iterations(cfg)
        self.samples_per_update = steps_per_iteration(cfg)

    def init_params_one(self, key):
        return init_params(key, self.cfg)

    def init_one(self, key, params):
        return init_train_state(key, params, self.cfg, self.auto)

    def update(self, ts: TD3TrainState, axis):
        return update(ts, self.cfg, self.auto)


def load_actor(cfg: Config, seeds: list[int], ckpt) -> tuple[dict, dict]:
    """The actor params stacked over seeds from a TD3 checkpoint, and its meta."""
    one = jax.eval_shape(lambda k: init_params(k, cfg)[0], jax.random.key(0))
    template = jax.tree.map(lambda x: jax.ShapeDtypeStruct((len(seeds),) + x.shape, x.dtype), one)
    return checkpoint.load_subtree(ckpt, ".learner.params.actor", template)
