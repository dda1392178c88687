"""One XLA CPU device per core, by default, for every process that imports ``qsne_jax``.

On a CPU, JAX shows one device, and its programs leave most of a rollout step's small ops on one
thread. With one device per core, the trainer's ``shard_map`` (``train/program.py``) steps each
slice of the env batch, and replays its minibatches, on its own core. On this project's 2-core
VM the full-QSNE update program was faster on two devices in 8 of 9 alternating A/Bs, by ~10 %
(up to 37 %), and slower in one plain back-to-back pair, at the price of a few seconds more
compile and init (docs/performance.md, experiments/bench_devices.py).

XLA reads the device count once, when the backend starts, so this has to run before the first
JAX computation: ``qsne_jax/__init__.py`` calls it. A count chosen already wins (one in
``XLA_FLAGS``, so ``--xla_force_host_platform_device_count=1`` keeps one device;
``JAX_NUM_CPU_DEVICES``; an ``XLA_FLAGS`` naming a flag file), and a backend that has already
started is not changed. Parallel study cells share the count (``ablate/runner._worker_init``).
GPUs are unaffected: the flag only splits the host platform.
"""

from __future__ import annotations

import os

FLAG = "--xla_force_host_platform_device_count"


def cores() -> int:
    """CPU cores this process may run on."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # not on Linux
        return os.cpu_count() or 1


def host_device_count(environ=os.environ) -> int | None:
    """The host device count ``XLA_FLAGS`` names (the last one, as XLA reads it), else None."""
    n = None
    for word in environ.get("XLA_FLAGS", "").split():
        if word.startswith(FLAG + "="):
            try:
                n = int(word.split("=", 1)[1].strip("'\""))
            except ValueError:
                n = None  # XLA will reject it itself, with its own message
    return n


def set_host_device_count(n: int, environ=os.environ) -> None:
    """``XLA_FLAGS`` with its host device count set to ``n`` (other flags kept)."""
    words = [w for w in environ.get("XLA_FLAGS", "").split() if not w.startswith(FLAG + "=")]
    environ["XLA_FLAGS"] = " ".join([*words, f"{FLAG}={n}"])


def split_host_per_core(environ=os.environ) -> None:
    """Sets ``FLAG=<cores>`` in ``environ["XLA_FLAGS"]``, unless the device count is chosen
    already: a count in ``XLA_FLAGS``, ``JAX_NUM_CPU_DEVICES``, or an ``XLA_FLAGS`` that is a
    flag file's path (XLA reads flags from the file then)."""
    flags = environ.get("XLA_FLAGS", "").strip()
    if FLAG in flags or "JAX_NUM_CPU_DEVICES" in environ or (flags and not flags.startswith("-")):
        return
    set_host_device_count(cores(), environ)
