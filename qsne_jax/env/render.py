"""``qsne render-world``: the map, a sampled start/goal, the robot and one clean vs degraded scan."""

from __future__ import annotations

from pathlib import Path

import jax
import numpy as np

from qsne_jax import obs_layout
from qsne_jax.config import Config, replace
from qsne_jax.env.nav import NavEnv, mover_poses
from qsne_jax.sim.lidar import ray_angles_rad
from qsne_jax.sim.model import HUSKY_LENGTH_M, HUSKY_WIDTH_M


def _scan_points(pose: np.ndarray, ranges_m: np.ndarray, keep: np.ndarray) -> np.ndarray:
    ang = pose[2] + np.asarray(ray_angles_rad(len(ranges_m)))
    pts = pose[:2] + ranges_m[:, None] * np.stack([np.cos(ang), np.sin(ang)], 1)
    return pts[keep]


def render_world(name: str, cfg: Config, out: str | Path, seed: int = 0) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.patches import Circle, Polygon

    cfg = replace(cfg, world={"name": name, "num_layouts": 1})
    env = NavEnv(cfg)
    world = env.worlds[0]
    state = jax.jit(env.reset)(jax.random.PRNGKey(seed))
    pose = np.asarray(state.info["pose"])
    goal = np.asarray(state.info["goal"])
    clean = np.asarray(state.info["clean_scan"])
    valid = np.asarray(state.info["valid"])
    noisy = np.asarray(obs_layout.scan(state.obs))
    r_max = cfg.lidar.range_max_m

    fig, axes = plt.subplots(1, 2, figsize=(15, 7), gridspec_kw={"width_ratios": [1.25, 1]})
    w_m, h_m = world.size_m
    for ax in axes:
        ax.imshow(world.occupancy, origin="lower", extent=(0, w_m, 0, h_m), cmap="Greys", vmin=0, vmax=1.6)
        if len(world.movers):
            for (x, y, _), kind, size in zip(
                np.asarray(mover_poses(env.arrays, 0, 0.0)), world.movers.kind, world.movers.size_m
            ):
                r = size[0] if kind == 0 else float(np.hypot(*size))
                ax.add_patch(Circle((x, y), r, color="tab:orange", alpha=0.6))
        c, s = np.cos(pose[2]), np.sin(pose[2])
        corners = np.array([[1, 1], [1, -1], [-1, -1], [-1, 1]]) * [HUSKY_LENGTH_M / 2, HUSKY_WIDTH_M / 2]
        ax.add_patch(Polygon(pose[:2] + corners @ np.array([[c, s], [-s, c]]), color="gold", ec="k", zorder=5))
        ax.arrow(pose[0], pose[1], 0.8 * c, 0.8 * s, width=0.05, color="k", zorder=6)
        ax.plot(*goal, marker="*", ms=18, color="tab:green", mec="k", zorder=6, ls="none", label="goal")
        hit = clean < r_max
        ax.scatter(*_scan_points(pose, clean, hit).T, s=3, c="tab:blue", label="clean scan", zorder=4)
        ax.scatter(*_scan_points(pose, noisy, valid & (noisy < r_max)).T, s=3, c="tab:red",
                   label=f"degraded ({cfg.degrade.condition}, {valid.mean():.0%} rays valid)", zorder=4)
        ax.set_aspect("equal")
        ax.set_xlabel("x (m)")
        ax.set_ylabel("y (m)")
    axes[0].set_xlim(0, w_m)
    axes[0].set_ylim(0, h_m)
    axes[0].set_title(f"{name} (seed {world.seed}, {w_m:.0f} x {h_m:.0f} m)")
    zoom = 8.0
    axes[1].set_xlim(pose[0] - zoom, pose[0] + zoom)
    axes[1].set_ylim(pose[1] - zoom, pose[1] + zoom)
    axes[1].set_title("robot, start pose and one scan (zoom)")
    axes[1].legend(loc="upper right", fontsize=8)
    fig.tight_layout()
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return out
