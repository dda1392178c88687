"""``qsne baseline {amcl,slam,oracle}``: the classical stack on the paired trials of ``qsne
eval`` (same layouts, start/goal and degradation stream: ``env.episodes.trial_states``), through
the one episode runner. The stacks are host objects (AMCL is C++); the jitted runner reaches
them through an ordered ``io_callback`` once per control step with the whole batch.

Rows: ``evaluate.trials.trial_metrics``'s (the paper's metrics, the trial's script) plus the
localisation error (mean and max, m and rad, over the trial's steps; at its last step, m), the
largest jump of the estimate (m: how much farther it moved in one step than the robot), the stack's host time per
control step (median and p95, ms), how the stack ended (``final_mode``: arrived, aborted,
unreachable, or still navigating when the episode ended), its recoveries, AMCL updates, and SLAM
keyframes and loop closures.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax.experimental import io_callback

from qsne_jax import obs_layout
from qsne_jax.baselines.nav_stack import MODES, NavStack, StackMap, check_source, pose_error
from qsne_jax.config import Config
from qsne_jax.env.episodes import Controller
from qsne_jax.env.nav import NavEnv
from qsne_jax.evaluate.run import write_trial
from qsne_jax.evaluate.stats import summarize
from qsne_jax.evaluate.trials import TRIAL_KEY_BASE, Episodes, evaluate, trial_metrics
from qsne_jax.logs.mcap_scene import EpisodeLogWriter, EpisodeStack
from qsne_jax.logs.progress import Progress
from qsne_jax.sim import lidar


class StackHost:
    """The N envs' stacks, created at each env's first step (start pose, goal and layout from
    its state; odometry seed ``key_base + i``, so trial i's drift is fixed too)."""

    def __init__(self, cfg: Config, env: NavEnv, key_base: int, log_costmaps: bool = False):
        self.cfg, self.key_base, self.log_costmaps = cfg, key_base, log_costmaps
        self.maps = [StackMap.of(w, cfg.baseline.map_cell_m) for w in env.worlds]
        self.angles = np.asarray(lidar.ray_angles_rad(), np.float64)
        self.stacks: dict[int, NavStack] = {}
        self.progress: Progress | None = None  # advanced once per control step of the batch

    def __call__(self, obs, pose, goal, layout, first, done, env_estimate):
        n = len(obs)
        cmd, est = np.zeros((n, 2), np.float32), np.zeros((n, 3), np.float32)
        loop_s, mode = np.zeros(n, np.float32), np.zeros(n, np.int32)
        obs, pose = np.asarray(obs, np.float64), np.asarray(pose, np.float64)
        env_estimate = np.asarray(env_estimate, np.float64)
        if self.progress is not None:
            self.progress.update(1, f"{int(np.sum(np.asarray(done)))}/{n} trials ended")
        for i in range(n):
            if first[i]:
                self.stacks[i] = NavStack(self.cfg, self.maps[int(layout[i])], pose[i], np.asarray(goal[i], np.float64),
                                          self.angles, self.key_base + i, log_costmaps=self.log_costmaps)
            if done[i]:  # the runner froze this env: its episode is over
                continue
            c, info = self.stacks[i].step(obs[i, obs_layout.SCAN], obs[i, obs_layout.VEL], pose[i], env_estimate[i])
            cmd[i], est[i], loop_s[i], mode[i] = c, info.estimate, info.loop_s, MODES.index(info.mode)
        return cmd, est, loop_s, mode


def stack_controller(cfg: Config, env: NavEnv, key_base: int, log_costmaps: bool = False) -> tuple[Controller, StackHost]:
    """The stack as an ``env.episodes`` controller; aux: estimate (N, 3), loop_s (N,), mode (N,).
    Checks the localisation source before anything runs (an error inside the callback would
    reach the caller wrapped in JAX's runtime error)."""
    check_source(cfg)
    host = StackHost(cfg, env, key_base, log_costmaps)

    def act(params, carry, state, first, key):
        n = state.obs.shape[0]
        shapes = (jax.ShapeDtypeStruct((n, 2), jnp.float32), jax.ShapeDtypeStruct((n, 3), jnp.float32),
                  jax.ShapeDtypeStruct((n,), jnp.float32), jax.ShapeDtypeStruct((n,), jnp.int32))
        cmd, est, loop_s, mode = io_callback(host, shapes, state.obs, state.info["pose"], state.info["goal"],
                                             state.pipeline_state.layout, first, state.done > 0,
                                             state.info.get("pose_estimate", state.info["pose"]), ordered=True)
        return carry, cmd, dict(estimate=est, loop_s=loop_s, mode=mode)

    return Controller(lambda n: (), act), host


class BaselineRun(NamedTuple):
    ep: Episodes  # the runner's records (scans kept with ``record``; no decoder, no semantic)
    estimate: np.ndarray  # (T, N, 3) the stacks' pose estimates
    rows: list[dict]  # one per trial (module docstring)
    host: StackHost  # the stacks (their plans and costmap snapshots, for the logs)
    env: NavEnv  # the env the trials ran in (its worlds, for the logs)


def run_baseline(cfg: Config, trials: int, key_base: int = TRIAL_KEY_BASE, record: bool = False) -> BaselineRun:
    """The stack on ``trials`` fixed trials of ``cfg``'s world (trial i from ``key_base + i``)."""
    env = NavEnv(cfg)
    controller, host = stack_controller(cfg, env, key_base, log_costmaps=record)

    host.progress = Progress(cfg.env.horizon, desc=f"baseline {cfg.baseline.localisation} {cfg.world.name}: "
                                                  f"{trials} trials, control steps")
    ep = evaluate(env, controller, trials, key_base, record_scans=record)
    host.progress.close()
    est, pose = ep.pose_estimate, ep.pose
    rows = []
    for row in trial_metrics(ep, cfg.sim.ctrl_dt_s):
        i, n = row["trial"], max(row["steps"], 1)
        err = np.array([pose_error(est[t, i], pose[t, i]) for t in range(n)])
        # a jump: the estimate's step moved this much more than the robot did (AMCL resampling
        # onto another hypothesis)
        d_est = np.diff(est[:n, i, :2], axis=0)
        d_true = np.diff(pose[:n, i, :2], axis=0)
        jump = float(np.hypot(*(d_est - d_true).T).max()) if n > 1 else 0.0
        stack = host.stacks[i]
        loop_ms = 1e3 * ep.extra["loop_s"][:n, i]
        rows.append(dict(row, world=cfg.world.name, condition=cfg.degrade.condition,
                         localisation=cfg.baseline.localisation,
                         loc_error_mean_rad=float(err[:, 1].mean()), loc_error_max_rad=float(err[:, 1].max()),
                         loc_jump_max_m=jump,
                         loop_ms_median=float(np.median(loop_ms)), loop_ms_p95=float(np.percentile(loop_ms, 95)),
                         final_mode=MODES[int(ep.extra["mode"][n - 1, i])], unreachable=stack.mode == "unreachable",
                         recoveries=stack.failures, amcl_updates=getattr(stack.localiser, "updates", 0),
                         slam_keyframes=getattr(stack.localiser, "keyframes", 0),
                         slam_loops=getattr(stack.localiser, "loops", 0)))
    return BaselineRun(ep, est, rows, host, env)


def baseline_summary(rows: list[dict]) -> dict:
    """``evaluate.stats.summarize`` of the paper's metrics plus the stack's own."""
    extra = ("loc_error_mean_m", "loc_error_mean_rad", "loop_ms_median", "loop_ms_p95", "recoveries")
    out = summarize(rows)
    out.update(summarize(rows, extra))
    out["final_modes"] = {m: sum(r["final_mode"] == m for r in rows) for m in MODES}
    return out


def write_result(path: Path, cfg: Config, rows: list[dict]) -> dict:
    result = dict(world=cfg.world.name, condition=cfg.degrade.condition, localisation=cfg.baseline.localisation,
                  amcl=cfg.baseline.amcl, trials=len(rows), summary=baseline_summary(rows), rows=rows)
    path.write_text(json.dumps(result, indent=2))
    return result


def baseline_command(cfg: Config, trials: int, out: str | Path, record_trials: int = 3) -> dict:
    """``qsne baseline``: ``run_baseline`` on ``trials`` evaluation trials; writes
    ``baseline_<source>_<world>_<condition>.json`` (every row and the summary) and ``.mcap`` (the
    first ``record_trials`` trials: scans, pose, plan, estimate, local costmap, the world)."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    stem = f"baseline_{cfg.baseline.localisation}_{cfg.world.name}_{cfg.degrade.condition}"
    ep, estimate, rows, host, env = run_baseline(cfg, trials, record=record_trials > 0)
    if record_trials > 0:
        with EpisodeLogWriter(out / f"{stem}.mcap") as log:
            for j in range(min(record_trials, trials)):
                n = int(ep.steps[j])
                st = host.stacks[j]
                write_trial(log, cfg, env, ep, j, dict(trial=j, world=cfg.world.name, source=cfg.baseline.localisation,
                                                      final_mode=rows[j]["final_mode"]),
                            stack=EpisodeStack(estimate=estimate[:n, j],
                                               plans={t: p for t, p in st.paths.items() if t < n},
                                               costmaps={t: c for t, c in st.costmaps.items() if t < n}))
    return write_result(out / f"{stem}.json", cfg, rows)


def format_baseline(result: dict) -> str:
    s = result["summary"]

    def pm(k, scale=1.0, spec=".2f"):
        m = s[k]
        return f"{format(m['mean'] * scale, spec)} +- {format(m['std'] * scale, spec)}"

    modes = ", ".join(f"{k} {v}" for k, v in s["final_modes"].items() if v)
    source = f"amcl ({result['amcl']} settings)" if result["localisation"] == "amcl" else result["localisation"]
    return "\n".join([
        f"{source} on {result['world']}, {result['condition']}: {result['trials']} trials",
        f"  success rate       {pm('success', 100, '.0f')} %",
        f"  path length        {pm('path_length_m')} m (successful trials)",
        f"  collisions/trial   {pm('collisions')}",
        f"  localisation error {pm('loc_error_mean_m')} m, {pm('loc_error_mean_rad')} rad (mean over steps)",
        f"  control loop       median {pm('loop_ms_median')} ms, p95 {pm('loop_ms_p95')} ms",
        f"  how the stacks ended: {modes}",
    ])
