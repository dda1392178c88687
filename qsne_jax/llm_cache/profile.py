"""Per-stage latency of the semantic module, like the paper's Table 2: prompt assembly, round
trip (the backend call), response parsing, and encoding (text -> embedding), each timed per
call over N situations, reported as median and p95 with the share of the total median.

The total (sum of the stages per call) is the number to feed the agent's latency model
(``[semantic] latency_median_s / latency_p95_s``); ``write_latency_config`` does that.
"""

from __future__ import annotations

import math
import re
import time
import tomllib
from pathlib import Path

import numpy as np

from qsne_jax.llm_cache.backends import Backend
from qsne_jax.llm_cache.sentence_encoders import Encoder
from qsne_jax.llm_cache.parse import parse_response
from qsne_jax.llm_cache.prompt import make_query
from qsne_jax.llm_cache.situations import Situations

STAGES = ("prompt assembly", "round trip", "response parsing", "encoding")


def profile_calls(
    situations: Situations, backend: Backend, encoder: Encoder, n: int, warmup: int = 2
) -> dict[str, np.ndarray]:
    """Time each stage for n calls (situations taken in order, cycling). The first ``warmup``
    calls (encoder and connection warm-up) are run but not recorded.

    Returns stage -> (n,) seconds, plus "total" (per-call sum) and "ok" (n,) bool."""
    times = {s: [] for s in STAGES}
    ok = []
    m = len(situations)
    for i in range(n + warmup):
        sit = situations.situation(i % m)
        t0 = time.perf_counter()
        q = make_query(sit)
        t1 = time.perf_counter()
        a = backend.query(q)
        t2 = time.perf_counter()
        parse_response(a.text) if a.ok else None
        t3 = time.perf_counter()
        encoder.encode([a.text]) if a.ok else None
        t4 = time.perf_counter()
        if i < warmup:
            continue
        for s, dt in zip(STAGES, (t1 - t0, t2 - t1, t3 - t2, t4 - t3)):
            times[s].append(dt)
        ok.append(a.ok)
    out = {s: np.asarray(v) for s, v in times.items()}
    out["total"] = sum(out[s] for s in STAGES)
    out["ok"] = np.asarray(ok, bool)
    return out


def summarise(times: dict[str, np.ndarray]) -> list[dict[str, float | str]]:
    """Rows {stage, median_ms, p95_ms, share_pct} for the stages and the total."""
    total_med = float(np.median(times["total"]))
    rows = []
    for s in STAGES + ("total",):
        med = float(np.median(times[s]))
        rows.append(
            {
                "stage": s,
                "median_ms": 1e3 * med,
                "p95_ms": 1e3 * float(np.percentile(times[s], 95)),
                "share_pct": 100.0 * med / total_med if total_med > 0 else float("nan"),
            }
        )
    return rows


def format_table(rows: list[dict], title: str = "") -> str:
    lines = [title] if title else []
    lines.append(f"{'component':<20}{'median (ms)':>14}{'p95 (ms)':>12}{'share of median (%)':>22}")
    for r in rows:
        lines.append(f"{r['stage']:<20}{r['median_ms']:>14.3f}{r['p95_ms']:>12.3f}{r['share_pct']:>22.1f}")
    return "\n".join(lines)


def write_latency_config(path: str | Path, median_s: float, p95_s: float) -> Path:
    """Set ``[semantic] latency_median_s`` and ``latency_p95_s`` in a TOML config, creating the
    file or the section if needed and leaving every other line as it was.

    The agent fits a log-normal that needs 0 < median < p95; a p95 equal to the median (a
    perfectly steady backend) is nudged up by 1 %, and the file says so in a comment."""
    if not (math.isfinite(median_s) and median_s > 0):
        raise ValueError(f"median latency must be a positive number, got {median_s}")
    nudged = p95_s <= median_s
    if nudged:
        p95_s = median_s * 1.01
    path = Path(path)
    text = path.read_text() if path.exists() else ""
    if text:
        tomllib.loads(text)  # refuse to edit a file that is not TOML
    new_keys = {"latency_median_s": f"{median_s:.6g}", "latency_p95_s": f"{p95_s:.6g}"}
    lines = text.splitlines()
    header = re.compile(r"^\s*\[([^\[\]]+)\]\s*(#.*)?$")
    start = next((i for i, l in enumerate(lines) if (m := header.match(l)) and m.group(1).strip() == "semantic"), None)
    note = "# latencies measured by `qsne profile-llm`" + (" (p95 nudged above the median)" if nudged else "")
    if start is None:
        if lines and lines[-1].strip():
            lines.append("")
        lines += ["[semantic]", note] + [f"{k} = {v}" for k, v in new_keys.items()]
    else:
        end = next((i for i in range(start + 1, len(lines)) if header.match(lines[i]) or lines[i].lstrip().startswith("[[")), len(lines))
        body = lines[start + 1 : end]
        for k, v in new_keys.items():
            pat = re.compile(rf"^\s*{k}\s*=")
            idx = next((i for i, l in enumerate(body) if pat.match(l)), None)
            if idx is None:
                body.append(f"{k} = {v}")
            else:
                body[idx] = f"{k} = {v}"
        if note not in body:
            body.insert(0, note)
        lines = lines[: start + 1] + body + lines[end:]
    out = "\n".join(lines) + "\n"
    parsed = tomllib.loads(out)["semantic"]
    assert parsed["latency_median_s"] == float(new_keys["latency_median_s"])
    path.write_text(out)
    return path
