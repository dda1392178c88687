"""Shared test setup: JAX's persistent compilation cache (compile is the main cost of this suite
on 2 cores) and float32 everywhere."""

import os
from pathlib import Path

import jax
import pytest

_CACHE = os.environ.get("QSNE_JAX_CACHE", str(Path(__file__).resolve().parent.parent / ".jax_cache"))
jax.config.update("jax_compilation_cache_dir", _CACHE)
jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.5)


# A training config small enough to compile and run in seconds-to-a-minute: 4 envs x 8 steps,
# 2 epochs x 2 minibatches, 3 updates. Shared so the compiled program is reused (cache hits).
TINY_TRAIN = ["world.name=lab", "ppo.num_envs=4", "ppo.rollout_steps=8", "ppo.epochs=2", "ppo.num_minibatches=2",
              "ppo.total_steps=96", "log.updates_per_chunk=1", "log.checkpoint_every_updates=1"]


@pytest.fixture(scope="session")
def tiny_train():
    return list(TINY_TRAIN)
