"""The QSNE network (paper 2.4-2.5): i_t = [f_t, e_t] -> LSTM(128) -> h_t -> three heads.

  f_t   encoder output (``encoders``; 6 for pqc/mlp/fourier, ``none_features`` for none)
  e_t   tanh(dense(E_in -> 256)) of the cached prototype embedding; exactly 0 when
        ``emb_valid`` is False (cold start, timeout, failed answer). Absent (not even zeros)
        when ``cfg.semantic.mode == "off"``.
  heads on h_t:
        policy  2 x 64 tanh -> mean (v_mps, w_radps); state-independent log std, init
                log(cfg.agent.init_std) = log [0.1, 0.05]
        value   2 x 64 tanh -> V
        decoder 128 -> 256 ReLU -> 720, sigmoid * r_max: the corrected scan in [0, r_max] m

Variants (``variant_config``): ppo_lstm (encoder none, semantic off), pqc (pqc, off),
llm (none, async), qsne (pqc, async).

Scan switch ``cfg.agent.policy_scan``: "raw" feeds the degraded scan of obs to the encoder;
"corrected" feeds the previous step's decoder output (stop-gradient, kept in the carry) instead,
and the degraded scan on the first step of an episode (no previous output yet). The semantic
module always reads the degraded scan (it is param-free, see below).

Split for recurrent PPO. Per step the rollout does
  1. ``semantic.semantic_step`` (param-free) -> SemanticOut, stored;
  2. ``network_step(params, tables, obs, sem_out, reset, carry)``: zeroes the carry where
     ``reset`` (the pre-step flag: this obs is the first of a new episode), runs the network,
     returns NetOut and the new carry;
  3. samples the action from NetOut and stores the raw sample and its log-prob (the env clips).
``act`` / ``act_batch`` do all three. The learner replays whole sequences with
``network_unroll`` (lax.scan) from the carry saved at rollout start and the stored obs,
SemanticOut and resets; that reproduces the rollout's NetOut, so the PPO ratio starts at 1.

Sync semantic mode: where ``sem_out.held`` the control loop is blocked; the network carry is not
advanced, the env gets the previous executed action (``act`` handles it) and the trainer should
leave held steps out of the policy loss (their sampled action is never executed).

Shapes: functions named ``*_batch`` and ``network_unroll`` take a leading env axis B (and time T
for the unroll); the others one sample. ``cfg`` is static (close over it or mark it static).
"""

from __future__ import annotations

import functools
import math
from typing import NamedTuple

import jax
import jax.numpy as jnp

from qsne_jax.agent import aggregate as agg
from qsne_jax.agent import encoders, nn
from qsne_jax.agent.semantic import SemanticOut, SemanticTables, SemState, init_state, semantic_step
from qsne_jax.config import Config, replace

ACTION_DIM = 2
OBS_DIM = agg.NUM_RAYS + 5
DEFAULT_EMBED_IN_DIM = 384  # a MiniLM-class sentence embedding


class NetCarry(NamedTuple):
    """Recurrent state of the network for one env (add a leading B for a batch)."""

    lstm: nn.LSTMState  # h, c: (H,)
    prev_scan_m: jnp.ndarray  # (720,) last decoder output (policy_scan "corrected")
    has_prev: jnp.ndarray  # () float32, 1 once prev_scan_m holds an output of this episode


class NetOut(NamedTuple):
    mean: jnp.ndarray  # (2,) action mean (v_mps, w_radps)
    log_std: jnp.ndarray  # (2,)
    value: jnp.ndarray  # ()
    decoded_m: jnp.ndarray  # (720,) corrected scan in [0, r_max]


class AgentCarry(NamedTuple):
    """Everything the agent carries between steps of one env."""

    net: NetCarry
    sem: SemState
    last_action: jnp.ndarray  # (2,) last executed action (held in sync mode)


class ActOut(NamedTuple):
    action: jnp.ndarray  # (2,) raw sample (mean if deterministic): store this, the env clips
    action_exec: jnp.ndarray  # (2,) what the env must execute (= last action where held)
    log_prob: jnp.ndarray  # () log-prob of ``action`` under the policy
    value: jnp.ndarray  # ()
    decoded_m: jnp.ndarray  # (720,)
    sem: SemanticOut  # store this too (the network replays on it)


# --------------------------------------------------------------------------------------------
# Config helpers


VARIANTS = {
    "ppo_lstm": ("none", "off"),
    "pqc": ("pqc", "off"),
    "llm": ("none", "async"),
    "qsne": ("pqc", "async"),
}


def variant_config(cfg: Config, name: str) -> Config:
    """The paper's ablation variant ``name`` (``VARIANTS``) on top of ``cfg``."""
    encoder, mode = VARIANTS[name]
    return replace(cfg, agent={"encoder": encoder}, semantic={"mode": mode})


def uses_semantic(cfg: Config) -> bool:
    return cfg.semantic.mode != "off"


def lstm_input_dim(cfg: Config) -> int:
    return encoders.feature_dim(cfg) + (cfg.semantic.embed_dim if uses_semantic(cfg) else 0)


# --------------------------------------------------------------------------------------------
# Params and carries


def init(key: jax.Array, cfg: Config, embed_in_dim: int = DEFAULT_EMBED_IN_DIM) -> dict:
    """Params pytree. ``embed_in_dim`` = the cache's embedding width (tables.embeddings.shape[1]).

    Jittable and vmappable over keys (one normal draw for everything, see ``nn.init_from_key``).
    """
    return nn.init_from_key(lambda normal: _init(normal, cfg, embed_in_dim), key)


def _init(normal: nn.Normal, cfg: Config, embed_in_dim: int) -> dict:
    a = cfg.agent
    p = {
        "encoder": encoders.init_from_normal(normal, cfg),
        "lstm": nn.lstm_init(normal, lstm_input_dim(cfg), a.lstm_size),
    }
    if uses_semantic(cfg):
        p["sem_proj"] = nn.dense_init(normal, embed_in_dim, cfg.semantic.embed_dim, scale=1.0)
    # policy mean: small last layer (near-constant initial mean, the PPO convention)
    pi = nn.mlp_init(normal, (a.lstm_size, a.head_hidden, a.head_hidden, ACTION_DIM), out_scale=0.01)
    pi["l2"]["b"] = jnp.asarray(a.init_action_mean, jnp.float32)
    p["pi"] = pi
    p["log_std"] = jnp.log(jnp.asarray(a.init_std, jnp.float32))
    p["v"] = nn.mlp_init(normal, (a.lstm_size, a.head_hidden, a.head_hidden, 1), out_scale=1.0)
    p["dec"] = nn.mlp_init(normal, (a.lstm_size, a.decoder_hidden, agg.NUM_RAYS), out_scale=1.0)
    return p


def param_count(cfg: Config, embed_in_dim: int = DEFAULT_EMBED_IN_DIM) -> dict[str, int]:
    """Trainable parameters per block and in total (shapes only, nothing computed)."""
    shapes = jax.eval_shape(lambda k: init(k, cfg, embed_in_dim), jax.random.key(0))
    out = {name: nn.count_params(sub) for name, sub in shapes.items()}
    out["total"] = sum(out.values())
    return out


def init_net_carry(cfg: Config, batch_shape: tuple[int, ...] = ()) -> NetCarry:
    h = jnp.zeros(batch_shape + (cfg.agent.lstm_size,), jnp.float32)
    return NetCarry(
        nn.LSTMState(h, h),
        jnp.zeros(batch_shape + (agg.NUM_RAYS,), jnp.float32),
        jnp.zeros(batch_shape, jnp.float32),
    )


def init_carry(cfg: Config, batch_shape: tuple[int, ...] = ()) -> AgentCarry:
    """Cold-start carry; (B,) for a batch of envs."""
    sem = init_state()
    sem = jax.tree_util.tree_map(lambda x: jnp.broadcast_to(x, batch_shape + x.shape), sem)
    return AgentCarry(init_net_carry(cfg, batch_shape), sem, jnp.zeros(batch_shape + (ACTION_DIM,), jnp.float32))


# --------------------------------------------------------------------------------------------
# The network, in components (timed separately by experiments/bench_agent.py)


def policy_scan_input(carry: NetCarry, obs: jnp.ndarray, cfg: Config) -> jnp.ndarray:
    """(720,) the scan the encoder sees: degraded, or last decoder output when corrected."""
    raw = obs[: agg.NUM_RAYS]
    if cfg.agent.policy_scan == "corrected":
        return jnp.where(carry.has_prev > 0, carry.prev_scan_m, raw)
    return raw


def semantic_embedding(params: dict, tables: SemanticTables, sem_out: SemanticOut) -> jnp.ndarray:
    """e_t (embed_dim,): tanh(W E[proto] + b), exactly 0 where not emb_valid."""
    raw = tables.embeddings[sem_out.proto]
    e = jnp.tanh(nn.dense_apply(params["sem_proj"], raw))
    return jnp.where(sem_out.emb_valid, e, 0.0)


def heads(params: dict, h: jnp.ndarray) -> tuple[jnp.ndarray, jnp.ndarray, jnp.ndarray]:
    """h (H,) -> (mean (2,), log_std (2,), value ())."""
    mean = nn.mlp_apply(params["pi"], h, act=jnp.tanh)
    value = nn.mlp_apply(params["v"], h, act=jnp.tanh)[..., 0]
    return mean, params["log_std"], value


def decoder(params: dict, h: jnp.ndarray, range_max_m: float) -> jnp.ndarray:
    """h (H,) -> corrected scan (720,) in [0, r_max] m."""
    return jax.nn.sigmoid(nn.mlp_apply(params["dec"], h, act=jax.nn.relu)) * range_max_m


def network_step(
    params: dict,
    tables: SemanticTables,
    obs: jnp.ndarray,
    sem_out: SemanticOut,
    reset: jnp.ndarray,
    carry: NetCarry,
    cfg: Config,
) -> tuple[NetOut, NetCarry]:
    """One env, one step. obs (725,), reset () bool (pre-step: obs starts an episode)."""
    zero = init_net_carry(cfg)
    carry = jax.tree_util.tree_map(lambda z, c: jnp.where(reset, z, c), zero, carry)
    scan_m = policy_scan_input(carry, obs, cfg)
    x = encoders.apply(params["encoder"], cfg, scan_m, obs[agg.NUM_RAYS :])
    if uses_semantic(cfg):
        x = jnp.concatenate([x, semantic_embedding(params, tables, sem_out)])
    lstm = nn.lstm_apply(params["lstm"], carry.lstm, x)
    mean, log_std, value = heads(params, lstm.h)
    decoded = decoder(params, lstm.h, cfg.lidar.range_max_m)
    new = NetCarry(lstm, jax.lax.stop_gradient(decoded), jnp.ones((), jnp.float32))
    if cfg.semantic.mode == "sync":
        # The control loop is blocked: nothing is observed, the recurrent state stands still.
        new = jax.tree_util.tree_map(lambda c, n: jnp.where(sem_out.held, c, n), carry, new)
    return NetOut(mean, log_std, value, decoded), new


def network_step_batch(params, tables, obs, sem_out, reset, carry, cfg: Config):
    """``network_step`` over a leading env axis B: obs (B, 725), reset (B,), carry (B, ...)."""
    return jax.vmap(network_step, (None, None, 0, 0, 0, 0, None))(params, tables, obs, sem_out, reset, carry, cfg)


def network_unroll(
    params: dict,
    tables: SemanticTables,
    obs: jnp.ndarray,
    sem_out: SemanticOut,
    resets: jnp.ndarray,
    carry0: NetCarry,
    cfg: Config,
) -> tuple[NetOut, NetCarry]:
    """Replay T steps of B envs with lax.scan.

    Args:
      obs: (T, B, 725); sem_out: SemanticOut of (T, B) arrays; resets: (T, B) bool pre-step
        reset flags; carry0: NetCarry of (B, ...) saved before step 0.
    Returns:
      NetOut of (T, B, ...) arrays and the carry after step T-1.
    """

    def body(carry, xs):
        o, s, r = xs
        out, carry = network_step_batch(params, tables, o, s, r, carry, cfg)
        return carry, out

    carry_t, outs = jax.lax.scan(body, carry0, (obs, sem_out, resets))
    return outs, carry_t


# --------------------------------------------------------------------------------------------
# Gaussian policy


def log_prob(mean: jnp.ndarray, log_std: jnp.ndarray, action: jnp.ndarray) -> jnp.ndarray:
    """Diagonal-Gaussian log density of ``action`` (..., 2) -> (...)."""
    z = (action - mean) * jnp.exp(-log_std)
    return jnp.sum(-0.5 * z**2 - log_std - 0.5 * math.log(2 * math.pi), axis=-1)


def entropy(log_std: jnp.ndarray) -> jnp.ndarray:
    """Entropy (nats) of the diagonal Gaussian, (..., 2) -> (...)."""
    return jnp.sum(log_std + 0.5 * math.log(2 * math.pi * math.e), axis=-1)


def sample(key: jax.Array, mean: jnp.ndarray, log_std: jnp.ndarray) -> jnp.ndarray:
    return mean + jnp.exp(log_std) * jax.random.normal(key, mean.shape, mean.dtype)


# --------------------------------------------------------------------------------------------
# Acting


def act_batch(
    params: dict,
    tables: SemanticTables,
    carry: AgentCarry,
    obs: jnp.ndarray,
    reset: jnp.ndarray,
    key: jax.Array,
    cfg: Config,
    deterministic: bool = False,
) -> tuple[AgentCarry, ActOut]:
    """One control step of B envs: semantic step, network step, action.

    Args:
      carry: AgentCarry of (B, ...); obs: (B, 725); reset: (B,) pre-step flags; key: PRNG key.
      deterministic: act with the mean (evaluation); log_prob is then that of the mean.
    Returns:
      new carry and ActOut of (B, ...). The rollout stores obs, reset, out.sem, out.action,
      out.log_prob, out.value; the env executes out.action_exec (and clips it).
    """
    batch = obs.shape[0]
    keys = jax.random.split(key, batch + 1)  # one split: each threefry call costs ~15 us here
    k_act = keys[0]
    sem, sem_out = jax.vmap(semantic_step, (0, 0, 0, 0, None, None))(
        carry.sem, obs, reset, keys[1:], tables, cfg
    )
    net_out, net = network_step_batch(params, tables, obs, sem_out, reset, carry.net, cfg)
    if deterministic:
        action = net_out.mean
    else:
        action = sample(k_act, net_out.mean, net_out.log_std)
    lp = log_prob(net_out.mean, net_out.log_std, action)
    last = jnp.where(reset[:, None], 0.0, carry.last_action)
    action_exec = jnp.where(sem_out.held[:, None], last, action)
    out = ActOut(action, action_exec, lp, net_out.value, net_out.decoded_m, sem_out)
    return AgentCarry(net, sem, action_exec), out


def act(params, tables, carry: AgentCarry, obs, reset, key, cfg: Config, deterministic: bool = False):
    """``act_batch`` for one env (no leading axis)."""
    add = lambda x: x[None]
    new, out = act_batch(
        params, tables, jax.tree_util.tree_map(add, carry), obs[None], jnp.asarray(reset)[None], key, cfg, deterministic
    )
    drop = lambda x: x[0]
    return jax.tree_util.tree_map(drop, new), jax.tree_util.tree_map(drop, out)


@functools.lru_cache(maxsize=None)
def jit_act_batch(cfg: Config, deterministic: bool = False):
    """A jitted ``act_batch`` for ``cfg`` (cached per config)."""
    return jax.jit(functools.partial(act_batch, cfg=cfg, deterministic=deterministic))
