"""The training job: jitted chunks of PPO updates, vmapped over seeds, with a host loop between
chunks that only reports progress, logs MCAP and writes checkpoints.

What the run leaves on disk is ``train/run_folder.py``. Ctrl-C stops after the chunk in
flight: the last finished state is checkpointed and the MCAP file finished.

Devices: with several devices (one per core on a CPU by default, ``qsne_jax/devices.py``; or
GPUs) the env batch of every seed is split over them with ``shard_map``
(``Trainer.state_spec``, ``train/program.py``): each device steps its envs and replays its
minibatch slices; gradients and metrics are averaged across devices (``pmean``), params stay
replicated. A multi-host run is the same program after ``jax.distributed.initialize()``.
"""

from __future__ import annotations

import functools
import json
import signal
import sys
import time
from pathlib import Path

import jax
import jax.numpy as jnp
from jax.sharding import PartitionSpec as P
import numpy as np

from qsne_jax.agent.semantic_cache import load_tables
from qsne_jax.config import Config, ConfigError, to_dict
from qsne_jax.env.nav import NavEnv
from qsne_jax.env.wrappers import BatchedAutoReset
from qsne_jax.logs.mcap_log import TrainLogWriter
from qsne_jax.train import checkpoint, ppo, run_folder, td3_loop
from qsne_jax.train.program import ChunkedTrainer


_clock = time.perf_counter  # the run's wall clock (a test replaces it)


def env_split(cfg: Config, n_devices: int) -> int:
    """The most of ``n_devices`` that cut ``ppo.num_envs`` into equal slices of whole minibatches."""
    p = cfg.ppo
    return max(d for d in range(1, n_devices + 1) if p.num_envs % d == 0 and (p.num_envs // d) % p.num_minibatches == 0)


class Trainer(ChunkedTrainer):
    """Compiled PPO training program for one config and a list of seeds (``train/program.py``)."""

    def __init__(self, cfg: Config, seeds: list[int]):
        super().__init__(cfg, seeds)
        self.env = NavEnv(cfg)
        self.auto = BatchedAutoReset(self.env, cfg.ppo.num_envs)
        self.tables = load_tables(cfg)
        self.n_updates = ppo.num_updates(cfg)
        self.samples_per_update = ppo.samples_per_update(cfg)

    def init_params_one(self, key) -> dict:
        return ppo.init_params(key, self.cfg, self.tables)

    def init_one(self, seed_key, params):
        return ppo.init_train_state(seed_key, params, self.cfg, self.auto)

    def update(self, ts: ppo.TrainState, axis):
        return ppo.update(ts, self.cfg, self.auto, self.tables, axis)

    @property
    def n_devices(self) -> int:
        """Devices the env batch is split over: the most of ``jax.devices()`` that split
        ``ppo.num_envs`` into equal slices ``ppo.num_minibatches`` divides (1: everything on the
        default device)."""
        p = self.cfg.ppo
        n = len(jax.devices())
        d = env_split(self.cfg, n)
        if jax.process_count() > 1 and d != n:  # a subset of the devices would leave hosts out
            raise ConfigError(f"{n} devices over {jax.process_count()} hosts: ppo.num_envs ({p.num_envs}) must split "
                              f"into {n} equal slices that ppo.num_minibatches ({p.num_minibatches}) divides")
        return d

    def state_spec(self, template):
        """The env axis (axis 1 of every runner leaf but the key and curriculum counts) split
        over the devices; the rest replicated."""
        envs = P(None, "dev")
        return ppo.TrainState(
            params=jax.tree.map(lambda _: P(), template.params),
            opt=jax.tree.map(lambda _: P(), template.opt),
            runner=ppo.RunnerState(
                env=jax.tree.map(lambda _: envs, template.runner.env),
                agent=jax.tree.map(lambda _: envs, template.runner.agent),
                reset=envs,
                stats=jax.tree.map(lambda _: envs, template.runner.stats),
                key=P(),
                curriculum_counts=P(),
            ),
            update=P(),
            env_steps=P(),
        )


def make_trainer(cfg: Config, seeds: list[int]):
    """The trainer of ``cfg.algorithm``: PPO (``Trainer``) or TD3 (``td3_loop.TD3Trainer``).

    The last one is kept: a run continued in the same process (stop, then ``resume``; a study
    resuming a cell) reuses its traced programs instead of tracing them again (seconds to tens
    of seconds). A trainer holds its config, env, compiled programs and, for PPO, the semantic
    tables as read when it was built; training state lives outside it."""
    return _trainer(cfg, tuple(seeds))


@functools.lru_cache(maxsize=1)
def _trainer(cfg: Config, seeds: tuple[int, ...]):
    return Trainer(cfg, list(seeds)) if cfg.algorithm == "ppo" else td3_loop.TD3Trainer(cfg, list(seeds))


def schedule(cfg: Config) -> tuple[int, int]:
    """(updates a run of ``cfg`` takes, env steps per update and seed), for its algorithm (a
    TD3 "update" is one iteration, ``td3_loop``)."""
    if cfg.algorithm == "ppo":
        return ppo.num_updates(cfg), ppo.samples_per_update(cfg)
    return td3_loop.num_iterations(cfg), td3_loop.steps_per_iteration(cfg)


def _progress(update: int, total: int, steps: int, total_steps: int, sps: float, metrics: dict) -> str:
    frac = update / total
    bar = "#" * int(24 * frac) + "-" * (24 - int(24 * frac))
    eta = (total_steps - steps) / sps if sps > 0 else float("nan")

    def fmt(name, spec):
        v = metrics.get(name)
        return "n/a" if v is None or not np.isfinite(v) else format(v, spec)

    return (
        f"[{bar}] update {update}/{total} steps {steps}/{total_steps} {sps:,.0f} steps/s "
        f"ETA {eta:,.0f}s | return {fmt('episodic_return', '.2f')} success {fmt('success_rate', '.0%')}"
    )


def train(
    cfg: Config,
    seeds: list[int],
    out_dir: str | Path,
    resume: bool = False,
    max_updates: int | None = None,
    quiet: bool = False,
) -> Path:
    """Train ``cfg`` for all ``seeds`` in one vmapped program; returns the run folder.

    ``max_updates`` stops early (tests, interruption drills); a later ``resume`` continues.
    Each checkpoint's meta holds ``train_wall_s``: the wall seconds of every part of the run up
    to it (construction and compile included), so a run killed without a chance to report
    (SIGKILL, a lost machine) still knows what its kept updates cost; the chunks it redoes count
    again, in the part that redid them.
    """
    t_start = _clock()
    out_dir = Path(out_dir)
    trainer = make_trainer(cfg, seeds)
    ckpt_dir = out_dir / "checkpoints"
    if resume:
        last = checkpoint.latest(out_dir)
        if last is None:
            raise FileNotFoundError(f"{out_dir}: no checkpoint to resume from")
        ts, meta = checkpoint.load(last, trainer.state_template())
        ts = jax.tree.map(jnp.asarray, ts)
        wall_before_s = meta.get("train_wall_s")  # None: a checkpoint from before it was recorded
        trained_on = meta.get("devices")  # not recorded before 2026-12-20
        if not quiet and trained_on not in (None, trainer.n_devices):
            # the env slices and their minibatches differ, and so does the rounding
            print(f"resuming a run trained on {trained_on} device(s) on {trainer.n_devices}: "
                  f"it continues correctly, but not bit for bit as it would have", flush=True)
        mcap_path = run_folder.train_log_path(out_dir, int(meta["update"]))
    else:
        run_folder.create(out_dir, cfg, seeds)
        wall_before_s = 0.0
        ts = trainer.init()
        mcap_path = run_folder.train_log_path(out_dir)

    if not quiet and trainer.n_devices > 1:
        print(f"env batch of each seed split over {trainer.n_devices} devices ({jax.devices()[0].platform})", flush=True)
    n_total = trainer.n_updates
    done = int(np.asarray(ts.update)[0])
    stop_at = n_total if max_updates is None else min(n_total, done + max_updates)
    k = max(1, cfg.log.updates_per_chunk)
    every = max(1, cfg.log.checkpoint_every_updates)
    total_steps = n_total * trainer.samples_per_update
    last_ckpt = done

    def save(ts):
        u = int(np.asarray(ts.update)[0])
        wall_s = None if wall_before_s is None else wall_before_s + _clock() - t_start
        checkpoint.save(ckpt_dir / f"ckpt_{u}.npz", ts, meta=dict(update=u, seeds=seeds, env_steps=int(np.asarray(ts.env_steps)[0]),
                                                                   devices=trainer.n_devices, train_wall_s=wall_s))
        if trainer.keep_checkpoints:
            checkpoint.prune(out_dir, trainer.keep_checkpoints)
        return u

    # SIGTERM as Ctrl-C, so a killed job still checkpoints and closes its MCAP file
    old = signal.signal(signal.SIGTERM, lambda *_: (_ for _ in ()).throw(KeyboardInterrupt()))
    interrupted = False
    with TrainLogWriter(mcap_path, metadata={"run": {"config": json.dumps(to_dict(cfg)), "seeds": json.dumps(seeds)}}) as log:
        try:
            while done < stop_at:
                n = min(k, stop_at - done)
                t0 = time.perf_counter()
                ts_next, metrics = trainer.run_updates(ts, n)
                metrics = jax.tree.map(np.asarray, metrics)
                dt = time.perf_counter() - t0
                sps = n * trainer.samples_per_update * len(seeds) / dt
                metrics["steps_per_s"] = np.full_like(metrics["step"], sps / len(seeds), dtype=np.float64)
                log.log_train_metrics_per_seed({k_: v for k_, v in metrics.items()}, seeds)
                # the state advances once its chunk's rows are logged: a Ctrl-C before this line
                # checkpoints the state before the chunk (rows and checkpoint agree; the resumed
                # run redoes the chunk, and readers keep a redone update's later rows)
                ts, done = ts_next, done + n
                if done - last_ckpt >= every or done == stop_at:
                    last_ckpt = save(ts)
                if not quiet:
                    last = {k_: float(np.nanmean(v[:, -1])) if np.isfinite(v[:, -1]).any() else None for k_, v in metrics.items()}
                    line = _progress(done, n_total, int(np.asarray(ts.env_steps)[0]), total_steps, sps / len(seeds), last)
                    print("\r" + line if sys.stdout.isatty() else line, end="" if sys.stdout.isatty() else "\n", flush=True)
        except KeyboardInterrupt:
            interrupted = True
            # a second Ctrl-C (or a study forwarding one) must not cut the checkpoint short
            held = signal.signal(signal.SIGINT, signal.SIG_IGN), signal.signal(signal.SIGTERM, signal.SIG_IGN)
            try:
                if not quiet:
                    print(f"\ninterrupted: checkpointing update {done}", flush=True)
                if done > last_ckpt:
                    save(ts)
            finally:
                signal.signal(signal.SIGINT, held[0])
                signal.signal(signal.SIGTERM, held[1])
        finally:
            signal.signal(signal.SIGTERM, old)
    if not quiet:
        print(f"\n{'stopped' if interrupted else 'done'}: {out_dir}", flush=True)
    return out_dir
