"""Host-side MCAP files: the robust file underneath every log (``McapFile``) and the training-
metrics log (``TrainLogWriter``). Evaluation episodes, drawn for Foxglove, are ``mcap_scene``.

Used by the trainer and the evaluator *between* jitted chunks, never inside ``jit``: every method
takes numpy arrays (or concrete ``jax.Array``s, which are copied to the host) and refuses tracers.

Encoding: every channel is ``json`` with a ``jsonschema`` schema (``foxglove_schemas``). JSON keeps
the files readable with nothing but the ``mcap`` package, and chunks are zstd-compressed
(``zstandard`` comes with ``mcap``), which takes most of JSON's size overhead back.

Training topics: ``/train/seed<s>/metrics`` (``qsne.TrainMetrics``), one message per PPO update
and seed (``log_train_metrics_per_seed``; the names are ``logs/metrics.py``), stamped with
wall-clock time.

Robustness: after every public call the current chunk is closed and the file flushed, so a run
killed at any point leaves a file whose complete chunks can be read back (``mcap_read`` falls back
to a sequential scan when the footer and summary are missing). ``finish()`` writes the summary;
it runs on ``with`` exit (Ctrl-C included) and at interpreter exit for writers left open.
"""

from __future__ import annotations

import atexit
import json
import math
import os
import time
import warnings
import weakref
from pathlib import Path
from typing import Any, Mapping, Sequence

import numpy as np
from mcap.writer import CompressionType, Writer

from qsne_jax.logs import foxglove_schemas as fs
from qsne_jax.logs.metrics import EXPECTED_NAN

NS_PER_S = 1_000_000_000

_OPEN_WRITERS: "weakref.WeakSet[McapFile]" = weakref.WeakSet()


@atexit.register
def _finish_open_writers() -> None:
    # A script that forgot finish() still leaves a complete file (not on SIGKILL: see module doc).
    for w in list(_OPEN_WRITERS):
        try:
            w.finish()
        except Exception:  # noqa: BLE001 - best effort at exit; the data chunks are on disk already
            pass


def _host(x: Any, name: str) -> np.ndarray:
    """Host numpy copy of ``x``; a clear error when called on a tracer (i.e. inside jit)."""
    if "Tracer" in type(x).__name__:
        raise TypeError(
            f"{name}: got a JAX tracer; the MCAP writer is host-side, call it between jitted "
            "chunks (on the outputs of the jitted function), not inside jit"
        )
    return np.asarray(x)


class McapFile:
    """One MCAP file being written: channels, JSON messages, metadata, flushing after every
    public call, and a summary on finish. Use as a context manager, or call ``finish()``. The
    writers of what goes in it are ``TrainLogWriter`` (below) and ``mcap_scene.EpisodeLogWriter``.

    Args:
      path: output file (parent folders are created).
      chunk_size_bytes: a chunk is closed early when it grows past this (uncompressed).
      compression: "zstd" (default), "lz4" or "none".
      fsync: also ``os.fsync`` after each flush (survives an OS crash, not only a killed process).
      metadata: optional ``{name: {key: str}}`` MCAP metadata records (e.g. the run's config).
    """

    def __init__(
        self,
        path: str | os.PathLike,
        *,
        chunk_size_bytes: int = 1 << 20,
        compression: str = "zstd",
        fsync: bool = False,
        metadata: Mapping[str, Mapping[str, str]] | None = None,
    ):
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        comp = {"zstd": CompressionType.ZSTD, "lz4": CompressionType.LZ4, "none": CompressionType.NONE}
        if compression not in comp:
            raise ValueError(f"compression must be one of {sorted(comp)}, got {compression!r}")
        self._file = open(self.path, "wb")
        self._writer = Writer(self._file, chunk_size=chunk_size_bytes, compression=comp[compression])
        self._writer.start(profile="", library="qsne_jax")
        self._fsync = fsync
        self._schema_ids: dict[str, int] = {}
        self._channel_ids: dict[str, int] = {}
        self._sequence: dict[int, int] = {}
        self._max_log_time_ns = -1
        self._warned_nonfinite: set[str] = set()
        self._finished = False
        _OPEN_WRITERS.add(self)
        for name, data in (metadata or {}).items():
            self.add_metadata(name, data)
        self.flush()

    # --- low level ---------------------------------------------------------------------------

    def _channel(self, topic: str, schema: dict) -> int:
        cid = self._channel_ids.get(topic)
        if cid is None:
            name = schema["title"]
            sid = self._schema_ids.get(name)
            if sid is None or name == "qsne.TrainMetrics":
                # The metrics schema lists the first message's keys, so it is one per topic.
                sid = self._writer.register_schema(
                    name, fs.JSON_SCHEMA_ENCODING, fs.schema_bytes(schema)
                )
                self._schema_ids.setdefault(name, sid)
            cid = self._writer.register_channel(topic, fs.JSON_MESSAGE_ENCODING, sid)
            self._channel_ids[topic] = cid
            self._sequence[cid] = 0
        return cid

    def _write_text(self, topic: str, schema: dict, text: str, log_time_ns: int) -> None:
        if self._finished:
            raise RuntimeError(f"{self.path}: writer already finished")
        cid = self._channel(topic, schema)
        t = int(log_time_ns)
        if t < 0:
            raise ValueError(f"log_time_ns must be >= 0, got {t}")
        self._writer.add_message(cid, t, text.encode(), t, self._sequence[cid])
        self._sequence[cid] += 1
        self._max_log_time_ns = max(self._max_log_time_ns, t)

    def write_json(self, topic: str, schema: dict, message: Mapping, log_time_ns: int) -> None:
        """Write one JSON message on ``topic`` (``schema``: a JSON Schema dict with a ``title``,
        the MCAP schema name). Does not flush; the public writers below do."""
        self._write_text(
            topic, schema, json.dumps(message, allow_nan=False, separators=(",", ":")), log_time_ns
        )

    def add_metadata(self, name: str, data: Mapping[str, str]) -> None:
        """An MCAP metadata record (string keys and values), e.g. the run's config as TOML."""
        self._writer.add_metadata(name, {str(k): str(v) for k, v in data.items()})
        self.flush()

    def flush(self) -> None:
        """Close the open chunk and push everything to the OS (and to disk with ``fsync``)."""
        if self._finished:
            return
        self._writer.flush()
        self._file.flush()
        if self._fsync:
            os.fsync(self._file.fileno())

    def finish(self) -> None:
        """Write the summary and footer and close the file. Idempotent; the file is closed even
        if writing the summary fails (the data chunks then still read back)."""
        if self._finished:
            return
        try:
            self._writer.finish()
            self._file.flush()
            if self._fsync:
                os.fsync(self._file.fileno())
        finally:
            self._finished = True
            self._file.close()
            _OPEN_WRITERS.discard(self)

    close = finish

    def __del__(self):
        # A writer dropped without finish(): still write the summary (best effort).
        try:
            self.finish()
        except Exception:  # noqa: BLE001 - never raise from a finalizer
            pass

    def __enter__(self):
        return self

    def __exit__(self, *exc) -> None:
        self.finish()

    # --- numbers ---------------------------------------------------------------------------

    def _number(self, key: str, v: Any) -> int | float | None:
        if isinstance(v, (bool, np.bool_)):
            return int(v)
        if isinstance(v, (int, np.integer)):
            return int(v)
        f = float(v)
        if math.isfinite(f):
            return f
        # NaN by design (a rate of an update where no episode ended: metrics.EXPECTED_NAN) is
        # quiet; any other non-finite number (a NaN PPO loss) is a fault worth seeing, once per name
        if key not in EXPECTED_NAN and key not in self._warned_nonfinite:
            warnings.warn(f"MCAP metrics: non-finite {key}={f} written as null", stacklevel=4)
            self._warned_nonfinite.add(key)
        return None


class TrainLogWriter(McapFile):
    """The training-metrics log of a run (``train.mcap``; ``train/run_folder.py``)."""

    def __init__(self, path: str | os.PathLike, **kwargs):
        super().__init__(path, **kwargs)
        self._last_train_time_ns: dict[str, int] = {}

    def log_train_metrics(
        self,
        metrics: Mapping[str, Any],
        *,
        topic: str = "/train/metrics",
        log_time_ns: int | None = None,
    ) -> int:
        """Write one ``/train/metrics`` message per PPO update.

        Args:
          metrics: flat ``{name: value}``; every value a number (python, numpy or a concrete
            jax scalar) for one update, or every value a (K,) array for the K updates of one
            jitted chunk. Ints stay ints; a non-finite float is written as ``null``. The names
            training writes are declared in ``logs/metrics.py``.
          topic: e.g. ``/train/seed3/metrics`` to keep seeds of a vmapped run apart.
          log_time_ns: stamp of the (last) update; default wall-clock now. The K updates of a
            chunk are spread evenly back to the previous call's stamp.
        Returns:
          the number of messages written (K).
        """
        if not metrics:
            raise ValueError("log_train_metrics: empty metrics")
        cols: dict[str, np.ndarray] = {}
        for k, v in metrics.items():
            if not isinstance(k, str):
                raise TypeError(f"metric names must be str, got {k!r}")
            a = _host(v, k)
            if a.dtype.kind not in "biuf":
                raise TypeError(f"metric {k!r}: expected numbers, got dtype {a.dtype}")
            if a.ndim > 1:
                raise ValueError(
                    f"metric {k!r}: shape {a.shape}; pass scalars or (K,) per update "
                    "(split seeds over topics)"
                )
            cols[k] = a
        lengths = {a.shape[0] for a in cols.values() if a.ndim == 1}
        if len(lengths) > 1 or (lengths and any(a.ndim == 0 for a in cols.values())):
            shapes = {k: a.shape for k, a in cols.items()}
            raise ValueError(f"metrics: every value must be a scalar or all the same (K,): {shapes}")
        k_updates = lengths.pop() if lengths else 1
        now = time.time_ns() if log_time_ns is None else int(log_time_ns)
        prev = self._last_train_time_ns.get(topic, now)
        times = [now] if k_updates == 1 else np.linspace(prev, now, k_updates + 1)[1:].astype(np.int64)
        if topic not in self._channel_ids:
            schema = fs.train_metrics_schema(list(cols))
        else:
            schema = {"title": "qsne.TrainMetrics"}  # channel exists: schema already registered
        for i in range(k_updates):
            msg = {k: self._number(k, (a if a.ndim == 0 else a[i]).item()) for k, a in cols.items()}
            self.write_json(topic, schema, msg, int(times[i]))
        self._last_train_time_ns[topic] = now
        self.flush()
        return k_updates

    def log_train_metrics_per_seed(
        self,
        metrics: Mapping[str, Any],
        seeds: Sequence[int],
        *,
        seed_axis: int = 0,
        log_time_ns: int | None = None,
    ) -> int:
        """Metrics of a ``vmap``-over-seeds run: every value has a seed axis of length
        ``len(seeds)`` at ``seed_axis`` (e.g. (S,) or (S, K)); seed ``s`` goes to topic
        ``/train/seed{s}/metrics`` with a ``seed`` key added. Returns messages written."""
        now = time.time_ns() if log_time_ns is None else int(log_time_ns)
        cols = {k: np.moveaxis(_host(v, k), seed_axis, 0) for k, v in metrics.items()}
        for k, a in cols.items():
            if a.shape[0] != len(seeds):
                raise ValueError(f"metric {k!r}: seed axis {a.shape[0]} != {len(seeds)} seeds")
        n = 0
        for i, seed in enumerate(seeds):
            per = {k: a[i] for k, a in cols.items()}
            k_updates = next((a.shape[0] for a in per.values() if a.ndim == 1), None)
            per["seed"] = np.full(k_updates, int(seed)) if k_updates else int(seed)
            topic = f"/train/seed{int(seed)}/metrics"
            n += self.log_train_metrics(per, topic=topic, log_time_ns=now)
        return n
