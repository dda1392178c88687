"""``qsne eval RUN_DIR``: the paper's metrics for a trained run, mean +- std over trials and
seeds, plus an MCAP log of the evaluation episodes."""

from __future__ import annotations

import json
from pathlib import Path

import jax
import numpy as np

from qsne_jax.agent.semantic_cache import load_tables
from qsne_jax.config import Config, replace
from qsne_jax.env.nav import NavEnv, mover_poses
from qsne_jax.evaluate.stats import summarize
from qsne_jax.evaluate.trials import TRIAL_KEY_BASE, Episodes, trial_metrics, trial_runner
from qsne_jax.logs.mcap_log import EpisodeScans, EpisodeScene, EpisodeSemantic, EpisodeStack, McapLogWriter, SceneGeometry
from qsne_jax.sim import model
from qsne_jax.train.loop import load_params


def evaluate_seeds(cfg: Config, seeds: list[int], params: dict, trials: int, key_base: int = TRIAL_KEY_BASE,
                   deterministic: bool = True, on_episodes=None) -> list[dict]:
    """The one evaluation path: every seed of ``params`` (stacked over ``seeds``) on ``trials``
    fixed trials of ``cfg``'s world (``trial_runner``, one traced program for all seeds), one row
    per (seed, trial): seed, world, the paper's metrics (``trial_metrics``) and the trial's
    script. ``on_episodes(i, seed, ep)``, when given, also receives seed i's recorded
    ``Episodes`` (scans kept only then)."""
    env, tables = NavEnv(cfg), load_tables(cfg)
    go = trial_runner(cfg, env, tables, trials, record=on_episodes is not None, deterministic=deterministic,
                      key_base=key_base)
    rows = []
    for i, seed in enumerate(seeds):
        ep = go(jax.tree.map(lambda x: x[i], params))
        rows += [dict(seed=seed, world=cfg.world.name, **r) for r in trial_metrics(ep, cfg.sim.ctrl_dt_s)]
        if on_episodes is not None:
            on_episodes(i, seed, ep)
    return rows


def evaluate_run(run_dir: str | Path, world: str | None = None, trials: int | None = None,
                 out: str | Path | None = None, record_seeds: int = 1) -> dict:
    """``qsne eval``: ``evaluate_seeds`` of a run's latest checkpoint on ``trials`` fixed trials
    (default: the run's ``log.eval_trials``); writes ``eval_<world>.json`` (every trial and the
    summary) and ``eval_<world>.mcap`` (episodes of the first ``record_seeds`` seeds) into
    ``out`` (default: the run folder)."""
    run_dir = Path(run_dir)
    cfg, seeds, params, update = load_params(run_dir)
    if world:
        cfg = replace(cfg, world={"name": world})
    trials = cfg.log.eval_trials if trials is None else trials
    out = Path(out or run_dir)
    out.mkdir(parents=True, exist_ok=True)
    name = cfg.world.name
    env = NavEnv(cfg)
    with McapLogWriter(out / f"eval_{name}.mcap") as log:
        def write(i, seed, ep):
            if i < record_seeds:
                for j in range(trials):
                    write_trial(log, cfg, env, ep, j, dict(seed=seed, trial=j, world=name))

        rows = evaluate_seeds(cfg, seeds, params, trials, on_episodes=write if record_seeds > 0 else None)
    result = dict(run=str(run_dir), update=update, world=name, trials=trials, seeds=seeds, summary=summarize(rows),
                  rows=rows)
    (out / f"eval_{name}.json").write_text(json.dumps(result, indent=2))
    return result


def write_trial(log: McapLogWriter, cfg: Config, env: NavEnv, ep: Episodes, j: int, info: dict,
                stack: EpisodeStack | None = None) -> None:
    """Trial ``j`` of recorded ``ep`` as one MCAP episode, with the simulator's geometry (and a
    classical stack's view, ``stack``). Episodes without a decoder (``corrected_m`` 0 rays wide)
    get no corrected scan."""
    n = int(ep.steps[j])
    corrected = ep.corrected_m[:n, j] if ep.corrected_m.shape[-1] else None
    world = env.worlds[int(ep.layout[j])]
    log.write_episode(
        scans=EpisodeScans(ep.noisy_m[:n, j], ep.valid[:n, j], corrected, ep.clean_m[:n, j]),
        pose=ep.pose[:n, j], cmd_vel=ep.cmd_vel[:n, j], goal_xy=ep.goal[j],
        geometry=SceneGeometry(goal_radius_m=cfg.env.goal_radius_m,
                               robot_size_m=(model.HUSKY_LENGTH_M, model.HUSKY_WIDTH_M, 2 * model.CHASSIS_Z_M),
                               lidar_height_m=model.LIDAR_HEIGHT_M, obstacle_height_m=model.OBSTACLE_HEIGHT_M),
        scene=EpisodeScene(boxes=world.boxes, posts=world.posts, occupancy=world.occupancy, cell_m=world.cell_m,
                           **episode_movers(env, int(ep.layout[j]), n)),
        semantic=EpisodeSemantic(trigger=ep.triggered[:n, j]),
        stack=stack,
        info=dict(info, success=bool(ep.success[j]), collision=bool(ep.collision[j]), steps=n),
        dt_s=cfg.sim.ctrl_dt_s,
    )


def episode_movers(env: NavEnv, layout: int, steps: int) -> dict:
    """``EpisodeScene``'s mover fields for ``steps`` control steps of ``layout``: centres
    (T, K, 2) at each scan's time and a bounding radius per mover (pedestrians are circles; a
    car, a box of half extents (a, b), is drawn as its circumscribed circle hypot(a, b)). Empty
    when the world has no movers."""
    m = env.worlds[layout].movers
    if len(m) == 0:
        return {}
    t_s = np.arange(steps) * env.cfg.sim.ctrl_dt_s
    xy = np.asarray(jax.vmap(lambda t: mover_poses(env.arrays, layout, t))(t_s))[..., :2]
    radius = np.where(m.kind == 0, m.size_m[:, 0], np.hypot(m.size_m[:, 0], m.size_m[:, 1]))
    return dict(movers_xy=xy, mover_radius_m=radius)


def format_summary(result: dict) -> str:
    s = result["summary"]

    def pm(k, scale=1.0, spec=".2f"):
        m = s[k]
        return f"{format(m['mean'] * scale, spec)} +- {format(m['std'] * scale, spec)} (n={m['n']})"

    return "\n".join([
        f"{result['world']}: {result['trials']} trials x {len(result['seeds'])} seeds, update {result['update']}",
        f"  success rate     {pm('success', 100, '.0f')} %",
        f"  path length      {pm('path_length_m')} m (successful trials)",
        f"  time to goal     {pm('time_to_goal_s')} s (successful trials)",
        f"  collisions/trial {pm('collisions')} (episodes end at the first contact)",
        f"  trigger rate     {pm('trigger_rate')}; embedding staleness {pm('staleness_s')} s",
        f"  shield rate      {pm('shield_rate')} (share of steps whose command the shield replaced)",
    ])
