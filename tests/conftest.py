"""Shared test setup: JAX's persistent compilation cache and cheaper XLA compiles (compile is the
main cost of this suite on 2 cores), and float32 everywhere."""

import os
from pathlib import Path

# LLVM at -O0 for the tests' programs: compiling, not running, is what this suite spends its time
# on (tiny batches), and -O0 roughly halves XLA's CPU compile time (the tiny training chunk: 28 s
# -> 17 s). Set before the first computation initialises the backend; subprocesses inherit it.
if "xla_backend_optimization_level" not in os.environ.get("XLA_FLAGS", ""):
    os.environ["XLA_FLAGS"] = (os.environ.get("XLA_FLAGS", "") + " --xla_backend_optimization_level=0").strip()
# XLA's older loop emitters for fused elementwise ops instead of its MLIR fusion emitters: they
# compile faster (a cold test_loop resume test 23-31 s against 31-40 s, five alternating fresh
# processes on 2 cores) and the suite's tiny programs do not notice that they run slower (the
# full-QSNE update ran ~20 % slower with them, so training keeps the default).
if "xla_cpu_use_fusion_emitters" not in os.environ["XLA_FLAGS"]:
    os.environ["XLA_FLAGS"] += " --xla_cpu_use_fusion_emitters=false"

# One host device, not one per core (qsne_jax/devices.py): the suite's programs are tiny, and a
# second device costs init and compile time in every test; the split is tested where it is the
# subject (tests/test_devices.py, tests/train/test_sharding.py). Subprocesses inherit it.
if "xla_force_host_platform_device_count" not in os.environ["XLA_FLAGS"]:
    os.environ["XLA_FLAGS"] += " --xla_force_host_platform_device_count=1"

import jax
import pytest

TESTS = Path(__file__).resolve().parent
# The test files that take longest from a cold cache (measured with --durations on 2 workers),
# longest first. They are scheduled first so that under `--dist loadfile` the two workers end
# together instead of one running a heavy file alone at the end (collection order is
# alphabetical, which put the training tests last).
HEAVY_FIRST = ("train/test_ppo.py", "train/test_td3_loop.py", "env/test_nav.py", "test_cli.py", "ablate/test_runner.py",
               "experiments/test_peer_brax_ppo.py", "baselines/test_run.py", "ablate/test_cells.py",
               "train/test_sharding.py", "agent/test_policy.py", "env/test_episodes.py", "evaluate/test_trials.py",
               "agent/test_shield.py", "env/test_bench.py", "agent/test_scan_fusion.py", "sim/test_model.py",
               "train/test_loop.py", "slam/test_online.py")


def pytest_collection_modifyitems(config, items):
    rank = {f: i for i, f in enumerate(HEAVY_FIRST)}
    items.sort(key=lambda it: rank.get(it.path.resolve().relative_to(TESTS).as_posix(), len(rank)))

_CACHE = os.environ.get("QSNE_JAX_CACHE", str(TESTS.parent / ".jax_cache"))
jax.config.update("jax_compilation_cache_dir", _CACHE)
jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.5)


# A training config small enough to compile and run in seconds-to-a-minute: 4 envs x 8 steps,
# 2 epochs x 2 minibatches, 3 updates, in chunks of 2 (so a run ends with a shorter chunk, which
# runs in the same program). Shared so the compiled program is reused (cache hits).
TINY_TRAIN = ["world.name=lab", "ppo.num_envs=4", "ppo.rollout_steps=8", "ppo.epochs=2", "ppo.num_minibatches=2",
              "ppo.total_steps=96", "log.updates_per_chunk=2", "log.checkpoint_every_updates=1"]


@pytest.fixture(scope="session")
def tiny_train():
    return list(TINY_TRAIN)


# The paper's network and learner (configs/paper.toml) on one layout at a small budget: what most
# component tests run on, so each component is checked without the deviations switched on around
# it; the shipped defaults (what `qsne train` runs) are tested through the CLI and their own tests.
PAPER_SMALL = ("world.num_layouts=1", "ppo.epochs=4", "ppo.total_steps=100000")


def paper_config(overrides=()):
    from qsne_jax.config import load_config

    return load_config("paper", list(PAPER_SMALL) + list(overrides))
