"""``qsne eval RUN_DIR``: the paper's metrics for a trained run, mean +- std over trials and
seeds, plus an MCAP log of the evaluation episodes."""

from __future__ import annotations

import json
from pathlib import Path

import jax
import numpy as np

from qsne_jax.agent.semantic_cache import load_tables
from qsne_jax.config import replace
from qsne_jax.env.nav import NavEnv, mover_poses
from qsne_jax.sim import model
from qsne_jax.evaluate.trials import run_trials, summarize, trial_metrics
from qsne_jax.train.loop import load_params


def evaluate_run(run_dir: str | Path, world: str | None = None, trials: int | None = None,
                 out: str | Path | None = None, record_seeds: int = 1) -> dict:
    """Evaluate every seed of a run on ``trials`` fixed trials (default: the run's
    ``log.eval_trials``); writes ``eval_<world>.json``
    (every trial and the summary) and ``eval_<world>.mcap`` (episodes of the first
    ``record_seeds`` seeds) into ``out`` (default: the run folder)."""
    from qsne_jax.logs.mcap_log import McapLogWriter

    run_dir = Path(run_dir)
    cfg, seeds, params, update = load_params(run_dir)
    if world:
        cfg = replace(cfg, world={"name": world})
    trials = cfg.log.eval_trials if trials is None else trials
    env = NavEnv(cfg)
    tables = load_tables(cfg)
    out = Path(out or run_dir)
    out.mkdir(parents=True, exist_ok=True)
    name = cfg.world.name
    rows = []
    with McapLogWriter(out / f"eval_{name}.mcap") as log:
        for i, seed in enumerate(seeds):
            p = jax.tree.map(lambda x: x[i], params)
            ep = run_trials(cfg, env, p, tables, trials, record=i < record_seeds)
            for r in trial_metrics(ep, cfg.sim.ctrl_dt_s):
                rows.append(dict(seed=seed, world=name, **r))
            if i < record_seeds:
                for j in range(trials):
                    n = int(ep.steps[j])
                    world = env.worlds[int(ep.layout[j])]
                    movers = episode_movers(env, int(ep.layout[j]), n)
                    log.write_episode(
                        noisy_m=ep.noisy_m[:n, j], valid=ep.valid[:n, j], pose=ep.pose[:n, j],
                        cmd_vel=ep.cmd_vel[:n, j], goal_xy=ep.goal[j], corrected_m=ep.corrected_m[:n, j],
                        clean_m=ep.clean_m[:n, j], boxes=world.boxes,
                        posts=world.posts, semantic_trigger=ep.triggered[:n, j],
                        info=dict(seed=seed, trial=j, world=name, success=bool(ep.success[j]),
                                  collision=bool(ep.collision[j]), steps=n),
                        dt_s=cfg.sim.ctrl_dt_s, goal_radius_m=cfg.env.goal_radius_m,
                        robot_size_m=(model.HUSKY_LENGTH_M, model.HUSKY_WIDTH_M, 2 * model.CHASSIS_Z_M),
                        lidar_height_m=model.LIDAR_HEIGHT_M, obstacle_height_m=model.OBSTACLE_HEIGHT_M,
                        **movers,
                    )
    summary = summarize(rows)
    result = dict(run=str(run_dir), update=update, world=name, trials=trials, seeds=seeds, summary=summary, rows=rows)
    (out / f"eval_{name}.json").write_text(json.dumps(result, indent=2))
    return result


def episode_movers(env: NavEnv, layout: int, steps: int) -> dict:
    """``write_episode``'s mover arguments for ``steps`` control steps of ``layout``: centres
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
        f"  success rate     {pm('success_rate', 100, '.0f')} %",
        f"  path length      {pm('path_length_m')} m (successful trials)",
        f"  time to goal     {pm('time_to_goal_s')} s (successful trials)",
        f"  collisions/trial {pm('collisions')} (episodes end at the first contact)",
        f"  trigger rate     {pm('trigger_rate')}; embedding staleness {pm('staleness_s')} s",
    ])
