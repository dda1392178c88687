"""Record mapping episodes: a scripted exploration route driven through ``NavEnv`` while agent
networks run along on the degraded scans and publish their corrected scans.

Who drives: the script (``route.py``, pure pursuit on the *true* pose), never the policy: a
trained policy does not yet drive well enough to map a world, and a scripted route keeps the
trajectory, the degradation noise and therefore the raw and clean streams identical across
agents, so their corrected streams are compared on the same data. The agents see exactly what
a deployed QSNE would (the env's 725-d observation, goal = end of the route) and their
decoder's ``scan_corrected`` is recorded; their actions are discarded. Collisions do not end an
episode here (the env never resets itself); they are counted.

Trial ``i`` uses env key ``PRNGKey(TRIAL_KEY_BASE + i)`` (the degradation noise stream, paired
across agents and streams like ``evaluate/trials.py``) and route start ``i`` of
``route.route_starts``.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from qsne_jax.agent import policy
from qsne_jax.config import Config
from qsne_jax.env import episodes
from qsne_jax.env.nav import NavEnv
from qsne_jax.evaluate.trials import TRIAL_KEY_BASE, evaluate
from qsne_jax.mapping import route


class Agent(NamedTuple):
    """A network that runs along: its own config (architecture), params and semantic tables."""

    name: str
    cfg: Config
    params: dict
    tables: object


class Recording(NamedTuple):
    """(N, T, ...) per-step records of N trials."""

    noisy_m: np.ndarray  # (N, T, 720) degraded scan, NULL_RANGE_M (-1) on null rays
    valid: np.ndarray  # (N, T, 720)
    clean_m: np.ndarray  # (N, T, 720)
    corrected_m: dict  # name -> (N, T, 720) that agent's decoder output, or a scan corrector's scan
    corrected_kept: dict  # name -> (N, T, 720) bool the rays of a scan corrector's scan to map (a decoder: none here)
    pose: np.ndarray  # (N, T, 3) true pose at the scan
    cmd_vel: np.ndarray  # (N, T, 2)
    collisions: np.ndarray  # (N,) steps in contact
    route_done: np.ndarray  # (N, T) bool the route's end was reached
    paths: list  # N arrays (P_i, 2)
    dt_s: float


def plan_trials(occupancy: np.ndarray, cell_m: float, trials: int, clearance_m: float, spacing_m: float,
                seed: int = 0, coverage: np.ndarray | None = None, avoid_max: float = 0.01) -> tuple[np.ndarray, list]:
    """(start poses (N, 3), paths): trial i starts at ``route_starts`` i facing its path.
    ``coverage`` (``route.mover_coverage``): starts and viewpoints off the movers' lanes, lane
    crossings only where needed (``route.plan_route``)."""
    exclude = None if coverage is None else coverage > avoid_max
    starts_xy = route.route_starts(occupancy, cell_m, trials, seed=seed, exclude=exclude)
    paths, starts = [], []
    for xy in starts_xy:
        p = route.plan_route(occupancy, cell_m, xy, clearance_m=clearance_m, spacing_m=spacing_m,
                             coverage=coverage, avoid_max=avoid_max)
        ahead = p[min(5, len(p) - 1)] - p[0]
        starts.append([xy[0], xy[1], float(np.arctan2(ahead[1], ahead[0]))])
        paths.append(p)
    return np.asarray(starts, np.float32), paths


def record_routes(
    env: NavEnv,
    agents: list[Agent],
    starts: np.ndarray,
    paths: list,
    steps: int,
    v_cruise_mps: float = 1.0,
) -> Recording:
    """Drive N routes for ``steps`` control steps: pure pursuit on the true pose as the
    controller of ``evaluate/trials.evaluate``, driving on through contacts, the agents' networks
    running along on the same observations.

    Args:
      env: the world (layout 0 is used).
      agents: networks that run along (may be empty: then no corrected stream).
      starts: (N, 3) start poses; paths: N arrays (P_i, 2).
    """
    n = len(paths)
    p_max = max(len(p) for p in paths)
    padded = jnp.asarray(np.stack([np.concatenate([p, np.repeat(p[-1:], p_max - len(p), 0)]) for p in paths]), jnp.float32)
    n_valid = jnp.asarray([len(p) for p in paths], jnp.int32)
    keys = episodes.trial_keys(n, TRIAL_KEY_BASE)
    cfg = env.cfg
    state = jax.jit(jax.vmap(env.reset_to, (0, 0, 0, None)))(keys, jnp.asarray(starts, jnp.float32), padded[:, -1], 0)

    def init(n):
        return [policy.init_carry(a.cfg, (n,)) for a in agents], route.Follower(jnp.zeros(n, jnp.int32))

    def act(params_list, carry, state, first, k):
        carries, fol = carry
        new_carries, decoded = [], []
        for a, p, c in zip(agents, params_list, carries):
            c, out = policy.act_batch(p, a.tables, c, state.obs, first, k, a.cfg, deterministic=True)
            new_carries.append(c)
            decoded.append(out.decoded_m)
        cmd, fol = jax.vmap(lambda q, pa, nv, f: route.pure_pursuit(q, pa, nv, f, v_cruise_mps, cfg.sim.max_w_radps))(
            state.info["pose"], padded, n_valid, fol)
        return (new_carries, fol), cmd, dict(decoded=decoded, done=jnp.all(cmd == 0.0, axis=1))

    ctrl = episodes.Controller(init, act, [a.params for a in agents])
    ep = evaluate(env, ctrl, n, record_scans=True, starts=state, steps=steps, on_done="ignore")
    t = lambda x: np.swapaxes(np.asarray(x), 0, 1)  # noqa: E731  (T, N, ...) -> (N, T, ...)
    return Recording(
        noisy_m=t(ep.noisy_m), valid=t(ep.valid), clean_m=t(ep.clean_m),
        corrected_m={a.name: t(d) for a, d in zip(agents, ep.extra["decoded"])}, corrected_kept={},
        pose=t(ep.pose), cmd_vel=t(ep.cmd_vel), collisions=np.asarray(ep.collisions), route_done=t(ep.extra["done"]),
        paths=list(paths), dt_s=cfg.sim.ctrl_dt_s,
    )
