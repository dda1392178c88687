"""Per-ray LiDAR degradation (paper 2.1): dropout ("flicker") and additive Gaussian noise.

Per ray and per step, independently: with probability ``p_drop`` the ray is null; otherwise,
with probability ``p_noise``, it gets N(0, noise_std_m^2) added. Surviving ranges are clipped
to [0, range_max_m]. Nulls are carried as a validity mask and, in the observation, as the
sentinel ``NULL_RANGE_M`` (-1 m: outside every valid range, never NaN).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from qsne_jax.config import DegradeConfig

NULL_RANGE_M = -1.0


def rates(cfg: DegradeConfig) -> tuple[float, float]:
    """(p_drop, p_noise) in force for the configured condition."""
    p_drop = cfg.p_drop if cfg.condition in ("both", "flicker") else 0.0
    p_noise = cfg.p_noise if cfg.condition in ("both", "noise") else 0.0
    return p_drop, p_noise


def degrade(
    key: jax.Array, clean_m: jax.Array, cfg: DegradeConfig, range_max_m: float
) -> tuple[jax.Array, jax.Array]:
    """Degrade clean ranges.

    Args:
      key: PRNG key.
      clean_m: (..., R) clean ranges in [0, range_max_m].
    Returns:
      ranges_m: (..., R) degraded ranges, ``NULL_RANGE_M`` where null, else in [0, range_max_m].
      valid: (..., R) bool, False where the ray was dropped.
    """
    p_drop, p_noise = rates(cfg)
    k_drop, k_noise_on, k_noise = jax.random.split(key, 3)
    shape = clean_m.shape
    valid = jax.random.uniform(k_drop, shape) >= p_drop
    noisy = jax.random.uniform(k_noise_on, shape) < p_noise
    noise_m = cfg.noise_std_m * jax.random.normal(k_noise, shape)
    ranges_m = jnp.clip(clean_m + jnp.where(noisy, noise_m, 0.0), 0.0, range_max_m)
    return jnp.where(valid, ranges_m, NULL_RANGE_M), valid
