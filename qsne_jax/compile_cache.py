"""How programs are compiled: JAX's persistent compilation cache for every entry point (``qsne``,
the ablation cells, the experiments), so a second run of the same program skips XLA
compilation; and ``jit_once`` for the programs a run executes once."""

from __future__ import annotations

import os
from pathlib import Path


def enable_compilation_cache() -> None:
    """Cache compiled programs under ``$QSNE_JAX_CACHE`` (default ~/.cache/qsne_jax/xla)."""
    import jax  # here, not at the top: ``qsne --help`` imports this module and needs no JAX

    cache_dir = os.environ.get("QSNE_JAX_CACHE", str(Path.home() / ".cache" / "qsne_jax" / "xla"))
    jax.config.update("jax_compilation_cache_dir", cache_dir)
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.5)


def jit_once(fun):
    """``jax.jit(fun)`` with LLVM at -O0, for a program a run executes once (a trainer's param
    init and env reset): the run waits for its compile, not its execution. On the full-QSNE
    config ``Trainer.init`` drops from 8-10 s to ~6 s of wall time on 2 cores, its compiles from
    11-12 s to ~7.5 s of CPU (two cold starts each, a scratch A/B on a quiet VM; at -O0 the update
    program ran 5x slower, so it is compiled as usual)."""
    import jax

    return jax.jit(fun, compiler_options={"xla_backend_optimization_level": 0})
