"""On-device replay of whole env streams with history windows, for the TD3 learners (jittable).

The buffer keeps the last ``capacity`` control steps of each of B envs as a time-major ring
(``(capacity, B, ...)`` arrays): per step the observation the network read, the executed action,
the reward, ``terminated`` (goal or collision: no bootstrap) and ``first`` (this observation
starts an episode). A transition is the step at ring slot t of env b; its next observation is
slot t + 1's, so the newest step (whose successor is not written yet) is never sampled, and a
step that ended its episode takes its next observation from ``final_obs`` (the observation the
episode ended on, which the auto-reset replaced).

History (LSTM-TD3's memory input): for observation o_t, the ``hist_len`` previous
(observation, action) pairs (o_{t-H}, a_{t-H}) ... (o_{t-1}, a_{t-1}), oldest first; entries
from before the episode's first step are zeros and masked out (``mask`` False), so no history
leaks across episodes, and entries older than the ring holds are masked the same way. The next
observation's history is the same window one step later.

Shapes: ``obs_dim`` O, ``act_dim`` A, B envs; ``sample`` returns a batch of N.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp


class Replay(NamedTuple):
    obs: jax.Array  # (C, B, O)
    action: jax.Array  # (C, B, A)
    reward: jax.Array  # (C, B)
    terminated: jax.Array  # (C, B) bool
    first: jax.Array  # (C, B) bool
    final_obs: jax.Array  # (C, B, O) the observation the episode ended on (where it ended)
    ended: jax.Array  # (C, B) bool, the episode ended on this step (terminated or truncated)
    written: jax.Array  # () int32, steps written so far (all envs step together)


class Batch(NamedTuple):
    obs: jax.Array  # (N, O)
    action: jax.Array  # (N, A)
    reward: jax.Array  # (N,)
    terminated: jax.Array  # (N,) bool
    next_obs: jax.Array  # (N, O)
    hist_obs: jax.Array  # (N, H, O) o_{t-H} .. o_{t-1}
    hist_act: jax.Array  # (N, H, A)
    hist_mask: jax.Array  # (N, H) bool
    next_hist_obs: jax.Array  # (N, H, O) o_{t-H+1} .. o_t
    next_hist_act: jax.Array  # (N, H, A)
    next_hist_mask: jax.Array  # (N, H) bool


def init(capacity: int, num_envs: int, obs_dim: int, act_dim: int) -> Replay:
    z = lambda *s, dt=jnp.float32: jnp.zeros((capacity, num_envs) + s, dt)  # noqa: E731
    return Replay(z(obs_dim), z(act_dim), z(), z(dt=bool), z(dt=bool), z(obs_dim), z(dt=bool), jnp.zeros((), jnp.int32))


def insert(buf: Replay, obs, action, reward, terminated, first, ended, final_obs) -> Replay:
    """Write one step of all B envs (each argument (B, ...)) at the ring's head."""
    t = buf.written % buf.obs.shape[0]
    put = lambda a, x: a.at[t].set(x.astype(a.dtype))  # noqa: E731
    return Replay(put(buf.obs, obs), put(buf.action, action), put(buf.reward, reward), put(buf.terminated, terminated),
                  put(buf.first, first), put(buf.final_obs, final_obs), put(buf.ended, ended), buf.written + 1)


def size(buf: Replay) -> jax.Array:
    """() transitions that can be sampled per env: written steps in the ring minus the newest."""
    return jnp.maximum(jnp.minimum(buf.written, buf.obs.shape[0]) - 1, 0)


def _window(buf: Replay, slot: jax.Array, env: jax.Array, hist_len: int, valid_back: jax.Array,
            include_slot: bool):
    """The H entries of ``env`` ending one step before ring ``slot`` (o_t's history), or at the
    slot itself with ``include_slot`` (o_{t+1}'s, seen from inside the slot's episode):
    (H, O), (H, A), (H,) mask. ``valid_back`` () how many steps back the ring still holds."""
    cap = buf.obs.shape[0]
    back = jnp.arange(hist_len, 0, -1) - int(include_slot)  # steps before the slot, oldest first
    # an entry j steps back is in the slot's episode iff no ``first`` at 0 .. j - 1 steps back;
    # entries the ring no longer holds are masked too (their ``first`` flags are not read)
    k = jnp.arange(hist_len + 1)
    firsts = buf.first[(slot - k) % cap, env] & (k <= valid_back)
    started_before = jnp.cumsum(firsts) - firsts  # firsts strictly closer than k steps back
    mask = (started_before[back] == 0) & (back <= valid_back)
    slots = (slot - back) % cap
    obs = jnp.where(mask[:, None], buf.obs[slots, env], 0.0)
    act = jnp.where(mask[:, None], buf.action[slots, env], 0.0)
    return obs, act, mask


def sample(buf: Replay, key: jax.Array, batch: int, hist_len: int) -> Batch:
    """``batch`` transitions drawn uniformly over (env, sampleable step), with their histories."""
    cap, n_envs = buf.obs.shape[:2]
    n = size(buf)
    k_t, k_e = jax.random.split(key)
    age = jax.random.randint(k_t, (batch,), 1, jnp.maximum(n, 1) + 1)  # 1 = the step before the newest
    newest = (buf.written - 1) % cap
    slot = (newest - age) % cap
    env = jax.random.randint(k_e, (batch,), 0, n_envs)
    nxt = (slot + 1) % cap
    held = jnp.minimum(buf.written, cap) - 1  # steps back from the newest the ring holds
    ended = buf.ended[slot, env]
    next_obs = jnp.where(ended[:, None], buf.final_obs[slot, env], buf.obs[nxt, env])

    window = jax.vmap(_window, (None, 0, 0, None, 0, None))
    h_obs, h_act, h_mask = window(buf, slot, env, hist_len, held - age, False)
    # the next observation's history: the same window one step on; after an episode end the
    # next observation is its final one, whose history is the ended episode's (still no leak:
    # that window ends at o_t, inside the episode)
    n_obs, n_act, n_mask = window(buf, slot, env, hist_len, held - age, True)
    return Batch(buf.obs[slot, env], buf.action[slot, env], buf.reward[slot, env], buf.terminated[slot, env], next_obs,
                 h_obs, h_act, h_mask, n_obs, n_act, n_mask)

