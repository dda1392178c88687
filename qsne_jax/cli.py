"""The ``qsne`` command. Each subcommand is a ``_cmd_*`` function plus its parser block in
``_parser``; heavy imports happen inside the command so ``qsne --help`` is instant."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from qsne_jax.compile_cache import enable_compilation_cache
from qsne_jax.errors import QsneError


def _load_cfg(args: argparse.Namespace):
    from qsne_jax.config import load_config

    return load_config(getattr(args, "config", None), getattr(args, "set", None) or ())


def _add_config_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--config", help="TOML file or shipped config name, e.g. qsne.toml (default: the defaults: full QSNE on office, a CPU-sized budget)")
    p.add_argument(
        "--set", action="append", default=[], metavar="KEY=VALUE", help="override, e.g. ppo.lr=1e-4"
    )


# --- world commands -------------------------------------------------------------------------


def _cmd_worlds(args: argparse.Namespace) -> int:
    from qsne_jax.sim import worlds

    print(f"{'name':<13}{'size (m)':>12}{'static':>8}{'moving':>8}  description")
    for name in worlds.WORLD_NAMES:
        w = worlds.build_world(name, seed=args.seed)
        print(
            f"{name:<13}{w.size_m[0]:>6.0f} x {w.size_m[1]:<4.0f}{len(w.boxes) + len(w.posts):>8}"
            f"{len(w.movers):>8}  {worlds.DESCRIPTIONS[name]}"
        )
    return 0


def _cmd_render_world(args: argparse.Namespace) -> int:
    from qsne_jax.env.render import render_world

    cfg = _load_cfg(args)
    out = render_world(args.name, cfg, args.out, seed=args.seed)
    print(f"wrote {out}")
    return 0


def _cmd_bench_env(args: argparse.Namespace) -> int:
    enable_compilation_cache()
    from qsne_jax.env.bench import run_bench

    run_bench(
        worlds=args.worlds,
        batches=args.batches,
        steps=args.steps,
        out=args.out,
        cfg=_load_cfg(args),
    )
    return 0


# --- log commands ---------------------------------------------------------------------------


def _cmd_inspect(args: argparse.Namespace) -> int:
    from qsne_jax.logs.mcap_read import format_inspect

    print(format_inspect(args.file))
    return 0


def _cmd_plot(args: argparse.Namespace) -> int:
    from qsne_jax.logs.plot import plot_training_curves

    out = plot_training_curves(args.file, args.out, smoothing=args.smoothing)
    print(f"wrote {out}")
    return 0


# --- semantic cache commands ----------------------------------------------------------------


def _cmd_build_cache(args: argparse.Namespace) -> int:
    enable_compilation_cache()
    from qsne_jax.llm_cache.commands import build_cache_cmd

    return build_cache_cmd(args)


def _cmd_cache_info(args: argparse.Namespace) -> int:
    from qsne_jax.llm_cache.commands import cache_info_cmd

    return cache_info_cmd(args)


def _cmd_profile_llm(args: argparse.Namespace) -> int:
    enable_compilation_cache()
    from qsne_jax.llm_cache.commands import profile_llm_cmd

    return profile_llm_cmd(args)


def _add_backend_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--backend", choices=["rules", "openai"], default="rules",
                   help="rules: offline deterministic stand-in for an LLM; openai: chat-completions API")
    p.add_argument("--base-url", default=None, help="openai: e.g. http://127.0.0.1:11434/v1 (default: OpenAI)")
    p.add_argument("--model", default=None, help="openai: model name (default gpt-4o-2024-08-06)")
    p.add_argument("--api-key-env", default=None, help="openai: env var with the key (default OPENAI_API_KEY)")
    p.add_argument("--timeout-s", type=float, default=None, help="openai: per-attempt limit (default 3.0)")
    p.add_argument("--retries", type=int, default=None, help="openai: retries after the first try (default 3)")
    p.add_argument("--rate-limit", type=float, default=None, help="openai: requests/s (default 5)")
    p.add_argument("--encoder", choices=["minilm", "hashing"], default="minilm",
                   help="minilm: all-MiniLM-L6-v2 (needs the 'semantic' extra); hashing: TESTS ONLY")
    p.add_argument("--seed", type=int, default=0, help="seed of the situations and the hashing encoder")


# --- training and evaluation ----------------------------------------------------------------

def _cmd_train(args: argparse.Namespace) -> int:
    enable_compilation_cache()
    import time

    from qsne_jax.config import parse_seeds
    from qsne_jax.train.loop import train
    from qsne_jax.train.run_folder import load_run

    if args.resume:
        cfg, seeds = load_run(args.resume)
        train(cfg, seeds, args.resume, resume=True)
        return 0
    cfg = _load_cfg(args)
    seeds = parse_seeds(args.seeds)
    name = Path(args.config).stem if args.config else "default"
    out = args.out or str(Path(cfg.log.out_dir) / f"{name}-{time.strftime('%Y%m%d-%H%M%S')}")
    print(f"training {Path(args.config).name if args.config else 'the defaults'} ({cfg.algorithm}) on {cfg.world.name}, seeds {seeds}, "
          f"{cfg.train_steps} env steps per seed -> {out}", flush=True)
    train(cfg, seeds, out)
    return 0


def _cmd_eval(args: argparse.Namespace) -> int:
    enable_compilation_cache()
    from qsne_jax.evaluate.run import evaluate_run, format_summary

    result = evaluate_run(args.run_dir, world=args.world, trials=args.trials, out=args.out, band=args.band,
                          record=args.record, overrides=args.set, corrector=args.corrector)
    print(format_summary(result))
    return 0


def _cmd_baseline(args: argparse.Namespace) -> int:
    enable_compilation_cache()
    from qsne_jax.baselines.run import baseline_command, format_baseline
    from qsne_jax.config import load_config

    sets = list(args.set) + [f"baseline.localisation={args.source}"]
    if args.world:
        sets.append(f"world.name={args.world}")
    if args.condition:
        sets.append(f"degrade.condition={args.condition}")
    result = baseline_command(load_config(args.config, sets), args.trials, args.out, args.record)
    print(format_baseline(result))
    return 0


def _cmd_map(args: argparse.Namespace) -> int:
    enable_compilation_cache()
    from qsne_jax.mapping.pipeline import format_map_summary, map_command

    doc = map_command(args.run_dir, args.world, args.trials, args.out, tuple(args.pose_modes), args.corrector)
    print(format_map_summary(doc))
    return 0


def _cmd_ablate(args: argparse.Namespace) -> int:
    from qsne_jax.ablate.spec import SpecError, load_spec

    try:
        spec = load_spec(args.spec, budget=args.budget, extra_set=tuple(args.set))
    except SpecError as e:
        print(f"qsne: spec error: {e}", file=sys.stderr)
        return 2
    if args.dry_run:
        for c in spec.cells():
            print(f"{c.cell_id}  seeds {list(c.seeds)}  eval {list(c.eval_worlds)}  {' '.join(c.overrides)}")
        return 0
    enable_compilation_cache()
    from qsne_jax.ablate.runner import run_study

    try:
        done = run_study(spec, out=args.out, jobs=args.jobs, backend=args.backend, address=args.address)
    except KeyboardInterrupt:
        print("qsne: interrupted; finished cells are kept, rerun the same command to continue", file=sys.stderr)
        return 130
    print(f"{len(done['ok'])} cells run, {len(done['skipped'])} skipped (finished), {len(done['failed'])} failed")
    return 1 if done["failed"] else 0


def _parser() -> argparse.ArgumentParser:
    from importlib.metadata import PackageNotFoundError, version

    ap = argparse.ArgumentParser(prog="qsne", description=__doc__)
    try:
        v = version("qsne_jax")
    except PackageNotFoundError:  # run from a source tree that was never installed
        v = "unknown (not installed)"
    ap.add_argument("--version", action="version", version=f"qsne {v}")
    sub = ap.add_subparsers(dest="command", required=True)

    p = sub.add_parser("train", help="train a QSNE variant (default: full QSNE on office, CPU config)")
    _add_config_args(p)
    p.add_argument("--seeds", default="0", help="e.g. 0-4: all seeds train in one vmapped program")
    p.add_argument("--out", default=None, help="run folder (default runs/<config or default>-<time>)")
    p.add_argument("--resume", metavar="RUN_DIR", default=None, help="continue a run from its latest checkpoint")
    p.set_defaults(func=_cmd_train)

    p = sub.add_parser("eval", help="evaluate a run: success, collisions, path, time; the policy alone and with the shield")
    p.add_argument("run_dir", help="a run folder (qsne train --out)")
    p.add_argument("--world", default=None, help="default: the training world")
    p.add_argument("--trials", type=int, default=None, help="default: the run's log.eval_trials")
    p.add_argument("--record", type=int, default=3, metavar="N",
                   help="trials of the first seed written to the MCAP log, the policy alone (0: none; default 3)")
    p.add_argument("--band", choices=["short", "long"], default="short",
                   help="start-goal distances of the trials: short 3-15 m (the protocol), long 15-40 m")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="evaluation-only override of the world, degrade, env or sim settings, e.g. "
                        "env.localisation=odometry (named in the output file)")
    p.add_argument("--corrector", default=None, metavar="NPZ",
                   help="a trained scan corrector (experiments/train_corrector.py) whose output is the MCAP's "
                        "/scan_corrected (default: the policy's decoder)")
    p.add_argument("--out", default=None, help="folder for eval_<world>[_long][_<set>].json/.mcap (default: the run)")
    p.set_defaults(func=_cmd_eval)

    p = sub.add_parser("baseline", help="the classical stack (localisation + global plan + DWA) on the eval trials")
    p.add_argument("source", choices=["amcl", "slam", "oracle", "env"],
                   help="localisation: AMCL on the saved map, SLAM, the true pose, or the env's own pose source "
                        "(env.localisation, e.g. --set env.localisation=amcl: the filter the policy reads)")
    p.add_argument("--config", default=None, help="the world, degradation and trial settings (default: the defaults)")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="override, e.g. baseline.amcl=nav2")
    p.add_argument("--world", default=None, help="default: the config's world")
    p.add_argument("--trials", type=int, default=10, help="fixed trials (keys 10000 + i, as qsne eval's)")
    p.add_argument("--condition", default=None, choices=["both", "noise", "flicker", "clean"],
                   help="LiDAR degradation (default: the config's, both)")
    p.add_argument("--record", type=int, default=3, help="trials written to the MCAP log (0: none)")
    p.add_argument("--out", default="runs/baselines", help="folder for baseline_<source>_<world>_<condition>.json/.mcap")
    p.set_defaults(func=_cmd_baseline)

    p = sub.add_parser("map", help="map a world from raw / corrected / clean scans on a scripted route; map metrics")
    p.add_argument("--run", dest="run_dir", default=None, help="run folder whose decoder gives the corrected stream")
    p.add_argument("--world", default="lab", help="world to map")
    p.add_argument("--trials", type=int, default=10, help="scripted exploration routes")
    p.add_argument("--pose-modes", nargs="+", default=["gt", "odom", "scanmatch"],
                   choices=["gt", "odom", "scanmatch", "posegraph"],
                   help="the poses each stream is mapped at: true, drifting odometry, scan-matched, pose graph")
    p.add_argument("--corrector", default=None, metavar="NPZ",
                   help="a trained scan corrector (experiments/train_corrector.py) mapped as the stream corrected:net")
    p.add_argument("--out", default="map_out", help="folder for map_<world>.json/.npz")
    p.set_defaults(func=_cmd_map)

    p = sub.add_parser("ablate", help="run a study spec: variants x worlds x seeds, paired trials, tables, figures")
    p.add_argument("spec", help="a study TOML (experiments/ablate_*.toml)")
    p.add_argument("--jobs", type=int, default=1, help="cells in parallel local processes")
    p.add_argument("--out", default=None, help="results folder (default experiments/results/ablate_<name>)")
    p.add_argument("--budget", default=None, help="a [budgets.<name>] table of the spec (default: full size)")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="config override for every cell (after the spec's)")
    p.add_argument("--backend", choices=["local", "ray"], default="local",
                   help="local processes, or tasks on a Ray cluster (the 'ray' extra)")
    p.add_argument("--address", default=None, help="ray: cluster address (default: auto)")
    p.add_argument("--dry-run", action="store_true", help="list the cells and exit")
    p.set_defaults(func=_cmd_ablate)

    p = sub.add_parser("worlds", help="list the named worlds")
    p.add_argument("--seed", type=int, default=0, help="layout seed of the listed worlds")
    p.set_defaults(func=_cmd_worlds)

    p = sub.add_parser("render-world", help="draw a world, a start/goal, the robot and a scan")
    p.add_argument("name", help="a world (qsne worlds lists them)")
    p.add_argument("--out", default="world.png", help="PNG to write")
    p.add_argument("--seed", type=int, default=0, help="key of the drawn start/goal and scan")
    _add_config_args(p)
    p.set_defaults(func=_cmd_render_world)

    p = sub.add_parser("bench-env", help="env steps/s per world and batch size")
    p.add_argument("--worlds", nargs="+", default=None, help="default: all")
    p.add_argument("--batches", nargs="+", type=int, default=[1, 16, 64, 256], help="env batch sizes timed")
    p.add_argument("--steps", type=int, default=200, help="control steps per timing")
    p.add_argument("--out", default=None, help="JSON file for the results")
    _add_config_args(p)
    p.set_defaults(func=_cmd_bench_env)

    p = sub.add_parser("inspect", help="an MCAP log: channels, counts, time range, metrics")
    p.add_argument("file", help="an .mcap file (finished or not)")
    p.set_defaults(func=_cmd_inspect)

    p = sub.add_parser("plot", help="training curves (return, success, steps to goal, episodes, curriculum cap) of a run")
    p.add_argument("file", help="a run folder or its train.mcap")
    p.add_argument("--out", default=None, help="PNG to write (default: curves.png in the run folder)")
    p.add_argument("--smoothing", type=float, default=None, help="EMA weight in [0, 1)")
    p.set_defaults(func=_cmd_plot)

    p = sub.add_parser("build-cache", help="build a semantic cache (situations -> k-means -> describer -> embeddings)")
    _add_backend_args(p)
    p.add_argument("--k", type=int, default=1024, help="prototypes")
    p.add_argument("--out", required=True, help="the .npz to write")
    p.add_argument("--situations", choices=["env", "synthetic"], default="env",
                   help="env: rollouts in the worlds x noise/flicker/both; synthetic: generated scans")
    p.add_argument("--situations-n", type=int, default=None, help="situations to collect (default 30 K)")
    p.add_argument("--worlds", nargs="+", default=None, help="env: worlds to collect in (default: all)")
    p.add_argument("--policy", choices=["random", "scripted"], default="scripted", help="env: collection policy")
    p.add_argument("--workers", type=int, default=1, help="concurrent queries")
    p.add_argument("--answers", default=None, help="resume sidecar (default <out>.answers.jsonl)")
    p.add_argument("--no-progress", action="store_true", help="no progress lines")
    p.set_defaults(func=_cmd_build_cache)

    p = sub.add_parser("cache-info", help="a semantic cache: manifest, counts, failures, examples")
    p.add_argument("path", nargs="?", default=None, help="cache file (default: the packaged cache)")
    p.add_argument("--examples", type=int, default=5, help="prototype descriptions printed")
    p.add_argument("--seed", type=int, default=0, help="which examples")
    p.set_defaults(func=_cmd_cache_info)

    p = sub.add_parser("profile-llm", help="per-stage latency of the semantic module (paper Table 2)")
    _add_backend_args(p)
    p.add_argument("--n", type=int, default=100, help="calls")
    p.add_argument("--json", default=None, help="write the table as JSON")
    p.add_argument("--write-config", default=None, metavar="TOML",
                   help="set [semantic] latency_median_s / latency_p95_s in this config")
    p.set_defaults(func=_cmd_profile_llm)

    sub_help = {a.dest: a.help for a in sub._choices_actions}  # the one-line help of each subcommand
    for name, p in sub.choices.items():
        p.description = p.description or sub_help[name]
        p.epilog = "examples:\n" + "\n".join(f"  {e}" for e in EXAMPLES[name])
        p.formatter_class = argparse.RawDescriptionHelpFormatter
    return ap


EXAMPLES = {
    "train": ["qsne train                                   # the defaults: full QSNE, office, 102,400 env steps",
              "qsne train --config qsne.toml --seeds 0-4    # the protocol: 2e6 steps per seed",
              "qsne train --config ppo_lstm.toml --set ppo.total_steps=200000",
              "qsne train --resume runs/default-20261224-070000"],
    "eval": ["qsne eval runs/default-20261224-070000 --trials 100",
             "qsne eval RUN --trials 50 --band long",
             "qsne eval RUN --set env.localisation=odometry     # the goal input from dead reckoning",
             "qsne eval RUN --corrector qsne_jax/data/scan_corrector.npz   # its scans as /scan_corrected"],
    "baseline": ["qsne baseline oracle --condition clean --trials 50",
                 "qsne baseline amcl --world indoor --set baseline.amcl=nav2",
                 "qsne baseline env --set env.localisation=amcl   # the policy's own particle filter"],
    "map": ["qsne map --world lab --trials 2 --pose-modes gt odom",
            "qsne map --world indoor --corrector qsne_jax/data/scan_corrector.npz",
            "qsne map --run RUN --world indoor               # with the run's decoder as the corrected stream"],
    "ablate": ["qsne ablate experiments/ablate_drive.toml --dry-run",
               "qsne ablate experiments/ablate_drive.toml --budget cpu --jobs 2"],
    "worlds": ["qsne worlds"],
    "render-world": ["qsne render-world parking --out parking.png"],
    "bench-env": ["qsne bench-env --worlds office --batches 32 --steps 100",
                  "qsne bench-env --worlds office --set env.localisation=amcl"],
    "inspect": ["qsne inspect runs/default-20261224-070000", "qsne inspect RUN/eval_office.mcap"],
    "plot": ["qsne plot runs/default-20261224-070000        # -> runs/default-20261224-070000/curves.png",
             "qsne plot RUN/train.mcap --out curves.png --smoothing 0.9"],
    "build-cache": ["qsne build-cache --backend rules --encoder hashing --situations synthetic --k 64 --out /tmp/c.npz"],
    "cache-info": ["qsne cache-info", "qsne cache-info my_cache.npz --examples 10"],
    "profile-llm": ["qsne profile-llm --backend rules --n 50"],
}


def main(argv: list[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except (QsneError, FileNotFoundError, FileExistsError) as e:
        print(f"qsne: {args.command}: {e}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
