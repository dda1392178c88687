"""The QSNE network (paper 2.4-2.5): i_t = [f_t, e_t] -> LSTM(128) -> h_t -> three heads.

  f_t   encoder output (``encoders``; 6 for pqc/mlp/fourier, ``none_features`` for none)
  s_t   (not in the paper; only when ``cfg.agent.scan_features == "conv"``) the robust scan
        features of ``scan_conv`` (``scan_features_dim``), between f_t and e_t
  e_t   tanh(dense(E_in -> 256)) of the cached prototype embedding; exactly 0 when
        ``emb_valid`` is False (cold start, timeout, failed answer). Absent (not even zeros)
        when ``cfg.semantic.mode == "off"``.
  heads on h_t:
        policy  2 x 64 tanh -> mean of the raw action u (2,); state-independent log std, init
                log(cfg.agent.init_std); the command is ``command(u)`` (``action_dist``:
                "gaussian" = u clipped by the env, the paper; "tanh" = squashed into the box)
        value   2 x 64 tanh -> V
        decoder 128 -> 256 ReLU -> 720, sigmoid * r_max: the corrected scan in [0, r_max] m

Every function taking ``cfg`` accepts a ``Config`` and reads only its ``AgentSections``
(``config.agent_sections``): no learner, world or logging setting reaches the network.

The paper's variants are defined by their config files only, ``configs/{ppo_lstm,pqc,llm,qsne}.toml``:
ppo_lstm (encoder none, semantic off), pqc (pqc, off), llm (none, async), qsne (pqc, async).

Scan fusion ``cfg.agent.scan_fusion_scans`` (not in the paper): K > 0 replaces the scan of obs,
for everything the network reads, by the robust median of the last K scans (``scan_fusion``,
param-free, its history in ``AgentCarry.fusion``); ``ActOut.obs_net`` is that observation and is
what the rollout stores, so the replay needs no fusion state.

Clearance input ``cfg.agent.clearance_input`` (not in the paper): the fused observation also
carries the arc clearance (m) of each command of the shield's grid (``shield.grid_clearance_m``,
``CLEARANCE_DIM`` numbers after the odometry, ``obs_layout.extra``); the LSTM reads them clipped
to [0, ``CLEARANCE_SCALE_M``] over that scale, and the shield reuses them.

Scan switch ``cfg.agent.policy_scan``: "raw" feeds the degraded scan of obs to the encoder;
"corrected" feeds the previous step's decoder output (stop-gradient, kept in the carry) instead,
and the degraded scan on the first step of an episode (no previous output yet). The semantic
module always reads the degraded scan (it is param-free, see below).

Split for recurrent PPO. Per step the rollout does
  1. ``semantic.semantic_step`` (param-free) -> SemanticOut, stored;
  2. ``network_step(params, tables, obs, sem_out, reset, carry)``: zeroes the carry where
     ``reset`` (the pre-step flag: this obs is the first of a new episode), runs the network,
     returns NetOut and the new carry;
  3. samples the raw action from NetOut and stores it and the log-density of its command.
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
from qsne_jax.agent import encoders, nn, scan_conv, scan_fusion, shield
from qsne_jax.agent.semantic import SemanticOut, SemanticTables, SemState, init_state, semantic_step
from qsne_jax import obs_layout
from qsne_jax.config import AgentSections, agent_sections

ACTION_DIM = 2
ODOMETRY_FEATURES = 6  # encoders.odometry_features, with agent.odometry_input
DEFAULT_EMBED_IN_DIM = 384  # a MiniLM-class sentence embedding
CLEARANCE_DIM = shield.NV * shield.NW  # agent.clearance_input
CLEARANCE_SCALE_M = 1.0  # clearances saturate here: beyond a metre in 0.6 s nothing is urgent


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
    fusion: scan_fusion.FusionState  # past scans (agent.scan_fusion_scans; empty when 0 or 1)


class ActOut(NamedTuple):
    action: jnp.ndarray  # (2,) raw sample u (mean if deterministic): store this
    action_exec: jnp.ndarray  # (2,) the command the env must execute, command(u) (= last where held)
    log_prob: jnp.ndarray  # () log-density of the command under the policy (action_log_prob)
    value: jnp.ndarray  # ()
    decoded_m: jnp.ndarray  # (720,)
    sem: SemanticOut  # store this too (the network replays on it)
    obs_net: jnp.ndarray  # (725 [+ 63],) the observation the network read (scan fused): store this
    mean: jnp.ndarray  # (2,) the raw action mean (the deterministic policy's u)
    shielded: jnp.ndarray  # () bool: the shield replaced the command (always False without it)


# --------------------------------------------------------------------------------------------
# Config helpers


def uses_semantic(cfg: AgentSections) -> bool:
    cfg = agent_sections(cfg)
    return cfg.semantic.mode != "off"


def lstm_input_dim(cfg: AgentSections) -> int:
    cfg = agent_sections(cfg)
    sem = cfg.semantic.embed_dim if uses_semantic(cfg) else 0
    odom = ODOMETRY_FEATURES if cfg.agent.odometry_input else 0
    return encoders.feature_dim(cfg) + scan_conv.feature_dim(cfg) + odom + clearance_dim(cfg) + sem


def clearance_dim(cfg: AgentSections) -> int:
    cfg = agent_sections(cfg)
    return CLEARANCE_DIM if cfg.agent.clearance_input else 0


# --------------------------------------------------------------------------------------------
# Params and carries


def init(key: jax.Array, cfg: AgentSections, embed_in_dim: int = DEFAULT_EMBED_IN_DIM) -> dict:
    """Params pytree. ``embed_in_dim`` = the cache's embedding width (tables.embeddings.shape[1]).

    Jittable and vmappable over keys (one normal draw for everything, see ``nn.init_from_key``).
    """
    cfg = agent_sections(cfg)
    return nn.init_from_key(lambda normal: _init(normal, cfg, embed_in_dim), key)


def _init(normal: nn.Normal, cfg: AgentSections, embed_in_dim: int) -> dict:
    a = cfg.agent
    p = {
        "encoder": encoders.init_from_normal(normal, cfg),
        "lstm": nn.lstm_init(normal, lstm_input_dim(cfg), a.lstm_size),
    }
    if uses_semantic(cfg):
        p["sem_proj"] = nn.dense_init(normal, embed_in_dim, cfg.semantic.embed_dim, scale=1.0)
    if a.scan_features != "off":
        p["scan"] = scan_conv.init(normal, cfg)
    # policy mean: small last layer (near-constant initial mean, the PPO convention)
    pi = nn.mlp_init(normal, (a.lstm_size, a.head_hidden, a.head_hidden, ACTION_DIM), out_scale=0.01)
    pi["l2"]["b"] = initial_mean_raw(cfg)
    p["pi"] = pi
    p["log_std"] = jnp.log(jnp.asarray(a.init_std, jnp.float32))
    p["v"] = nn.mlp_init(normal, (a.lstm_size, a.head_hidden, a.head_hidden, 1), out_scale=1.0)
    p["dec"] = nn.mlp_init(normal, (a.lstm_size, a.decoder_hidden, agg.NUM_RAYS), out_scale=1.0)
    return p


def param_count(cfg: AgentSections, embed_in_dim: int = DEFAULT_EMBED_IN_DIM) -> dict[str, int]:
    """Trainable parameters per block and in total (shapes only, nothing computed)."""
    cfg = agent_sections(cfg)
    shapes = jax.eval_shape(lambda k: init(k, cfg, embed_in_dim), jax.random.key(0))
    out = {name: nn.count_params(sub) for name, sub in shapes.items()}
    out["total"] = sum(out.values())
    return out


def init_net_carry(cfg: AgentSections, batch_shape: tuple[int, ...] = ()) -> NetCarry:
    cfg = agent_sections(cfg)
    h = jnp.zeros(batch_shape + (cfg.agent.lstm_size,), jnp.float32)
    return NetCarry(
        nn.LSTMState(h, h),
        jnp.zeros(batch_shape + (agg.NUM_RAYS,), jnp.float32),
        jnp.zeros(batch_shape, jnp.float32),
    )


def init_carry(cfg: AgentSections, batch_shape: tuple[int, ...] = ()) -> AgentCarry:
    """Cold-start carry; (B,) for a batch of envs."""
    cfg = agent_sections(cfg)
    sem = init_state()
    sem = jax.tree_util.tree_map(lambda x: jnp.broadcast_to(x, batch_shape + x.shape), sem)
    fusion = scan_fusion.init_state(cfg.agent.scan_fusion_scans, batch_shape)
    return AgentCarry(init_net_carry(cfg, batch_shape), sem, jnp.zeros(batch_shape + (ACTION_DIM,), jnp.float32), fusion)


# fuse_batch and network_step_batch are jitted (cfg static) so that a program calling them at
# the same shapes more than once traces each once: the rollout does (acting, the truncated
# episodes' final value, the bootstrap value after the last step).
def fuse_batch(fusion: scan_fusion.FusionState, obs: jnp.ndarray, reset: jnp.ndarray, cfg: AgentSections
               ) -> tuple[scan_fusion.FusionState, jnp.ndarray]:
    """The observation the network reads (B, 725 + clearance_dim): obs (B, 725) with its scan
    fused over the last ``agent.scan_fusion_scans`` scans (``scan_fusion``), obs itself when that
    is 0; with ``agent.clearance_input`` the grid's arc clearances (m) of that scan appended."""
    # jitted on the sections, so a Config and its sections share one trace
    return _fuse_batch(fusion, obs, reset, agent_sections(cfg))


@functools.partial(jax.jit, static_argnames="cfg")
def _fuse_batch(fusion, obs, reset, cfg: AgentSections):
    if cfg.agent.scan_fusion_scans == 0:
        return fusion, obs
    step = lambda f, o, r: scan_fusion.step(f, obs_layout.scan(o), obs_layout.velocity(o), r, cfg.sim.ctrl_dt_s)
    fusion, scan = jax.vmap(step)(fusion, obs, reset)
    parts = [scan, obs_layout.odometry(obs)]
    if cfg.agent.clearance_input:
        parts.append(jax.vmap(lambda s: shield.grid_clearance_m(s, cfg.sim.max_v_mps, cfg.sim.max_w_radps))(scan))
    # computed once: without the barrier XLA fused the fusion's elementwise median into each
    # consumer of the fused obs (network, shield) and recomputed it there; acting in an
    # evaluation scan took ~7x as long (the training rollout stores the fused obs, which
    # materialised it). A barrier on the scan alone, before the concatenation, did not help.
    return fusion, jax.lax.optimization_barrier(jnp.concatenate(parts, axis=-1))


# --------------------------------------------------------------------------------------------
# The network, in components (timed separately by experiments/bench_agent.py)


def policy_scan_input(carry: NetCarry, obs: jnp.ndarray, cfg: AgentSections) -> jnp.ndarray:
    """(720,) the scan the encoder sees: degraded, or last decoder output when corrected."""
    cfg = agent_sections(cfg)
    raw = obs_layout.scan(obs)
    if cfg.agent.policy_scan == "corrected":
        return jnp.where(carry.has_prev > 0, carry.prev_scan_m, raw)
    return raw


def semantic_table(params: dict, tables: SemanticTables) -> jnp.ndarray:
    """(K, embed_dim) tanh(W E_k + b) of every prototype: cheaper than per sample when a batch
    holds more samples than the cache has prototypes (the learner's replay)."""
    return jnp.tanh(nn.dense_apply(params["sem_proj"], tables.embeddings))


def semantic_embedding(params: dict, tables: SemanticTables, sem_out: SemanticOut,
                       table: jnp.ndarray | None = None) -> jnp.ndarray:
    """e_t (embed_dim,): tanh(W E[proto] + b), exactly 0 where not emb_valid; from the
    projected ``table`` (``semantic_table``) when given."""
    if table is None:
        e = jnp.tanh(nn.dense_apply(params["sem_proj"], tables.embeddings[sem_out.proto]))
    else:
        e = table[sem_out.proto]
    return jnp.where(sem_out.emb_valid, e, 0.0)


def lstm_input(params: dict, tables: SemanticTables, scan_m: jnp.ndarray, d: jnp.ndarray,
               sem_out: SemanticOut, cfg: AgentSections, table: jnp.ndarray | None = None,
               clear_m: jnp.ndarray | None = None) -> jnp.ndarray:
    """i_t (lstm_input_dim,) for one sample: [f_t, scan features, odometry features, clearance
    features, e_t] (the middle three where configured). scan_m (720,), d (5,), clear_m
    (clearance_dim,)."""
    cfg = agent_sections(cfg)
    one = jax.tree_util.tree_map(lambda x: x[None], sem_out)
    return lstm_input_batch(params, tables, scan_m[None], d[None], one, cfg, table, clear_m=clear_m[None])[0]


def lstm_input_batch(params: dict, tables: SemanticTables, scan_m: jnp.ndarray, d: jnp.ndarray,
                     sem_out: SemanticOut, cfg: AgentSections, table: jnp.ndarray | None = None,
                     u: jnp.ndarray | None = None, clear_m: jnp.ndarray | None = None) -> jnp.ndarray:
    """``lstm_input`` over a flat batch: scan_m (N, 720), d (N, 5), sem_out of (N,) arrays, u
    (N, 6) the precomputed aggregate or None, clear_m (N, clearance_dim) the grid's clearances
    (``obs_layout.extra`` of the network observation) -> (N, lstm_input_dim). The encoder runs
    batch-wise (``encoders.apply_batch``)."""
    cfg = agent_sections(cfg)
    parts = [encoders.apply_batch(params["encoder"], cfg, scan_m, d, u)]
    if cfg.agent.scan_features != "off":
        parts.append(jax.vmap(scan_conv.apply, (None, 0))(params["scan"], scan_m))
    if cfg.agent.odometry_input:
        parts.append(encoders.odometry_features(d, cfg))
    if cfg.agent.clearance_input:
        parts.append(clearance_features(clear_m))
    if uses_semantic(cfg):
        parts.append(jax.vmap(lambda s: semantic_embedding(params, tables, s, table))(sem_out))
    return jnp.concatenate(parts, axis=-1)


def clearance_features(clear_m: jnp.ndarray) -> jnp.ndarray:
    """(..., clearance_dim) grid clearances (m) -> what a network reads of them, in [0, 1]."""
    return jnp.clip(clear_m / CLEARANCE_SCALE_M, 0.0, 1.0)


def heads(params: dict, h: jnp.ndarray) -> tuple[jnp.ndarray, jnp.ndarray, jnp.ndarray]:
    """h (..., H) -> (mean (..., 2), log_std (2,), value (...))."""
    mean = nn.mlp_apply(params["pi"], h, act=jnp.tanh)
    value = nn.mlp_apply(params["v"], h, act=jnp.tanh)[..., 0]
    return mean, params["log_std"], value


def decoder(params: dict, h: jnp.ndarray, range_max_m: float, rays: jnp.ndarray | None = None) -> jnp.ndarray:
    """h (..., H) -> corrected scan (..., 720) in [0, r_max] m; only the rays ``rays`` (n,)
    when given (..., n): the learner's reconstruction loss on a random subset of rays."""
    dec = params["dec"]
    hidden = jax.nn.relu(nn.dense_apply(dec["l0"], h))
    w, b = dec["l1"]["w"], dec["l1"]["b"]
    if rays is not None:
        w, b = w[:, rays], b[rays]
    return jax.nn.sigmoid(hidden @ w + b) * range_max_m


def _reset_carry(carry: NetCarry, reset: jnp.ndarray, cfg: AgentSections) -> NetCarry:
    zero = init_net_carry(cfg, reset.shape)
    r = lambda z, c: jnp.where(reset.reshape(reset.shape + (1,) * (c.ndim - reset.ndim)), z, c)
    return jax.tree_util.tree_map(r, zero, carry)


def network_step(
    params: dict,
    tables: SemanticTables,
    obs: jnp.ndarray,
    sem_out: SemanticOut,
    reset: jnp.ndarray,
    carry: NetCarry,
    cfg: AgentSections,
) -> tuple[NetOut, NetCarry]:
    """One env, one step. obs (725 + clearance_dim,) the network observation (``fuse_batch``),
    reset () bool (pre-step: obs starts an episode)."""
    cfg = agent_sections(cfg)
    carry = _reset_carry(carry, reset, cfg)
    x = lstm_input(params, tables, policy_scan_input(carry, obs, cfg), obs_layout.odometry(obs), sem_out, cfg,
                   clear_m=obs_layout.extra(obs))
    lstm = nn.lstm_apply(params["lstm"], carry.lstm, x)
    mean, log_std, value = heads(params, lstm.h)
    decoded = decoder(params, lstm.h, cfg.lidar.range_max_m)
    # The decoder output enters the carry only where the policy reads it back, so a rollout in
    # "raw" mode that does not keep it does not compute it.
    prev = jax.lax.stop_gradient(decoded) if cfg.agent.policy_scan == "corrected" else carry.prev_scan_m
    new = NetCarry(lstm, prev, jnp.ones((), jnp.float32))
    if cfg.semantic.mode == "sync":
        # The control loop is blocked: nothing is observed, the recurrent state stands still.
        new = jax.tree_util.tree_map(lambda c, n: jnp.where(sem_out.held, c, n), carry, new)
    return NetOut(mean, log_std, value, decoded), new


def network_step_batch(params, tables, obs, sem_out, reset, carry, cfg: AgentSections):
    """``network_step`` over a leading env axis B: obs (B, 725 + clearance_dim), reset (B,), carry (B, ...)."""
    return _network_step_batch(params, tables, obs, sem_out, reset, carry, agent_sections(cfg))


@functools.partial(jax.jit, static_argnames="cfg")
def _network_step_batch(params, tables, obs, sem_out, reset, carry, cfg: AgentSections):
    return jax.vmap(network_step, (None, None, 0, 0, 0, 0, None))(params, tables, obs, sem_out, reset, carry, cfg)


def replay_aggregate(obs: jnp.ndarray, cfg: AgentSections) -> jnp.ndarray | None:
    """(T, B, 6) the param-free aggregate of stored observations (T, B, 725) for
    ``network_unroll(agg_u=...)``, or None where the replay cannot use one (encoder none, or
    the corrected scan, which depends on the carry)."""
    cfg = agent_sections(cfg)
    if not encoders.uses_aggregate(cfg) or cfg.agent.policy_scan == "corrected":
        return None
    return agg.aggregate(obs_layout.scan(obs), obs_layout.odometry(obs), cfg.lidar.range_max_m, cfg.env.odom_frame)


def network_unroll(
    params: dict,
    tables: SemanticTables,
    obs: jnp.ndarray,
    sem_out: SemanticOut,
    resets: jnp.ndarray,
    carry0: NetCarry,
    cfg: AgentSections,
    decode_rays: jnp.ndarray | None = None,
    agg_u: jnp.ndarray | None = None,
) -> tuple[NetOut, NetCarry]:
    """Replay T steps of B envs.

    Args:
      obs: (T, B, 725 + clearance_dim) network observations; sem_out: SemanticOut of (T, B) arrays; resets: (T, B) bool pre-step
        reset flags; carry0: NetCarry of (B, ...) saved before step 0; decode_rays: (n,) ray
        indices to decode (default all 720); agg_u: (T, B, 6) ``replay_aggregate(obs)`` when
        already computed (raw policy scan only).
    Returns:
      NetOut of (T, B, ...) arrays (decoded_m (T, B, n)) and the carry after step T-1.

    With the raw scan as policy input nothing before the LSTM depends on the carry, so the
    inputs and their input-to-hidden product are computed for all T * B samples at once and
    only h @ W_hh runs step by step (``nn.lstm_scan``, with its own backward pass); the heads
    then run on the stacked h. That is the same arithmetic as ``network_step`` (the rollout),
    in a few large matmuls instead of T small ones. The "corrected" scan depends on the
    previous step's decoder, so that mode steps.
    """
    cfg = agent_sections(cfg)
    if cfg.agent.policy_scan == "corrected":
        def body(carry, xs):
            o, s, r = xs
            out, carry = network_step_batch(params, tables, o, s, r, carry, cfg)
            return carry, out

        carry_t, outs = jax.lax.scan(body, carry0, (obs, sem_out, resets))
        if decode_rays is not None:
            outs = outs._replace(decoded_m=outs.decoded_m[..., decode_rays])
        return outs, carry_t

    t, b = resets.shape
    # projecting every prototype pays off only when the replay holds more samples than the cache
    table = semantic_table(params, tables) if uses_semantic(cfg) and t * b >= tables.embeddings.shape[0] else None
    flat = lambda x: x.reshape((t * b,) + x.shape[2:])
    u = None if agg_u is None else flat(agg_u)
    o = flat(obs)
    x = lstm_input_batch(params, tables, obs_layout.scan(o), obs_layout.odometry(o), jax.tree_util.tree_map(flat, sem_out),
                         cfg, table, u, obs_layout.extra(o))
    x = x.reshape(t, b, -1)
    xw = nn.lstm_input_projection(params["lstm"], x)  # (T, B, 4H)
    held = sem_out.held if cfg.semantic.mode == "sync" else jnp.zeros_like(resets)

    h, lstm_t = nn.lstm_scan(params["lstm"], carry0.lstm, xw, resets, held)

    def rest(carry, xs):  # the carry's other fields (the learner discards them: XLA drops this)
        r, hd = xs
        carry = _reset_carry(carry, r, cfg)
        new = carry._replace(has_prev=jnp.ones_like(carry.has_prev))
        return jax.tree_util.tree_map(lambda c, n: jnp.where(hd.reshape(hd.shape + (1,) * (c.ndim - 1)), c, n), carry, new), None

    carry_t, _ = jax.lax.scan(rest, carry0, (resets, held))
    carry_t = carry_t._replace(lstm=lstm_t)
    mean, log_std, value = heads(params, h)
    decoded = decoder(params, h, cfg.lidar.range_max_m, decode_rays)
    return NetOut(mean, log_std, value, decoded), carry_t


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


# The action distribution (``cfg.agent.action_dist``). The stored action is always the raw
# Gaussian sample u ~ N(mean, std) (..., 2); ``command`` maps it to (v_mps, w_radps):
#   "gaussian" (the paper): the command is u itself, clipped by the env to [0, v_max] x
#              [-w_max, w_max]; a mean below 0 m/s then stands still.
#   "tanh"     (not in the paper): lo + (hi - lo) (tanh(u) + 1) / 2, so every mean is inside
#              the box and the deterministic policy cannot sit beyond a clip. The log-density
#              of the command is the Gaussian's minus log |da/du| (change of variables).


def action_bounds(cfg: AgentSections) -> tuple[jnp.ndarray, jnp.ndarray]:
    """(lo (2,), hi (2,)) of the command (v_mps, w_radps)."""
    cfg = agent_sections(cfg)
    s = cfg.sim
    return jnp.array([0.0, -s.max_w_radps], jnp.float32), jnp.array([s.max_v_mps, s.max_w_radps], jnp.float32)


def command(action: jnp.ndarray, cfg: AgentSections) -> jnp.ndarray:
    """Raw action u (..., 2) -> the command the env executes (..., 2)."""
    cfg = agent_sections(cfg)
    if cfg.agent.action_dist == "gaussian":
        return action
    lo, hi = action_bounds(cfg)
    return lo + (hi - lo) * 0.5 * (jnp.tanh(action) + 1.0)


def action_log_prob(mean: jnp.ndarray, log_std: jnp.ndarray, action: jnp.ndarray, cfg: AgentSections) -> jnp.ndarray:
    """Log density (...) of the command ``command(action)`` for a raw sample ``action`` (..., 2).
    For "tanh": log N(u) - sum log((hi - lo) / 2 (1 - tanh(u)^2)), with
    log(1 - tanh(u)^2) = 2 (log 2 - u - softplus(-2 u)) (stable for large |u|)."""
    cfg = agent_sections(cfg)
    lp = log_prob(mean, log_std, action)
    if cfg.agent.action_dist == "gaussian":
        return lp
    lo, hi = action_bounds(cfg)
    log_det = jnp.log(0.5 * (hi - lo)) + 2.0 * (math.log(2.0) - action - jax.nn.softplus(-2.0 * action))
    return lp - jnp.sum(log_det, axis=-1)


def initial_mean_raw(cfg: AgentSections) -> jnp.ndarray:
    """(2,) raw mean u whose command is ``cfg.agent.init_action_mean`` (the policy head's bias
    at init; for "tanh" the inverse squash, the command clipped inside the open box)."""
    cfg = agent_sections(cfg)
    a = jnp.asarray(cfg.agent.init_action_mean, jnp.float32)
    if cfg.agent.action_dist == "gaussian":
        return a
    lo, hi = action_bounds(cfg)
    frac = jnp.clip((a - lo) / (hi - lo), 0.01, 0.99)
    return jnp.arctanh(2.0 * frac - 1.0)


# --------------------------------------------------------------------------------------------
# Acting


def shield_batch(obs_net: jnp.ndarray, cmd: jnp.ndarray, cfg: AgentSections) -> tuple[jnp.ndarray, jnp.ndarray]:
    """(B, obs) network observations, (B, 2) commands -> ((B, 2) the shield's commands, (B,)
    whether it replaced each): ``shield.filter_batch`` on the fused scan the network read, with
    the grid clearances it already holds under ``agent.clearance_input``."""
    cfg = agent_sections(cfg)
    grid = obs_layout.extra(obs_net) if cfg.agent.clearance_input else None
    safe = shield.filter_batch(obs_layout.scan(obs_net), cmd, cfg.sim.max_v_mps, cfg.sim.max_w_radps, grid)
    return safe, jnp.any(safe != cmd, axis=-1)


def act_batch(
    params: dict,
    tables: SemanticTables,
    carry: AgentCarry,
    obs: jnp.ndarray,
    reset: jnp.ndarray,
    key: jax.Array,
    cfg: AgentSections,
    deterministic: bool = False,
) -> tuple[AgentCarry, ActOut]:
    """One control step of B envs: semantic step, network step, action.

    Args:
      carry: AgentCarry of (B, ...); obs: (B, 725); reset: (B,) pre-step flags; key: PRNG key.
      deterministic: act with the mean (evaluation); log_prob is then that of the mean.
    Returns:
      new carry and ActOut of (B, ...). The rollout stores out.obs_net, reset, out.sem, out.action,
      out.log_prob, out.value; the env executes out.action_exec (and clips it).
    """
    cfg = agent_sections(cfg)
    batch = obs.shape[0]
    keys = jax.random.split(key, batch + 1)  # one split: each threefry call costs ~15 us here
    k_act = keys[0]
    sem, sem_out = jax.vmap(semantic_step, (0, 0, 0, 0, None, None))(
        carry.sem, obs, reset, keys[1:], tables, cfg
    )
    fusion, obs_net = fuse_batch(carry.fusion, obs, reset, cfg)
    net_out, net = network_step_batch(params, tables, obs_net, sem_out, reset, carry.net, cfg)
    if deterministic:
        action = net_out.mean
    else:
        action = sample(k_act, net_out.mean, net_out.log_std)
    lp = action_log_prob(net_out.mean, net_out.log_std, action, cfg)
    last = jnp.where(reset[:, None], 0.0, carry.last_action)
    action_exec = jnp.where(sem_out.held[:, None], last, command(action, cfg))
    shielded = jnp.zeros((batch,), bool)
    if cfg.agent.shield:
        action_exec, shielded = shield_batch(obs_net, action_exec, cfg)
    out = ActOut(action, action_exec, lp, net_out.value, net_out.decoded_m, sem_out, obs_net, net_out.mean, shielded)
    return AgentCarry(net, sem, action_exec, fusion), out


def act(params, tables, carry: AgentCarry, obs, reset, key, cfg: AgentSections, deterministic: bool = False):
    """``act_batch`` for one env (no leading axis)."""
    cfg = agent_sections(cfg)
    add = lambda x: x[None]
    new, out = act_batch(
        params, tables, jax.tree_util.tree_map(add, carry), obs[None], jnp.asarray(reset)[None], key, cfg, deterministic
    )
    drop = lambda x: x[0]
    return jax.tree_util.tree_map(drop, new), jax.tree_util.tree_map(drop, out)


def jit_act_batch(cfg: AgentSections, deterministic: bool = False):
    """A jitted ``act_batch`` for ``cfg`` (cached per agent sections)."""
    return _jit_act_batch(agent_sections(cfg), deterministic)


@functools.lru_cache(maxsize=None)
def _jit_act_batch(cfg: AgentSections, deterministic: bool):
    return jax.jit(functools.partial(act_batch, cfg=cfg, deterministic=deterministic))
