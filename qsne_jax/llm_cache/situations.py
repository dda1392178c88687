"""Situations for the cache: observations -> (sector summary, odometry, situation key).

The summary and the key are the agent's own (``qsne_jax.agent.semantic.sector_summary`` and
``situation_key``), so the cache is keyed exactly as the agent looks it up.

Observation layout (725,): obs[:720] degraded ranges in m (null = ``NULL_RANGE_M`` = -1), ray i
at 2*pi*i/720 CCW from forward; obs[720:725] = [dx_body_m, dy_body_m, dphi_rad, v_mps, w_radps].

``synthetic_observations`` makes scans without the env (random round obstacles and a rectangular
room around the robot, degraded by ``sim.degrade``): for tests, and as a labelled fallback when
no env rollouts are available.
"""

from __future__ import annotations

import functools
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from qsne_jax.agent import semantic as sem
from qsne_jax.config import DegradeConfig
from qsne_jax.llm_cache.prompt import Situation
from qsne_jax.obs_layout import NUM_RAYS, OBS_SIZE
from qsne_jax.sim.degrade import NULL_RANGE_M, degrade



class Situations(NamedTuple):
    """N collected situations (host numpy).

    summary: (N, 36) [mean_m (12), var_m2 (12), null_frac (12)].
    odom: (N, 5) [dx_body_m, dy_body_m, dphi_rad, v_mps, w_radps].
    keys: (N, D) float32 situation keys (D = agent.semantic.KEY_DIM).
    condition: (N,) str, the degradation condition each came from.
    """

    summary: np.ndarray
    odom: np.ndarray
    keys: np.ndarray
    condition: np.ndarray

    def situation(self, i: int) -> Situation:
        """The i-th situation as the describers take it."""
        s = self.summary[i]
        return Situation(s[:12], s[12:24], s[24:36], self.odom[i])

    def __len__(self) -> int:  # NamedTuple's len would be the field count
        return int(self.summary.shape[0])


def concat(parts: list[Situations]) -> Situations:
    return Situations(*(np.concatenate([getattr(p, f) for p in parts]) for f in Situations._fields))


@functools.lru_cache(maxsize=4)
def _summarise_fn(range_max_m: float):
    @jax.jit
    def f(obs):
        summary = sem.sector_summary(obs[:, :NUM_RAYS], range_max_m)
        keys = sem.situation_key(summary, obs[:, NUM_RAYS + 2], range_max_m)
        return summary, keys

    return f


def from_observations(obs: np.ndarray, condition: str, range_max_m: float = 30.0) -> Situations:
    """(N, 725) observations -> Situations (the agent's summary and key of each)."""
    obs = np.asarray(obs, np.float32)
    if obs.ndim != 2 or obs.shape[1] != OBS_SIZE:
        raise ValueError(f"observations must be (N, {OBS_SIZE}), got {obs.shape}")
    summary, keys = _summarise_fn(float(range_max_m))(jnp.asarray(obs))
    return Situations(
        np.asarray(summary, np.float32),
        obs[:, NUM_RAYS:].copy(),
        np.asarray(keys, np.float32),
        np.full((obs.shape[0],), condition),
    )


# --------------------------------------------------------------------------------------------
# Synthetic scans (no env needed)


def synthetic_clean_scans(
    rng: np.random.Generator, n: int, range_max_m: float = 30.0, max_obstacles: int = 6
) -> np.ndarray:
    """(n, 720) clean ranges: the robot inside a random rectangular room (2-30 m a side, robot
    anywhere in it) with 0..max_obstacles round obstacles (radius 0.2-1.5 m, 0.5-8 m away).
    Exact ray-wall and ray-circle intersections."""
    ang = 2.0 * np.pi * np.arange(NUM_RAYS) / NUM_RAYS
    c, s = np.cos(ang)[None, :], np.sin(ang)[None, :]  # (1, 720)
    half = rng.uniform(1.0, 15.0, (n, 2))
    pos = rng.uniform(-0.9, 0.9, (n, 2)) * (half - 0.5).clip(0.1)
    yaw = rng.uniform(-np.pi, np.pi, (n, 1))
    cw, sw = np.cos(ang[None, :] + yaw), np.sin(ang[None, :] + yaw)  # world-frame directions
    with np.errstate(divide="ignore"):
        tx = np.where(cw > 0, (half[:, :1] - pos[:, :1]) / cw, (-half[:, :1] - pos[:, :1]) / cw)
        ty = np.where(sw > 0, (half[:, 1:] - pos[:, 1:]) / sw, (-half[:, 1:] - pos[:, 1:]) / sw)
    r = np.minimum(np.abs(tx), np.abs(ty))
    k = rng.integers(0, max_obstacles + 1, n)
    for j in range(max_obstacles):
        d = rng.uniform(0.5, 8.0, (n, 1))
        th = rng.uniform(-np.pi, np.pi, (n, 1))
        rad = rng.uniform(0.2, 1.5, (n, 1))
        ox, oy = d * np.cos(th), d * np.sin(th)  # body frame
        b = ox * c + oy * s  # projection of the centre on the ray
        disc = b**2 - (ox**2 + oy**2 - rad**2)
        hit = (disc >= 0) & (b > 0) & (j < k)[:, None]
        t = b - np.sqrt(np.maximum(disc, 0.0))
        r = np.where(hit & (t > 0), np.minimum(r, t), r)
    return np.clip(r, 0.0, range_max_m).astype(np.float32)


def synthetic_observations(
    seed: int, n: int, condition: str = "both", range_max_m: float = 30.0, blackout_prob: float = 0.1
) -> np.ndarray:
    """(n, 725) degraded observations from synthetic scans, with a random body-frame goal and
    velocities. With probability ``blackout_prob`` a scan also loses 1-3 whole sectors (a
    blacked-out sector, as a real occlusion or a failed LiDAR segment would give)."""
    rng = np.random.default_rng(seed)
    clean = synthetic_clean_scans(rng, n, range_max_m)
    ranges, _ = degrade(jax.random.key(seed), jnp.asarray(clean), DegradeConfig(condition=condition), range_max_m)
    ranges = np.array(ranges)
    for i in np.nonzero(rng.uniform(size=n) < blackout_prob)[0]:
        start = rng.integers(0, 12)
        for k in range(rng.integers(1, 4)):
            sector = (start + k) % 12
            rays = (sector * 60 - 30 + np.arange(60)) % NUM_RAYS
            ranges[i, rays] = NULL_RANGE_M
    dist = rng.uniform(0.5, 15.0, n)
    bearing = rng.uniform(-np.pi, np.pi, n)
    odom = np.stack(
        [dist * np.cos(bearing), dist * np.sin(bearing), bearing, rng.uniform(0, 2.0, n), rng.uniform(-1, 1, n)],
        axis=1,
    ).astype(np.float32)
    return np.concatenate([ranges, odom], axis=1)


def synthetic_situations(seed: int, n_per_condition: int, conditions=("noise", "flicker", "both")) -> Situations:
    """Situations from synthetic scans over the given degradation conditions."""
    return concat(
        [from_observations(synthetic_observations(seed + i, n_per_condition, c), c) for i, c in enumerate(conditions)]
    )
