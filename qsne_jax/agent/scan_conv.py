"""Robust LiDAR scan encoder (not in the paper): a circular 1-D conv over the 720 rays -> (F,).

A scan input for the LSTM beside f_t (``cfg.agent.scan_features == "conv"``), built to survive
the degradation (about half the rays null, half the rest with N(0, 2 m) noise) rather than to
summarise it away like the 6-number aggregate.

Per-ray channels (``ray_channels``), (720, 2):
  0  near   valid rays: 1 - min(r, NEAR_FIELD_M) / NEAR_FIELD_M, i.e. 1 at 0 m, falling linearly
            to 0 at 8 m and beyond; null rays: exactly 0. What steering needs is close
            obstacles; beyond 8 m (4 s at the Husky's 2 m/s) the range matters little, and the
            clip keeps large noisy far readings from dominating the channel.
  1  valid  1 for a valid ray, 0 for a null one (any negative range, not just the -1 sentinel).
With both, "no return" (near 0, valid 0), "nothing within 8 m" (near 0, valid 1) and
"obstacle at 0 m" (near 1, valid 1) are three distinct inputs, and a null ray reaches the
network only through the mask channel.

Trunk (``trunk``), all convolutions circular (the scan wraps: ray 719 neighbours ray 0):
  conv1  kernel 8, stride 4,  2 -> 16 channels, 720 -> 180 positions, ReLU
  conv2  kernel 4, stride 4, 16 -> 32 channels, 180 ->  45 positions, ReLU
Total stride 16 rays (8 deg): rolling the scan by 16 rays rolls the (45, 32) map by one
position. Position k of conv2 sees rays 16k - 2 .. 16k + 17 (mod 720), 20 rays = 10 deg, so
each of the 45 positions keeps its bearing; the head then reads the map as a whole:
  head   dense 45 * 32 = 1440 -> F = cfg.agent.scan_features_dim, tanh (F in [-1, 1] like f_t)

A strided circular conv is computed as a reshape and one matmul (``circular_conv``): the
wrapped scan is cut into blocks of ``stride`` rays, ``kernel / stride`` consecutive blocks are
laid side by side, and the (positions, kernel * C_in) patch matrix meets the
(kernel * C_in, C_out) weights. No gather. On this 2-core CPU (shared with training jobs) it
beat ``lax.conv_general_dilated`` (NWC and NCW) at batch 2048, forward+backward ~150 ms vs
~200 ms, and tied it at batch 16. At these channel counts the cost is memory traffic, not
FLOPs: conv1's (B, 180, 16) activations are the biggest array, ~24 MB at batch 2048.

Cost at F = 64 (``forward_flops``, 2 FLOPs per multiply-add, matmuls only):
  conv1 180 * 16 * 16 * 2 = 92,160; conv2 45 * 64 * 32 * 2 = 184,320;
  head 1440 * 64 * 2 = 184,320; total 460,800 FLOPs per sample (~0.46 MFLOP), plus ~6k
  elementwise ops (channels, biases, ReLU, tanh). Parameters: 272 + 2,080 + 92,224 = 94,576.

API (one sample; batch with ``jax.vmap(apply, in_axes=(None, 0))``; no Python control flow on
values, so it runs under ``jax.vmap``, ``jax.lax.scan`` and ``jax.grad``):
  init(normal, cfg) -> params         {"conv1", "conv2", "head"}: each {"w", "b"}
  apply(params, scan_m (720,)) -> (F,)
  trunk(params, scan_m (720,)) -> (45, 32) the last conv layer's map (after ReLU)
  ray_channels(scan_m (720,)) -> (720, 2)
  feature_dim(cfg) -> F, or 0 when ``scan_features == "off"``
The features depend on the observation only (no carry): where the scan fed in is the raw one,
the learner's replay can run ``apply`` on all (T * B) scans as one batch before its time scan.
"""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp

from qsne_jax.agent import nn
from qsne_jax.config import AgentSections, agent_sections
from qsne_jax.obs_layout import NUM_RAYS

NEAR_FIELD_M = 8.0
NUM_CHANNELS_IN = 2  # near, valid
# (kernel, stride, out channels) of the two conv layers
CONV_LAYERS = ((8, 4, 16), (4, 4, 32))
TOTAL_STRIDE = math.prod(s for _, s, _ in CONV_LAYERS)  # 16 rays
TRUNK_POSITIONS = NUM_RAYS // TOTAL_STRIDE  # 45
TRUNK_CHANNELS = CONV_LAYERS[-1][2]  # 32


def feature_dim(cfg: AgentSections) -> int:
    """Width of the scan features the LSTM gets: ``scan_features_dim``, or 0 when "off"."""
    cfg = agent_sections(cfg)
    if cfg.agent.scan_features == "off":
        return 0
    if cfg.agent.scan_features == "conv":
        return cfg.agent.scan_features_dim
    raise ValueError(f"unknown agent.scan_features {cfg.agent.scan_features!r}")


def forward_flops(features_dim: int) -> int:
    """Matmul FLOPs (2 per multiply-add) of one ``apply``; 460,800 at F = 64."""
    flops, n, c_in = 0, NUM_RAYS, NUM_CHANNELS_IN
    for kernel, stride, c_out in CONV_LAYERS:
        n //= stride
        flops += 2 * n * kernel * c_in * c_out
        c_in = c_out
    return flops + 2 * n * c_in * features_dim


def init(normal: nn.Normal, cfg: AgentSections) -> dict:
    """Params {"conv1", "conv2", "head"}, each {"w": (fan_in, fan_out), "b": (fan_out,)}.

    Conv weights are (kernel * C_in, C_out), rows ordered (tap, channel) as ``circular_conv``
    lays out its patches; orthogonal * sqrt(2) before ReLU, the head orthogonal * 1 before tanh
    (the 1440 inputs are ReLU outputs, O(1) each: a larger gain would start tanh saturated).
    Draws only through ``normal`` (wrap in ``nn.init_from_key`` to start from a key).
    """
    cfg = agent_sections(cfg)
    p = {}
    c_in = NUM_CHANNELS_IN
    for i, (kernel, _, c_out) in enumerate(CONV_LAYERS):
        p[f"conv{i + 1}"] = nn.dense_init(normal, kernel * c_in, c_out, scale=2**0.5)
        c_in = c_out
    p["head"] = nn.dense_init(normal, TRUNK_POSITIONS * TRUNK_CHANNELS, cfg.agent.scan_features_dim, scale=1.0)
    return p


def ray_channels(scan_m: jnp.ndarray) -> jnp.ndarray:
    """(720,) ranges in metres (null < 0) -> (720, 2) float32 [near, valid] (module docstring)."""
    valid = scan_m >= 0.0
    near = 1.0 - jnp.minimum(jnp.maximum(scan_m, 0.0), NEAR_FIELD_M) / NEAR_FIELD_M
    # where, not multiply by the mask: a null ray's value must not reach the graph at all
    near = jnp.where(valid, near, 0.0)
    return jnp.stack([near, valid.astype(jnp.float32)], axis=-1)


def circular_conv(p: dict, x: jnp.ndarray, kernel: int, stride: int) -> jnp.ndarray:
    """Strided circular 1-D convolution (cross-correlation), no activation.

    Args:
      p: {"w": (kernel * C_in, C_out), "b": (C_out,)}.
      x: (N, C_in), position 0 following position N - 1. N and kernel multiples of stride.
    Returns:
      (N // stride, C_out); output j sees inputs stride * j - (kernel - stride) // 2 + [0, kernel)
      (mod N), so rolling x by ``stride`` rolls the output by one.
    """
    n, c_in = x.shape
    if n % stride or kernel % stride:
        raise ValueError(f"N={n} and kernel={kernel} must be multiples of stride={stride}")
    pad = kernel - stride
    left = pad // 2
    # wrap: the tail before the head, the head after the tail
    xp = jnp.concatenate([x[n - left :], x, x[: pad - left]], axis=0) if pad else x
    blocks = xp.reshape(xp.shape[0] // stride, stride * c_in)  # (N/s + k/s - 1, s * C_in)
    n_out = n // stride
    taps = kernel // stride
    patches = jnp.concatenate([blocks[j : j + n_out] for j in range(taps)], axis=1)  # (N/s, k * C_in)
    return nn.dense_apply(p, patches)


def trunk(params: dict, scan_m: jnp.ndarray) -> jnp.ndarray:
    """(720,) ranges (null < 0) -> (45, 32) last conv map after ReLU (position k ~ rays 16k..)."""
    x = ray_channels(scan_m)
    for i, (kernel, stride, _) in enumerate(CONV_LAYERS):
        x = jax.nn.relu(circular_conv(params[f"conv{i + 1}"], x, kernel, stride))
    return x


def apply(params: dict, scan_m: jnp.ndarray) -> jnp.ndarray:
    """(720,) ranges in metres (null < 0) -> (F,) scan features in [-1, 1]."""
    return jnp.tanh(nn.dense_apply(params["head"], trunk(params, scan_m).reshape(-1)))
