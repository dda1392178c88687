"""Paper Tables 5 and 7 and Figure 14 (mapping from corrected scans), end to end.

For each world: plan ``--trials`` scripted exploration routes (``qsne_jax/mapping/route.py``),
drive them through NavEnv with the agents' networks running along on the degraded scans
(``mapping/record.py``: the script drives, never the policy), then map the raw, fused and
agreeing (no learning), corrected (the decoders' and the scan corrector's) and clean streams
with true poses (gt), with drifting odometry alone (odom), with Karto-scan-matched drifting
odometry (scanmatch) and with its pose graph (posegraph), and score every map
(``mapping/metrics.py``, paper 3.2). Mapping time is given by the paper's literal rule and with
a stated tolerance (``mapping/pipeline.py``).

Table 5: raw vs corrected (the scan corrector ``--corrector``, and the ``--qsne`` checkpoint's
decoder) vs clean, every world. Table 7 / Figure 13: lab, one decoder stream per ablation run
(``--variant name=run_dir``) and per trained seed (``--t7-seeds``); variants without a checkpoint
are listed as missing. The Table 5 run's seed 0 reuses its stream. Per variant: the mean over
seeds of each seed's mean over the routes with a Student t interval over seeds (the metrics are
continuous); each variant against PPO-LSTM by the seed-cluster bootstrap (seeds drawn, routes
nested, paired by seed index and route), Holm-adjusted within the table; the synergy of the
paper's Table 7; and a verdict on each of the paper's claims.

    python experiments/mapping.py --pose-modes gt scanmatch     # 4 worlds x 20 trials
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

from qsne_jax.compile_cache import enable_compilation_cache
from qsne_jax.config import ConfigError, parse_seeds
from qsne_jax.mapping.pipeline import POSE_MODES

VARIANTS_T7 = ("ppo_lstm", "pqc", "llm", "qsne")
CORRECTOR = ROOT / "qsne_jax" / "data" / "scan_corrector.npz"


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
                f"Err {t['error_m']:.2f} m  T {t['mapping_time_s']:.0f} s{'' if t['converged'] else '*'}"
                f" (tol {t['mapping_time_tol_s']:.0f} s{'' if t['converged_tol'] else '*'})",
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
    ap.add_argument("--trials", type=int, default=20)
    ap.add_argument("--qsne", default="runs/learn_office_teach20/qsne",
                    help="run whose latest checkpoint (seed 0) is the Table 5 decoder; default: the protocol run of "
                         "experiments/learn_office.py --variants qsne --tag _teach20")
    ap.add_argument("--variant", action="append", default=None, metavar="NAME=RUN_DIR",
                    help="Table 7 checkpoints (lab); default the four paper variants' protocol runs of "
                         "experiments/learn_office.py")
    ap.add_argument("--t7-seeds", default="0-4", help="seed indices of each Table 7 run to map (e.g. 0-4 or 0,2)")
    ap.add_argument("--pose-modes", nargs="+", default=list(POSE_MODES), choices=POSE_MODES)
    ap.add_argument("--corrector", default=str(CORRECTOR.relative_to(ROOT)), metavar="NPZ",
                    help="the scan corrector (experiments/train_corrector.py writes it), mapped as the stream "
                         "corrected:net; 'none' leaves it out")
    ap.add_argument("--report", metavar="JSON", help="recompute Table 7 and rewrite the .md of a finished run's JSON, exit")
    ap.add_argument("--tag", default="")
    ap.add_argument("--out", default=str(ROOT / "experiments" / "results"))
    args = ap.parse_args()
    if args.report:
        return report(Path(args.report))
    try:
        t7_seeds = parse_seeds(args.t7_seeds)
    except ConfigError as e:
        raise SystemExit(f"--t7-seeds: {e}") from None
    enable_compilation_cache()
    import jax

    from qsne_jax.mapping import pipeline as mrun

    corrector = None if args.corrector == "none" else ROOT / args.corrector
    if corrector:
        from qsne_jax.agent import scan_corrector

        corrector_meta = scan_corrector.load(corrector)[1]  # a missing or wrong file fails before the recordings
    variants = args.variant or [f"{v}=runs/learn_office_teach20/{v}" for v in VARIANTS_T7]
    variants = dict(v.split("=", 1) for v in variants)
    out_dir = Path(args.out)
    out_dir.mkdir(parents=True, exist_ok=True)
    stem = "mapping" + (f"_{args.tag}" if args.tag else "")
    s = mrun.MappingSettings(trials=args.trials, pose_modes=tuple(args.pose_modes))
    t_start = time.time()
    main_agent, main_info = mrun.agent_from_run(ROOT / args.qsne, "qsne")
    main_info = _relative(main_info)
    t7_agents, t7_info, t7_stream = [], {}, {}
    for name, rd in variants.items():
        t7_info[name], t7_stream[name] = {}, {}
        if not (ROOT / rd).exists():
            continue  # listed as missing
        for i in t7_seeds:
            if i == 0 and (ROOT / rd).resolve() == (ROOT / args.qsne).resolve():
                info, stream = main_info, "corrected:qsne"  # the same network: reuse its stream
            else:
                a, info = mrun.agent_from_run(ROOT / rd, f"t7_{name}_{i}", seed_index=i)
                info = _relative(info)
                t7_agents.append(a)
                stream = f"corrected:{a.name}"
            t7_info[name][str(i)], t7_stream[name][str(i)] = info, stream
    from qsne_jax.provenance import provenance

    result = {
        "command": " ".join(["python", "experiments/mapping.py"] + sys.argv[1:]), "provenance": provenance(),
        "machine": {"cpu": platform.machine(), "cores": os.cpu_count(), "jax": jax.__version__,
                     "load_avg_start": os.getloadavg()},
        "settings": {"trials": args.trials, "every": s.every, "v_cruise_mps": s.v_cruise_mps, "idle_s": s.idle_s,
                      "drift": s.drift.__dict__, "matcher": s.matcher.__dict__, "sensor": s.model.__dict__,
                      "pose_modes": list(s.pose_modes), "window_s": s.window_s,
                      "tol_window_cells": s.tol_window_cells, "routes": {k: v.__dict__ for k, v in mrun.ROUTES.items()},
                      "env_keys": "PRNGKey(10000 + trial)", "odom_seeds": "20000 + trial",
                      "route_starts": "route.route_starts(seed 0)", "world_seed": 0},
        "driver": "scripted exploration route, pure pursuit on the true pose (the policy does not drive)",
        "decoder_table5": main_info, "decoders_table7": t7_info, "table7_streams": t7_stream,
        "scan_corrector": {"path": str(corrector.relative_to(ROOT)), "trained": corrector_meta} if corrector else None,
        "worlds": {},
    }
    for world in args.worlds:
        t0 = time.time()
        agents = [main_agent] + (t7_agents if world == "lab" else [])
        rec, w, pinfo = mrun.record_world(main_agent.cfg, world, agents, s)
        t_corr = time.time()
        if corrector:
            rec = mrun.with_corrector(rec, corrector)
        t_corr = time.time() - t_corr
        res = mrun.map_world(rec, w, s)
        entry = {"plan": pinfo, "collisions_per_trial": rec.collisions.tolist(),
                     "route_done_step": [int(np.argmax(d)) if d.any() else -1 for d in rec.route_done],
                     "scan_error_m": mrun.decoder_error(rec),
                     "scan_coverage": mrun.scan_coverage(rec), "odom_error": res["odom_error"], "rows": {}}
        for key, r in res["results"].items():
            entry["rows"][key] = {"summary": mrun.summarize(r["trials"]), "pose_error": r["pose_error"],
                                      "wall_s": r["wall_s"], "trials": r["trials"]}
        entry["wall_s"] = time.time() - t0
        if corrector:  # the corrector's cost: every scan of the recording, one trial's stream at a time
            entry["scan_corrector_cost"] = {"wall_s": t_corr, "scans": int(rec.noisy_m.shape[0] * rec.noisy_m.shape[1]),
                                            "ms_per_scan": 1e3 * t_corr / (rec.noisy_m.shape[0] * rec.noisy_m.shape[1]),
                                            "load_avg_1min": os.getloadavg()[0]}
        result["worlds"][world] = entry
        if world == "lab":
            result["table7"] = {mode: table7(entry["rows"], t7_stream, mode) for mode in s.pose_modes}
        # one seed per variant in the figure; the Table 5 stream is drawn already
        t7_only = [v[min(v)] for v in t7_stream.values() if v and v[min(v)] != "corrected:qsne"]
        streams = (["raw", "fused", "agreeing", "corrected:qsne"] + (["corrected:net"] if corrector else []) + ["clean"]
                   + (t7_only if world == "lab" else []))
        for mode in s.pose_modes:
            figure(world, out_dir / f"{stem}_{world}_{mode}.png", res, res["gt"], rec.paths[0], streams, mode)
        print(f"{world}: {entry['wall_s']:.0f} s", flush=True)
        (out_dir / f"{stem}.json").write_text(json.dumps(result, indent=1, default=float))
    result["machine"]["load_avg_end"] = os.getloadavg()
    result["wall_s"] = time.time() - t_start
    (out_dir / f"{stem}.json").write_text(json.dumps(result, indent=1, default=float))
    (out_dir / f"{stem}.md").write_text(markdown(result))
    print(markdown(result))
    return 0


# the paper's Table 7 (lab, Figure 13): accuracy (%), mapping time (s), completeness (%)
PAPER_T7 = {"ppo_lstm": (74, 88, 74), "pqc": (83, 78, 83), "llm": (80, 82, 80), "qsne": (89, 72, 89)}
T7_METRICS = (("accuracy", 100.0), ("mapping_time_tol_s", 1.0), ("completeness", 100.0))  # (metric, scale)


def _relative(info: dict) -> dict:
    """The run and checkpoint paths of an ``agent_from_run`` description from their ``runs/``
    folder on (the same in every checkout); other paths as they are."""
    def rel(v):
        parts = Path(v).parts
        return str(Path(*parts[parts.index("runs"):])) if "runs" in parts else v
    return {k: rel(v) if k in ("run", "checkpoint") else v for k, v in info.items()}


def claim_verdict(diff: float, ci: list[float], p: float, claimed: float) -> str:
    """Ours (``diff``, its 95 % interval ``ci``, adjusted ``p``) against the paper's ``claimed``
    change of the same metric."""
    outside = not ci[0] <= claimed <= ci[1]
    if p < 0.05:
        if (diff > 0) != (claimed > 0):
            return "disagrees (opposite sign)"
        return "agrees in sign, not size" if outside else "agrees"
    return "disagrees (claim outside CI)" if outside else "cannot tell at this size"


def table7(rows: dict, streams: dict, mode: str) -> dict:
    """Table 7 of one pose mode from the lab rows: per variant the mean over seeds of each seed's
    route mean (t interval over seeds); each variant minus PPO-LSTM by the seed-cluster bootstrap
    (Holm within the table); synergy (full - PQC - LLM gains, from the means); and a verdict per
    claim of the paper (agrees / disagrees: the Holm-adjusted p < 0.05 with the claimed / the
    opposite sign; a change whose 95 % interval excludes the paper's is called so; else cannot
    tell)."""
    from qsne_jax.evaluate import stats

    per = {}  # variant -> trial rows with seed and trial
    for v, by_seed in streams.items():
        trs = [dict(t, seed=int(i), trial=j) for i, stream in by_seed.items() if f"{stream}|{mode}" in rows
               for j, t in enumerate(rows[f"{stream}|{mode}"]["trials"])]
        if trs:
            per[v] = trs
    out = {"variants": {}, "vs_ppo_lstm": {}, "synergy": {}, "claims": []}
    for v, trs in per.items():
        seeds = sorted({t["seed"] for t in trs})
        out["variants"][v] = {"seeds": seeds, "routes": len(trs) // len(seeds),
                              "converged_tol": float(np.mean([t.get("converged_tol", True) for t in trs]))}
        for m, scale in T7_METRICS:
            means = [scale * np.mean([t[m] for t in trs if t["seed"] == i]) for i in seeds]
            out["variants"][v][m] = stats.describe(means)
    if "ppo_lstm" not in per:
        return out
    tests = []
    for v in (x for x in per if x != "ppo_lstm"):
        common = sorted({t["seed"] for t in per[v]} & {t["seed"] for t in per["ppo_lstm"]})
        if not common:
            continue
        for m, scale in T7_METRICS:
            r = stats.seed_bootstrap([t for t in per[v] if t["seed"] in common],
                                     [t for t in per["ppo_lstm"] if t["seed"] in common], m)
            r = dict(r, diff=scale * r["diff"], ci=[scale * c for c in r["ci"]], se=scale * r["se"], mdd=scale * r["mdd"])
            out["vs_ppo_lstm"].setdefault(v, {})[m] = r
            tests.append((v, m))
    for (v, m), p in zip(tests, stats.holm([out["vs_ppo_lstm"][v][m]["p"] for v, m in tests])):
        out["vs_ppo_lstm"][v][m]["p_holm"] = p
    if all(v in out["vs_ppo_lstm"] for v in ("pqc", "llm", "qsne")):
        g = lambda v, m: out["vs_ppo_lstm"][v][m]["diff"]  # noqa: E731
        out["synergy"] = {m: g("qsne", m) - g("pqc", m) - g("llm", m) for m, _ in T7_METRICS}
    for v in ("pqc", "llm", "qsne"):
        for k, (m, _) in enumerate(T7_METRICS):
            r = out["vs_ppo_lstm"].get(v, {}).get(m)
            if r is None:
                continue
            claimed = PAPER_T7[v][k] - PAPER_T7["ppo_lstm"][k]
            verdict = claim_verdict(r["diff"], r["ci"], r["p_holm"], claimed)
            out["claims"].append({"variant": v, "metric": m, "paper_diff": claimed, "diff": r["diff"],
                                  "ci": r["ci"], "p_holm": r["p_holm"], "mdd": r["mdd"], "verdict": verdict})
    return out


def report(path: Path) -> int:
    """Table 7 recomputed from the route scores a finished run stored, the .md rewritten; the
    run's own provenance stays, the code that reported it is recorded beside."""
    from qsne_jax.provenance import provenance

    result = json.loads(path.read_text())
    lab = result.get("worlds", {}).get("lab")
    if lab is None:
        raise SystemExit(f"{path}: no lab world, so no Table 7")
    result["decoder_table5"] = _relative(result["decoder_table5"])
    result["decoders_table7"] = {v: {i: _relative(x) for i, x in by.items()}
                                 for v, by in result["decoders_table7"].items()}
    result["table7"] = {m: table7(lab["rows"], result["table7_streams"], m) for m in result["settings"]["pose_modes"]}
    result["reported_with"] = provenance()
    path.write_text(json.dumps(result, indent=1, default=float))
    path.with_suffix(".md").write_text(markdown(result))
    print(markdown(result))
    return 0


def _rng(vals, spec=".2f", scale=1.0):
    vals = [v * scale for v in vals]
    return f"{format(min(vals), spec)}-{format(max(vals), spec)}" if len(vals) > 1 else format(vals[0], spec)


def _ckpt(info) -> str:
    rw = info.get("reward", {})
    rws = ", ".join(f"{k.removeprefix('reward_')} {v:g}" for k, v in rw.items())
    return (f"`{info.get('checkpoint', info['run'])}` (update {info['update']}, {info['env_steps']} env steps, "
            f"trained on {info['train_world']}, encoder {info['encoder']}, semantic {info['semantic']}; reward: {rws})")


def markdown(result) -> str:
    st = result["settings"]
    worlds = result["worlds"]
    modes = st["pose_modes"]
    lines = [f"# Mapping from corrected scans ({st['trials']} trials per world)", ""]
    # the headline, stated plainly: is the corrected stream any good for mapping? The scan
    # corrector's when the run has one, else the decoder's
    if worlds:
        corr = "corrected:net" if all("corrected:net" in e["scan_error_m"] for e in worlds.values()) else "corrected:qsne"
        what = "the scan corrector's" if corr == "corrected:net" else "the decoder's"
        f1 = {k: [e["rows"][f"{k}|gt"]["summary"]["accuracy"]["mean"] for e in worlds.values()]
              for k in ("raw", "fused", "agreeing", corr, "clean") if all(f"{k}|gt" in e["rows"] for e in worlds.values())}
        better = [c > r for c, r in zip(f1.get(corr, []), f1.get("raw", []))]
        verdict = ("better than" if better and all(better) else "worse than" if better and not any(better)
                   else "mixed against" if better else "not compared with")
        err = [e["scan_error_m"][corr] for e in worlds.values()]
        cov = [e.get("scan_coverage", {}).get(corr) for e in worlds.values()]
        lines += [f"**Result, stated plainly: for mapping, {what} corrected scans are {verdict} the raw degraded "
                  "scans** (F1 with true poses, world by world). "
                  f"Their mean |corrected - clean| range error is {_rng(err, '.3f')} m over the rays they give"
                  + (f" ({_rng(cov, '.0f', 100)} % of the rays)" if all(c is not None for c in cov) else "")
                  + f", against {_rng([e['scan_error_m']['raw_valid'] for e in worlds.values()])} m for the raw "
                  "stream over its valid rays. With true poses the maps reach F1 "
                  + ", ".join(f"{_rng(v, '.0f', 100)} % from {k.replace('corrected:net', 'corrected').replace('corrected:qsne', 'corrected')}"
                              for k, v in f1.items())
                  + ". The paper's claim is corrected close to clean and far above raw.", ""]
    lines += [f"Table 5 decoder: {_ckpt(result['decoder_table5'])}.", "",
              f"Driver: {result['driver']}. Machine: {result['machine']}. Wall {result.get('wall_s', float('nan')):.0f} s.", "",
              ("Definitions. Streams: raw = degraded scan, null rays skipped; fused = the policy's scan fusion of it "
              "(the robust median of the last 3 scans moved by odometry: no learning); agreeing = the degraded rays "
              "within the scan corrector's tolerance of the fused scan, the others null (no learning); corrected = the "
              "decoder's output, every ray used; corrected:net = the scan corrector's output (agent/scan_corrector.py): "
              "the rays it keeps are mapped, every ray is scan-matched; clean = the simulator's exact scan. Poses: gt = true; odom = drifting odometry alone "
              f"(drift {st['drift']}); scanmatch = that odometry corrected by Karto scan matching on the stream being mapped; "
              "posegraph = the same front end plus loop closures in a gtsam pose graph (qsne_jax/slam/online.py), "
              "every step's pose read from the final, loop-closed graph. "
              f"Mapping time, paper rule: first scan until no trinary cell change for {st['window_s']:.0f} s (a run that never "
              "gets such a window counts at the episode length; 'conv' = share of trials that got one). Mapping time, "
              f"tolerant: the same with a window counting as quiet when fewer than {st['tol_window_cells']} cells "
              "(0.5 m^2) change in it in all: noisy streams flip a few cells at almost every scan, so the paper rule "
              "rarely fires for them. F1 and completeness over occupied cells (p > 0.65) after rigid registration; "
              "map error = mean distance (m) of the registered occupied cells to the ground-truth surface."), ""]
    for mode in modes:
        lines += [f"## Table 5 layout, poses: {mode}", "",
                  ("| world | stream | map error (m) | mapping time (s), paper rule | conv | mapping time (s), tol. | conv | "
                  "completeness (%) | accuracy F1 (%) | pose error (m) |"),
                  "|---|---|---|---|---|---|---|---|---|---|"]
        for world, e in worlds.items():
            for stn in ("raw", "fused", "agreeing", "corrected:qsne", "corrected:net", "clean"):
                r = e["rows"].get(f"{stn}|{mode}")
                if r is None:
                    continue
                sm = r["summary"]
                lines.append(f"| {world} | {stn.replace(':qsne', '')} | {_pm(sm, 'error_m')} | "
                             f"{_pm(sm, 'mapping_time_s', 1, '.0f')} | {100 * sm['converged']:.0f}% | "
                             f"{_pm(sm, 'mapping_time_tol_s', 1, '.0f')} | {100 * sm['converged_tol']:.0f}% | "
                             f"{_pm(sm, 'completeness', 100, '.0f')} | {_pm(sm, 'accuracy', 100, '.0f')} | "
                             f"{r['pose_error']['trans_m']:.2f} |")
        lines.append("")
    cmp_modes = [m for m in POSE_MODES if m in modes]
    err_modes = [m for m in cmp_modes if m != "gt"]  # true poses have no pose error
    if {"odom", "scanmatch"} <= set(modes):
        lines += ["## What scan matching and loop closure buy (F1 %, mean over trials; pose error = mean translation "
                  "error, m)", "",
                  "| world | stream | F1 " + " | F1 ".join(cmp_modes) + " | pose err " + " | pose err ".join(err_modes) + " |",
                  "|---" * (2 + len(cmp_modes) + len(err_modes)) + "|"]
        for world, e in worlds.items():
            for stn in ("raw", "agreeing", "corrected:qsne", "corrected:net", "clean"):
                rows = {m: e["rows"].get(f"{stn}|{m}") for m in cmp_modes}
                if any(v is None for v in rows.values()):
                    continue
                f1s = " | ".join(f"{100 * v['summary']['accuracy']['mean']:.0f}" for v in rows.values())
                errs = " | ".join(f"{rows[m]['pose_error']['trans_m']:.2f}" for m in err_modes)
                lines.append(f"| {world} | {stn.replace(':qsne', '')} | {f1s} | {errs} |")
        lines.append("")
    lines += ["## Scans and routes", "", "Scan error (mean |scan - clean| in m; raw over its valid rays, a corrected stream over the rays it gives):", ""]
    for world, e in worlds.items():
        lane = e["plan"].get("route_in_mover_lanes_m")
        lines.append(f"- {world}: " + ", ".join(f"{k} {v:.2f}" for k, v in e["scan_error_m"].items())
                     + f"; collision steps per trial {e['collisions_per_trial']}; route lengths (m) "
                     + ", ".join(f"{x:.0f}" for x in e["plan"]["route_length_m"])
                     + (f"; route length in the movers' lanes (m) {', '.join(f'{x:.1f}' for x in lane)}" if lane else ""))
    lines.append("")
    for mode, t in result.get("table7", {}).items():
        lines += [f"## Table 7 / Figure 13 (lab, poses: {mode})", "",
                  "Each variant's own decoder output mapped on every ray; mean over seeds of each seed's mean over "
                  "the routes, ± the t 95 % half-width over seeds; Δ against PPO-LSTM by the seed-cluster bootstrap "
                  "[95 % interval], Holm-adjusted p. A map that never converges counts at the episode length.", "",
                  "| variant | seeds | accuracy (%) | Δ acc (pp) | mapping time tol. (s) | Δ time (s) | completeness (%) "
                  "| Δ comp (pp) | paper acc / time / comp |", "|---|---|---|---|---|---|---|---|---|"]
        for v in VARIANTS_T7:
            r = t["variants"].get(v)
            if r is None:
                lines.append(f"| {v} | missing (no trained checkpoint) | | | | | | | {' / '.join(map(str, PAPER_T7[v]))} |")
                continue
            cells = []
            for m, _ in T7_METRICS:
                cells.append(f"{r[m]['mean']:.1f} ± {r[m]['ci_half']:.1f}" if r[m]["n"] > 1 else f"{r[m]['mean']:.1f}")
                if m == "mapping_time_tol_s":
                    cells[-1] += f" ({100 * r['converged_tol']:.0f} % converged)"
                d = t["vs_ppo_lstm"].get(v, {}).get(m)
                cells.append(f"{d['diff']:+.1f} [{d['ci'][0]:+.1f}, {d['ci'][1]:+.1f}], p {d['p_holm']:.2g}" if d else "")
            lines.append(f"| {v} | {len(r['seeds'])} x {r['routes']} | " + " | ".join(cells)
                         + f" | {' / '.join(map(str, PAPER_T7[v]))} |")
        order = sorted(t["variants"], key=lambda v: -t["variants"][v]["accuracy"]["mean"])
        lines += ["", "Order by mean accuracy: " + " > ".join(order) + " (paper: qsne > pqc > llm > ppo_lstm)."]
        if t["synergy"]:
            lines += ["", "Synergy (full - PQC - LLM gains): " + ", ".join(
                f"{m} {x:+.1f}" for m, x in t["synergy"].items()) + " (paper: 0, 0, 0)."]
        if t["claims"]:
            mdd = max(c["mdd"] for c in t["claims"] if c["metric"] == "accuracy")
            lines += ["", f"Minimum detectable accuracy difference at this size (80 % power): up to {mdd:.1f} pp.", "",
                      "| claim (vs PPO-LSTM) | paper | ours [95 %] | Holm p | verdict |", "|---|---|---|---|---|"]
            lines += [f"| {c['variant']} {c['metric']} | {c['paper_diff']:+d} | {c['diff']:+.1f} "
                      f"[{c['ci'][0]:+.1f}, {c['ci'][1]:+.1f}] | {c['p_holm']:.2g} | {c['verdict']} |" for c in t["claims"]]
        lines.append("")
    if result.get("decoders_table7"):
        lines += ["Table 7 checkpoints: " + "; ".join(
            f"{v}: " + (f"{_ckpt(next(iter(by.values())))}, seeds {[i['seed'] for i in by.values()]}" if by else "missing")
            for v, by in result["decoders_table7"].items()), ""]
    return "\n".join(lines) + "\n"


if __name__ == "__main__":
    sys.exit(main())
