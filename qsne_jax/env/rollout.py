"""The one rollout kernel: a batch of envs driven for T control steps in one ``lax.scan``.

Every loop over the env is this kernel with its own three pieces: the training rollouts of PPO
(``train/ppo.py``) and TD3 (``train/td3_loop.py``), the episode runner every evaluation goes
through (``env/episodes.py``), the env benchmark (``env/bench.py``) and the experiments' loops.

Step t, from the carry (the env state, the caller's carry ``user``):
  1. ``act(user, state, x_t) -> (user, action, aux)``: the controller (a policy, a classical
     stack, random commands); ``x_t`` is the step's slice of ``xs`` (its keys), or None.
  2. ``env_step(state, action) -> next``: the env, with whatever reset the caller wants.
  3. ``record(user, state, action, aux, next) -> (state, user, out_t)``: what the step is to the
     caller (a PPO transition, episode counts) and the env state carried on (``next``, or a
     frozen env's last state).
Returns ``((state, user), outs)``, ``outs`` the ``out_t`` stacked over the T steps.
"""

from __future__ import annotations

from typing import Any, Callable

import jax

Act = Callable[[Any, Any, Any], tuple[Any, jax.Array, Any]]
EnvStep = Callable[[Any, jax.Array], Any]
Record = Callable[[Any, Any, jax.Array, Any, Any], tuple[Any, Any, Any]]


def rollout(act: Act, env_step: EnvStep, record: Record, state: Any, user: Any, xs: Any = None,
            length: int | None = None) -> tuple[tuple[Any, Any], Any]:
    """T steps (``length``, or the leading axis of ``xs``) of the module docstring's loop."""

    def body(carry, x):
        s, u = carry
        u, action, aux = act(u, s, x)
        nxt = env_step(s, action)
        s, u, out = record(u, s, action, aux, nxt)
        return (s, u), out

    return jax.lax.scan(body, (state, user), xs, length=length)
