"""Batched auto-reset for ``NavEnv``.

Brax's own ``AutoResetWrapper`` restores the cached first state of each env, so every episode
of an env would repeat one start/goal. ``BatchedAutoReset`` instead draws a fresh layout,
start and goal from ``env.reset`` for the envs that finished, and keeps what the finished step
observed in ``info["final_obs"]``. It works on the whole batch so that the reset (one extra
LiDAR scan per env) runs only on control steps where some env finished (``lax.cond`` at batch
level; under ``vmap`` a per-env cond would compute the reset every step).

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

    def reset(self, key: jax.Array) -> State:
        """Reset ``batch_size`` envs from one key."""
        state = self._reset(jax.random.split(key, self.batch_size))
        state.info["final_obs"] = state.obs
        return state

    def step(self, state: State, action: jax.Array) -> State:
        """Step the batch: ``action`` (B, 2)."""
        nxt = self._step(state, action)
        done = nxt.done > 0
        keys = jax.vmap(jax.random.split)(nxt.pipeline_state.rng)  # (B, 2, 2)
        nxt = nxt.replace(pipeline_state=nxt.pipeline_state.replace(rng=keys[:, 0]))

        def with_resets(nxt: State) -> State:
            fresh = self._reset(keys[:, 1])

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

        final_obs = nxt.obs
        nxt = jax.lax.cond(jnp.any(done), with_resets, lambda s: s, nxt)
        nxt.info["final_obs"] = final_obs
        return nxt
