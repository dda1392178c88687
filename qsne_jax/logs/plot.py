"""Training curves from an MCAP log, in the layout of the paper's Figure 5: average episodic
return, success rate and steps to goal against environment steps, raw and smoothed; below them
the episodes that ended in each update and the curriculum's start-goal cap. An update in which
no episode ended has no return, success or steps to goal: the lines break there rather than
carry a value across it."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from qsne_jax.logs.mcap_read import LogError, run_train_metrics

# (panel title, candidate metric keys in order of preference, y scale factor, y label)
PANELS = (
    ("Average episodic return", ("episodic_return",), 1.0, "return"),
    ("Success rate", ("success_rate",), 100.0, "success (%)"),
    ("Steps to goal", ("steps_to_goal", "episode_length"), 1.0, "steps"),
)
X_KEYS = ("step", "update")  # names of logs/metrics.py


def ema(y: np.ndarray, weight: float) -> np.ndarray:
    """Exponential moving average, unbiased from the start (as TensorBoard's); NaN entries (no
    episode ended in that update) stay NaN and do not enter the average."""
    out = np.full_like(y, np.nan, dtype=np.float64)
    acc, norm = 0.0, 0.0
    for i, v in enumerate(y):
        if np.isfinite(v):
            acc = weight * acc + (1 - weight) * v
            norm = weight * norm + (1 - weight)
            out[i] = acc / norm
    return out


def default_out(mcap_path: str | os.PathLike) -> Path:
    """``curves.png`` in the run folder: ``mcap_path`` itself when it is one, else its folder."""
    p = Path(mcap_path)
    return (p if p.is_dir() else p.parent) / "curves.png"


def plot_training_curves(
    mcap_path: str | os.PathLike, out_path: str | os.PathLike | None = None, *, smoothing: float | None = None
) -> Path:
    """Write a PNG of the /train/*metrics curves of ``mcap_path`` (a train.mcap or a run folder)
    to ``out_path`` (default ``default_out``); one line per metrics topic (e.g. one per seed).
    ``smoothing`` is the EMA weight (default: ~1/20 of the run). Raises LogError if the file has
    no training metrics (an evaluation log, say)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    runs = run_train_metrics(mcap_path)
    if not runs:
        raise LogError(f"{mcap_path}: no training metrics (/train/seed<k>/metrics) to plot; an evaluation log "
                       "is read with qsne inspect")
    fig, axes = plt.subplots(4, 1, figsize=(7.5, 10.0), sharex=True)
    colors = ("tab:blue", "tab:red", "tab:green")
    x_label = "update"
    for p, (ax, (title, keys, scale, ylabel)) in enumerate(zip(axes[:3], PANELS)):
        drew = False
        for j, (topic, cols) in enumerate(sorted(runs.items())):
            xk = next((k for k in X_KEYS if k in cols), None)
            n = len(next(iter(cols.values())))
            x = cols[xk] if xk else np.arange(n, dtype=np.float64)
            x_label = "environment steps" if xk == "step" else "update"
            yk = next((k for k in keys if k in cols), None)
            if yk is None:
                continue
            y = cols[yk] * scale
            w = smoothing if smoothing is not None else max(0.0, 1.0 - 20.0 / max(n, 1))
            c = colors[p] if len(runs) == 1 else f"C{j}"
            label = topic if len(runs) > 1 else yk
            ax.plot(x, y, color=c, alpha=0.25, lw=1)
            ax.plot(x, ema(y, w), color=c, lw=2, label=f"{label} (smoothed)")
            drew = True
        ax.set_title(title)
        ax.set_ylabel(ylabel)
        ax.grid(alpha=0.3)
        if drew:
            ax.legend(loc="best", fontsize=8)
        else:
            ax.text(0.5, 0.5, f"not logged ({' / '.join(keys)})", transform=ax.transAxes, ha="center")
    ax, cap_ax = axes[3], axes[3].twinx()
    for j, (topic, cols) in enumerate(sorted(runs.items())):
        xk = next((k for k in X_KEYS if k in cols), None)
        x = cols[xk] if xk else np.arange(len(next(iter(cols.values()))), dtype=np.float64)
        c = f"C{j}"
        if "episodes" in cols:
            ax.plot(x, cols["episodes"], color=c, lw=1, label=f"{topic if len(runs) > 1 else 'episodes'} ended")
        if "curriculum_goal_max_m" in cols:
            cap_ax.plot(x, cols["curriculum_goal_max_m"], color=c, ls="--", lw=1.5)
    ax.set_title("Episodes per update (solid) and the curriculum's start-goal cap (dashed)")
    ax.set_ylabel("episodes ended")
    cap_ax.set_ylabel("goal cap (m)")
    ax.grid(alpha=0.3)
    axes[-1].set_xlabel(x_label)
    fig.suptitle(f"Training progress: {Path(mcap_path).name}")
    fig.tight_layout()
    out = Path(out_path) if out_path is not None else default_out(mcap_path)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return out


def seed_mean(rows: list[np.ndarray]) -> np.ndarray:
    """Mean over seeds of equal-length rows, ignoring NaN (an update that ended no episode);
    NaN where no seed has a value (np.nanmean warns there)."""
    a = np.stack(rows)
    n = np.sum(~np.isnan(a), axis=0)
    return np.where(n > 0, np.nansum(a, axis=0) / np.maximum(n, 1), np.nan)


def plot_protocol_curves(out: dict, path: Path) -> None:
    """The protocol's figure (experiments/learn_office.py ``out``): success, collision, time-out
    and shield rates of the training episodes against env steps and wall seconds, the mean over
    seeds per variant, the floors (random, scripted) as dashed lines."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(4, 2, figsize=(11, 12), sharey="row")
    for row, (key, label) in enumerate([("success_rate", "success"), ("collision_rate", "collision"),
                                        ("timeout", "timeout"), ("shield_rate", "shield-replaced")]):
        for col, xkey in enumerate(("step", "wall_s")):
            ax = axes[row, col]
            for name, v in out["variants"].items():
                xs, ys = [], []
                for c in v.get("curves", {}).values():
                    x = np.array([np.nan if a is None else a for a in c[xkey]], float)
                    s = np.array([np.nan if a is None else a for a in c["success_rate"]], float)
                    k = np.array([np.nan if a is None else a for a in c["collision_rate"]], float)
                    if key == "shield_rate":  # the shield driving, else the share it would replace
                        k2 = "shield_rate" if any(a for a in c.get("shield_rate", []) if a) else "teacher_rate"
                        y = np.array([np.nan if a is None else a for a in c.get(k2, [None] * len(x))], float)
                    else:
                        y = s if key == "success_rate" else k if key == "collision_rate" else 1 - s - k
                    xs.append(x)
                    ys.append(y)
                if not xs or np.all(np.isnan(xs[0])):
                    continue
                n = min(len(x) for x in xs)
                x, y = seed_mean([x[:n] for x in xs]), seed_mean([y[:n] for y in ys])
                ax.plot(x, y, label=f"{name} ({len(xs)} seeds)")
            for fname, f in out.get("floors", {}).items():
                if label in f:
                    ax.axhline(f[label], ls="--", lw=1, color="grey" if fname == "random" else "black", label=fname)
            ax.set_xlabel("env steps per seed" if xkey == "step" else "wall seconds (all seeds together)")
            if xkey == "step":  # plain labels of 6-7 digits ran into each other
                ax.ticklabel_format(axis="x", style="sci", scilimits=(0, 0))
            ax.set_ylabel("shield-replaced (driving)\nor would-replace (teacher)" if key == "shield_rate"
                          else f"{label} rate (training episodes)")
            ax.set_ylim(-0.02, 1.02)
            ax.grid(alpha=0.3)
    axes[0, 0].legend(fontsize=7)
    fig.suptitle("office, standard degradation: training-episode rates (lines); random and scripted "
                 "controllers on the evaluation trials (dashed)", fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
