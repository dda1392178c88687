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


def _window(buf: Replay, slot: jax.Array, env: jax.Array, hist_len: int, valid_back: jax.Array):
    """History ending before ring ``slot`` of ``env``: (H, O), (H, A), (H,) mask. ``valid_back``
    () how many steps back the ring still holds this env's stream."""
    cap = buf.obs.shape[0]
    back = jnp.arange(hist_len, 0, -1)  # H .. 1 steps before the slot
    slots = (slot - back) % cap
    # the episode of the slot began at the latest ``first`` at or before it: entries before that
    # step (an earlier episode) are masked; so are entries the ring no longer holds
    k = jnp.arange(hist_len + 1)  # 0 .. H steps back from the slot
    firsts = buf.first[(slot - k) % cap, env] & (k <= valid_back)
    # entry j steps back is in the episode iff no ``first`` at 0 .. j - 1 steps back
    started_before = jnp.cumsum(firsts) - firsts  # firsts strictly closer than k
    in_episode = (started_before[1:] == 0) & (k[1:] <= valid_back)  # for j = 1 .. H
    mask = in_episode[::-1]  # oldest first, like ``back``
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

    def hist(s, e, back_ok):
        return _window(buf, s, e, hist_len, back_ok)

    h_obs, h_act, h_mask = jax.vmap(hist)(slot, env, held - age)
    # the next observation's history: the same window one step on; after an episode end the
    # next observation is its final one, whose history is the ended episode's (still no leak:
    # that window ends at o_t, inside the episode)
    n_obs, n_act, n_mask = jax.vmap(lambda s, e, b: _window_incl(buf, s, e, hist_len, b))(slot, env, held - age)
    return Batch(buf.obs[slot, env], buf.action[slot, env], buf.reward[slot, env], buf.terminated[slot, env], next_obs,
                 h_obs, h_act, h_mask, n_obs, n_act, n_mask)


def _window_incl(buf: Replay, slot: jax.Array, env: jax.Array, hist_len: int, valid_back: jax.Array):
    """The history of slot + 1's observation as seen from inside slot's episode: the H pairs
    ending at ``slot`` itself, masked before the slot's episode start."""
    cap = buf.obs.shape[0]
    back = jnp.arange(hist_len - 1, -1, -1)  # H - 1 .. 0 steps before the slot
    slots = (slot - back) % cap
    k = jnp.arange(hist_len)
    firsts = buf.first[(slot - k) % cap, env] & (k <= valid_back)
    started_before = jnp.cumsum(firsts) - firsts
    in_episode = (started_before == 0) & (k <= valid_back)
    mask = in_episode[::-1]
    obs = jnp.where(mask[:, None], buf.obs[slots, env], 0.0)
    act = jnp.where(mask[:, None], buf.action[slots, env], 0.0)
    return obs, act, mask
