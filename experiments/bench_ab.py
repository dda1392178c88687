"""A/B of training speed: a git commit against this checkout, on the same machine, alternating.

    python experiments/bench_ab.py --base 9b8f362 [--rounds 2] [--config configs/qsne.toml]
        [--base-set key=value ...] [--set key=value ...]

A shared machine's speed changes from day to day and drifts within an hour, so a speed-up is
only shown by timing both builds back to back. ``--base`` is checked out into a temporary git
worktree; each round times the base and this checkout (the base first in odd rounds, this
checkout first in even ones), each in a fresh process whose
``qsne_jax`` is that build's (PYTHONPATH), on the same config file (this checkout's), the
base with ``--base-set`` overrides on top (``--base HEAD --base-set ...`` times one build under
two settings):

  cold      Trainer construction, init, and the lower + compile of the chunk program a run
            compiles (``log.updates_per_chunk`` updates), each in s, with the persistent
            compilation cache at an empty folder (a first run's start)
  update    that chunk's seconds per update (rollout + learner), best of 4 calls
  env       one rollout's env steps alone (random commands), best of 4
  rollout   the rollout alone, best of 4;   learner  the learner alone on its trajectory, best of 4
  fusion    ``scan_fusion.step`` for 32 envs (K = 3 history filled), ms per control step
  shield    ``shield.filter_batch`` for 32 envs, ms per control step

Writes experiments/results/bench_ab.json (every round of both sides, the machine and the load),
rewritten after each round.
Run it on a quiet machine.
"""

import argparse
import json
import os
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

# this checkout's bench helpers (the child imports them too: its sys.path[0] is this folder)
from bench_train import best_of, cpu_model, env_stepping_s, rollout_and_learner  # noqa: E402

ROOT = Path(__file__).resolve().parent.parent


def per_call_s(f, args, repeats=10, inner=20):
    """Best-of wall seconds per call of a fast jitted ``f``, timed over ``inner`` calls."""
    return best_of(lambda *a: [f(*a) for _ in range(inner)][-1], args, repeats)[0] / inner


def measure(config: str, overrides: list[str]) -> dict:
    """Timings of the build on sys.path (run in a child process)."""
    import jax
    import jax.numpy as jnp

    import qsne_jax
    from qsne_jax.agent import scan_fusion, shield
    from qsne_jax.compile_cache import enable_compilation_cache
    from qsne_jax.config import load_config
    from qsne_jax.train import ppo
    from qsne_jax.train.loop import Trainer

    enable_compilation_cache()
    cfg = load_config(config, overrides)
    t0 = time.perf_counter()
    trainer = Trainer(cfg, [0])
    t1 = time.perf_counter()
    ts = jax.block_until_ready(trainer.init())
    t2 = time.perf_counter()
    # the chunk a run compiles, of log.updates_per_chunk updates: the one-update chunk timed
    # before was, for a static scan, a loop of trip count 1, which XLA may inline
    per_chunk = cfg.log.updates_per_chunk
    try:  # since the chunk program takes its update count as an argument
        args = (jnp.int32(per_chunk),)
        lowered = trainer.chunk_fn(per_chunk).lower(ts, *args)
    except (TypeError, ValueError):  # a base from before (on several devices: a shard_map spec error)
        args = ()
        lowered = trainer.chunk_fn(per_chunk).lower(ts)
    t3 = time.perf_counter()
    chunk = lowered.compile()
    cold = dict(construct_s=t1 - t0, init_s=t2 - t1, lower_s=t3 - t2, compile_s=time.perf_counter() - t3)
    ts, _ = chunk(ts, *args)
    jax.block_until_ready(ts)
    update_s = float("inf")
    for _ in range(4):
        t0 = time.perf_counter()
        ts, _ = chunk(ts, *args)
        jax.block_until_ready(ts)
        update_s = min(update_s, (time.perf_counter() - t0) / per_chunk)
    rollout_s, learner_s, _, _ = rollout_and_learner(trainer, ts, cfg, seeds=1, repeats=4)
    env_s = env_stepping_s(trainer, ts, cfg, seeds=1, repeats=4)

    b, k = 32, jax.random.split(jax.random.PRNGKey(0), 3)
    scan = jax.random.uniform(k[0], (b, 720), minval=-1.0, maxval=8.0)  # about 1 in 9 null
    state = scan_fusion.init_state(3, (b,))
    state = state._replace(valid=jnp.ones_like(state.valid), points_xy=3.0 * jax.random.normal(k[1], state.points_xy.shape))
    fuse = jax.jit(jax.vmap(lambda s, x, v, r: scan_fusion.step(s, x, v, r, cfg.sim.ctrl_dt_s)))
    fusion_ms = 1e3 * per_call_s(fuse, (state, scan, jnp.full((b, 2), 0.5), jnp.zeros((b,), bool)))
    cmd = jax.random.uniform(k[2], (b, 2))
    filt = jax.jit(lambda s, c: shield.filter_batch(s, c, cfg.sim.max_v_mps, cfg.sim.max_w_radps))
    shield_ms = 1e3 * per_call_s(filt, (jnp.abs(scan) + 0.3, cmd))
    n = ppo.samples_per_update(cfg)
    return dict(build=str(Path(qsne_jax.__file__).parent.parent), overrides=overrides, chunk_updates=per_chunk, update_s=update_s, steps_per_s=n / update_s,
                rollout_s=rollout_s, learner_s=learner_s, env_s=env_s, cold=cold, fusion_ms_per_step_32_envs=fusion_ms,
                shield_ms_per_step_32_envs=shield_ms)


def run_side(root: Path, config: str, overrides: list[str]) -> dict:
    with tempfile.TemporaryDirectory() as cache:  # every side compiles cold
        env = dict(os.environ, PYTHONPATH=str(root), QSNE_JAX_CACHE=cache)
        done = subprocess.run([sys.executable, str(Path(__file__).resolve()), "--measure", "--config", config,
                               "--set", *overrides],
                              cwd=root, env=env, capture_output=True, text=True)
    if done.returncode != 0:
        raise RuntimeError(f"measuring {root} failed (exit {done.returncode}):\n{done.stderr[-4000:]}")
    return json.loads(done.stdout.strip().splitlines()[-1])


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--base", help="git commit to compare against")
    ap.add_argument("--rounds", type=int, default=2)
    ap.add_argument("--config", default=str(ROOT / "configs" / "qsne.toml"))
    ap.add_argument("--base-set", nargs="*", default=[], help="config overrides for the base side only")
    ap.add_argument("--set", nargs="*", default=[], help="config overrides for this checkout's side only")
    ap.add_argument("--measure", action="store_true", help=argparse.SUPPRESS)  # the child's entry
    ap.add_argument("--out", default=str(ROOT / "experiments" / "results" / "bench_ab.json"))
    args = ap.parse_args()
    if args.measure:
        print(json.dumps(measure(args.config, args.set)))
        return
    if not args.base:
        ap.error("--base COMMIT is required")
    config = str(Path(args.config).resolve())
    head = subprocess.run(["git", "rev-parse", "HEAD"], cwd=ROOT, check=True, capture_output=True, text=True).stdout.strip()
    base = subprocess.run(["git", "rev-parse", args.base], cwd=ROOT, check=True, capture_output=True, text=True).stdout.strip()
    dirty = bool(subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"], cwd=ROOT, check=True,
                                capture_output=True, text=True).stdout.strip())
    # a SIGTERM (kill, a timeout) unwinds like Ctrl-C, so the worktree below is removed and the
    # running child killed
    signal.signal(signal.SIGTERM, lambda *_: sys.exit(143))
    load0 = os.getloadavg()[0]
    rounds = []

    def write():  # after every round, so an interrupted A/B keeps the rounds it finished
        result = dict(base=base, this=head, this_has_uncommitted_changes=dirty, config=Path(args.config).name,
                      base_set=args.base_set, set=args.set,
                      machine=dict(cpu_model=cpu_model(), cores=os.cpu_count(), load_avg_1min_start=load0,
                                   load_avg_1min_end=os.getloadavg()[0]),
                      rounds=rounds)
        Path(args.out).parent.mkdir(parents=True, exist_ok=True)
        Path(args.out).write_text(json.dumps(result, indent=2))

    with tempfile.TemporaryDirectory() as tmp:
        wt = Path(tmp) / "base"
        subprocess.run(["git", "worktree", "add", "--detach", str(wt), base], cwd=ROOT, check=True, capture_output=True)
        try:
            for i in range(args.rounds):
                # the order alternates: a build timed second in every round met a VM that had
                # drifted in the meantime (its cold compile was longer in 4 of 4 rounds)
                sides = [("base", wt), ("this", ROOT)][:: 1 if i % 2 == 0 else -1]
                row = {name: run_side(build, config, args.base_set if name == "base" else args.set) for name, build in sides}
                row["first"] = sides[0][0]
                rounds.append(row)
                print(f"round {i + 1}: update {row['base']['update_s']:.3f} s -> {row['this']['update_s']:.3f} s "
                      f"({row['base']['steps_per_s']:,.0f} -> {row['this']['steps_per_s']:,.0f} env steps/s); "
                      f"fusion {row['base']['fusion_ms_per_step_32_envs']:.2f} -> {row['this']['fusion_ms_per_step_32_envs']:.2f} ms; "
                      f"shield {row['base']['shield_ms_per_step_32_envs']:.2f} -> {row['this']['shield_ms_per_step_32_envs']:.2f} ms; "
                      f"env {row['base']['env_s']:.3f} -> {row['this']['env_s']:.3f} s; cold compile "
                      f"{row['base']['cold']['compile_s']:.1f} -> {row['this']['cold']['compile_s']:.1f} s",
                      flush=True)
                write()
        finally:
            subprocess.run(["git", "worktree", "remove", "--force", str(wt)], cwd=ROOT, capture_output=True)


if __name__ == "__main__":
    main()
