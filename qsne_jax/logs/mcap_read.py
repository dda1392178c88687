"""Reading our MCAP logs back: messages, a summary, training metrics and evaluation episodes.

A finished file is read with the ``mcap`` library's seeking reader (summary and indexes). A file
whose writer never finished (Ctrl-C without cleanup, SIGKILL, a crash, a copy taken mid-run) has
no footer or summary; it is then read with the library's sequential ``StreamReader``, which needs
neither, and the scan stops at the first incomplete record: everything up to the last complete
chunk comes back and ``LogSummary.complete`` is False with the reason in ``note``.

Nothing here imports jax, so ``qsne inspect`` starts fast.
"""

from __future__ import annotations

import base64
import datetime
import json
import os
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Iterable, Iterator

import numpy as np
from mcap.reader import make_reader
from mcap.records import Channel, Message, Metadata, Schema
from mcap.stream_reader import StreamReader

from qsne_jax.errors import QsneError
from qsne_jax.logs import metrics
from qsne_jax.logs.mcap_log import NS_PER_S
from qsne_jax.logs.mcap_scene import NULL_RANGE_M

MCAP_MAGIC = b"\x89MCAP0\r\n"


class LogError(QsneError):
    """A file given as an MCAP log is not one."""

_MAGIC = bytes([137, 77, 67, 65, 80, 48, 13, 10])
_FOOTER_BYTES = 1 + 8 + 8 + 8 + 4  # opcode, length, summary_start, summary_offset_start, crc


@dataclass(frozen=True)
class LogMessage:
    """One decoded message. ``data`` is the parsed JSON (a dict)."""

    topic: str
    schema_name: str
    log_time_ns: int
    data: Any


@dataclass(frozen=True)
class ChannelInfo:
    id: int
    topic: str
    message_encoding: str
    schema_name: str
    schema_encoding: str
    schema: Any  # the parsed JSON schema, or None


@dataclass
class LogSummary:
    path: Path
    size_bytes: int
    channels: list[ChannelInfo]
    message_counts: dict[str, int]  # per topic
    start_time_ns: int | None
    end_time_ns: int | None
    complete: bool  # footer and summary present
    note: str = ""  # why the sequential fallback was used, and where it stopped
    metadata: dict[str, dict[str, str]] = field(default_factory=dict)

    @property
    def num_messages(self) -> int:
        return sum(self.message_counts.values())


def _has_footer(path: Path) -> bool:
    size = path.stat().st_size
    if size < 2 * len(_MAGIC) + _FOOTER_BYTES:
        return False
    with open(path, "rb") as f:
        f.seek(size - len(_MAGIC) - _FOOTER_BYTES)
        tail = f.read()
    return tail[-len(_MAGIC) :] == _MAGIC and tail[0] == 0x02  # opcode FOOTER


def _decode(schema: Schema | None, channel: Channel, message: Message) -> LogMessage:
    if channel.message_encoding != "json":
        raise ValueError(f"{channel.topic}: message encoding {channel.message_encoding!r} is not json")
    return LogMessage(
        channel.topic, schema.name if schema else "", message.log_time, json.loads(message.data)
    )


def _channel_info(channel: Channel, schema: Schema | None) -> ChannelInfo:
    parsed = None
    if schema is not None and schema.encoding == "jsonschema" and schema.data:
        try:
            parsed = json.loads(schema.data)
        except ValueError:
            parsed = None
    return ChannelInfo(
        channel.id,
        channel.topic,
        channel.message_encoding,
        schema.name if schema else "",
        schema.encoding if schema else "",
        parsed,
    )


class McapLogReader:
    """Reads one MCAP file, finished or not. Each method opens the file anew."""

    def __init__(self, path: str | os.PathLike):
        self.path = Path(path)
        if not self.path.exists():
            raise FileNotFoundError(f"{self.path}: no such file")
        with open(self.path, "rb") as f:
            if f.read(len(MCAP_MAGIC)) != MCAP_MAGIC:
                raise LogError(f"{self.path}: not an MCAP file (it does not start with the MCAP magic bytes)")
        self.complete = _has_footer(self.path)
        self.note = ""
        if self.complete:
            try:
                with open(self.path, "rb") as f:
                    if make_reader(f).get_summary() is None:
                        raise ValueError("no summary section")
            except Exception as e:  # noqa: BLE001 - any damage: use the sequential reader
                self.complete = False
                self.note = f"footer present but summary unreadable ({type(e).__name__}: {e})"
        else:
            self.note = "no footer/summary (writer not finished): read sequentially"

    # --- the sequential fallback -------------------------------------------------------------

    def _stream(self) -> Iterator[Schema | Channel | Message | Any]:
        """Records in file order up to the first incomplete or corrupt one (CRCs checked)."""
        with open(self.path, "rb") as f:
            it = StreamReader(f, validate_crcs=True).records
            offset_hint = 0
            while True:
                try:
                    rec = next(it)
                except StopIteration:
                    return
                except Exception as e:  # noqa: BLE001 - a torn tail: EndOfFile, struct, zstd, CRC
                    offset_hint = f.tell()
                    stop = f"stopped at byte ~{offset_hint} of {self.path.stat().st_size}"
                    why = f"{type(e).__name__}: {e}" if str(e) else type(e).__name__
                    if "stopped" not in self.note:
                        self.note += f"; {stop} ({why})"
                    return
                yield rec

    def _stream_messages(
        self, topics: set[str] | None
    ) -> Iterator[tuple[Schema | None, Channel, Message]]:
        schemas: dict[int, Schema] = {}
        channels: dict[int, Channel] = {}
        for rec in self._stream():
            if isinstance(rec, Schema):
                schemas[rec.id] = rec
            elif isinstance(rec, Channel):
                channels[rec.id] = rec
            elif isinstance(rec, Message):
                ch = channels.get(rec.channel_id)
                if ch is None or (topics is not None and ch.topic not in topics):
                    continue
                yield schemas.get(ch.schema_id), ch, rec

    # --- public ------------------------------------------------------------------------------

    def iter_messages(
        self, topics: Iterable[str] | str | None = None, *, log_time_order: bool = True
    ) -> Iterator[LogMessage]:
        """Decoded messages (optionally only ``topics``), in log-time order for a finished file
        and in file (= write) order for an unfinished one."""
        if isinstance(topics, str):
            topics = [topics]
        topic_set = set(topics) if topics is not None else None
        if self.complete:
            with open(self.path, "rb") as f:
                reader = make_reader(f)
                for schema, channel, message in reader.iter_messages(
                    topics=list(topic_set) if topic_set is not None else None,
                    log_time_order=log_time_order,
                ):
                    yield _decode(schema, channel, message)
        else:
            for schema, channel, message in self._stream_messages(topic_set):
                yield _decode(schema, channel, message)

    def summary(self) -> LogSummary:
        """Channels, schemas, per-topic message counts and time range."""
        size = self.path.stat().st_size
        if self.complete:
            with open(self.path, "rb") as f:
                reader = make_reader(f)
                s = reader.get_summary()
                stats = s.statistics
                chans = [_channel_info(c, s.schemas.get(c.schema_id)) for c in s.channels.values()]
                counts = Counter()
                for cid, n in (stats.channel_message_counts if stats else {}).items():
                    counts[s.channels[cid].topic] += n
                meta = {m.name: dict(m.metadata) for m in reader.iter_metadata()}
            have = stats is not None and stats.message_count > 0
            return LogSummary(
                self.path,
                size,
                sorted(chans, key=lambda c: c.id),
                dict(counts),
                stats.message_start_time if have else None,
                stats.message_end_time if have else None,
                True,
                self.note,
                meta,
            )
        schemas: dict[int, Schema] = {}
        chans: dict[int, Channel] = {}
        counts = Counter()
        t_min = t_max = None
        meta: dict[str, dict[str, str]] = {}
        for rec in self._stream():
            if isinstance(rec, Schema):
                schemas[rec.id] = rec
            elif isinstance(rec, Channel):
                chans[rec.id] = rec
            elif isinstance(rec, Metadata):
                meta[rec.name] = dict(rec.metadata)
            elif isinstance(rec, Message) and rec.channel_id in chans:
                counts[chans[rec.channel_id].topic] += 1
                t_min = rec.log_time if t_min is None else min(t_min, rec.log_time)
                t_max = rec.log_time if t_max is None else max(t_max, rec.log_time)
        infos = [_channel_info(c, schemas.get(c.schema_id)) for c in chans.values()]
        return LogSummary(
            self.path, size, sorted(infos, key=lambda c: c.id), dict(counts), t_min, t_max, False,
            self.note, meta,
        )

    def train_metrics(self, topic_prefix: str = "/train/") -> dict[str, dict[str, np.ndarray]]:
        """``{topic: {metric: (U,) float64}}`` for every ``qsne.TrainMetrics`` topic under
        ``topic_prefix``, in log-time order; NaN where a message lacked the key or had null."""
        rows: dict[str, list[dict]] = {}
        topics = [
            c.topic
            for c in self.summary().channels
            if c.schema_name == "qsne.TrainMetrics" and c.topic.startswith(topic_prefix)
        ]
        if not topics:
            return {}
        for m in self.iter_messages(topics):
            rows.setdefault(m.topic, []).append(m.data)
        out: dict[str, dict[str, np.ndarray]] = {}
        for topic, msgs in rows.items():
            keys: dict[str, None] = {}
            for d in msgs:
                keys.update(dict.fromkeys(d))
            out[topic] = {
                k: np.array([np.nan if d.get(k) is None else d[k] for d in msgs], np.float64)
                for k in keys
            }
        return out

    def update_times_ns(self, seed: int = 0) -> dict[int, int]:
        """``{update: log time in ns}`` of one seed's training rows. The host stamps all of a
        chunk's rows when the chunk returns, so this is when each update's chunk finished (the
        wall clock of the benchmarks and the Brax comparison)."""
        return {int(m.data["update"]): m.log_time_ns for m in self.iter_messages(f"/train/seed{seed}/metrics")}

    def episodes(self) -> list[dict[str, Any]]:
        """Evaluation episodes back as arrays (the inverse of ``mcap_scene.EpisodeLogWriter.write_episode``).

        Each: ``header`` (the /eval/episode dict), ``noisy_m`` (T, R) float32 with
        ``NULL_RANGE_M`` at null rays, ``valid`` (T, R) bool, ``corrected_m``/``clean_m`` (T, R)
        (``NULL_RANGE_M`` at null rays too) or None, ``corrected_kept`` (T, R) bool (the rays to
        map: intensity 1; the scan matcher's only: 0.5) or None, ``pose`` (T, 3) [x, y, yaw], ``cmd_vel`` (T, 2), ``goal_xy`` (2,),
        ``semantic_trigger`` (T,) bool or None, ``semantic_text`` list or None, ``occupancy``
        (H, W) bool and ``cell_m`` from /map, or None. Steps that an unfinished file lost are NaN
        (poses, commands) / invalid (scans).
        """
        headers = [m.data for m in self.iter_messages("/eval/episode")]
        eps = []
        for h in headers:
            eps.append({"header": h, "_steps": {}, "goal_xy": None, "map": (None, None)})
        if not eps:
            return []
        starts = np.array([h["start_time_ns"] for h in headers], np.int64)
        order = np.argsort(starts, kind="stable")

        def which(t_ns: int) -> tuple[int, int]:
            i = int(np.searchsorted(starts[order], t_ns, side="right")) - 1
            e = int(order[max(i, 0)])
            h = headers[e]
            step = int(round((t_ns - h["start_time_ns"]) / (h["dt_s"] * NS_PER_S)))
            return e, step

        scan_keys = (
            ("/noisy_scan", "noisy_m"),
            ("/scan_corrected", "corrected_m"),
            ("/scan_clean", "clean_m"),
        )
        topics = ["/goal", "/map", "/pose", "/cmd_vel", "/semantic"] + [t for t, _ in scan_keys]
        for m in self.iter_messages(topics):
            e, step = which(m.log_time_ns)
            if m.topic == "/goal":
                p = m.data["pose"]["position"]
                eps[e]["goal_xy"] = np.array([p["x"], p["y"]])
            elif m.topic == "/map":
                eps[e]["map"] = grid_occupancy(m.data)
            else:
                eps[e]["_steps"].setdefault(m.topic, {})[step] = m.data

        out = []
        for ep in eps:
            h, steps = ep["header"], ep["_steps"]
            T = int(h["num_steps"])
            r = dict(header=h, goal_xy=ep["goal_xy"], occupancy=ep["map"][0], cell_m=ep["map"][1])
            for topic, key in scan_keys:
                per = steps.get(topic)
                if per is None:
                    r[key] = None
                    if key == "noisy_m":
                        r["valid"] = None
                    if key == "corrected_m":
                        r["corrected_kept"] = None
                    continue
                R = len(next(iter(per.values()))["ranges"])
                ranges = np.zeros((T, R), np.float32)
                inten = np.zeros((T, R), np.float64)
                for t, d in per.items():
                    ranges[t] = np.asarray(d["ranges"], np.float32)
                    inten[t] = np.asarray(d["intensities"], np.float64) if len(d["intensities"]) else 1.0
                ok = inten != 0
                if key == "noisy_m":
                    r["valid"] = ok
                if key == "corrected_m":
                    r["corrected_kept"] = inten == 1.0
                r[key] = np.where(ok, ranges, np.float32(NULL_RANGE_M))
            pose = np.full((T, 3), np.nan)
            for t, d in steps.get("/pose", {}).items():
                p, q = d["pose"]["position"], d["pose"]["orientation"]
                pose[t] = [p["x"], p["y"], 2.0 * np.arctan2(q["z"], q["w"])]
            r["pose"] = pose
            cmd = np.full((T, 2), np.nan)
            for t, d in steps.get("/cmd_vel", {}).items():
                cmd[t] = [d["v_m_s"], d["w_rad_s"]]
            r["cmd_vel"] = cmd
            sem = steps.get("/semantic")
            if sem is None:
                r["semantic_trigger"] = r["semantic_text"] = None
            else:
                fired = [bool(sem.get(t, {}).get("triggered", False)) for t in range(T)]
                r["semantic_trigger"] = np.array(fired, bool)
                r["semantic_text"] = [sem.get(t, {}).get("text", "") for t in range(T)]
            out.append(r)
        return out


def grid_occupancy(grid: dict) -> tuple[np.ndarray, float]:
    """A /map ``foxglove.Grid`` message (``mcap_scene.occupancy_grid``) -> ((H, W) bool, cell_m)."""
    cells = np.frombuffer(base64.b64decode(grid["data"]), np.uint8)
    w = int(grid["column_count"])
    return cells.reshape(-1, w) > 0, float(grid["cell_size"]["x"])


# --- a training run's metrics, over all its parts --------------------------------------------


def train_log_parts(path: str | os.PathLike) -> list[Path]:
    """The MCAP files of one training run in order: ``train.mcap``, then each
    ``train_resumed_<update>.mcap`` by update. ``path`` is the run folder or any of its parts;
    another file stands alone."""
    p = Path(path)
    run = p if p.is_dir() else p.parent
    if p.is_dir() or p.name == "train.mcap" or p.name.startswith("train_resumed_"):
        resumed = sorted(run.glob("train_resumed_*.mcap"), key=lambda f: int(f.stem.rsplit("_", 1)[1]))
        parts = ([run / "train.mcap"] if (run / "train.mcap").exists() else []) + resumed
        if parts:
            return parts
        if p.is_dir():
            raise LogError(f"{p}: no train.mcap or train_resumed_*.mcap in this folder")
    return [p]


def run_train_metrics(path: str | os.PathLike) -> dict[str, dict[str, np.ndarray]]:
    """``train_metrics`` of a whole run (``train_log_parts``) as one log: per topic the parts'
    columns joined in order, then ordered by ``step`` keeping the last row of each step (a
    resumed run redoes the updates after its last checkpoint; the redone rows win)."""
    joined: dict[str, list[dict[str, np.ndarray]]] = {}
    for part in train_log_parts(path):
        for topic, cols in McapLogReader(part).train_metrics().items():
            joined.setdefault(topic, []).append(cols)
    out: dict[str, dict[str, np.ndarray]] = {}
    for topic, parts in joined.items():
        keys = list(dict.fromkeys(k for c in parts for k in c))
        n = [len(next(iter(c.values()))) for c in parts]
        cols = {k: np.concatenate([c.get(k, np.full(m, np.nan)) for c, m in zip(parts, n)]) for k in keys}
        if "step" in cols:
            last = {}
            for i, s_ in enumerate(cols["step"]):
                last[s_] = i
            idx = np.array(sorted(last.values(), key=lambda i: cols["step"][i]), int)
            cols = {k: v[idx] for k, v in cols.items()}
        out[topic] = cols
    return out


# --- inspect -------------------------------------------------------------------------------

def _fmt_time(ns: int | None) -> str:
    if ns is None:
        return "-"
    if ns > 10**17:  # wall-clock (unix epoch) stamps, as training messages use
        return datetime.datetime.fromtimestamp(ns / NS_PER_S, datetime.timezone.utc).strftime(
            "%Y-%m-%d %H:%M:%S.%f UTC"
        )[:-7] + " UTC"
    return f"{ns / NS_PER_S:.3f} s"


def _fmt_num(x: float) -> str:
    if not np.isfinite(x):
        return "nan"
    if float(x).is_integer() and abs(x) < 1e12:
        return f"{int(x)}"
    return f"{x:.4g}"


def episode_windows(cols: dict[str, np.ndarray], parts: int = 5) -> list[dict]:
    """The training episodes of one seed's metric columns pooled over ``parts`` equal runs of
    consecutive updates (fewer if there are fewer updates): per part the first and last update,
    the episodes that ended, and the shares of them that reached the goal and that collided
    (NaN when none ended). A rate per update weighs an update with one episode like one with
    twenty; pooled by episode counts, the parts show whether the run learned."""
    eps = np.nan_to_num(np.asarray(cols["episodes"], float))
    upd = np.asarray(cols.get("update", np.arange(1, len(eps) + 1)))
    out = []
    for idx in np.array_split(np.arange(len(eps)), min(parts, len(eps))):
        n = eps[idx].sum()
        row = dict(first_update=int(upd[idx[0]]), last_update=int(upd[idx[-1]]), episodes=int(round(n)))
        for rate in ("success_rate", "collision_rate"):
            r = np.nan_to_num(np.asarray(cols[rate], float)[idx])  # NaN only where no episode ended
            row[rate] = float((r * eps[idx]).sum() / n) if n > 0 else float("nan")
        out.append(row)
    return out


def localisation_errors_m(rd: "McapLogReader") -> np.ndarray:
    """Position error (m) of every /stack/estimate message against the /pose of the same stamp."""
    true, est = {}, {}
    for m in rd.iter_messages(["/pose", "/stack/estimate"]):
        p = m.data["pose"]["position"]
        (true if m.topic == "/pose" else est)[m.log_time_ns] = (p["x"], p["y"])
    both = sorted(set(true) & set(est))
    if not both:
        return np.zeros(0)
    return np.hypot(*(np.array([est[t] for t in both]) - np.array([true[t] for t in both])).T)


def format_inspect(path: str | os.PathLike) -> str:
    """The text that ``qsne inspect FILE`` prints; a run folder reads as its first log part."""
    parts = train_log_parts(path)
    rd = McapLogReader(parts[0] if Path(path).is_dir() else path)
    s = rd.summary()
    lines = [f"file      {s.path}  ({s.size_bytes / 1e6:.2f} MB)"]
    lines.append(
        "status    complete (footer + summary)"
        if s.complete
        else f"status    RECOVERED, writer did not finish: {s.note.lstrip('; ')}"
    )
    dur = "" if s.start_time_ns is None else f"  ({(s.end_time_ns - s.start_time_ns) / NS_PER_S:.3f} s)"
    lines.append(f"time      {_fmt_time(s.start_time_ns)} -> {_fmt_time(s.end_time_ns)}{dur}")
    lines.append(f"messages  {s.num_messages} on {len(s.channels)} channels")
    lines.append("")
    w = max([len(c.topic) for c in s.channels] + [5])
    ws = max([len(c.schema_name) for c in s.channels] + [6])
    lines.append(f"  {'id':>3}  {'topic':<{w}}  {'schema':<{ws}}  {'encoding':<16}  {'messages':>8}")
    for c in s.channels:
        enc = f"{c.message_encoding}/{c.schema_encoding}"
        n = s.message_counts.get(c.topic, 0)
        lines.append(f"  {c.id:>3}  {c.topic:<{w}}  {c.schema_name:<{ws}}  {enc:<16}  {n:>8}")
    schemas = sorted({(c.schema_name, c.schema_encoding) for c in s.channels})
    lines.append("")
    lines.append("schemas   " + ", ".join(f"{n} ({e})" for n, e in schemas))
    if s.metadata:
        lines.append("metadata  " + ", ".join(f"{k} ({len(v)} keys)" for k, v in s.metadata.items()))
    merged = f" (merged from {len(parts)} parts: {', '.join(p.name for p in parts)})" if len(parts) > 1 else ""
    for topic, cols in (run_train_metrics(path) if merged else rd.train_metrics()).items():
        n = len(next(iter(cols.values())))
        lines.append("")
        lines.append(f"training metrics on {topic}: {n} updates{merged}")
        wm = max(len(k) for k in cols)
        lines.append(f"  {'metric':<{wm}}  {'first':>11}  {'last':>11}  {'min':>11}  {'max':>11}  best")
        upd = cols.get("update")
        for k, v in cols.items():
            fin = np.isfinite(v)
            if not fin.any():
                lines.append(f"  {k:<{wm}}  {'all null':>11}")
                continue
            vf = v[fin]
            d = metrics.better(k)
            best = "-"
            if d:
                i = int(np.flatnonzero(fin)[np.argmax(vf) if d > 0 else np.argmin(vf)])
                has_upd = upd is not None and np.isfinite(upd[i])
                at = f"update {_fmt_num(upd[i])}" if has_upd else f"#{i}"
                best = f"{_fmt_num(v[i])} ({'max' if d > 0 else 'min'}, at {at})"
            lines.append(
                f"  {k:<{wm}}  {_fmt_num(vf[0]):>11}  {_fmt_num(vf[-1]):>11}  "
                f"{_fmt_num(vf.min()):>11}  {_fmt_num(vf.max()):>11}  {best}"
            )
        if {"episodes", "success_rate", "collision_rate"} <= set(cols):
            lines.append("  training episodes, pooled over the run's fifths:")
            pct = lambda x: "-" if np.isnan(x) else f"{100 * x:.0f} %"
            for part in episode_windows(cols):
                lines.append(f"    updates {part['first_update']}-{part['last_update']}: {part['episodes']} ended, "
                             f"{pct(part['success_rate'])} reached the goal, {pct(part['collision_rate'])} collided")
    if s.message_counts.get("/stack/estimate", 0):
        err = localisation_errors_m(rd)
        if len(err):
            lines.append("")
            lines.append(f"localisation (/stack/estimate against the true /pose): {len(err)} steps, position error "
                         f"mean {err.mean():.2f} m, p95 {np.percentile(err, 95):.2f} m, max {err.max():.2f} m, "
                         f"{100 * (err > 0.5).mean():.0f} % of steps > 0.5 m")
    eps = s.message_counts.get("/eval/episode", 0)
    if eps:
        lines.append("")
        lines.append(f"evaluation episodes: {eps}")
        shown = 20
        for m in rd.iter_messages("/eval/episode"):
            if shown == 0:
                lines.append("  ...")
                break
            shown -= 1
            h = dict(m.data)
            t0 = _fmt_time(h.pop("start_time_ns"))
            head = f"  #{h.pop('episode')}  t0 {t0}  {h.pop('num_steps')} steps"
            h.pop("dt_s", None)
            rest = "  ".join(
                f"{k}={_fmt_num(v) if isinstance(v, (int, float)) else v}" for k, v in h.items()
            )
            lines.append(f"{head}  {rest}".rstrip())
    return "\n".join(lines)
