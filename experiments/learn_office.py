"""Does it solve the task? The paper's protocol on office (standard degradation: p_drop 0.5,
N(0, 2 m) on half the rest): each variant trained for its config's step budget on several seeds
(all seeds in one vmapped program), then the deterministic policy on the fixed evaluation trials
(keys 10000 + i, never used to choose a setting: experiments/tune_office.py chooses on keys
20000 + i) of the training layouts, in the 3-15 m band and (``--long-trials``) the 15-40 m band,
and of layouts never seen in training (world seeds from ``--unseen-seed``, 3-15 m), beside a
uniform random policy and the scripted reactive controller on the same trials, and
(``--oracle``) the classical stack given the same true pose (``qsne baseline oracle``), paired by
trial. Every policy evaluation has two columns (evaluate/run.py): "alone", the network's command
drives (the headline), and "shield", the safety shield between it and the wheels.

    python experiments/learn_office.py [--variants qsne ppo_lstm pqc llm paper lstm_td3 risk_td3] [--seeds 0-4]
        [--trials 100] [--long-trials 100] [--oracle] [--set k=v ...] [--tag _x] [--curves-only]

Writes experiments/results/learn_office<tag>.json (per seed rates, the mean over seeds with its
Student-t 95 % CI, the pooled trials' Wilson 95 % interval, every trial's outcome, McNemar's exact
test against the stack per seed and pooled and the seed-cluster bootstrap of the difference
(``stats.seed_bootstrap``), training curves against env steps and wall seconds,
wall times, machine, load) and learn_office<tag>.png (success / collision / timeout / shield
rate of the training episodes against env steps and against seconds, the floors as lines). Runs
go to runs/learn_office<tag>/<variant>.
A variant whose run folder already holds a finished training is evaluated, not retrained;
``--curves-only`` re-reads the curves of finished runs into existing results, recomputes the
comparisons with the stack and redraws.
"""

import argparse
import json
import os
import platform
import sys
import time
from pathlib import Path

import jax
import numpy as np

from qsne_jax.baselines import scripted
from qsne_jax.evaluate.run import band_config, evaluate_columns, split_columns
from qsne_jax.evaluate.stats import column_report, json_ready, mcnemar_by_trial, seed_bootstrap, wilson
from qsne_jax.compile_cache import enable_compilation_cache
from qsne_jax.config import load_config, parse_seeds, replace, to_dict
from qsne_jax.env.nav import NavEnv
from qsne_jax.env.episodes import random_commands
from qsne_jax.evaluate.trials import TRIAL_KEY_BASE, run_commands
from qsne_jax.logs.mcap_read import McapLogReader, train_log_parts
from qsne_jax.logs.plot import plot_protocol_curves
from qsne_jax.train import checkpoint
from qsne_jax.train.loop import schedule, train
from qsne_jax.train.run_folder import load_params, load_run

ROOT = Path(__file__).resolve().parent.parent
RESULTS = ROOT / "experiments" / "results"
CURVE_KEYS = ("step", "success_rate", "collision_rate", "episode_length", "curriculum_goal_max_m", "shield_rate",
              "teacher_rate")
TRIAL_KEYS = ("seed", "trial", "success", "collisions", "timeout", "steps", "shield_rate", "path_length_m")


def rates(succ: np.ndarray, coll: np.ndarray) -> dict:
    return dict(success=float(succ.mean()), collision=float(coll.mean()), timeout=float((~succ & ~coll).mean()))


def evaluate(cfg, seeds, params, trials: int, band: str = "short") -> dict:
    """Both columns (policy alone, policy + shield) on the evaluation trials of ``cfg``'s layouts
    in ``band``."""
    rows = evaluate_columns(band_config(cfg, band), seeds, params, trials)
    cols = {name: column_report(rs, TRIAL_KEYS) for name, rs in split_columns(rows).items()}
    return dict(cols, band=band, world_seed=cfg.world.seed, layouts=cfg.world.num_layouts)


def oracle_stack(cfg, trials: int, band: str) -> dict:
    """The classical stack (plan + costmap + DWA + recoveries) with the true pose on the same
    trials of ``band`` (``qsne baseline oracle``)."""
    from qsne_jax.baselines.run import run_baseline

    rows = run_baseline(replace(band_config(cfg, band), baseline={"localisation": "oracle"}), trials).rows
    return dict(rows=[{k: r[k] for k in TRIAL_KEYS if k in r} for r in rows],
                success=wilson(sum(r["success"] for r in rows), len(rows)),
                collision=wilson(sum(r["collisions"] > 0 for r in rows), len(rows)))


def compare_with_stack(out: dict) -> None:
    """Each variant's policy alone against the classical stack on the same trials, where the
    file has the stack's rows: McNemar's exact test per seed and pooled (one network's trials),
    and the seed-cluster bootstrap of the difference (the method's seeds)."""
    stack = out.get("oracle_stack", {})
    for v in out["variants"].values():
        for band, key in (("short", "eval_training_layouts"), ("long", "eval_training_layouts_long")):
            if band in stack and "alone" in v.get(key, {}):
                rows = v[key]["alone"]["trials"]
                v[key]["alone_vs_oracle_stack"] = mcnemar_by_trial(rows, stack[band]["rows"])
                v[key]["alone_vs_oracle_stack_seeds"] = seed_bootstrap(rows, stack[band]["rows"])


def curves(run_dir: Path, seeds: list[int], steps_per_update: int) -> dict:
    """Training-episode rates per update and seed against env steps and wall seconds of training.

    Wall seconds run from each part's start (train.mcap, then every resumed part), the parts
    laid end to end: a part starts one chunk (compile included) before its first rows were
    logged, that chunk's duration read off its ``steps_per_s``; the process start-up before it
    is not counted. A resumed part redoes the updates after its checkpoint: the later rows win.
    """
    rows: dict[str, dict[float, dict]] = {}
    offset = 0.0
    for path in train_log_parts(run_dir):
        log = McapLogReader(path)
        msgs = {seed: list(log.iter_messages(f"/train/seed{seed}/metrics")) for seed in seeds}
        first = msgs[seeds[0]]
        if not first:
            continue
        t_first = first[0].log_time_ns / 1e9
        in_chunk = sum(m.log_time_ns == first[0].log_time_ns for m in first)
        start = t_first - in_chunk * steps_per_update / first[0].data["steps_per_s"]
        for seed, ms in msgs.items():
            for m in ms:
                row = {k: None if m.data.get(k) is None or not np.isfinite(m.data[k]) else float(m.data[k])
                       for k in CURVE_KEYS}
                row["wall_s"] = offset + m.log_time_ns / 1e9 - start
                rows.setdefault(str(seed), {})[row["step"]] = row
        offset += first[-1].log_time_ns / 1e9 - start
    return {seed: {k: [by_step[s][k] for s in sorted(by_step)] for k in CURVE_KEYS + ("wall_s",)}
            for seed, by_step in rows.items()}


def train_wall(v: dict) -> None:
    """``v["train"]["wall_s"]``: every training part of the run end to end (the curves' last
    wall second); a resumed run's process timed only its own part, kept as ``wall_s_last_part``."""
    t = v.get("train")
    if not t or not v.get("curves"):
        return
    if t.get("resumed") and "wall_s_last_part" not in t:
        t["wall_s_last_part"] = t["wall_s"]
    t["wall_s"] = round(max(c["wall_s"][-1] for c in v["curves"].values()), 1)
    t["wall_s_of"] = "every training part end to end, from the MCAP logs; process start-up not counted"


def save(path: Path, out: dict) -> None:
    """Write ``out`` into the result file, merged into what is there now: another call with the
    same tag (a variant, the floors, the stack) may have written since this one read it."""
    disk = json.loads(path.read_text()) if path.exists() else {}
    variants = {**disk.get("variants", {}), **out.get("variants", {})}
    disk.update(out)
    disk["variants"] = variants
    tmp = path.with_suffix(".json.tmp")
    tmp.write_text(json.dumps(json_ready(disk), indent=1, allow_nan=False))
    tmp.replace(path)


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--variants", nargs="*", default=["qsne", "ppo_lstm", "pqc", "llm", "paper"],
                    help="none: only the floors (and --oracle) on the trials")
    ap.add_argument("--seeds", default="0-4")
    ap.add_argument("--trials", type=int, default=100)
    ap.add_argument("--long-trials", type=int, default=0, help="evaluation trials of the 15-40 m band (0: none)")
    ap.add_argument("--oracle", action="store_true",
                    help="also run the classical stack with the true pose on the same trials, paired by trial")
    ap.add_argument("--unseen-seed", type=int, default=100, help="first world seed of the unseen layouts")
    ap.add_argument("--set", nargs="*", default=[], dest="overrides", help="config overrides for every variant")
    ap.add_argument("--tag", default="")
    ap.add_argument("--curves-only", action="store_true",
                    help="only re-read the training curves of finished runs into the results, recompute the "
                         "comparisons with the stack, and redraw the plot")
    args = ap.parse_args()
    enable_compilation_cache()
    seeds = parse_seeds(args.seeds)
    out_path = RESULTS / f"learn_office{args.tag}.json"
    out = json.loads(out_path.read_text()) if out_path.exists() else {}
    if args.curves_only and not out:
        raise SystemExit(f"--curves-only: no results at {out_path}")
    if not args.curves_only:
        from qsne_jax import provenance

        for v in out.get("variants", {}).values():  # a file written before variants kept their own
            v.setdefault("command", out.get("command"))
            v.setdefault("provenance", out.get("provenance"))
        out.update(command="python experiments/learn_office.py " + " ".join(sys.argv[1:]),
                   provenance=provenance.provenance(),
                   machine=dict(cpu=platform.processor() or platform.machine(), cores=os.cpu_count(), jax=jax.__version__,
                                devices=len(jax.devices()), xla_flags=os.environ.get("XLA_FLAGS", "")),
                   protocol=dict(world="office", degradation="both (p_drop 0.5, p_noise 0.5, sigma 2 m)", seeds=seeds,
                                 trials=args.trials, long_trials=args.long_trials, trial_keys=f"{TRIAL_KEY_BASE} + i",
                                 policy="deterministic (mean)", columns="alone: shield off; shield: agent.shield on",
                                 unseen_world_seeds=f"{args.unseen_seed}.."))
    out.setdefault("variants", {})
    base_cfg = load_config(ROOT / "configs" / "qsne.toml", args.overrides) if not args.variants else None
    for variant in args.variants:
        cfg = load_config(ROOT / "configs" / f"{variant}.toml", args.overrides)
        base_cfg = base_cfg or cfg
        run_dir = ROOT / "runs" / f"learn_office{args.tag}" / variant
        last = checkpoint.latest(run_dir)
        t0 = None
        n_updates, steps_per_update = schedule(cfg)
        if args.curves_only:
            if last is None or variant not in out["variants"]:
                raise SystemExit(f"{variant}: no finished run at {run_dir} with results in {out_path}")
            out["variants"][variant]["curves"] = curves(run_dir, load_run(run_dir)[1], steps_per_update)
            train_wall(out["variants"][variant])
            continue
        if last is None or checkpoint.read_meta(last)["update"] < n_updates:
            t0 = time.time()
            load0 = os.getloadavg()[0]
            train(cfg, seeds, run_dir, resume=last is not None)
            wall = time.time() - t0
            done = checkpoint.latest(run_dir)
            if done is None or checkpoint.read_meta(done)["update"] < n_updates:
                raise SystemExit(f"{variant}: training was interrupted; rerun to resume")
            out["variants"].setdefault(variant, {})["train"] = dict(
                wall_s=round(wall, 1), seeds=len(seeds), env_steps_per_seed=n_updates * steps_per_update,
                load_avg_1min_at_start=load0, load_avg_1min_at_end=os.getloadavg()[0], resumed=last is not None)
        cfg, seeds_run, params, _ = load_params(run_dir)
        v = out["variants"].setdefault(variant, {})
        v["command"], v["provenance"] = out["command"], out["provenance"]  # the file's are the latest run's
        v["config"] = to_dict(cfg)
        v["eval_training_layouts"] = evaluate(cfg, seeds_run, params, args.trials)
        if args.long_trials:
            v["eval_training_layouts_long"] = evaluate(cfg, seeds_run, params, args.long_trials, "long")
        v["eval_unseen_layouts"] = evaluate(replace(cfg, world={"seed": args.unseen_seed}), seeds_run, params, args.trials)
        v["curves"] = curves(run_dir, seeds_run, steps_per_update)
        train_wall(v)
        for key in ("eval_training_layouts", "eval_training_layouts_long", "eval_unseen_layouts"):
            for col in ("alone", "shield"):
                e = v.get(key, {}).get(col)
                if e:
                    print(f"{variant} {key} {col}: success {e['over_seeds']['success']['mean']:.1%} "
                          f"collided {e['over_seeds']['collision']['mean']:.1%} "
                          f"shield-replaced {e['over_seeds']['shield_rate']['mean']:.1%}; per seed "
                          f"{[r['success'] for r in e['per_seed']]}", flush=True)
        RESULTS.mkdir(parents=True, exist_ok=True)
        save(out_path, out)
    if args.curves_only:
        compare_with_stack(out)
        save(out_path, out)
        plot_protocol_curves(out, RESULTS / f"learn_office{args.tag}.png")
        return
    floors = {}
    env = NavEnv(base_cfg)
    r = run_commands(base_cfg, env, random_commands(env), args.trials)
    floors["random"] = rates(r.success, r.collision)
    cmd = scripted.command
    r = run_commands(base_cfg, env, lambda s, _: jax.vmap(cmd)(s.obs, s.obs[:, :720]), args.trials)
    floors["scripted_degraded_scan"] = rates(r.success, r.collision)
    out["floors"] = floors
    if args.oracle:
        # the stack does not learn: a run of the same trials (same tag) is reused
        bands = [("short", args.trials)] + ([("long", args.long_trials)] if args.long_trials else [])
        have = out.get("oracle_stack", {})
        out["oracle_stack"] = {band: have[band] if len(have.get(band, {}).get("rows", [])) == n
                               else oracle_stack(base_cfg, n, band) for band, n in bands}
        print("oracle stack", {b: (o["success"]["rate"], o["collision"]["rate"]) for b, o in out["oracle_stack"].items()},
              flush=True)
    compare_with_stack(out)
    save(out_path, out)
    print("floors", floors, flush=True)
    plot_protocol_curves(out, RESULTS / f"learn_office{args.tag}.png")


if __name__ == "__main__":
    main()
