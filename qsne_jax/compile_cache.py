"""JAX's persistent compilation cache for every entry point (``qsne``, the ablation cells, the
experiments): a second run of the same program skips XLA compilation."""

from __future__ import annotations

import os
from pathlib import Path


def enable_compilation_cache() -> None:
    """Cache compiled programs under ``$QSNE_JAX_CACHE`` (default ~/.cache/qsne_jax/xla)."""
    import jax  # here, not at the top: ``qsne --help`` imports this module and needs no JAX

    cache_dir = os.environ.get("QSNE_JAX_CACHE", str(Path.home() / ".cache" / "qsne_jax" / "xla"))
    jax.config.update("jax_compilation_cache_dir", cache_dir)
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.5)
