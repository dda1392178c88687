"""The mapping experiment of one world: record scripted routes with agents running along, then
map every scan stream under every pose mode and score the maps (paper 3.2, Tables 5 and 7).

Streams: ``raw`` (the degraded scan, nulls skipped), ``fused`` (the policy's scan fusion),
``agreeing`` (the degraded rays that agree with the fused scan), ``clean`` (the simulator's
exact scan) and ``corrected:<name>`` (an agent's decoder output, every ray used; ``net``: the
scan corrector's, its kept rays mapped and every ray scan-matched). Pose modes: ``gt`` (true
poses), ``odom`` (drifting odometry, ``odometry.py``), ``scanmatch`` (odometry corrected by
Karto on the stream being mapped, ``scanmatch.py``) and ``posegraph`` (that front end plus the
gtsam pose graph's loop closures, ``slam/online.py``; every step's pose from the final graph).
Odometry noise of trial i is seeded with 20000 + i, so every stream of a trial drifts the same
way.

Mapping time is reported twice (``metrics.mapping_time``): ``mapping_time_s`` is the paper's
literal definition (no trinary cell change at all for 15 s); on a noisy stream some cell flips
at almost every scan, so it rarely converges and then reads the episode length (censored).
``mapping_time_tol_s`` counts a 15 s window as quiet when fewer than ``tol_window_cells`` (50,
i.e. 0.5 m^2 of map) cells change in it in all, so the column says when the map stopped growing.

Routes keep off the movers' lanes (``route.mover_coverage``): parking's main lane carries the
moving cars, so its routes start and look around outside it and cross it only at its ends.
"""

from __future__ import annotations

import json
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from qsne_jax.agent import scan_corrector, scan_fusion
from qsne_jax.agent.semantic_cache import load_tables
from qsne_jax.config import Config, load_config, replace
from qsne_jax.env.nav import NavEnv
from qsne_jax.evaluate import stats
from qsne_jax.logs.progress import Progress
from qsne_jax.mapping import grid, metrics, record, route
from qsne_jax.slam import online, scanmatch
from qsne_jax.sim import lidar, odometry
from qsne_jax.sim.degrade import NULL_RANGE_M
from qsne_jax.train import checkpoint
from qsne_jax.train.run_folder import load_params
from qsne_jax.sim.worlds import build_world

ODOM_SEED_BASE = 20_000
POSE_MODES = ("gt", "odom", "scanmatch", "posegraph")


@dataclass(frozen=True)
class RouteSettings:
    """Per-world route planning (``route.py``): viewpoint spacing and clearance (m)."""

    spacing_m: float
    clearance_m: float = 0.45


ROUTES = {
    "lab": RouteSettings(4.0),
    "indoor": RouteSettings(5.0),
    "outdoor": RouteSettings(6.0),
    # 0.45 m opens the 1.0 m aisles between the car rows and the side strips, so the route can
    # look around outside the main lane (the movers' lane) and cross it at its ends
    "parking": RouteSettings(8.0, 0.45),
}


@dataclass(frozen=True)
class MappingSettings:
    trials: int = 10
    v_cruise_mps: float = 1.0
    idle_s: float = 20.0  # standing still after the route, so a converged map can be seen
    every: int = 2  # integrate one scan in ``every`` (5 Hz at the 10 Hz control rate)
    drift: odometry.OdomDrift = field(default_factory=lambda: odometry.DEFAULT_DRIFT)
    matcher: scanmatch.MatcherSettings = field(default_factory=scanmatch.MatcherSettings)
    model: grid.SensorModel = field(default_factory=grid.SensorModel)
    pose_modes: tuple[str, ...] = POSE_MODES
    window_s: float = 15.0
    tol_window_cells: int = 50  # the tolerant mapping time: < 50 cells change in a 15 s window


def agent_from_run(run_dir: str | Path, name: str | None = None, seed_index: int = 0) -> tuple[record.Agent, dict]:
    """An agent from a run folder's latest checkpoint (its ``seed_index``-th seed) and a
    description of it."""
    cfg, seeds, params, update = load_params(run_dir)
    if not 0 <= seed_index < len(seeds):
        raise ValueError(f"{run_dir}: seed index {seed_index} out of range; the run trained seeds {list(seeds)}")
    p0 = jax.tree.map(lambda x: x[seed_index], params)
    name = name or Path(run_dir).name
    ckpt = checkpoint.latest(run_dir)
    info = {"run": str(run_dir), "checkpoint": str(ckpt), "checkpoint_mtime_utc": time.strftime(
                "%Y-%m-%dT%H:%M:%SZ", time.gmtime(Path(ckpt).stat().st_mtime)),
            "update": update, "seed": int(seeds[seed_index]), "encoder": cfg.agent.encoder,
            "semantic": cfg.semantic.mode, "train_world": cfg.world.name,
            "env_steps": update * cfg.ppo.num_envs * cfg.ppo.rollout_steps,
            "reward": {k: v for k, v in asdict(cfg.env).items() if k.startswith("reward")}}
    return record.Agent(name, cfg, p0, load_tables(cfg)), info


def world_config(base: Config, world: str, steps: int, world_seed: int = 0) -> Config:
    return replace(base, world={"name": world, "seed": world_seed, "num_layouts": 1}, env={"horizon": steps + 1})


def record_world(base_cfg: Config, world: str, agents: list[record.Agent], s: MappingSettings, world_seed: int = 0):
    """(Recording, World, planning info) of ``s.trials`` routes in ``world``'s layout
    ``world_seed`` (0: the mapping experiment's; others: layouts it never maps)."""
    w = build_world(world, world_seed)
    rs = ROUTES.get(world, RouteSettings(5.0))
    cov = route.mover_coverage(w.movers, w.occupancy.shape, w.cell_m)  # zeros without movers
    starts, paths = record.plan_trials(w.occupancy, w.cell_m, s.trials, rs.clearance_m, rs.spacing_m, coverage=cov)
    lane_m = [lane_exposure_m(p, cov, w.cell_m) for p in paths] if cov.any() else None
    lengths = [float(np.hypot(*np.diff(p, axis=0).T).sum()) for p in paths]
    # turning on the spot at corners costs ~40 % over the straight-line time (measured on lab)
    steps = int(np.ceil((max(lengths) / s.v_cruise_mps * 1.4 + s.idle_s) / base_cfg.sim.ctrl_dt_s))
    cfg = world_config(base_cfg, world, steps, world_seed)
    env = NavEnv(cfg)
    t0 = time.time()
    rec = record.record_routes(env, agents, starts, paths, steps, s.v_cruise_mps)
    return rec, w, {"route_length_m": lengths, "steps": steps, "record_wall_s": time.time() - t0,
                    "route": asdict(rs), "route_in_mover_lanes_m": lane_m}


def lane_exposure_m(path: np.ndarray, coverage: np.ndarray, cell_m: float, thresh: float = 0.01) -> float:
    """Length (m) of ``path`` over cells a mover covers more than ``thresh`` of the time."""
    ij = np.clip(np.floor(path[:, ::-1] / cell_m).astype(int), 0, np.array(coverage.shape) - 1)
    seg = np.hypot(*np.diff(path, axis=0).T)
    return float(seg[coverage[ij[1:, 0], ij[1:, 1]] > thresh].sum())


FUSED_SCANS = 3  # the policy's scan fusion (agent.scan_fusion_scans by default)


def fused_stream(rec: record.Recording, num_scans: int = FUSED_SCANS) -> np.ndarray:
    """(N, T, 720) the recording's degraded scans through the policy's scan fusion
    (agent/scan_fusion.py: the robust median of the last ``num_scans`` scans, moved by the
    executed command's odometry): the corrected scan that needs no learning."""
    def one(s, c):
        return jax.vmap(scan_fusion.robust_median)(scan_fusion.history_stream(s, c, num_scans, rec.dt_s))

    return np.asarray(jax.jit(jax.vmap(one))(jnp.asarray(rec.noisy_m), jnp.asarray(rec.cmd_vel, jnp.float32)))


_history_stream = jax.jit(scan_fusion.history_stream, static_argnames=("num_scans", "dt_s"))


def history_stream(rec: record.Recording, num_scans: int) -> np.ndarray:
    """(N, T, K, 720) each step's last K = ``num_scans`` scans seen from its pose (the
    corrector's input), a trial at a time (traced once per shape, not per recording)."""
    return np.stack([np.asarray(_history_stream(jnp.asarray(s), jnp.asarray(c, jnp.float32), num_scans=num_scans,
                                                dt_s=rec.dt_s)) for s, c in zip(rec.noisy_m, rec.cmd_vel)])


def with_corrector(rec: record.Recording, path: str | Path, name: str = "net") -> record.Recording:
    """``rec`` with the scan corrector of ``path`` (agent/scan_corrector.py) run on its degraded
    stream, as the corrected stream ``corrected:<name>`` (its ranges and kept rays)."""
    params, _ = scan_corrector.load(path)
    ranges, kept = zip(*[scan_corrector.correct_stream(params, s, c, rec.dt_s) for s, c in zip(rec.noisy_m, rec.cmd_vel)])
    return rec._replace(corrected_m={**rec.corrected_m, name: np.stack(ranges)},
                        corrected_kept={**rec.corrected_kept, name: np.stack(kept)})


def agreeing_stream(noisy_m: np.ndarray, fused_m: np.ndarray) -> np.ndarray:
    """The degraded rays within ``scan_corrector.TOL_M`` of the fused scan, the others null: the
    scan corrector's confidence gate by a fixed rule (no learning). A noisy reading (N(0, 2 m))
    rarely lands that close to the median of its neighbours in time, an exact one does."""
    agree = (noisy_m >= 0.0) & (fused_m >= 0.0) & (np.abs(noisy_m - fused_m) < scan_corrector.TOL_M)
    return np.where(agree, noisy_m, np.float32(NULL_RANGE_M))


class Stream(NamedTuple):
    """One scan stream as a SLAM front end reads it: (N, T, 720) each."""

    matched_m: np.ndarray  # what the scan matcher correlates
    mapped_m: np.ndarray  # what the grid integrates (nulls skipped)


def mapped_stream(rec: record.Recording, name: str) -> np.ndarray:
    """The corrected stream ``name``'s rays that the grid maps: a scan corrector's kept rays,
    a decoder's every ray."""
    d = rec.corrected_m[name]
    return scan_corrector.kept_only(d, rec.corrected_kept[name]) if name in rec.corrected_kept else d


def streams_of(rec: record.Recording) -> dict[str, Stream]:
    """The scan streams mapped: the degraded one, two that need no learning (the fused scan, and
    the degraded rays that agree with it), each agent's decoder or scan corrector output, and
    the clean one (the bound). Each is matched and mapped as it is, except a scan corrector's:
    matched on every ray, mapped on its kept rays (agent/scan_corrector.py)."""
    fused = fused_stream(rec)
    plain = {"raw": rec.noisy_m, "fused": fused, "agreeing": agreeing_stream(rec.noisy_m, fused), "clean": rec.clean_m}
    out = {k: Stream(v, v) for k, v in plain.items()}
    for name, d in rec.corrected_m.items():
        out[f"corrected:{name}"] = Stream(d, mapped_stream(rec, name))
    return out


def poses_for(mode: str, stream_m: np.ndarray, rec: record.Recording, odom: np.ndarray, s: MappingSettings, w):
    """(N, T, 3) poses of ``mode`` for one stream, plus per-trial matcher stats (``w``: the
    world, whose grid the pose graph's own map uses)."""
    if mode == "gt":
        return rec.pose, None
    if mode == "odom":
        return odom, None
    out, stats = [], []
    for i in range(len(stream_m)):
        if mode == "posegraph":
            p, st = online.posegraph_poses(stream_m[i], odom[i], np.ones(len(odom[i]), bool), w.occupancy.shape,
                                           w.cell_m, np.asarray(lidar.ray_angles_rad(), np.float64), s.model.range_max_m)
        else:
            p, st = scanmatch.scanmatch_poses(stream_m[i], odom[i], settings=s.matcher)
        out.append(p)
        stats.append(st)
    return np.stack(out), stats


def pose_error(est: np.ndarray, true: np.ndarray) -> dict:
    """Mean translation (m) and absolute yaw (rad) error of (N, T, 3) poses."""
    d = np.hypot(est[..., 0] - true[..., 0], est[..., 1] - true[..., 1])
    dyaw = np.abs(odometry.wrap(est[..., 2] - true[..., 2]))
    return {"trans_m": float(d.mean()), "yaw_rad": float(dyaw.mean()), "final_trans_m": float(d[:, -1].mean())}


def map_world(rec: record.Recording, w, s: MappingSettings, keep_maps: int = 1) -> dict:
    """Every stream x pose mode: per-trial scores, mapping times, pose errors; the final
    probability maps of the first ``keep_maps`` trials (for figures)."""
    n, t_steps, _ = rec.noisy_m.shape
    spec = grid.GridSpec.for_world(w.size_m, w.cell_m)
    gt = metrics.gt_surface(w.occupancy)
    odom = np.stack([odometry.drift_odometry(rec.pose[i], s.drift, ODOM_SEED_BASE + i) for i in range(n)])
    # only the integrated scans (one in ``every``) go through the grid's scan: the others would
    # leave the map unchanged anyway, and skipping them halves the grid's work
    sel = np.arange(0, t_steps, s.every)
    active = np.ones((n, len(sel)), bool)
    dt_map_s = rec.dt_s * s.every
    results, maps = {}, {}
    streams = streams_of(rec)
    bar = Progress(len(streams) * len(s.pose_modes), desc=f"map {w.name}: {n} trials, stream x pose mode")
    for sname, stream in streams.items():
        for mode in s.pose_modes:
            t0 = time.time()
            poses, sm_stats = poses_for(mode, stream.matched_m, rec, odom, s, w)
            t_sm = time.time() - t0
            run = grid.build_maps(jnp.asarray(poses[:, sel], jnp.float32), jnp.asarray(stream.mapped_m[:, sel], jnp.float32),
                                  jnp.asarray(active), spec, s.model)
            lo = np.asarray(run.logodds)
            changes = np.asarray(run.changes)
            t_map = time.time() - t0 - t_sm
            trials = []
            for i in range(n):
                prob = grid.probabilities(lo[i])
                sc = metrics.score_map(prob, gt, w.cell_m)
                mt, conv = metrics.mapping_time(changes[i], dt_map_s, s.window_s)
                mt_tol, conv_tol = metrics.mapping_time(changes[i], dt_map_s, s.window_s,
                                                        max_window_changes=s.tol_window_cells - 1)
                tail = changes[i][-round(s.window_s / dt_map_s):]
                trials.append({
                    "accuracy": sc.accuracy, "completeness": sc.completeness, "error_m": sc.error_m,
                    "mapping_time_s": mt, "converged": conv,
                    "mapping_time_tol_s": mt_tol, "converged_tol": conv_tol,
                    "changes_last_window": int(tail.sum()),
                    "tp": sc.tp, "fp": sc.fp, "fn": sc.fn,
                    "registration": sc.registration._asdict(),
                    "matcher": sm_stats[i] if sm_stats else None})
                if i < keep_maps:
                    maps[(sname, mode, i)] = prob.astype(np.float32)
            results[f"{sname}|{mode}"] = {
                "stream": sname, "pose_mode": mode, "trials": trials, "pose_error": pose_error(poses, rec.pose),
                "wall_s": {"poses": t_sm, "grid": t_map, "score": time.time() - t0 - t_sm - t_map}}
            bar.update(1, f"{sname}|{mode} done")
    bar.close()
    return {"results": results, "maps": maps, "gt": gt, "odom_error": pose_error(odom, rec.pose)}


def decoder_error(rec: record.Recording) -> dict:
    """How good each corrected stream is as a scan: mean |corrected - clean| (m) over the rays
    with a clean return within the mapping range (``scan_corrector.RANGE_M``) that it maps
    (every ray for a decoder; the rays a scan corrector keeps), a scan corrector's over every
    such ray too (``<name> (every ray)``: what the matcher reads), and the raw stream's over its
    valid ones (for scale)."""
    ret = rec.clean_m < scan_corrector.RANGE_M
    out = {"raw_valid": float(np.abs(rec.noisy_m - rec.clean_m)[rec.valid & ret].mean())}
    for name, d in rec.corrected_m.items():
        m = mapped_stream(rec, name)
        out[f"corrected:{name}"] = float(np.abs(m - rec.clean_m)[(m >= 0.0) & ret].mean())
        if name in rec.corrected_kept:
            out[f"corrected:{name} (every ray)"] = float(np.abs(d - rec.clean_m)[ret].mean())
    return out


def scan_coverage(rec: record.Recording) -> dict:
    """The share of rays each stream maps (raw: its valid rays; a corrected stream: its non-null
    ones, a scan corrector's kept ones)."""
    return {"raw": float(rec.valid.mean()),
            **{f"corrected:{n}": float((mapped_stream(rec, n) >= 0.0).mean()) for n in rec.corrected_m}}


MAPPING_METRICS = ("accuracy", "completeness", "error_m", "mapping_time_s", "mapping_time_tol_s", "changes_last_window")


def summarize(trials: list[dict]) -> dict:
    """``stats.summarize`` of the mapping metrics (mapping time over all trials, censored ones
    at the episode length) plus the converged fractions."""
    out = stats.summarize(trials, MAPPING_METRICS)
    out["converged"] = float(np.mean([t["converged"] for t in trials]))
    if "converged_tol" in trials[0]:
        out["converged_tol"] = float(np.mean([t["converged_tol"] for t in trials]))
    return out


def map_command(run_dir: str | Path | None, world: str, trials: int, out: str | Path,
                pose_modes: tuple[str, ...] = POSE_MODES, corrector: str | Path | None = None) -> dict:
    """``qsne map``: scripted routes in ``world`` with the run's network (if any) running along;
    maps and scores of every stream x pose mode (with ``corrector``, the scan corrector's
    stream too); writes ``<out>/map_<world>.json`` and ``<out>/map_<world>.npz`` (final
    probability maps of trial 0, ground truth, path)."""
    s = MappingSettings(trials=trials, pose_modes=tuple(pose_modes))
    agents, info = [], None
    if run_dir:
        agent, info = agent_from_run(run_dir, "qsne")
        agents, base = [agent], agent.cfg
    else:
        base = load_config(None)
    if corrector:
        scan_corrector.load(corrector)  # a missing or wrong file fails before the recording
    rec, w, pinfo = record_world(base, world, agents, s)
    if corrector:
        rec = with_corrector(rec, corrector)
    res = map_world(rec, w, s)
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    summary = {k: {"summary": summarize(r["trials"]), "pose_error": r["pose_error"]} for k, r in res["results"].items()}
    doc = {"world": world, "trials": trials, "decoder": info, "plan": pinfo, "scan_error_m": decoder_error(rec),
           "scan_coverage": scan_coverage(rec),
           "odom_error": res["odom_error"], "settings": {"drift": asdict(s.drift), "window_s": s.window_s,
                                                       "tol_window_cells": s.tol_window_cells, "every": s.every},
               "collisions_per_trial": rec.collisions.tolist(), "summary": summary,
               "driver": "scripted exploration route (pure pursuit on the true pose)"}
    (out / f"map_{world}.json").write_text(json.dumps(stats.json_ready(doc), indent=1, default=float, allow_nan=False))
    np.savez_compressed(out / f"map_{world}.npz", gt=res["gt"], path=rec.paths[0],
                        **{f"{sn}|{m}": p for (sn, m, _), p in res["maps"].items()})
    return doc


def format_map_summary(doc: dict) -> str:
    dec = doc.get("decoder")
    lines = [f"{doc['world']}: {doc['trials']} trials, {doc['plan']['steps']} steps, driver: {doc['driver']}",
             "decoder: " + (f"{dec['checkpoint']} ({dec['env_steps']} env steps)" if dec else "none (no --run)"),
             "scan error vs clean (m): " + ", ".join(f"{k} {v:.2f}" for k, v in doc["scan_error_m"].items()),
             "rays given: " + ", ".join(f"{k} {100 * v:.0f} %" for k, v in doc["scan_coverage"].items()),
             f"collision steps per trial: {doc['collisions_per_trial']}",
             f"{'stream|poses':<28}{'F1 %':>8}{'compl %':>9}{'err m':>8}{'time s':>8}{'conv':>6}{'tol s':>8}{'conv':>6}"]
    for k, r in doc["summary"].items():
        s = r["summary"]
        tol = s.get("mapping_time_tol_s", {"mean": float("nan")})["mean"]
        lines.append(f"{k:<28}{100 * s['accuracy']['mean']:>8.1f}{100 * s['completeness']['mean']:>9.1f}"
                     f"{s['error_m']['mean']:>8.3f}{s['mapping_time_s']['mean']:>8.1f}{100 * s['converged']:>5.0f}%"
                     f"{tol:>8.1f}{100 * s.get('converged_tol', float('nan')):>5.0f}%")
    lines.append("time s: the paper's mapping time (no cell change for 15 s); tol s: fewer than "
                 f"{MappingSettings.tol_window_cells} cells change in the 15 s window; conv: share of trials that converged "
                 "(the others count at the episode length)")
    return "\n".join(lines)
