"""The scripted reactive controller (a floor of the protocol, experiments/scripted_baseline.py):
it steers at the goal bearing of the observation's d_t, turns towards the more open side when the
closest ray in the front +-29 deg is nearer than TURN_AWAY_M, and slows down near obstacles.
Nothing is learned and nothing is remembered: it bounds what a purely reactive policy can do."""

from __future__ import annotations

import jax
import jax.numpy as jnp

from qsne_jax.obs_layout import GOAL, NUM_RAYS

FRONT_RAD = 0.5
TURN_AWAY_M = 1.2


def command(obs: jax.Array, scan_m: jax.Array) -> jax.Array:
    """(OBS_SIZE,) observation, (NUM_RAYS,) scan (nulls < 0) -> (2,) [v, w]."""
    ang = jnp.arange(NUM_RAYS) * (2 * jnp.pi / NUM_RAYS)
    ang = jnp.where(ang > jnp.pi, ang - 2 * jnp.pi, ang)
    scan_m = jnp.where(scan_m < 0, 30.0, scan_m)
    dx, dy = obs[GOAL][0], obs[GOAL][1]
    bearing = jnp.arctan2(dy, dx)
    front_m = jnp.min(jnp.where(jnp.abs(ang) < FRONT_RAD, scan_m, 30.0))
    left_m = jnp.mean(jnp.where((ang > 0.3) & (ang < 1.5), scan_m, 0.0))
    right_m = jnp.mean(jnp.where((ang < -0.3) & (ang > -1.5), scan_m, 0.0))
    w = jnp.where(front_m < TURN_AWAY_M, jnp.where(left_m > right_m, 1.0, -1.0), jnp.clip(2.0 * bearing, -1, 1))
    v = jnp.where(jnp.abs(bearing) < 0.6, jnp.clip(0.5 * (front_m - 0.8), 0.0, 1.0), 0.05)
    return jnp.stack([v, w])
