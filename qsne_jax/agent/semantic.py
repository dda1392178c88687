"""Semantic module (paper 2.5), simulated inside the jitted agent step.

The LLM is not called at run time. Offline, a cache builder (``qsne_jax/llm_cache/``) asks the
LLM about a codebook of prototype situations and stores each answer's sentence embedding
(``agent/semantic_cache.py`` is the file format). At run time a query is a nearest-prototype
lookup of the current situation key, delivered after a simulated LLM latency.

Pieces, all per sample (vmap for a batch):

Sector summary Sigma_t (36,) = [mean_m (12), var_m2 (12), null_frac (12)], sectors as in
``aggregate`` (12 x 60 rays centred on 0, 30, ... deg). Mean and population variance over the
sector's valid rays (paper 2.5 formulas), null_frac = 1 - n_valid / 60. An all-null sector
reports mean = r_max ("no evidence of an obstacle"), var = 0, null_frac = 1: finite, and its
emptiness is visible in null_frac.

Trigger gate (faithful to the paper): fires when t % K == 0 (t = control steps since the episode
started, K = ``trigger_every_steps`` = 10; so also on the first step) or when the largest sector
variance exceeds tau (``variance_tau_m2`` = 2.0 m^2). With the paper's degradation (half the
surviving rays get N(0, 2 m) noise) a sector's variance is ~p_noise * sigma^2 = 2.0 = tau on its
own, so the variance rule fires on nearly every step (``measure_trigger_rate``).

Situation key (KEY_DIM = 38,): [mean_m / r_max (12), sqrt(var_m2) / r_max (12), null_frac (12),
cos(beta), sin(beta)], beta the goal bearing (rad, d_t[2]; in the world-frame odometry variant
d_t[2] is the yaw, the only angle there is). Every block is O(1) so Euclidean
distance weighs them alike; the key is invertible (``key_to_summary``) so a cache builder can
write the prompt of a prototype from the key alone.

Query life cycle (SemState, per environment):
  - a query issued at step t (gate fired and none in flight) draws its latency from a log-normal
    with the configured median (0.619 s) and p95 (1.41 s); it returns at step
    t + ceil(latency / ctrl_dt) with the prototype nearest to the key of step t's observation;
  - triggers while a query is in flight are dropped;
  - the policy uses the latest returned embedding; before the first return of an episode
    (cold start) the embedding is zero (``emb_valid`` False);
  - a query whose latency exceeds ``timeout_s`` (3.0 s) is abandoned at issue + 3.0 s and zeroes
    the embedding (the paper's "timeout zeros the cache"); a prototype the LLM failed on
    (``failed`` in the cache) also gives the zero embedding.
Modes (``cfg.semantic.mode``):
  async      as above (the paper's default).
  sync       the control loop blocks on each query: from the issuing step until the step before
             it returns, ``held`` is True (the env repeats the last command, the network does not
             advance); on the return step the policy acts with the fresh embedding, and no query
             is issued on that step. With ~100 % triggers the policy acts at
             1 / (ceil(latency / 0.1 s) * 0.1 s + 0.1 s): 1.2 Hz measured with the fitted
             latency model (the paper's sync variant: 1.4 Hz).
  throttled  as async, but at most one query per ``throttle_s`` (5 s).
  off        no queries; emb_valid always False (the network then has no e_t input at all).

Split for recurrent PPO: ``semantic_step`` is param-free and non-differentiable; the rollout
stores its ``SemanticOut`` per step and the learner replays the network on the stored outputs
(``policy.network_unroll``), so replay reproduces the rollout exactly.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from qsne_jax import obs_layout
from qsne_jax.agent import aggregate as agg
from qsne_jax.config import Config, SemanticConfig
from qsne_jax.sim.degrade import degrade

KEY_DIM = 3 * agg.NUM_SECTORS + 2  # 38
Z_95 = 1.6448536269514722  # standard-normal 95th percentile


# --------------------------------------------------------------------------------------------
# Summary, key, lookup


def sector_summary(ranges_m: jnp.ndarray, range_max_m: float) -> jnp.ndarray:
    """(..., 720) ranges (null < 0) -> (..., 36) [mean_m (12), var_m2 (12), null_frac (12)]."""
    r = agg.sector_rays(ranges_m)  # (..., 12, 60)
    valid = r >= 0.0
    n = jnp.sum(valid, axis=-1).astype(jnp.float32)
    n_safe = jnp.maximum(n, 1.0)
    rv = jnp.where(valid, r, 0.0)
    mean = jnp.sum(rv, axis=-1) / n_safe
    var = jnp.sum(jnp.where(valid, (r - mean[..., None]) ** 2, 0.0), axis=-1) / n_safe
    empty = n == 0
    mean = jnp.where(empty, range_max_m, mean)
    var = jnp.where(empty, 0.0, var)
    null_frac = 1.0 - n / agg.RAYS_PER_SECTOR
    return jnp.concatenate([mean, var, null_frac], axis=-1)


def split_summary(summary: jnp.ndarray) -> tuple[jnp.ndarray, jnp.ndarray, jnp.ndarray]:
    """(..., 36) -> mean_m, var_m2, null_frac, each (..., 12)."""
    k = agg.NUM_SECTORS
    return summary[..., :k], summary[..., k : 2 * k], summary[..., 2 * k :]


def situation_key(summary: jnp.ndarray, goal_bearing_rad: jnp.ndarray, range_max_m: float = 30.0) -> jnp.ndarray:
    """(..., 36) summary and (...) goal bearing -> (..., KEY_DIM = 38) normalised key."""
    mean, var, null = split_summary(summary)
    b = jnp.asarray(goal_bearing_rad)[..., None]
    return jnp.concatenate(
        [mean / range_max_m, jnp.sqrt(jnp.maximum(var, 0.0)) / range_max_m, null, jnp.cos(b), jnp.sin(b)],
        axis=-1,
    ).astype(jnp.float32)


def key_to_summary(key, range_max_m: float = 30.0):
    """Inverse of ``situation_key`` (numpy or jax): (..., 38) -> (summary (..., 36), bearing_rad (...))."""
    xp = jnp if isinstance(key, jax.Array) else np
    k = agg.NUM_SECTORS
    mean = key[..., :k] * range_max_m
    var = (key[..., k : 2 * k] * range_max_m) ** 2
    null = key[..., 2 * k : 3 * k]
    bearing = xp.arctan2(key[..., 3 * k + 1], key[..., 3 * k])
    return xp.concatenate([mean, var, null], axis=-1), bearing


def nearest_prototype(key: jnp.ndarray, prototypes: jnp.ndarray) -> jnp.ndarray:
    """Index of the prototype nearest (Euclidean) to key; ties go to the lowest index.

    key (..., D), prototypes (K, D) -> (...) int32. (min, then the first index attaining it:
    two plain reductions, ~2x faster on CPU than argmin's variadic reduce.)
    """
    k = prototypes.shape[0]
    d2 = jnp.sum(prototypes**2, axis=-1) - 2.0 * key @ prototypes.T  # + |key|^2, same for all
    m = jnp.min(d2, axis=-1, keepdims=True)
    return jnp.min(jnp.where(d2 == m, jnp.arange(k, dtype=jnp.int32), k), axis=-1).astype(jnp.int32)


class SemanticTables(NamedTuple):
    """The cache as device arrays, passed to the jitted step (data, not params).

    prototypes (K, KEY_DIM) f32; embeddings (K, E) f32 with failed rows zeroed; failed (K,) bool.
    """

    prototypes: jnp.ndarray
    embeddings: jnp.ndarray
    failed: jnp.ndarray


def dummy_tables(embed_in_dim: int = 1) -> SemanticTables:
    """One all-zero prototype, marked failed: for mode "off" and for shape-only use."""
    return SemanticTables(
        jnp.zeros((1, KEY_DIM), jnp.float32),
        jnp.zeros((1, embed_in_dim), jnp.float32),
        jnp.ones((1,), bool),
    )


def synthetic_tables(seed: int = 0, k: int = 16, embed_in_dim: int = 384) -> SemanticTables:
    """Random codebook for tests and benchmarks only (not an LLM's answers); numpy RNG, no compile."""
    rng = np.random.default_rng(seed)
    protos = rng.uniform(size=(k, KEY_DIM)).astype(np.float32)
    emb = (rng.standard_normal((k, embed_in_dim)) / math.sqrt(embed_in_dim)).astype(np.float32)
    return SemanticTables(jnp.asarray(protos), jnp.asarray(emb), jnp.zeros((k,), bool))


# --------------------------------------------------------------------------------------------
# Latency model


def latency_lognormal(cfg: SemanticConfig) -> tuple[float, float]:
    """(mu, sigma) of log(latency_s) with median exp(mu) and p95 exp(mu + 1.645 sigma)."""
    if not (0.0 < cfg.latency_median_s < cfg.latency_p95_s):
        raise ValueError("semantic.latency_median_s must be > 0 and < latency_p95_s")
    mu = math.log(cfg.latency_median_s)
    sigma = (math.log(cfg.latency_p95_s) - mu) / Z_95
    return mu, sigma


def sample_latency_s(key: jax.Array, cfg: SemanticConfig, shape=()) -> jnp.ndarray:
    """Latency draws in seconds from the fitted log-normal."""
    mu, sigma = latency_lognormal(cfg)
    return jnp.exp(mu + sigma * jax.random.normal(key, shape, jnp.float32))


# --------------------------------------------------------------------------------------------
# The per-step state machine


class SemState(NamedTuple):
    """Per-environment bookkeeping of the simulated LLM (all scalars; batch by stacking)."""

    t_step: jnp.ndarray  # int32, control steps since the episode started
    inflight: jnp.ndarray  # bool, a query is in flight
    steps_left: jnp.ndarray  # int32, steps until the in-flight query returns or times out
    inflight_proto: jnp.ndarray  # int32, prototype the in-flight query will return
    inflight_timeout: jnp.ndarray  # bool, the in-flight query will time out (zero embedding)
    emb_valid: jnp.ndarray  # bool, the current embedding is a real answer (else e_t = 0)
    emb_proto: jnp.ndarray  # int32, prototype of the current embedding
    last_issue_step: jnp.ndarray  # int32, t_step of the last issued query (very negative: none)


class SemanticOut(NamedTuple):
    """What the rollout stores per step; the network consumes proto, emb_valid, held."""

    proto: jnp.ndarray  # int32, prototype index of the embedding in use this step
    emb_valid: jnp.ndarray  # bool, False -> e_t = 0 (cold start, timeout, failed, mode off)
    held: jnp.ndarray  # bool, sync mode: loop blocked, the last command is repeated
    triggered: jnp.ndarray  # bool, the gate fired (before dropping / throttling)
    issued: jnp.ndarray  # bool, a query was sent this step
    delivered: jnp.ndarray  # bool, a query returned (or timed out) this step


_NEVER = -(2**30)


def init_state() -> SemState:
    """Cold-start state of one environment."""
    i0 = jnp.zeros((), jnp.int32)
    f = jnp.zeros((), bool)
    return SemState(i0, f, i0, i0, f, f, i0, jnp.full((), _NEVER, jnp.int32))


def gate(summary: jnp.ndarray, t_step: jnp.ndarray, cfg: SemanticConfig) -> tuple[jnp.ndarray, jnp.ndarray]:
    """(triggered, variance_fired) for one step: t % K == 0 or max sector variance > tau."""
    _, var, _ = split_summary(summary)
    var_fired = jnp.max(var, axis=-1) > cfg.variance_tau_m2
    periodic = (t_step % cfg.trigger_every_steps) == 0
    return periodic | var_fired, var_fired


def semantic_step(
    state: SemState, obs: jnp.ndarray, reset: jnp.ndarray, key: jax.Array, tables: SemanticTables, cfg: Config
) -> tuple[SemState, SemanticOut]:
    """Advance one control step for one environment.

    Args:
      state: SemState of this env (carried from the previous step).
      obs: (725,) observation of this step.
      reset: () bool, this step is the first of a new episode (state restarts cold).
      key: PRNG key (latency draw).
      tables: the cache.
      cfg: full config (static).
    Returns:
      (new state, SemanticOut of this step).
    """
    sc = cfg.semantic
    state = jax.tree_util.tree_map(lambda a, b: jnp.where(reset, a, b), init_state(), state)
    f = jnp.zeros((), bool)
    if sc.mode == "off":
        out = SemanticOut(jnp.zeros((), jnp.int32), f, f, f, f, f)
        return state._replace(t_step=state.t_step + 1), out

    dt = cfg.sim.ctrl_dt_s
    summary = sector_summary(obs_layout.scan(obs), cfg.lidar.range_max_m)

    # 1. The in-flight query ages by one step; it returns (or times out) when its count runs out.
    steps_left = jnp.where(state.inflight, state.steps_left - 1, state.steps_left)
    arrive = state.inflight & (steps_left <= 0)
    answer_ok = ~state.inflight_timeout & ~tables.failed[state.inflight_proto]
    emb_valid = jnp.where(arrive, answer_ok, state.emb_valid)
    emb_proto = jnp.where(arrive, state.inflight_proto, state.emb_proto)
    inflight = state.inflight & ~arrive

    # 2. Gate, then issue if allowed.
    triggered, _ = gate(summary, state.t_step, sc)
    can_issue = ~inflight
    if sc.mode == "sync":
        can_issue = can_issue & ~arrive  # the loop acts on the fresh answer this step
    if sc.mode == "throttled":
        throttle_steps = int(round(sc.throttle_s / dt))
        can_issue = can_issue & (state.t_step - state.last_issue_step >= throttle_steps)
    issue = triggered & can_issue
    latency_s = sample_latency_s(key, sc)
    timeout = latency_s > sc.timeout_s
    # Small epsilon: a latency of exactly k * dt returns at step +k despite float rounding.
    n_steps = jnp.maximum(jnp.ceil(jnp.minimum(latency_s, sc.timeout_s) / dt - 1e-4), 1).astype(jnp.int32)
    bearing = obs[obs_layout.GOAL][2]
    proto_new = nearest_prototype(situation_key(summary, bearing, cfg.lidar.range_max_m), tables.prototypes)

    new = SemState(
        t_step=state.t_step + 1,
        inflight=inflight | issue,
        steps_left=jnp.where(issue, n_steps, steps_left),
        inflight_proto=jnp.where(issue, proto_new, state.inflight_proto),
        inflight_timeout=jnp.where(issue, timeout, state.inflight_timeout),
        emb_valid=emb_valid,
        emb_proto=emb_proto,
        last_issue_step=jnp.where(issue, state.t_step, state.last_issue_step),
    )
    held = (inflight | issue) if sc.mode == "sync" else f
    out = SemanticOut(emb_proto, emb_valid, held, triggered, issue, arrive)
    return new, out


# --------------------------------------------------------------------------------------------
# Measurement helper


def measure_trigger_rate(
    key: jax.Array, clean_scans_m: jnp.ndarray, cfg: Config, goal_d: jnp.ndarray | None = None
) -> dict[str, float]:
    """Run the gate and query machine over a sequence of scans degraded by ``cfg.degrade``.

    Args:
      key: PRNG key (degradation and latency).
      clean_scans_m: (T, B, 720) clean ranges (one episode of T steps per column b).
      cfg: config (degradation condition, semantic mode).
      goal_d: (5,) d_t used for every step (default: goal 5 m ahead).
    Returns:
      dict with gate_rate (fraction of steps the gate fired), variance_rate (variance rule
      alone), issued_per_s (queries sent per second of control time), valid_fraction (steps with
      a non-zero embedding) and held_fraction (sync: steps with the loop blocked).
    """
    t_len, batch, _ = clean_scans_m.shape
    if goal_d is None:
        goal_d = jnp.array([5.0, 0.0, 0.0, 0.0, 0.0], jnp.float32)
    tables = dummy_tables()
    tables = tables._replace(failed=jnp.zeros((1,), bool))

    def step(carry, xs):
        sem, k = carry
        clean, t = xs
        k, k_deg, k_sem = jax.random.split(k, 3)
        ranges, _ = degrade(k_deg, clean, cfg.degrade, cfg.lidar.range_max_m)
        obs = jnp.concatenate([ranges, jnp.broadcast_to(goal_d, (batch, 5))], axis=-1)
        reset = jnp.full((batch,), t == 0)
        sem, out = jax.vmap(semantic_step, (0, 0, 0, 0, None, None))(
            sem, obs, reset, jax.random.split(k_sem, batch), tables, cfg
        )
        var_fired = jax.vmap(lambda o: gate(sector_summary(obs_layout.scan(o), cfg.lidar.range_max_m), 1, cfg.semantic)[1])(obs)
        return (sem, k), (out, var_fired)

    sem0 = jax.vmap(lambda _: init_state())(jnp.arange(batch))
    _, (outs, var_fired) = jax.lax.scan(step, (sem0, key), (clean_scans_m, jnp.arange(t_len)))
    return {
        "gate_rate": float(jnp.mean(outs.triggered)),
        "variance_rate": float(jnp.mean(var_fired)),
        "issued_per_s": float(jnp.mean(outs.issued)) / cfg.sim.ctrl_dt_s,
        "valid_fraction": float(jnp.mean(outs.emb_valid)),
        "held_fraction": float(jnp.mean(outs.held)),
    }
