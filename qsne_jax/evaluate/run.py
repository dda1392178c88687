"""``qsne eval RUN_DIR``: the paper's metrics for a trained run, mean +- std over trials and
seeds, plus an MCAP log of the evaluation episodes.

Every evaluation of a PPO policy reports two columns on the same trials: "policy alone" (the
network's command drives, ``agent.shield`` off: the headline) and "policy + shield" (the safety
shield of ``agent/shield.py`` between the network and the wheels, with the share of commands it
replaced). Distance bands (``config.BANDS_M``): "short" is the protocol's 3-15 m, "long" 15-40 m (the
paper's Gazebo episodes are 35-90 m of path)."""

from __future__ import annotations

import json
import re
import typing
from pathlib import Path

import jax
import numpy as np

from qsne_jax.agent import scan_corrector
from qsne_jax.agent.semantic_cache import load_tables
from qsne_jax.config import BANDS_M, Config, ConfigError, replace, with_overrides
from qsne_jax.env.nav import NavEnv, mover_poses
from qsne_jax.evaluate.stats import json_ready, summarize, wilson
from qsne_jax.evaluate.trials import TRIAL_KEY_BASE, Episodes, trial_metrics, trial_runner
from qsne_jax.logs.progress import Progress
from qsne_jax.provenance import provenance
from qsne_jax.logs.mcap_scene import EpisodeLogWriter, EpisodeScans, EpisodeScene, EpisodeSemantic, EpisodeStack, SceneGeometry
from qsne_jax.sim import model
from qsne_jax.train.run_folder import load_params


SHIELD_SETTINGS = {"alone": False, "shield": True}  # column -> agent.shield


def band_config(cfg: Config, band: str) -> Config:
    """``cfg`` with the evaluation trials' start-goal distances of ``band`` (``BANDS_M``)."""
    if band not in BANDS_M:
        raise ValueError(f"unknown band {band!r}: one of {', '.join(BANDS_M)}")
    lo, hi = BANDS_M[band]
    return replace(cfg, world={"start_goal_min_m": lo, "start_goal_max_m": hi})


def shield_columns(cfg: Config) -> dict[str, Config]:
    """column name -> the config it evaluates: "alone" and "shield" for a policy that reads the
    fused scan (the QSNE agent and the TD3 baselines alike); only "alone" for one without scan
    fusion (the shield reads the fused scan)."""
    if cfg.agent.scan_fusion_scans == 0:
        return {"alone": replace(cfg, agent={"shield": False})}
    return {name: replace(cfg, agent={"shield": on}) for name, on in SHIELD_SETTINGS.items()}


def evaluate_columns(cfg: Config, seeds: list[int], params: dict, trials: int, key_base: int = TRIAL_KEY_BASE,
                     on_episodes=None, progress: Progress | None = None) -> list[dict]:
    """``evaluate_seeds`` once per ``shield_columns`` column on the same trials; every row gets
    ``shield`` (bool). ``on_episodes`` receives the "alone" column's episodes; ``progress``
    advances by one per (column, seed)."""
    rows = []
    for name, c in shield_columns(cfg).items():
        rs = evaluate_seeds(c, seeds, params, trials, key_base, on_episodes=on_episodes if name == "alone" else None,
                            progress=progress, note=name)
        rows += [dict(r, shield=SHIELD_SETTINGS[name]) for r in rs]
    return rows


def split_columns(rows: list[dict]) -> dict[str, list[dict]]:
    """``evaluate_columns`` rows -> "alone" / "shield" -> that column's rows (columns with rows only;
    a row without ``shield`` is the policy alone)."""
    out = {name: [r for r in rows if r.get("shield", False) == on] for name, on in SHIELD_SETTINGS.items()}
    return {name: rs for name, rs in out.items() if rs}


def column_summaries(rows: list[dict]) -> dict[str, dict]:
    """"alone" / "shield" -> ``summarize`` of that column's rows plus Wilson 95 % intervals of
    its success, collision and time-out rates (``rates``)."""
    out = {}
    for name, rs in split_columns(rows).items():
        s = summarize([{k: v for k, v in r.items() if k != "shield"} for r in rs])
        s["rates"] = {k: wilson(sum(bool(r[k]) for r in rs), len(rs)) for k in ("success", "collisions", "timeout")}
        out[name] = s
    return out


def evaluate_seeds(cfg: Config, seeds: list[int], params: dict, trials: int, key_base: int = TRIAL_KEY_BASE,
                   deterministic: bool = True, on_episodes=None, progress: Progress | None = None,
                   note: str = "") -> list[dict]:
    """The one evaluation path: every seed of ``params`` (stacked over ``seeds``) on ``trials``
    fixed trials of ``cfg``'s world (``trial_runner``, one traced program for all seeds), one row
    per (seed, trial): seed, world, the paper's metrics (``trial_metrics``) and the trial's
    script. ``on_episodes(i, seed, ep)``, when given, also receives seed i's recorded
    ``Episodes`` (scans kept only then). ``progress`` advances by one per seed."""
    env, tables = NavEnv(cfg), load_tables(cfg)
    go = trial_runner(cfg, env, tables, trials, record=on_episodes is not None, deterministic=deterministic,
                      key_base=key_base)
    rows = []
    for i, seed in enumerate(seeds):
        ep = go(jax.tree.map(lambda x: x[i], params))
        rows += [dict(seed=seed, world=cfg.world.name, **r) for r in trial_metrics(ep, cfg.sim.ctrl_dt_s)]
        if on_episodes is not None:
            on_episodes(i, seed, ep)
        if progress is not None:
            progress.update(1, f"{note} seed {seed}".strip())
    return rows


# What an evaluation may change of a trained run: where and how it is tested, not the network
EVAL_SECTIONS = ("world", "degrade", "env", "sim")


def evaluation_config(cfg: Config, overrides: typing.Sequence[str]) -> Config:
    """``cfg`` with evaluation-only ``overrides`` (``qsne eval --set``: the pose source, the
    degradation, the world...); a key outside ``EVAL_SECTIONS`` would not match the trained
    network and is refused, naming it."""
    for text in overrides:
        section = text.split("=", 1)[0].strip().split(".")[0]
        if section not in EVAL_SECTIONS:
            raise ConfigError(f"--set {text!r}: an evaluation may only change {', '.join(EVAL_SECTIONS)} "
                              f"(the network was trained with the run's {section!r} settings)")
    return with_overrides(cfg, overrides)


def evaluate_run(run_dir: str | Path, world: str | None = None, trials: int | None = None,
                 out: str | Path | None = None, record: int = 3, band: str = "short",
                 overrides: typing.Sequence[str] = (), corrector: str | Path | None = None) -> dict:
    """``qsne eval``: ``evaluate_columns`` of a run's latest checkpoint on ``trials`` fixed trials
    (default: the run's ``log.eval_trials``) of ``band``; writes ``eval_<world>[_<band>].json``
    (every trial, ``summary`` of the policy alone and ``summary_shield`` with the shield) and
    ``eval_<world>[_<band>].mcap`` (the policy alone's first ``record`` trials of the first
    seed: every trial records ~12 MB of scans) into ``out`` (default: the run folder); the band is
    named unless it is "short". ``overrides``: ``evaluation_config``'s, named in the file name and
    recorded. ``corrector``: a trained scan corrector (agent/scan_corrector.py) whose output on
    each recorded trial is its ``/scan_corrected``, in place of the policy's decoder."""
    run_dir = Path(run_dir)
    corrector_params = scan_corrector.load(corrector)[0] if corrector else None  # a bad file fails first
    cfg, seeds, params, update = load_params(run_dir)
    if world:
        cfg = replace(cfg, world={"name": world})
    cfg = evaluation_config(band_config(cfg, band), overrides)
    trials = cfg.log.eval_trials if trials is None else trials
    out = Path(out or run_dir)
    out.mkdir(parents=True, exist_ok=True)
    name = cfg.world.name
    stem = f"eval_{name}" if band == "short" else f"eval_{name}_{band}"
    if overrides:
        stem += "_" + "_".join(re.sub(r"[^A-Za-z0-9.=-]+", "-", o) for o in overrides)
    env = NavEnv(cfg)
    with EpisodeLogWriter(out / f"{stem}.mcap") as log:
        def write(i, seed, ep):
            if i == 0:
                for j in range(min(record, trials)):
                    n = int(ep.steps[j])
                    corrected, kept = (None, None) if corrector_params is None else scan_corrector.correct_stream(
                        corrector_params, ep.noisy_m[:n, j], ep.cmd_vel[:n, j], cfg.sim.ctrl_dt_s)
                    write_trial(log, cfg, env, ep, j, dict(seed=seed, trial=j, world=name), corrected_m=corrected,
                                corrected_kept=kept)

        bar = Progress(len(shield_columns(cfg)) * len(seeds), desc=f"eval {name} {band}: {trials} trials per seed")
        rows = evaluate_columns(cfg, seeds, params, trials, on_episodes=write if record > 0 else None, progress=bar)
        bar.close()
    cols = column_summaries(rows)
    result = dict(run=str(run_dir), update=update, world=name, band=band, start_goal_m=list(BANDS_M[band]),
                  trials=trials, seeds=seeds, overrides=list(overrides), localisation=cfg.env.localisation,
                  scan_corrected=str(corrector) if corrector else "the policy's decoder",
                  provenance=provenance(), summary=cols["alone"], summary_shield=cols.get("shield"), rows=rows)
    (out / f"{stem}.json").write_text(json.dumps(json_ready(result), indent=2, allow_nan=False))
    return result


def write_trial(log: EpisodeLogWriter, cfg: Config, env: NavEnv, ep: Episodes, j: int, info: dict,
                stack: EpisodeStack | None = None, corrected_m: np.ndarray | None = None,
                corrected_kept: np.ndarray | None = None) -> None:
    """Trial ``j`` of recorded ``ep`` as one MCAP episode, with the simulator's geometry (and a
    classical stack's view, ``stack``). ``/scan_corrected`` is ``corrected_m`` (T, 720) with its
    ``corrected_kept`` rays (a scan corrector's) where given, else the decoder's output; episodes
    without a decoder (``corrected_m`` 0 rays wide) get none."""
    n = int(ep.steps[j])
    corrected = corrected_m if corrected_m is not None else ep.corrected_m[:n, j] if ep.corrected_m.shape[-1] else None
    if stack is None and cfg.env.localisation != "true":
        stack = EpisodeStack(estimate=ep.pose_estimate[:n, j])  # the pose the policy's goal input came from
    world = env.worlds[int(ep.layout[j])]
    log.write_episode(
        scans=EpisodeScans(ep.noisy_m[:n, j], ep.valid[:n, j], corrected, ep.clean_m[:n, j], corrected_kept),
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
    """The two columns side by side: the policy alone, and the policy + shield where there is one."""
    cols = [("policy alone", result["summary"])]
    if result.get("summary_shield"):
        cols.append(("policy + shield", result["summary_shield"]))

    def rate(s, k):
        r = s["rates"][k]
        return f"{100 * r['rate']:.0f} % [{100 * r['low']:.0f}, {100 * r['high']:.0f}]"

    def pm(s, k, spec=".2f"):
        m = s.get(k) or {}
        if m.get("mean") is None or not np.isfinite(m["mean"]):
            return "-"  # no trial to average (e.g. path length without a success)
        return f"{format(m['mean'], spec)} +- {format(m['std'], spec)}"

    rows = [("success (Wilson 95 %)", lambda s: rate(s, "success")),
            ("collided", lambda s: rate(s, "collisions")),
            ("timed out", lambda s: rate(s, "timeout")),
            ("path length (m, successes)", lambda s: pm(s, "path_length_m")),
            ("time to goal (s, successes)", lambda s: pm(s, "time_to_goal_s")),
            ("trigger rate", lambda s: pm(s, "trigger_rate")),
            ("commands shield-replaced", lambda s: pm(s, "shield_rate"))]
    if result.get("localisation", "true") != "true":
        rows.append(("pose error (m, mean per trial)", lambda s: pm(s, "loc_error_mean_m")))
    lo, hi = result.get("start_goal_m", BANDS_M["short"])
    head = (f"{result['world']} {lo:g}-{hi:g} m: {result['trials']} trials x {len(result['seeds'])} seeds, "
            f"update {result['update']}")
    w = 28
    lines = [head, " " * w + "".join(f"{name:>22}" for name, _ in cols)]
    lines += [f"  {label:<{w - 2}}" + "".join(f"{fn(s):>22}" for _, s in cols) for label, fn in rows]
    return "\n".join(lines)
