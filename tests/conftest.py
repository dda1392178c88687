"""Shared test setup: JAX's persistent compilation cache (compile is the main cost of this suite
on 2 cores) and float32 everywhere."""

import os
from pathlib import Path

import jax

_CACHE = os.environ.get("QSNE_JAX_CACHE", str(Path(__file__).resolve().parent.parent / ".jax_cache"))
jax.config.update("jax_compilation_cache_dir", _CACHE)
jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.5)
