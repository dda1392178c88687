"""The ``qsne`` command. Each subcommand is a ``_cmd_*`` function plus its parser block in
``_parser``; heavy imports happen inside the command so ``qsne --help`` is instant."""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path


def enable_compilation_cache() -> None:
    """JAX's persistent compilation cache: a second run of the same config skips XLA compile."""
    import jax

    cache_dir = os.environ.get("QSNE_JAX_CACHE", str(Path.home() / ".cache" / "qsne_jax" / "xla"))
    jax.config.update("jax_compilation_cache_dir", cache_dir)
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.5)


def _load_cfg(args: argparse.Namespace):
    from qsne_jax.config import load_config

    return load_config(getattr(args, "config", None), getattr(args, "set", None) or ())


def _add_config_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--config", help="TOML config file (default: the paper's values)")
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
    from qsne_jax.sim.render import render_world

    cfg = _load_cfg(args)
    out = render_world(args.name, cfg, args.out, seed=args.seed)
    print(f"wrote {out}")
    return 0


def _cmd_bench_env(args: argparse.Namespace) -> int:
    enable_compilation_cache()
    sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "experiments"))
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


def _parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="qsne", description=__doc__)
    sub = ap.add_subparsers(dest="command", required=True)

    p = sub.add_parser("worlds", help="list the named worlds")
    p.add_argument("--seed", type=int, default=0)
    p.set_defaults(func=_cmd_worlds)

    p = sub.add_parser("render-world", help="draw a world, a start/goal, the robot and a scan")
    p.add_argument("name")
    p.add_argument("--out", default="world.png")
    p.add_argument("--seed", type=int, default=0)
    _add_config_args(p)
    p.set_defaults(func=_cmd_render_world)

    p = sub.add_parser("bench-env", help="env steps/s per world and batch size")
    p.add_argument("--worlds", nargs="+", default=None, help="default: all")
    p.add_argument("--batches", nargs="+", type=int, default=[1, 16, 64, 256])
    p.add_argument("--steps", type=int, default=200, help="control steps per timing")
    p.add_argument("--out", default=None, help="JSON file for the results")
    _add_config_args(p)
    p.set_defaults(func=_cmd_bench_env)

    p = sub.add_parser("inspect", help="an MCAP log: channels, counts, time range, metrics")
    p.add_argument("file", help="an .mcap file (finished or not)")
    p.set_defaults(func=_cmd_inspect)

    p = sub.add_parser("plot", help="training curves (return, success, steps to goal) from an MCAP log")
    p.add_argument("file", help="an .mcap file with /train/metrics")
    p.add_argument("--out", default="curves.png")
    p.add_argument("--smoothing", type=float, default=None, help="EMA weight in [0, 1)")
    p.set_defaults(func=_cmd_plot)

    return ap


def main(argv: list[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    from qsne_jax.config import ConfigError

    try:
        return int(args.func(args) or 0)
    except ConfigError as e:
        print(f"qsne: config error: {e}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
