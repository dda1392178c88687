"""Observation encoders (one interface, chosen by ``cfg.agent.encoder``); output f_t for the LSTM.

  pqc      aggregate u (6) -> wires (n) -> statevector PQC -> <Z> (n,). L * n * 2 trainable
           angles (48 at 6 qubits x 4 layers), init 0.1 * N(0, 1).
  mlp      aggregate u (6) -> dense 6->4 tanh -> dense 4->6 tanh (6,). Exactly 58 parameters:
           the paper's matched classical baseline (Table 10). The output tanh keeps f_t in
           [-1, 1] like <Z>.
  fourier  aggregate u (6) -> cos(u @ Omega + b) (6,), Omega ~ N(0, fourier_std^2) (6, 6) and
           b ~ U(0, 2 pi) (6,) drawn by numpy from ``cfg.agent.fourier_seed``. Zero trainable
           parameters: regenerated deterministically at trace time (a jit constant), never
           stored in params, so the optimizer cannot touch them and a checkpoint needs nothing.
  none     plain PPO-LSTM: the 725-d observation as 726 O(1) numbers (``normalised_observation``:
           720 scaled ranges and 6 odometry features), through dense 726 ->
           ``cfg.agent.none_features`` tanh.

All take one sample: ``apply(params, cfg, scan_m (720,), d (5,)) -> (feature_dim(cfg),)``;
batch with ``jax.vmap(..., in_axes=(None, None, 0, 0))`` (the PQC unitary is then built once).
"""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np

from qsne_jax.agent import aggregate as agg
from qsne_jax.agent import nn, pqc
from qsne_jax.config import AgentSections, agent_sections

MLP_SIZES = (6, 4, 6)
# ``normalised_observation``'s odometry block: [x, y, cos, sin, v, w], see there.
NUM_ODOM_FEATURES = 6
# Length scales of that block's first two numbers: body-frame goal offsets (goals lie 1.5-15 m
# away) and world-frame positions (maps are 12-100 m across). Both clipped to +-ODOM_CLIP.
GOAL_SCALE_M = 10.0
WORLD_SCALE_M = 50.0
ODOM_CLIP = 3.0


def feature_dim(cfg: AgentSections) -> int:
    """Length of f_t for the configured encoder."""
    cfg = agent_sections(cfg)
    e = cfg.agent.encoder
    if e == "pqc":
        return cfg.agent.n_qubits
    if e in ("mlp", "fourier"):
        return 6
    if e == "none":
        return cfg.agent.none_features
    raise ValueError(f"unknown encoder {e!r}")


def init(key: jax.Array, cfg: AgentSections) -> dict:
    """Trainable encoder params (an empty dict for ``fourier``)."""
    cfg = agent_sections(cfg)
    return nn.init_from_key(lambda normal: init_from_normal(normal, cfg), key)


def init_from_normal(normal: nn.Normal, cfg: AgentSections) -> dict:
    """``init`` drawing from an ``nn.Normal`` source (used by ``policy.init``)."""
    cfg = agent_sections(cfg)
    e = cfg.agent.encoder
    if e == "pqc":
        if cfg.agent.n_qubits not in pqc.SUPPORTED_QUBITS:
            raise ValueError(f"agent.n_qubits must be one of {pqc.SUPPORTED_QUBITS}")
        # the authors' initialisation: 0.1 * N(0, 1)
        return {"weights": 0.1 * normal((cfg.agent.n_layers, cfg.agent.n_qubits, 2))}
    if e == "mlp":
        return nn.mlp_init(normal, MLP_SIZES, scale=1.0, out_scale=1.0)
    if e == "fourier":
        return {}
    if e == "none":
        n_in = agg.NUM_RAYS + NUM_ODOM_FEATURES
        return {"dense": nn.dense_init(normal, n_in, cfg.agent.none_features, scale=2**0.5)}
    raise ValueError(f"unknown encoder {e!r}")


def fourier_features(cfg: AgentSections) -> tuple[np.ndarray, np.ndarray]:
    """The fixed (Omega (6, 6), b (6,)) float32 of the ``fourier`` encoder, from the seed."""
    cfg = agent_sections(cfg)
    rng = np.random.default_rng(cfg.agent.fourier_seed)
    omega = (cfg.agent.fourier_std * rng.standard_normal((6, 6))).astype(np.float32)
    b = rng.uniform(0.0, 2.0 * math.pi, 6).astype(np.float32)
    return omega, b


def normalised_observation(scan_m: jnp.ndarray, d: jnp.ndarray, cfg: AgentSections) -> jnp.ndarray:
    """(..., 720), (..., 5) -> (..., 726) O(1) input of the ``none`` encoder: the ranges, then
    ``odometry_features(d)``.

    Ranges: valid rays r / r_max in [0, 1]; null rays -1 (any negative range; distinct from
    "obstacle at 0 m", and kept as a sentinel rather than a 720-wide mask so the dense layer
    stays 726 wide).
    """
    cfg = agent_sections(cfg)
    r_max = cfg.lidar.range_max_m
    scan = jnp.where(scan_m >= 0.0, scan_m / r_max, -1.0)
    return jnp.concatenate([scan, odometry_features(d, cfg)], axis=-1)


def odometry_features(d: jnp.ndarray, cfg: AgentSections) -> jnp.ndarray:
    """(..., 5) odometry d_t -> (..., 6), all O(1) so the goal is not drowned by 720 ranges
    (the old d / 50 m put a 5 m goal at 0.1 beside ranges of order 0.5):
      body  d = [dx, dy, bearing, v, w] -> [clip(dx / 10 m), clip(dy / 10 m), cos(bearing),
            sin(bearing), v / max_v, w / max_w]: a unit vector to the goal at every distance
            (even past the clip), the offsets for how far.
      world d = [x, y, yaw, v, w] -> [clip(x / 50 m), clip(y / 50 m), cos(yaw), sin(yaw),
            v / max_v, w / max_w]: no wrap-around jump of the yaw at +-pi.
    clip is to [-3, 3].
    """
    cfg = agent_sections(cfg)
    length_m = GOAL_SCALE_M if cfg.env.odom_frame == "body" else WORLD_SCALE_M
    xy = jnp.clip(d[..., :2] / length_m, -ODOM_CLIP, ODOM_CLIP)
    angle = d[..., 2:3]  # goal bearing (body) or yaw (world), rad
    vel = d[..., 3:5] / jnp.array([cfg.sim.max_v_mps, cfg.sim.max_w_radps], jnp.float32)
    return jnp.concatenate([xy, jnp.cos(angle), jnp.sin(angle), vel], axis=-1)


def apply(params: dict, cfg: AgentSections, scan_m: jnp.ndarray, d: jnp.ndarray) -> jnp.ndarray:
    """f_t for one sample. scan_m: (720,) ranges (null < 0); d: (5,) -> (feature_dim(cfg),)."""
    cfg = agent_sections(cfg)
    return apply_batch(params, cfg, scan_m[None], d[None])[0]


def uses_aggregate(cfg: AgentSections) -> bool:
    """The encoder reads the 6-number aggregate u (pqc, mlp, fourier), not the raw scan."""
    cfg = agent_sections(cfg)
    return cfg.agent.encoder != "none"


def apply_batch(params: dict, cfg: AgentSections, scan_m: jnp.ndarray, d: jnp.ndarray,
                u: jnp.ndarray | None = None) -> jnp.ndarray:
    """``apply`` over a flat batch: scan_m (N, 720), d (N, 5) -> (N, feature_dim(cfg)).

    ``u`` (N, 6): the aggregate of these samples when already computed. It is param-free and
    its trimmed means cost more than the whole PQC on this CPU (~40 us per sample), so the
    learner computes it once per update, not once per epoch and minibatch. The PQC runs as
    one batch sharing the weights (``pqc.expectations_batch``: statewise for a few circuits,
    one circuit unitary and one matmul for many)."""
    cfg = agent_sections(cfg)
    e = cfg.agent.encoder
    if e == "none":
        return jnp.tanh(nn.dense_apply(params["dense"], normalised_observation(scan_m, d, cfg)))
    if u is None:
        u = agg.aggregate(scan_m, d, cfg.lidar.range_max_m, cfg.env.odom_frame)  # (N, 6)
    if e == "pqc":
        theta = agg.encoding_angles(pqc.wire_inputs(u, cfg.agent.n_qubits))
        return pqc.expectations_batch(theta, params["weights"])
    if e == "mlp":
        return nn.mlp_apply(params, u, act=jnp.tanh, final_act=jnp.tanh)
    if e == "fourier":
        omega, b = fourier_features(cfg)
        return jnp.cos(u @ omega + b)
    raise ValueError(f"unknown encoder {e!r}")

