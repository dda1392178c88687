"""End-to-end training throughput: env steps/s including the learner, where an update's time
goes, compile times, and the learner's FLOPs per env step.

    python experiments/bench_train.py [--config configs/qsne.toml] [--updates 6] [--seeds 1]
    python experiments/bench_train.py --config configs/lstm_td3.toml --out experiments/results/bench_train_lstm_td3.json

Parts, each jitted alone on the config's batch (best of ``--repeats``, wall clock), on the
trainer's devices as the update program runs them (several: a ``shard_map`` over the env split):
  env      the batched env (physics, LiDAR, degradation, auto-reset) stepping random commands
           for one rollout's T steps
  rollout  the trainer's rollout: env stepping + acting (semantic step, network, sampling) +
           bookkeeping; "acting" is rollout - env
  learner  GAE + epochs x minibatches of replay, loss, backward and Adam
  update   the trainer's jitted chunk per update (rollout + learner in one program); "rest" is
           what it takes beyond the two parts jitted alone (curriculum, metrics, fusion of the
           two into one program); "host" is the wall time per update of a ``qsne train`` run
           (one update per chunk: metrics to numpy, MCAP, progress line) beyond it
  without  the rollout and the learner again with one optional component removed (scan fusion
           with all that reads it, the shield, the shield teacher, the clearance input, the conv
           scan features, the semantic module, the PQC encoder; those the config has on): what
           each costs, by difference
FLOPs: XLA's cost analysis of the compiled learner (multiply-add = 2) counts each loop body
once (not times its trip count: epochs x minibatches x T), so it is a lower bound. Compile: point QSNE_JAX_CACHE at an empty folder for the cold time; the
warm time is the same program compiled again, read from that cache.
Writes experiments/results/bench_train.json (``--out``); run it on a quiet machine (the JSON
records the load average).
"""

import argparse
import json
import os
import platform
import shutil
import tempfile
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import PartitionSpec as P

from qsne_jax.compile_cache import enable_compilation_cache
from qsne_jax.config import load_config, with_overrides
from qsne_jax.env.episodes import command_box
from qsne_jax.env.rollout import rollout
from qsne_jax.logs.mcap_read import McapLogReader
from qsne_jax.train import ppo, td3_loop
from qsne_jax.train.loop import Trainer, train
from qsne_jax.provenance import cpu_model, provenance

ROOT = Path(__file__).resolve().parent.parent


def best_of(f, args, repeats):
    out = f(*args)
    jax.block_until_ready(out)
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        out = f(*args)
        jax.block_until_ready(out)
        times.append(time.perf_counter() - t0)
    return min(times), out


# Optional parts of the network and the acting, each removed alone (the fusion takes the shield
# with it: the shield refuses the raw scan).
COMPONENTS = {
    # scan fusion and everything that reads the fused scan
    "scan_fusion": ("agent.scan_fusion_scans=0", "agent.shield=false", "agent.clearance_input=false",
                    "ppo.shield_teacher_coef=0"),
    "shield": ("agent.shield=false",),
    "shield_teacher": ("ppo.shield_teacher_coef=0",),
    "clearance_input": ("agent.clearance_input=false",),
    "conv_scan_features": ('agent.scan_features="off"',),
    "semantic": ('semantic.mode="off"',),
    "pqc_encoder": ('agent.encoder="none"', "agent.odometry_input=false"),
}


def rollout_and_learner(trainer, ts, cfg, seeds: int, repeats: int):
    """Best-of wall seconds of one rollout and of one learner call on its trajectory, each
    jitted alone as the update program runs it: on several devices a ``shard_map`` over the
    trainer's env split (jitted plainly on the split state, XLA partitioned them itself, and the
    learner took 0.52-0.62 s where it takes 0.31-0.34 s in the update; 2026-12-24). Also the
    jitted learner and its inputs (for XLA's cost analysis)."""
    auto, tables = trainer.auto, trainer.tables
    axis = "dev" if trainer.n_devices > 1 else None
    keys = jax.random.split(jax.random.PRNGKey(0), seeds)

    def roll(ts):
        _, traj, last_value, _ = ppo.rollout(ts.params, ts.runner, cfg, auto, tables, axis)
        return traj, last_value

    def learn(ts, traj, last_value):
        return jax.vmap(ppo.learn, (0, 0, 0, 1, 0, 0, None, None, None))(
            ts.params, ts.opt, ts.runner.agent.net, traj, last_value, keys, cfg, tables, axis)

    if axis is not None:  # the chunk program's own specs and mesh (train/program.py)
        spec, mesh = trainer.state_spec(trainer.state_template()), trainer._mesh()
        traj_spec, value_spec = P(None, None, axis), P(None, axis)  # (T, S, B, ...), (S, B)
        roll = jax.shard_map(roll, mesh=mesh, in_specs=(spec,), out_specs=(traj_spec, value_spec), check_vma=False)
        learn = jax.shard_map(learn, mesh=mesh, in_specs=(spec, traj_spec, value_spec), out_specs=P(), check_vma=False)
    roll, learn = jax.jit(roll), jax.jit(learn)
    rollout_s, (traj, last_value) = best_of(roll, (ts,), repeats)
    learner_s, _ = best_of(learn, (ts, traj, last_value), repeats)
    return rollout_s, learner_s, learn, (traj, last_value)


def env_stepping_s(trainer, ts, cfg, seeds: int, repeats: int) -> float:
    """Best-of seconds of one rollout's env steps alone (uniform random commands, auto-reset),
    all seeds' envs as one batch, split over the devices as in the update program."""
    lo, hi = command_box(cfg.sim)
    axis = "dev" if trainer.n_devices > 1 else None

    def env_only(env):  # (S, B, ...) envs, B this device's slice
        s, b = env.obs.shape[:2]
        flat = jax.tree.map(lambda x: x.reshape((s * b,) + x.shape[2:]), env)
        key = jax.random.PRNGKey(1)
        if axis is not None:
            key = jax.random.fold_in(key, jax.lax.axis_index(axis))

        def act(u, state, k):
            return u, jax.random.uniform(k, (s * b, 2), minval=lo, maxval=hi), ()

        def record(u, state, a, aux, nxt):
            return nxt, u, None

        return rollout(act, trainer.auto.step, record, flat, (), jax.random.split(key, cfg.ppo.rollout_steps))[0][0]

    if axis is not None:
        env_spec = trainer.state_spec(trainer.state_template()).runner.env
        env_only = jax.shard_map(env_only, mesh=trainer._mesh(), in_specs=(env_spec,), out_specs=P(axis), check_vma=False)
    return best_of(jax.jit(env_only), (ts.runner.env,), repeats)[0]


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--config", default=str(ROOT / "configs" / "qsne.toml"))
    ap.add_argument("--set", nargs="*", default=[], dest="overrides")
    ap.add_argument("--updates", type=int, default=6, help="updates timed in the jitted chunk")
    ap.add_argument("--seeds", type=int, default=1)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--out", default=str(ROOT / "experiments" / "results" / "bench_train.json"))
    args = ap.parse_args()
    enable_compilation_cache()
    load0 = os.getloadavg()[0]
    cfg = load_config(args.config, args.overrides)
    if cfg.algorithm != "ppo":
        return bench_td3(args, cfg, load0)
    t0 = time.perf_counter()
    trainer = Trainer(cfg, list(range(args.seeds)))
    ts = trainer.place(trainer.init())  # where the chunk program keeps it (split over devices)
    jax.block_until_ready(ts)
    init_s = time.perf_counter() - t0
    n_step = ppo.samples_per_update(cfg) * args.seeds

    # the whole update, as `qsne train` runs it (chunks of updates in one program)
    chunk, one = trainer.chunk_fn(1), jnp.int32(1)  # the program of one update, run once
    t0 = time.perf_counter()
    compiled = chunk.lower(ts, one).compile()
    compile_s = time.perf_counter() - t0
    # the same program again, as a second `qsne train` meets it: JAX's in-process caches
    # cleared, so it is read back from the persistent compilation cache
    jax.clear_caches()
    t0 = time.perf_counter()
    chunk.lower(ts, one).compile()
    warm_compile_s = time.perf_counter() - t0
    # placed before each call, as `run_updates` does: on several devices the chunk returns
    # zero-size leaves (e.g. MJX's eq_active) replicated, not split as the program takes them
    ts, _ = compiled(trainer.place(ts), one)
    jax.block_until_ready(ts)
    t0 = time.perf_counter()
    for _ in range(args.updates):
        ts, _ = compiled(trainer.place(ts), one)
    jax.block_until_ready(ts)
    update_s = (time.perf_counter() - t0) / args.updates

    # parts
    rollout_s, learner_s, learn, (traj, last_value) = rollout_and_learner(trainer, ts, cfg, args.seeds, args.repeats)
    cost = learn.lower(ts, traj, last_value).compile().cost_analysis()
    cost = cost[0] if isinstance(cost, (list, tuple)) else cost
    # a shard_map program is one device's share: the learner's FLOPs are n_devices times it
    learner_flops = float(cost.get("flops", float("nan"))) * trainer.n_devices
    env_s = env_stepping_s(trainer, ts, cfg, args.seeds, args.repeats)

    # what each optional component costs: the rollout and the learner with it removed
    without = {}
    for name, removal in COMPONENTS.items():
        c = with_overrides(cfg, removal)
        if c == cfg:
            continue  # already off in this config
        tr = Trainer(c, list(range(args.seeds)))
        r_s, l_s, _, _ = rollout_and_learner(tr, tr.place(tr.init()), c, args.seeds, args.repeats)
        without[name] = dict(overrides=list(removal), rollout_s=r_s, learner_s=l_s)

    # host work: a short `qsne train` into a scratch folder, one update per chunk; the MCAP stamps
    # of consecutive updates (after the first, which compiles) give its wall time per update
    tmp = Path(tempfile.mkdtemp())
    n_host = 5
    small = load_config(args.config, [*args.overrides, f"ppo.total_steps={n_host * ppo.samples_per_update(cfg)}",
                                      "log.updates_per_chunk=1", "log.checkpoint_every_updates=100"])
    train(small, list(range(args.seeds)), tmp / "run", quiet=True)
    stamps = sorted(McapLogReader(tmp / "run" / "train.mcap").update_times_ns().values())
    train_update_s = float(np.median(np.diff(stamps))) / 1e9
    shutil.rmtree(tmp, ignore_errors=True)

    result = dict(
        provenance=provenance(),
        machine=dict(cpu=platform.processor() or platform.machine(), cpu_model=cpu_model(), cores=os.cpu_count(), jax=jax.__version__,
                     devices=trainer.n_devices, load_avg_1min_start=load0, load_avg_1min_end=os.getloadavg()[0]),
        config=Path(args.config).name, overrides=args.overrides, seeds=args.seeds,
        ppo=dict(num_envs=cfg.ppo.num_envs, rollout_steps=cfg.ppo.rollout_steps, epochs=cfg.ppo.epochs,
                 num_minibatches=cfg.ppo.num_minibatches, recon_rays=cfg.ppo.recon_rays),
        env_steps_per_update=n_step,
        steps_per_s_including_learner=n_step / update_s,
        update_s=update_s,
        breakdown_s=dict(env_stepping=env_s, acting=max(rollout_s - env_s, 0.0), learner=learner_s,
                         rest_of_update_program=update_s - rollout_s - learner_s,
                         host=train_update_s - update_s),
        qsne_train_s_per_update=train_update_s,
        rollout_s=rollout_s,
        without_component_s=without,
        learner_flops_per_update_xla_loop_bodies_once=learner_flops,
                compile_s=dict(update_program=compile_s, update_program_warm_cache=warm_compile_s, cache_dir=os.environ.get("QSNE_JAX_CACHE", "~/.cache/qsne_jax/xla")),
        init_s=init_s,
    )
    print(json.dumps(result, indent=2))
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(json.dumps(result, indent=2))


def bench_td3(args, cfg, load0: float) -> None:
    """The TD3 baselines (``algorithm`` lstm_td3 / risk_td3): one iteration (num_envs x
    update_every env steps, then the learner burst) as ``qsne train`` runs it, and its two parts
    jitted alone: collecting (env stepping, features, acting, replay writes) and the learner."""
    seeds = list(range(args.seeds))
    trainer = td3_loop.TD3Trainer(cfg, seeds)
    ts = trainer.init()
    t0 = time.perf_counter()
    ts, _ = trainer.run_updates(ts, 1)  # compiles
    jax.block_until_ready(ts)
    compile_s = time.perf_counter() - t0
    t0 = time.perf_counter()
    for _ in range(args.updates):
        ts, _ = trainer.run_updates(ts, 1)
    jax.block_until_ready(ts)
    iter_s = (time.perf_counter() - t0) / args.updates
    collect = jax.jit(lambda ts: td3_loop.collect(ts, cfg, trainer.auto))
    collect_s, _ = best_of(collect, (ts,), args.repeats)
    keys = jax.random.split(jax.random.PRNGKey(0), args.seeds)
    learn = jax.jit(lambda ts: jax.vmap(lambda st, buf, k, e: td3_loop.learn(st, buf, k, e, cfg))(
        ts.learner, ts.replay, keys, jnp.full_like(ts.env_steps, cfg.td3.update_after)))
    learner_s, _ = best_of(learn, (ts,), args.repeats)
    n_step = td3_loop.steps_per_iteration(cfg) * args.seeds
    result = dict(
        provenance=provenance(),
        machine=dict(cpu=platform.processor() or platform.machine(), cpu_model=cpu_model(), cores=os.cpu_count(), jax=jax.__version__,
                     load_avg_1min_start=load0, load_avg_1min_end=os.getloadavg()[0]),
        config=Path(args.config).name, overrides=args.overrides, seeds=args.seeds, algorithm=cfg.algorithm,
        td3=dict(num_envs=cfg.td3.num_envs, update_every=cfg.td3.update_every, batch_size=cfg.td3.batch_size,
                 hist_len=cfg.td3.hist_len, learner_steps_per_iteration=td3_loop.learner_steps(cfg)),
        env_steps_per_iteration=n_step,
        steps_per_s_including_learner=n_step / iter_s,
        iteration_s=iter_s,
        breakdown_s=dict(collect=collect_s, learner=learner_s, learner_per_step_ms=1e3 * learner_s / td3_loop.learner_steps(cfg)),
        compile_and_first_iteration_s=compile_s,
    )
    print(json.dumps(result, indent=2))
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(json.dumps(result, indent=2))


if __name__ == "__main__":
    main()
