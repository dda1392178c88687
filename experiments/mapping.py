"""Paper Tables 5 and 7 and Figure 14 (mapping from corrected scans), end to end.

For each world: plan ``--trials`` scripted exploration routes (``qsne_jax/mapping/route.py``),
drive them through NavEnv with the agents' networks running along on the degraded scans
(``mapping/record.py``: the script drives, never the policy), then map the raw, corrected and
clean streams with true poses and with Karto-scan-matched drifting odometry, and score every
map (``mapping/metrics.py``, paper 3.2).

Table 5: raw vs corrected (``--qsne`` checkpoint) vs clean, every world. Table 7: lab, one
corrected stream per ablation checkpoint given (``--variant name=run_dir``); variants without a
checkpoint are listed as missing.

    python experiments/mapping.py                 # the issue's size: 4 worlds x 10 trials
    python experiments/mapping.py --trials 2 --worlds lab --tag smoke

Writes experiments/results/mapping[_tag].json, .md and mapping[_tag]_<world>.png.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from qsne_jax.cli import enable_compilation_cache

VARIANTS_T7 = ("ppo_lstm", "pqc", "llm", "qsne")


def _pm(s, key, scale=1.0, spec=".2f"):
    m = s[key]
    return f"{format(m['mean'] * scale, spec)} ± {format(m['std'] * scale, spec)}"


def figure(world_name, out, res, gt, path, streams, mode, trial=0):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    maps = res["maps"]
    n = 1 + len(streams)
    fig, axes = plt.subplots(1, n, figsize=(3.2 * n, 3.6))
    h, w = gt.shape
    ext = (0, w * 0.1, 0, h * 0.1)
    axes[0].imshow(np.where(gt, 0.0, 1.0), cmap="gray", origin="lower", extent=ext, vmin=0, vmax=1)
    axes[0].set_title("ground truth (surface)", fontsize=9)
    for sp in axes[0].spines.values():
        sp.set_color("tab:blue")
        sp.set_linewidth(3)
    axes[0].plot(path[:, 0], path[:, 1], color="tab:green", lw=0.8)
    for ax, s in zip(axes[1:], streams):
        prob = maps[(s, mode, trial)]
        ax.imshow(1.0 - prob, cmap="gray", origin="lower", extent=ext, vmin=0, vmax=1)
        t = res["results"][f"{s}|{mode}"]["trials"][trial]
        ax.set_title(s.replace("corrected:", "corrected "), fontsize=9)
        ax.text(0.02, 0.98, f"F1 {100 * t['accuracy']:.0f}%  Cmp {100 * t['completeness']:.0f}%\n"
                f"Err {t['error_m']:.2f} m  T {t['mapping_time_s']:.0f} s{'' if t['converged'] else '*'}",
                transform=ax.transAxes, va="top", fontsize=7, color="tab:red",
                bbox={"facecolor": "white", "alpha": 0.7, "lw": 0})
    for ax in axes:
        ax.plot([0.5, 5.5], [0.5, 0.5], color="k", lw=2)  # 5 m scale bar
        ax.set_xticks([])
        ax.set_yticks([])
    fig.suptitle(f"{world_name}, trial {trial}, poses: {mode}  (* not converged; bar 5 m)", fontsize=10)
    fig.tight_layout()
    fig.savefig(out, dpi=110)
    plt.close(fig)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--worlds", nargs="+", default=["indoor", "outdoor", "parking", "lab"])
    ap.add_argument("--trials", type=int, default=10)
    ap.add_argument("--qsne", default="runs/learning_check_3e5/qsne", help="checkpoint of the Table 5 decoder")
    ap.add_argument("--variant", action="append", default=None, metavar="NAME=RUN_DIR",
                    help="Table 7 checkpoints (lab); default ppo_lstm and qsne of runs/learning_check")
    ap.add_argument("--pose-modes", nargs="+", default=["gt", "scanmatch"])
    ap.add_argument("--tag", default="")
    ap.add_argument("--out", default=str(ROOT / "experiments" / "results"))
    args = ap.parse_args()
    enable_compilation_cache()
    import jax

    from qsne_jax.mapping import run as mrun

    variants = args.variant or ["ppo_lstm=runs/learning_check/ppo_lstm", "qsne=runs/learning_check/qsne"]
    variants = dict(v.split("=", 1) for v in variants)
    out_dir = Path(args.out)
    out_dir.mkdir(parents=True, exist_ok=True)
    stem = "mapping" + (f"_{args.tag}" if args.tag else "")
    s = mrun.MappingSettings(trials=args.trials, pose_modes=tuple(args.pose_modes))
    t_start = time.time()
    main_agent, main_info = mrun.agent_from_run(ROOT / args.qsne, "qsne")
    t7_agents, t7_info = [], {}
    for name, rd in variants.items():
        a, info = mrun.agent_from_run(ROOT / rd, f"t7_{name}")
        t7_agents.append(a)
        t7_info[name] = info
    result = {
        "machine": {"cpu": platform.machine(), "cores": os.cpu_count(), "jax": jax.__version__,
                     "load_avg_start": os.getloadavg()},
        "settings": {"trials": args.trials, "every": s.every, "v_cruise_mps": s.v_cruise_mps, "idle_s": s.idle_s,
                      "drift": s.drift.__dict__, "matcher": s.matcher.__dict__, "sensor": s.model.__dict__,
                      "pose_modes": list(s.pose_modes), "window_s": s.window_s,
                      "env_keys": "PRNGKey(10000 + trial)", "odom_seeds": "20000 + trial",
                      "route_starts": "route.route_starts(seed 0)", "world_seed": 0},
        "driver": "scripted exploration route, pure pursuit on the true pose (the policy does not drive)",
        "decoder_table5": main_info, "decoders_table7": t7_info, "worlds": {},
    }
    for world in args.worlds:
        t0 = time.time()
        agents = [main_agent] + (t7_agents if world == "lab" else [])
        rec, w, pinfo = mrun.record_world(main_agent.cfg, world, agents, s)
        res = mrun.map_world(rec, w, s)
        entry = {"plan": pinfo, "collisions_per_trial": rec.collision.sum(1).tolist(),
                     "route_done_step": [int(np.argmax(d)) if d.any() else -1 for d in rec.route_done],
                     "scan_error_m": mrun.decoder_error(rec), "odom_error": res["odom_error"], "rows": {}}
        for key, r in res["results"].items():
            entry["rows"][key] = {"summary": mrun.summarize(r["trials"]), "pose_error": r["pose_error"],
                                      "wall_s": r["wall_s"], "trials": r["trials"]}
        entry["wall_s"] = time.time() - t0
        result["worlds"][world] = entry
        streams = ["raw", "corrected:qsne", "clean"] + ([f"corrected:t7_{n}" for n in variants] if world == "lab" else [])
        for mode in s.pose_modes:
            figure(world, out_dir / f"{stem}_{world}_{mode}.png", res, res["gt"], rec.paths[0], streams, mode)
        print(f"{world}: {entry['wall_s']:.0f} s", flush=True)
        (out_dir / f"{stem}.json").write_text(json.dumps(result, indent=1, default=float))
    result["machine"]["load_avg_end"] = os.getloadavg()
    result["wall_s"] = time.time() - t_start
    (out_dir / f"{stem}.json").write_text(json.dumps(result, indent=1, default=float))
    (out_dir / f"{stem}.md").write_text(markdown(result, variants))
    print(markdown(result, variants))
    return 0


def markdown(result, variants) -> str:
    lines = [f"# Mapping from corrected scans ({result['settings']['trials']} trials per world)", "",
             (f"Driver: {result['driver']}. Table 5 decoder: {result['decoder_table5']['run']} "
             f"(update {result['decoder_table5']['update']}, {result['decoder_table5']['env_steps']} env steps, "
             f"trained on {result['decoder_table5']['train_world']}). Machine: {result['machine']}. "
             f"Wall {result.get('wall_s', float('nan')):.0f} s."), ""]
    for mode in result["settings"]["pose_modes"]:
        lines += [f"## Table 5 layout, poses: {mode}", "",
                  "| world | stream | map error (m) | mapping time (s) | converged | completeness (%) | accuracy F1 (%) | pose error (m) |",
                  "|---|---|---|---|---|---|---|---|"]
        for world, e in result["worlds"].items():
            for st in ("raw", "corrected:qsne", "clean"):
                r = e["rows"].get(f"{st}|{mode}")
                if r is None:
                    continue
                s = r["summary"]
                lines.append(f"| {world} | {st.replace(':qsne', '')} | {_pm(s, 'error_m')} | {_pm(s, 'mapping_time_s', 1, '.0f')} | "
                             f"{100 * s['converged']:.0f}% | {_pm(s, 'completeness', 100, '.0f')} | {_pm(s, 'accuracy', 100, '.0f')} | "
                             f"{r['pose_error']['trans_m']:.2f} |")
        lines.append("")
    lines += ["Scan error (mean |scan - clean| in m; raw over its valid rays):", ""]
    for world, e in result["worlds"].items():
        lines.append(f"- {world}: " + ", ".join(f"{k} {v:.2f}" for k, v in e["scan_error_m"].items())
                     + f"; collisions per trial {e['collisions_per_trial']}; route lengths (m) "
                     + ", ".join(f"{x:.0f}" for x in e["plan"]["route_length_m"]))
    lines.append("")
    if "lab" in result["worlds"]:
        e = result["worlds"]["lab"]
        for mode in result["settings"]["pose_modes"]:
            lines += [f"## Table 7 layout (lab, poses: {mode})", "",
                      "| variant | checkpoint | accuracy (%) | Δ acc (pp) | mapping time (s) | Δ time (s) | completeness (%) | Δ comp (pp) |",
                      "|---|---|---|---|---|---|---|---|"]
            base = e["rows"].get(f"corrected:t7_ppo_lstm|{mode}")
            for v in VARIANTS_T7:
                r = e["rows"].get(f"corrected:t7_{v}|{mode}")
                if r is None:
                    lines.append(f"| {v} | missing (no trained checkpoint) | | | | | | |")
                    continue
                s = r["summary"]
                info = result["decoders_table7"][v]
                if base is not None:
                    b = base["summary"]
                    da = f"{100 * (s['accuracy']['mean'] - b['accuracy']['mean']):+.1f}"
                    dt = f"{s['mapping_time_s']['mean'] - b['mapping_time_s']['mean']:+.1f}"
                    dc = f"{100 * (s['completeness']['mean'] - b['completeness']['mean']):+.1f}"
                else:
                    da = dt = dc = ""
                lines.append(f"| {v} | {info['run']} ({info['env_steps']} steps) | {_pm(s, 'accuracy', 100, '.0f')} | {da} | "
                             f"{_pm(s, 'mapping_time_s', 1, '.0f')} | {dt} | {_pm(s, 'completeness', 100, '.0f')} | {dc} |")
            lines.append("")
    return "\n".join(lines) + "\n"


if __name__ == "__main__":
    sys.exit(main())
