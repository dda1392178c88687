"""Collect situations from env rollouts: worlds x the three degradation conditions.

One rollout per world drives a batch of Huskies with a collection policy (below) and records,
every ``stride`` control steps, the *clean* scan and the odometry d_t. Each recorded scan is then
degraded three times, once per condition (noise, flicker, both, at the configured rates), so the
three conditions share trajectories and differ only in the degradation, and one rollout (one
MJX compile) per world serves all three.

Collection policies (they see the clean scan: they exist to visit situations, not to be good):
  scripted  steer toward the goal bearing, slow down and veer away from near obstacles,
            with Gaussian steering noise and 20 % uniformly random actions; it still hits things
            now and then, which is wanted (near-obstacle situations).
  random    uniform v in [0, v_max], w in [-w_max, w_max] each step.
Episodes that end (goal, collision, horizon) are reset in place (``env.episodes``, "reset").
"""

from __future__ import annotations

import time

import jax
import jax.numpy as jnp
import numpy as np

from qsne_jax import obs_layout
from qsne_jax.config import DegradeConfig, load_config
from qsne_jax.env import episodes
from qsne_jax.env.nav import NavEnv
from qsne_jax.llm_cache.situations import Situations, concat, from_observations
from qsne_jax.obs_layout import NUM_RAYS, ODOM_SIZE
from qsne_jax.sim import worlds as world_mod
from qsne_jax.sim.degrade import degrade

CONDITIONS = ("noise", "flicker", "both")
FRONT_HALF_RAYS = 40  # +-20 deg
SIDE_RAYS = slice(40, 140), slice(580, 680)  # left 20..70 deg, right -70..-20 deg


def scripted_action(key: jax.Array, clean_m: jax.Array, odom: jax.Array, max_v: float, max_w: float) -> jax.Array:
    """(720,) clean ranges, (5,) odometry -> (2,) [v_mps, w_radps]."""
    k_noise, k_rand, k_pick = jax.random.split(key, 3)
    front_m = jnp.minimum(jnp.min(clean_m[:FRONT_HALF_RAYS]), jnp.min(clean_m[-FRONT_HALF_RAYS:]))
    left_m, right_m = jnp.min(clean_m[SIDE_RAYS[0]]), jnp.min(clean_m[SIDE_RAYS[1]])
    bearing = odom[2]
    # Away from the nearer side when something is within 2 m ahead.
    avoid = jnp.where(front_m < 2.0, jnp.sign(left_m - right_m + 1e-3) * (2.0 - front_m), 0.0)
    w = 1.5 * bearing + avoid + 0.3 * jax.random.normal(k_noise)
    v = 0.6 * (front_m - 0.9)
    scripted = jnp.stack([jnp.clip(v, 0.0, 0.75 * max_v), jnp.clip(w, -max_w, max_w)])
    rand = jax.random.uniform(k_rand, (2,), minval=jnp.array([0.0, -max_w]), maxval=jnp.array([max_v, max_w]))
    return jnp.where(jax.random.uniform(k_pick) < 0.2, rand, scripted)


def random_action(key: jax.Array, clean_m, odom, max_v: float, max_w: float) -> jax.Array:
    return jax.random.uniform(key, (2,), minval=jnp.array([0.0, -max_w]), maxval=jnp.array([max_v, max_w]))


def rollout_world(
    world: str, seed: int, n_samples: int, batch: int = 32, stride: int = 10, policy: str = "scripted",
    num_layouts: int = 2,
) -> tuple[np.ndarray, np.ndarray, dict]:
    """Drive ``batch`` envs in ``world`` and record every ``stride`` steps.

    Returns clean scans (n, 720), odometry (n, 5) and counters (episodes ended, collisions)."""
    # the goal itself in the odometry (the situations' goal features), no path fields to build
    cfg = load_config(None, [f"world.name={world}", f"world.seed={seed}", f"world.num_layouts={num_layouts}",
                             "env.goal_input=goal", "env.progress_distance=euclidean"])
    env = NavEnv(cfg)
    act = {"scripted": scripted_action, "random": random_action}[policy]
    max_v, max_w = cfg.sim.max_v_mps, cfg.sim.max_w_radps
    n_rec = -(-n_samples // batch)

    def commands(state, key):
        keys = jax.random.split(key, state.obs.shape[0])
        return jax.vmap(lambda k, c, o: act(k, c, o, max_v, max_w))(keys, state.info["clean_scan"],
                                                                     obs_layout.odometry(state.obs))

    k0, k1 = jax.random.split(jax.random.key(seed))
    start = jax.jit(jax.vmap(env.reset))(jax.random.split(k0, batch))
    r = episodes.run(env, episodes.command_controller(commands), start, n_rec * stride, k1, "reset",
                     lambda s, cmd, aux, nxt: (nxt.info["clean_scan"], obs_layout.odometry(nxt.obs)), record_every=stride)
    clean, odom = r.records
    clean = clean.reshape(-1, NUM_RAYS)[:n_samples]
    odom = odom.reshape(-1, ODOM_SIZE)[:n_samples]
    return clean, odom, {"episodes_ended": int(r.episodes.sum()), "collisions": int(r.collisions.sum()),
                         "steps": int(n_rec * stride * batch)}


def collect_env_situations(
    n_total: int, seed: int = 0, worlds=None, policy: str = "scripted", batch: int = 32, stride: int = 10,
    num_layouts: int = 2, log=print,
) -> tuple[Situations, str, dict]:
    """About ``n_total`` situations: an equal share of clean scans per world, each degraded under
    noise, flicker and both. Returns (Situations, degradation text for the manifest, details)."""
    names = list(worlds) if worlds else list(world_mod.WORLD_NAMES)
    per_world = -(-n_total // (len(CONDITIONS) * len(names)))
    parts, details = [], {}
    dcfg = {c: DegradeConfig(condition=c) for c in CONDITIONS}
    range_max_m = 30.0
    deg = jax.jit(lambda k, x, c: degrade(k, x, dcfg[c], range_max_m)[0], static_argnums=2)
    for wi, name in enumerate(names):
        t0 = time.perf_counter()
        clean, odom, info = rollout_world(name, seed + wi, per_world, batch, stride, policy, num_layouts)
        info["seconds"] = round(time.perf_counter() - t0, 1)
        details[name] = info
        log(f"  {name}: {clean.shape[0]} scans, {info['steps']} env steps, {info['episodes_ended']} episodes ended "
            f"({info['collisions']} collisions), {info['seconds']} s")
        for ci, c in enumerate(CONDITIONS):
            key = jax.random.fold_in(jax.random.key(seed), 1000 * wi + ci)
            ranges = np.asarray(deg(key, jnp.asarray(clean), c))
            parts.append(from_observations(np.concatenate([ranges, odom], axis=1), c, range_max_m))
    s = concat(parts)
    d = DegradeConfig()
    desc = (
        f"env rollouts in worlds {', '.join(names)} ({num_layouts} layouts each, {policy} policy, "
        f"every {stride} steps); each clean scan degraded under {', '.join(CONDITIONS)} "
        f"(p_drop {d.p_drop}, p_noise {d.p_noise}, sigma {d.noise_std_m} m); {len(s)} situations"
    )
    return s, desc, {"source": "env", "policy": policy, "stride": stride, "batch": batch,
                     "num_layouts": num_layouts, "worlds": details}
