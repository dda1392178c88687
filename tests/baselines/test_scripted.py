"""The scripted reactive controller (a protocol floor) on hand-made scans."""

import jax.numpy as jnp
import numpy as np

from qsne_jax.baselines.scripted import TURN_AWAY_M, command
from qsne_jax.obs_layout import GOAL, NUM_RAYS, OBS_SIZE


def _obs(dx, dy):
    o = np.zeros(OBS_SIZE, np.float32)
    o[GOAL] = [dx, dy, np.arctan2(dy, dx)]
    return jnp.asarray(o)


def test_steers_at_the_goal_in_the_open_and_turns_away_from_a_near_wall():
    open_scan = jnp.full(NUM_RAYS, 10.0)
    v, w = np.asarray(command(_obs(2.0, 2.0), open_scan))  # goal 45 deg left
    assert w == 1.0 and v == 0.05  # bearing 0.79 rad: turn at full rate, creep
    v, w = np.asarray(command(_obs(5.0, 0.0), open_scan))
    assert w == 0.0 and v == 1.0  # straight at it, full cruise
    wall = np.full(NUM_RAYS, 10.0, np.float32)
    wall[:30] = wall[-30:] = TURN_AWAY_M - 0.4  # a wall just ahead
    wall[NUM_RAYS // 2 + 60: NUM_RAYS - 60] = 0.9  # the right side closed, the left open
    v, w = np.asarray(command(_obs(5.0, 0.0), jnp.asarray(wall)))
    assert w == 1.0 and v == 0.0  # turns to the open left, stopped by the wall
    nulls = jnp.full(NUM_RAYS, -1.0)  # an all-null scan reads as open space, no NaN
    assert np.isfinite(np.asarray(command(_obs(5.0, 0.0), nulls))).all()
