"""The one episode runner: N envs driven by a controller for T control steps in one jitted
rollout (``env/rollout.py``, the kernel training runs too), with the episode bookkeeping every
user of episodes outside training needs (evaluation trials, the random and scripted floors, the
mapping recorder, the LLM-cache collection).

A controller (``Controller``) is two pure functions and their parameters: ``init(n)`` gives its
carry for n envs (a pytree, ``()`` when it keeps none) and ``act(params, carry, state, first,
key)`` gives the new carry, the commands (N, 2) and an ``aux`` pytree of (N, ...) arrays the
``record`` function may store. ``params`` enter the jitted program as an argument (not as
constants baked into it). ``first`` (N,) is True on the first step of an env's episode, so a recurrent controller
clears its memory there.

What happens when an episode ends (``on_done``):
  "freeze"  each env runs one episode; after its last step the env keeps its final state and
            its later steps are masked out (``active`` False). The evaluation trials.
  "reset"   an ended episode restarts in place from a fresh layout/start/goal
            (``wrappers.start_fresh``, keyed off the env's own rng); every step is active.
  "ignore"  ``done`` is ignored and the env keeps stepping (a scripted route that drives on
            through contacts); every step is active.

Bookkeeping per env over its active steps: episodes ended, those that reached the goal, those
that ended in a collision (for "ignore": steps in contact), steps taken. With "freeze" they are
the one episode's outcome (0 or 1) and ``final.info["path_length_m"]`` is its path length.
"""

from __future__ import annotations

from typing import Any, Callable, Literal, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from qsne_jax.config import SimConfig
from qsne_jax.env.nav import NavEnv, State
from qsne_jax.env.rollout import rollout
from qsne_jax.env.wrappers import start_fresh

OnDone = Literal["freeze", "reset", "ignore"]


class Controller(NamedTuple):
    """``init(n) -> carry``; ``act(params, carry, state (N envs), first (N,) bool, key) ->
    (carry, commands (N, 2) [v_mps, w_radps], aux pytree of (N, ...))``."""

    init: Callable[[int], Any]
    act: Callable[..., tuple[Any, jax.Array, Any]]
    params: Any = ()


def command_controller(command_fn: Callable[[State, jax.Array], jax.Array]) -> Controller:
    """A memoryless controller from ``command_fn(state (N envs), key) -> (N, 2)`` (random and
    scripted policies); aux is empty."""
    return Controller(lambda n: (), lambda params, carry, state, first, key: ((), command_fn(state, key), ()))


def random_commands(env: NavEnv) -> Callable[[State, jax.Array], jax.Array]:
    """``command_fn`` of the uniform random policy over the env's command box."""
    lo, hi = command_box(env.cfg.sim)
    return lambda s, k: jax.random.uniform(k, (s.obs.shape[0], 2), minval=lo, maxval=hi)


def command_box(s: SimConfig) -> tuple[jax.Array, jax.Array]:
    """(lo, hi) (2,) each: [0, max_v] x [-max_w, max_w], what ``NavEnv.step`` executes (``s``: its
    ``cfg.sim``)."""
    return jnp.array([0.0, -s.max_w_radps]), jnp.array([s.max_v_mps, s.max_w_radps])


class Rollout(NamedTuple):
    """Result of ``run`` for N envs and T steps (numpy arrays)."""

    active: np.ndarray  # (T, N) bool, the step belongs to a counted episode
    records: Any  # pytree of (T, N, ...) from ``record`` (every ``record_every``-th step: T // record_every)
    episodes: np.ndarray  # (N,) int, episodes ended
    successes: np.ndarray  # (N,) int, of those, reached the goal
    collisions: np.ndarray  # (N,) int, of those, ended in a collision ("ignore": steps in contact)
    steps: np.ndarray  # (N,) int, active steps
    final: State  # (N envs) the state after the last step (frozen at its end for "freeze")


def _where_rows(mask: jax.Array, a: jax.Array, b: jax.Array) -> jax.Array:
    return jnp.where(mask.reshape(mask.shape + (1,) * (a.ndim - 1)), a, b)


def run(
    env: NavEnv,
    controller: Controller,
    state: State,
    steps: int,
    key: jax.Array,
    on_done: OnDone = "freeze",
    record: Callable[[State, jax.Array, Any, State], Any] | None = None,
    record_every: int = 1,
) -> Rollout:
    """Drive the N envs of ``state`` (a batch from ``jax.vmap(env.reset)``) for ``steps``
    control steps with ``controller.params``; step t's controller key is
    ``jax.random.split(key, steps)[t]``.

    ``record(state, cmd, aux, nxt) -> pytree of (N, ...)``: what to keep of a step (state before
    it, the clipped command it executed, the controller's aux, the state after it); recorded on
    steps record_every - 1, 2 record_every - 1, ... (``steps`` must be a multiple). None keeps
    nothing. Callers pass closures over the same objects, so ``run`` is traced per call: to run
    several params (seeds) or start states through one traced program, use ``runner``."""
    go = runner(env, controller, state.obs.shape[0], steps, on_done, record, record_every)
    return go(controller.params, state, key)


def runner(
    env: NavEnv,
    controller: Controller,
    n: int,
    steps: int,
    on_done: OnDone = "freeze",
    record: Callable[[State, jax.Array, Any, State], Any] | None = None,
    record_every: int = 1,
) -> Callable[[Any, State, jax.Array], Rollout]:
    """``run`` as ``f(params, state, key) -> Rollout`` for batches of ``n`` envs: traced and
    compiled on its first call, reused by the next ones (``controller.params`` is not read)."""
    if on_done not in ("freeze", "reset", "ignore"):
        raise ValueError(f"on_done must be freeze, reset or ignore, got {on_done!r}")
    if record_every < 1 or steps % record_every:
        raise ValueError(f"steps ({steps}) must be a positive multiple of record_every ({record_every})")
    lo, hi = command_box(env.cfg.sim)
    step_batch, reset_batch = jax.vmap(env.step), jax.vmap(env.reset)
    record = record or (lambda *_: ())

    def act(u, state, k):
        params, carry, active, first, count = u
        carry, cmd, aux = controller.act(params, carry, state, first, k)
        return (params, carry, active, first, count), jnp.clip(cmd, lo, hi), aux

    def record_step(u, state, cmd, aux, nxt):
        params, carry, active, first, count = u
        rec = record(state, cmd, aux, nxt)
        ended = (nxt.done > 0) & active if on_done != "ignore" else jnp.zeros((n,), bool)
        hit = nxt.info["collision"] & (ended if on_done != "ignore" else active)
        count = (count[0] + ended, count[1] + (ended & nxt.info["success"]), count[2] + hit, count[3] + active)
        if on_done == "freeze":
            nxt = jax.tree.map(lambda a, b: _where_rows(active, a, b), nxt, state)
            return nxt, (params, carry, active & ~ended, jnp.zeros_like(first), count), (active, rec)
        if on_done == "reset":
            nxt = start_fresh(reset_batch, nxt, ended)
            return nxt, (params, carry, active, ended, count), (active, rec)
        return nxt, (params, carry, active, jnp.zeros_like(first), count), (active, rec)

    def steps_of(state, u, ks):
        return rollout(act, step_batch, record_step, state, u, ks)

    def chunk(c, ks):
        c, (active, rec) = steps_of(*c, ks)
        return c, (active, jax.tree.map(lambda x: x[-1], rec))

    @jax.jit
    def go(params, state, key):
        zeros = jnp.zeros((n,), jnp.int32)
        u0 = (params, controller.init(n), jnp.ones((n,), bool), jnp.ones((n,), bool), (zeros,) * 4)
        ks = jax.random.split(key, steps).reshape((steps // record_every, record_every) + key.shape[-1:])
        if record_every == 1:
            c, (active, rec) = steps_of(state, u0, ks[:, 0])
        else:
            c, (active, rec) = jax.lax.scan(chunk, (state, u0), ks)
            active = active.reshape((-1, n))
        return c, active, rec

    def call(params, state: State, key: jax.Array) -> Rollout:
        if state.obs.shape[0] != n:
            raise ValueError(f"this runner steps {n} envs, got a batch of {state.obs.shape[0]}")
        (final, (_, _, _, _, count)), active, rec = go(params, state, key)
        ep, succ, coll, taken = (np.asarray(x) for x in count)
        return Rollout(active=np.asarray(active), records=jax.tree.map(np.asarray, rec), episodes=ep, successes=succ,
                       collisions=coll, steps=taken, final=final)

    return call


def trial_keys(trials: int, key_base: int) -> jax.Array:
    """(N, 2) the env keys of fixed trials: trial i's is ``PRNGKey(key_base + i)``."""
    return jnp.stack([jax.random.PRNGKey(key_base + i) for i in range(trials)])


def trial_states(env: NavEnv, trials: int, key_base: int) -> State:
    """The N = ``trials`` start states of fixed trials: trial i is ``env.reset(PRNGKey(key_base
    + i))``, so its layout, start, goal and degradation stream depend only on (world, i)."""
    return jax.jit(jax.vmap(env.reset))(trial_keys(trials, key_base))
