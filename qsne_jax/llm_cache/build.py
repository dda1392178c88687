"""Build a semantic cache: situations -> k-means prototypes -> one query per prototype ->
parsed fields -> sentence embeddings -> ``agent.semantic_cache.save_cache``.

Which situation is described: each prototype is a k-means centroid in key space (the cell the
agent's nearest-prototype lookup falls into); its prompt is written from the *collected*
situation nearest to that centroid, so the numbers the describer reads are a real, consistent
scan (a centroid's averaged null fractions and means are not) and the prompt has the real
odometry (the key keeps only the goal bearing).

Resuming: every finished answer is appended, as one JSON line, to a sidecar file (default
``<out>.answers.jsonl``) keyed by sha256(backend name, model, prompt). A restarted build with the
same situations, seed and K reproduces the same prompts and takes their successful answers
from the sidecar without asking again; failed answers are asked again.
"""

from __future__ import annotations

import concurrent.futures as cf
import datetime
import hashlib
import json
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import jax
import numpy as np

from qsne_jax.agent.semantic_cache import save_cache
from qsne_jax.llm_cache import kmeans as km
from qsne_jax.llm_cache.backends import Answer, Backend
from qsne_jax.llm_cache.sentence_encoders import Encoder
from qsne_jax.llm_cache.parse import FIELD_NAMES, UNKNOWN, parse_response
from qsne_jax.logs.progress import Progress
from qsne_jax.llm_cache.prompt import PROMPT_TEMPLATE, make_query, prompt_hash
from qsne_jax.llm_cache.situations import Situations

RULES_NOTE = (
    "backend 'rules' is a deterministic rule-based describer that stands in for an LLM: "
    "no language model wrote these texts"
)


def default_answers_path(out: str | Path) -> Path:
    out = Path(out)
    return out.with_name(out.name + ".answers.jsonl")


def answer_key(backend: Backend, prompt: str) -> str:
    """Sidecar key: sha256 of backend name, model and prompt (a new backend never reuses)."""
    return hashlib.sha256(f"{backend.name}\n{backend.model}\n{prompt}".encode("utf-8")).hexdigest()


def load_answers(path: Path) -> dict[str, dict[str, Any]]:
    """key -> record of a sidecar; the last record of a key wins; a torn last line (a build
    killed mid-write) is skipped."""
    out: dict[str, dict[str, Any]] = {}
    if not path.is_file():
        return out
    for line in path.read_text(encoding="utf-8").splitlines():
        try:
            rec = json.loads(line)
        except json.JSONDecodeError:
            continue
        if isinstance(rec, dict) and "key" in rec:
            out[rec["key"]] = rec
    return out


@dataclass
class BuildReport:
    path: Path
    k: int
    n_situations: int
    n_failed: int
    n_resumed: int
    n_asked: int
    seconds_kmeans: float
    seconds_queries: float
    seconds_encode: float
    seconds_total: float
    kmeans_inertia: float
    kmeans_iterations: int


def ask_all(
    backend: Backend,
    prompts_and_queries: list,
    answers_path: Path,
    workers: int = 1,
    progress: bool = True,
) -> tuple[list[dict[str, Any]], int, int]:
    """Ask each (key, query) not already answered; append every answer to the sidecar.

    Returns (records in input order, n_resumed, n_asked); a prompt that occurs twice is
    asked once."""
    done = load_answers(answers_path)
    records: list[dict[str, Any] | None] = [None] * len(prompts_and_queries)
    todo: list[int] = []  # first index of each distinct prompt still to ask
    same: dict[str, list[int]] = {}  # key -> every index with that prompt
    for i, (key, q) in enumerate(prompts_and_queries):
        rec = done.get(key)
        if rec is not None and rec.get("ok"):
            records[i] = rec
            continue
        if key not in same:
            todo.append(i)
        same.setdefault(key, []).append(i)
    n_resumed = sum(r is not None for r in records)

    answers_path.parent.mkdir(parents=True, exist_ok=True)
    lock = threading.Lock()
    bar = Progress(len(todo), desc=f"{backend.name}", enabled=progress and bool(todo))
    n_fail = 0

    def one(i: int) -> dict[str, Any]:
        key, q = prompts_and_queries[i]
        a: Answer = backend.query(q)
        return {
            "key": key,
            "ok": a.ok,
            "text": a.text,
            "error": a.error,
            "attempts": a.attempts,
            "latency_s": a.latency_s,
        }

    with open(answers_path, "a", encoding="utf-8") as fh:

        def record(i: int, rec: dict[str, Any]) -> None:
            nonlocal n_fail
            with lock:
                for j in same[rec["key"]]:  # two centroids can share a nearest situation
                    records[j] = rec
                fh.write(json.dumps(rec) + "\n")
                fh.flush()  # a killed build keeps every answer written so far
                n_fail += not rec["ok"]
                bar.update(1, note=f"failed {n_fail}" if n_fail else "")

        if workers <= 1:
            for i in todo:
                record(i, one(i))
        else:
            with cf.ThreadPoolExecutor(max_workers=workers) as pool:
                futures = {pool.submit(one, i): i for i in todo}
                for f in cf.as_completed(futures):
                    record(futures[f], f.result())
    bar.close()
    return [r for r in records if r is not None], n_resumed, len(todo)


def build_cache(
    situations: Situations,
    backend: Backend,
    encoder: Encoder,
    out: str | Path,
    k: int = 1024,
    seed: int = 0,
    degradation: str = "",
    answers_path: str | Path | None = None,
    workers: int = 1,
    kmeans_iters: int = 50,
    extra_manifest: dict[str, Any] | None = None,
    progress: bool = True,
    log=print,
) -> BuildReport:
    """Cluster, describe, embed and save.

    Args:
      situations: N >= k collected situations (keys (N, 38)).
      backend: describer (``make_backend``); encoder: sentence encoder (``make_encoder``).
      out: the .npz to write (``save_cache``).
      k: prototypes; seed: k-means seed.
      degradation: the manifest's description of the degradation the situations came from.
      answers_path: the resume sidecar (default ``<out>.answers.jsonl``).
      workers: concurrent queries (threads; the backend's rate limit still applies).
    """
    t_start = time.perf_counter()
    out = Path(out)
    answers_path = Path(answers_path) if answers_path is not None else default_answers_path(out)
    n = len(situations)
    log(f"k-means: {n} situations -> {k} prototypes (seed {seed})")
    t0 = time.perf_counter()
    res = km.kmeans(jax.random.key(seed), situations.keys, k, max_iters=kmeans_iters)
    reps = np.asarray(km.nearest_points(situations.keys, res.centroids))
    centroids = np.asarray(res.centroids, np.float32)
    t_kmeans = time.perf_counter() - t0
    log(
        f"k-means: {int(res.iterations)} iterations, inertia {float(res.inertia):.4g}, "
        f"{int(res.empty)} empty clusters, {t_kmeans:.1f} s"
    )

    queries = [make_query(situations.situation(int(i))) for i in reps]
    keyed = [(answer_key(backend, q.prompt), q) for q in queries]
    t0 = time.perf_counter()
    records, n_resumed, n_asked = ask_all(backend, keyed, answers_path, workers, progress)
    t_queries = time.perf_counter() - t0
    if n_resumed:
        log(f"resumed {n_resumed} answers from {answers_path}")

    failed = np.array([not r["ok"] for r in records], bool)
    texts = [r["text"] if r["ok"] else "" for r in records]
    parsed = [parse_response(t) if ok else dict.fromkeys(FIELD_NAMES, UNKNOWN) for t, ok in zip(texts, ~failed)]
    fields = {f: [p[f] for p in parsed] for f in FIELD_NAMES}

    t0 = time.perf_counter()
    emb = np.zeros((k, encoder.dim), np.float32)
    ok_idx = np.nonzero(~failed)[0]
    if ok_idx.size:
        emb[ok_idx] = encoder.encode([texts[i] for i in ok_idx])
    t_encode = time.perf_counter() - t0

    counts = np.bincount(np.asarray(res.assign), minlength=k)
    manifest = {
        "backend": backend.name,
        "model": backend.model,
        "prompt_template": PROMPT_TEMPLATE,
        "prompt_hash": prompt_hash(PROMPT_TEMPLATE),
        "encoder": encoder.name,
        "degradation": degradation,
        "created": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
        "n_situations": int(n),
        "n_failed": int(failed.sum()),
        "kmeans": {
            "seed": int(seed),
            "iterations": int(res.iterations),
            "inertia": float(res.inertia),
            "empty_clusters": int(res.empty),
            "cluster_size_min": int(counts.min()),
            "cluster_size_median": float(np.median(counts)),
            "cluster_size_max": int(counts.max()),
        },
        "prompt_source": "collected situation nearest to each k-means centroid",
        "failure_fallback": "failed prototypes have the zero embedding and failed = true",
    }
    if backend.name == "rules":
        manifest["note"] = RULES_NOTE
    else:
        manifest["generation"] = {
            k_: getattr(backend, k_) for k_ in ("base_url", "temperature", "max_tokens", "timeout_s") if hasattr(backend, k_)
        }
    manifest.update(extra_manifest or {})
    path = save_cache(out, centroids, emb, failed, texts, fields, manifest)
    t_total = time.perf_counter() - t_start
    log(
        f"wrote {path} ({path.stat().st_size / 1e6:.2f} MB): K={k}, failed {int(failed.sum())}, "
        f"asked {n_asked}, resumed {n_resumed}; k-means {t_kmeans:.1f} s, queries {t_queries:.1f} s, "
        f"encoding {t_encode:.1f} s, total {t_total:.1f} s"
    )
    return BuildReport(
        path, k, n, int(failed.sum()), n_resumed, n_asked, t_kmeans, t_queries, t_encode, t_total,
        float(res.inertia), int(res.iterations),
    )
