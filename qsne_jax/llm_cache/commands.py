"""Bodies of the ``qsne build-cache``, ``qsne cache-info`` and ``qsne profile-llm`` commands
(``cli.py`` holds their parsers and imports this module lazily)."""

from __future__ import annotations

import argparse
import collections
import json
import time
from pathlib import Path

import numpy as np

from qsne_jax.agent.semantic_cache import default_cache_path, load_cache
from qsne_jax.llm_cache import collect, profile
from qsne_jax.llm_cache import situations as sit
from qsne_jax.llm_cache.backends import make_backend
from qsne_jax.llm_cache.build import build_cache
from qsne_jax.llm_cache.sentence_encoders import make_encoder

CONDITIONS = ("noise", "flicker", "both")


def _backend(args: argparse.Namespace):
    if args.backend == "openai":
        return make_backend(
            "openai",
            base_url=args.base_url,
            model=args.model,
            api_key_env=args.api_key_env,
            timeout_s=args.timeout_s,
            max_retries=args.retries,
            rate_per_s=args.rate_limit,
        )
    return make_backend(args.backend)


def _situations(args: argparse.Namespace, n_total: int):
    """Situations over the three degradation conditions, from env rollouts or synthetic scans;
    returns (Situations, description for the manifest)."""
    per_cond = -(-n_total // len(CONDITIONS))
    if args.situations == "synthetic":
        s = sit.synthetic_situations(args.seed, per_cond, CONDITIONS)
        desc = (
            f"synthetic scans (random room + round obstacles, not the env worlds), conditions "
            f"{', '.join(CONDITIONS)} at the default rates (p_drop 0.5, p_noise 0.5, sigma 2 m), "
            f"10 % of scans with 1-3 blacked-out sectors; {len(s)} situations"
        )
        return s, desc, {"source": "synthetic"}
    return collect.collect_env_situations(
        n_total=n_total, seed=args.seed, worlds=args.worlds, policy=args.policy, log=print
    )


def build_cache_cmd(args: argparse.Namespace) -> int:
    n_total = args.situations_n or 30 * args.k
    t0 = time.perf_counter()
    situations, degradation, extra = _situations(args, n_total)
    print(f"collected {len(situations)} situations in {time.perf_counter() - t0:.1f} s")
    backend = _backend(args)
    encoder = make_encoder(args.encoder)
    extra = dict(extra, collect_seconds=round(time.perf_counter() - t0, 1))
    build_cache(
        situations,
        backend,
        encoder,
        args.out,
        k=args.k,
        seed=args.seed,
        degradation=degradation,
        answers_path=args.answers,
        workers=args.workers,
        extra_manifest={"collection": extra},
        progress=not args.no_progress,
    )
    return 0


def cache_info_cmd(args: argparse.Namespace) -> int:
    path = args.path or default_cache_path()
    c = load_cache(path)
    m = dict(c.manifest)
    template = m.pop("prompt_template", "")
    print(f"file: {path} ({Path(path).stat().st_size / 1e6:.2f} MB)")
    print("manifest:")
    for key in sorted(m):
        v = m[key]
        print(f"  {key}: {json.dumps(v) if isinstance(v, (dict, list)) else v}")
    print(f"  prompt_template: {template}")
    k = c.prototypes.shape[0]
    n_failed = int(c.failed.sum())
    print(f"counts: K = {k} prototypes, key dim {c.prototypes.shape[1]}, embedding dim {c.embeddings.shape[1]}")
    print(f"failures: {n_failed} of {k} ({100.0 * n_failed / k:.1f} %) have failed = true (zero embedding)")
    distinct = len(set(c.texts[~c.failed].tolist()))
    print(f"distinct texts: {distinct}")
    for name, arr in (("sector", c.field_sector), ("distance", c.field_distance), ("action", c.field_action)):
        top = collections.Counter(arr.tolist()).most_common(6)
        print(f"field {name}: " + ", ".join(f"{v} {n}" for v, n in top))
    rng = np.random.default_rng(args.seed)
    idx = rng.choice(k, size=min(args.examples, k), replace=False)
    print("examples:")
    for i in sorted(idx.tolist()):
        status = "FAILED" if c.failed[i] else repr(str(c.texts[i]))
        print(
            f"  [{i}] {status}\n       sector={c.field_sector[i]} distance={c.field_distance[i]} "
            f"action={c.field_action[i]}"
        )
    return 0


def profile_llm_cmd(args: argparse.Namespace) -> int:
    backend = _backend(args)
    encoder = make_encoder(args.encoder)
    s = sit.synthetic_situations(args.seed, -(-args.n // len(CONDITIONS)), CONDITIONS)
    # Interleave conditions so a short run sees all three.
    order = np.argsort(np.arange(len(s)) % (len(s) // len(CONDITIONS)), kind="stable")
    s = sit.Situations(*(a[order] for a in s))
    times = profile.profile_calls(s, backend, encoder, args.n)
    rows = profile.summarise(times)
    ok = times["ok"]
    title = (
        f"profile-llm: backend {backend.name} ({backend.model}), encoder {encoder.name}, "
        f"{args.n} calls on synthetic situations (noise/flicker/both), {int(ok.sum())} ok, "
        f"{int((~ok).sum())} failed"
    )
    print(profile.format_table(rows, title))
    total = rows[-1]
    if args.json:
        Path(args.json).write_text(json.dumps({"title": title, "rows": rows}, indent=2) + "\n")
        print(f"wrote {args.json}")
    if args.write_config:
        path = profile.write_latency_config(args.write_config, total["median_ms"] / 1e3, total["p95_ms"] / 1e3)
        print(f"wrote [semantic] latency_median_s / latency_p95_s to {path}")
    return 0
