"""Batched auto-reset for ``NavEnv``: ours and a Brax-protocol one.

Brax's own ``AutoResetWrapper`` restores the cached first state of each env, so every episode
of an env would repeat one start/goal. ``BatchedAutoReset`` instead draws a fresh layout,
start and goal from ``env.reset`` for the envs that finished, and keeps what the finished step
observed in ``info["final_obs"]``. It works on the whole batch so that the reset (one extra
LiDAR scan per env) runs only on control steps where some env finished (``lax.cond`` at batch
level; under ``vmap`` a per-env cond would compute the reset every step). ``BraxAutoReset`` is
the same reset in the place of Brax's wrapper, for Brax's own trainers (``experiments/peer_brax_ppo.py``).

After ``step``: ``obs``, ``pipeline_state`` and the observation-describing info
(``clean_scan``, ``valid``, ``pose``, ``goal``) belong to the episode that continues or starts;
``reward``, ``done`` and the transition info (``terminated``, ``truncated``, ``success``,
``collision``, ``path_length_m``, ``episode_steps``) belong to the step just taken.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from qsne_jax.env.nav import NavEnv, State

_OBS_INFO = ("clean_scan", "valid", "pose", "goal")


class BatchedAutoReset:
    def __init__(self, env: NavEnv, batch_size: int):
        self.env = env
        self.batch_size = batch_size
        self._reset = jax.vmap(env.reset)
        self._step = jax.vmap(env.step)

    def reset(self, key: jax.Array, goal_max_m: jax.Array | None = None) -> State:
        """Reset ``batch_size`` envs from one key (under a curriculum cap () when given)."""
        keys = jax.random.split(key, self.batch_size)
        if goal_max_m is None:
            state = self._reset(keys)
        else:
            state = self._reset(keys, jnp.broadcast_to(goal_max_m, (self.batch_size,)))
        state.info["final_obs"] = state.obs
        return state

    def step(self, state: State, action: jax.Array) -> State:
        """Step the batch: ``action`` (B, 2)."""
        nxt = self._step(state, action)
        final_obs = nxt.obs
        nxt = start_fresh(self._reset, nxt, nxt.done > 0)
        nxt.info["final_obs"] = final_obs
        return nxt


def start_fresh(reset_batch, state: State, done: jax.Array) -> State:
    """``state`` (B envs) with the envs where ``done`` (B,) bool holds replaced by new episodes
    from ``reset_batch`` (``jax.vmap(NavEnv.reset)``), each reset keyed off its env's rng (which
    is split every call, reset or not) under the env's own curriculum cap ``goal_max_m``. Only
    ``pipeline_state``, ``obs`` and the observation-describing info change; reward, done,
    metrics and the transition info still describe the step just taken."""
    keys = jax.vmap(jax.random.split)(state.pipeline_state.rng)  # (B, 2, 2)
    state = state.replace(pipeline_state=state.pipeline_state.replace(rng=keys[:, 0]))

    def with_resets(nxt: State) -> State:
        fresh = reset_batch(keys[:, 1], nxt.pipeline_state.goal_max_m)  # each env keeps its cap

        def pick(a, b):
            return jnp.where(done.reshape(done.shape + (1,) * (a.ndim - 1)), a, b)

        info = dict(nxt.info)
        for k in _OBS_INFO:
            info[k] = pick(fresh.info[k], nxt.info[k])
        return nxt.replace(
            pipeline_state=jax.tree.map(pick, fresh.pipeline_state, nxt.pipeline_state),
            obs=pick(fresh.obs, nxt.obs),
            info=info,
        )

    return jax.lax.cond(jnp.any(done), with_resets, lambda s: s, state)


class BraxAutoReset:
    """Stand-in for Brax's ``AutoResetWrapper`` (outermost, over ``EpisodeWrapper(VmapWrapper(
    NavEnv))``, the stack ``brax.envs.training.wrap`` builds) for Brax's own trainers: an env
    that finished starts a fresh episode (``start_fresh``) instead of Brax's cached first state.

    Like Brax's wrapper it clears ``done`` before the inner step and restarts
    ``EpisodeWrapper``'s ``info["steps"]`` where the last step ended an episode. It also sets
    ``info["truncation"]`` (Brax's GAE masks those steps instead of treating them as terminal)
    to done-but-not-terminated: NavEnv ends episodes at ``env.horizon`` itself, so
    ``EpisodeWrapper`` sees ``done`` already set there and would report no truncation."""

    def __init__(self, env):
        self.env = env
        self._reset = jax.vmap(env.unwrapped.reset)

    def __getattr__(self, name):
        if name == "env":  # not set yet (copy, pickle): do not recurse
            raise AttributeError(name)
        return getattr(self.env, name)

    def reset(self, rng: jax.Array) -> State:
        """``rng`` (B, 2): one key per env, as Brax passes them."""
        return self.env.reset(rng)

    def step(self, state: State, action: jax.Array) -> State:
        """``action`` (B, 2) -> the next (B,) state."""
        info = dict(state.info)
        if "steps" in info:
            info["steps"] = jnp.where(state.done > 0, jnp.zeros_like(info["steps"]), info["steps"])
        nxt = self.env.step(state.replace(done=jnp.zeros_like(state.done), info=info), action)
        info = dict(nxt.info)
        if "truncation" in info:
            info["truncation"] = nxt.done * (1.0 - info["terminated"].astype(nxt.done.dtype))
        return start_fresh(self._reset, nxt.replace(info=info), nxt.done > 0)
