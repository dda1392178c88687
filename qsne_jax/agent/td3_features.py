"""What the learned baselines (``algorithm`` lstm_td3 / risk_td3) read of an observation: a
compact feature vector per env and step, the same function in training and in evaluation.

They read the same observation stack as the QSNE agent, set by the same keys: the scan fused
over the last ``agent.scan_fusion_scans`` degraded scans (``policy.fuse_batch``; 0: the raw
degraded scan, as the prior methods' robots had it), the goal input of ``env.goal_input`` (the
waypoint by default) and, with ``agent.clearance_input``, the shield grid's arc clearances.

  scan   (td3.scan_beams,) every (720 / scan_beams)-th ray of that scan, a null read as
         td3.scan_range_m (ROS's inf -> range_max, what both codes' robots report), clipped to
         td3.scan_range_m and divided by it: in [0, 1].
  odom   (6,) ``encoders.odometry_features``: the goal (or waypoint) offset and bearing, and the
         achieved speeds, as the QSNE agent gets them.
  clear  (policy.clearance_dim,) with agent.clearance_input: the grid's clearances as the QSNE
         network reads them (``policy.clearance_features``).
  risk   risk_td3 only, (risk.K * 4,): the K riskiest tracked obstacles' (x, y) / r_max and
         (vx, vy) / max_v (``agent/risk.py``), tracked in that same scan. As in the
         perceived-risk code, obstacles are detected only within r_max (its scan is clipped at
         0.6 m there, r_max here). The tracker's previous obstacles are carried, cleared at an
         episode's first step.

The carry is (the fusion's past scans, the tracker's obstacles or ()); ``features`` also
returns the largest collision probability of the step's obstacles (0 for lstm_td3), which the
perceived-risk reward charges for (``train/td3_loop.py``), and the network observation it read
(the safety shield's input when it is on in an evaluation).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from qsne_jax import obs_layout
from qsne_jax.agent import encoders, policy, risk, scan_fusion
from qsne_jax.config import Config

ODOM_FEATURES = 6


def size(cfg: Config) -> int:
    """F, the feature width."""
    return (cfg.td3.scan_beams + ODOM_FEATURES + policy.clearance_dim(cfg)
            + (risk.K * 4 if cfg.algorithm == "risk_td3" else 0))


def init_carry(cfg: Config, n: int):
    """(the fusion's empty history, the tracker's previous obstacles (risk_td3) or ()) for n envs."""
    fusion = scan_fusion.init_state(cfg.agent.scan_fusion_scans, (n,))
    if cfg.algorithm != "risk_td3":
        return fusion, ()
    return fusion, jax.tree.map(lambda x: jnp.broadcast_to(x, (n,) + x.shape), risk.empty())


def scan_features(scan_m: jax.Array, cfg: Config) -> jax.Array:
    """(..., 720) ranges (null < 0) -> (..., scan_beams) in [0, 1]."""
    t = cfg.td3
    r = scan_m[..., :: obs_layout.NUM_RAYS // t.scan_beams]
    return jnp.where(r < 0.0, 1.0, jnp.minimum(r, t.scan_range_m) / t.scan_range_m)


def _risk_one(prev: risk.Obstacles, scan_m: jax.Array, vel: jax.Array, first: jax.Array, dt_s: float, max_v: float):
    near = jnp.where(scan_m > risk.R_MAX_M, -1.0, scan_m)
    prev = jax.tree.map(lambda e, p: jnp.where(first, e, p), risk.empty(), prev)
    tracked = risk.associate(prev, risk.clusters(near), vel[0], vel[1], dt_s)
    cp = risk.collision_probability(tracked, vel[0], dt_s)
    f = risk.riskiest(tracked, cp).reshape(risk.K, 4) / jnp.array([risk.R_MAX_M, risk.R_MAX_M, max_v, max_v])
    return tracked, f.reshape(-1), jnp.max(cp)


def features(carry, obs: jax.Array, first: jax.Array, cfg: Config):
    """(N, 725) observations, (N,) first-step flags -> (carry, (N, F) features, (N,) max CP,
    (N, 725 + clearance_dim) the network observation: the fused scan in place of the raw one)."""
    fusion, tracker = carry
    fusion, obs_net = policy.fuse_batch(fusion, obs, first, cfg)
    scan = obs_layout.scan(obs_net)
    parts = [scan_features(scan, cfg), encoders.odometry_features(obs_layout.odometry(obs_net), cfg)]
    if cfg.agent.clearance_input:
        parts.append(policy.clearance_features(obs_layout.extra(obs_net)))
    if cfg.algorithm != "risk_td3":
        return (fusion, tracker), jnp.concatenate(parts, -1), jnp.zeros(obs.shape[0]), obs_net
    tracker, f, cp = jax.vmap(_risk_one, (0, 0, 0, 0, None, None))(
        tracker, scan, obs_layout.velocity(obs), first, cfg.sim.ctrl_dt_s, cfg.sim.max_v_mps)
    return (fusion, tracker), jnp.concatenate(parts + [f], -1), cp, obs_net
