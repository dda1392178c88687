"""Per-stage latency of the semantic module, the analogue of the paper's Table 2.

    python experiments/profile_llm.py                       # rules backend + MiniLM, 500 calls
    python experiments/profile_llm.py --backend openai --base-url http://127.0.0.1:11434/v1 --model llama3.1:8b
    python experiments/profile_llm.py --out results.json --write-config configs/my_run.toml

Stages per call: prompt assembly, round trip (the backend call), response parsing (regex), and
encoding (all-MiniLM-L6-v2, 384-d). The situations are synthetic scans under noise, flicker and
both, interleaved. The printout states the machine and its load, since the numbers depend on them
(this is a shared 2-core CPU). With the rules backend the "round trip" is the rule-based
describer, not an LLM call: the paper's 612 ms GPT-4o round trip has no counterpart offline.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
from pathlib import Path

import numpy as np


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--backend", choices=["rules", "openai"], default="rules")
    ap.add_argument("--base-url", default=None)
    ap.add_argument("--model", default=None)
    ap.add_argument("--encoder", choices=["minilm", "hashing"], default="minilm")
    ap.add_argument("--n", type=int, default=500, help="calls (paper: 500)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", default=None, help="JSON file for rows + machine")
    ap.add_argument("--write-config", default=None, help="TOML to receive [semantic] latency_median_s / latency_p95_s")
    args = ap.parse_args(argv)

    from qsne_jax.llm_cache import profile, situations as sit
    from qsne_jax.llm_cache.backends import make_backend
    from qsne_jax.llm_cache.sentence_encoders import make_encoder

    backend = make_backend(args.backend, base_url=args.base_url, model=args.model) if args.backend == "openai" else make_backend("rules")
    encoder = make_encoder(args.encoder)
    per = -(-args.n // 3)
    s = sit.synthetic_situations(args.seed, per, ("noise", "flicker", "both"))
    order = np.argsort(np.arange(len(s)) % per, kind="stable")
    s = sit.Situations(*(a[order] for a in s))
    times = profile.profile_calls(s, backend, encoder, args.n)
    rows = profile.summarise(times)
    try:
        import torch

        torch_threads = torch.get_num_threads()
    except ImportError:
        torch_threads = None
    machine = {
        "cpu_count": os.cpu_count(),
        "load_average_1_5_15": os.getloadavg(),
        "python": sys.version.split()[0],
        "platform": platform.platform(),
        "processor": platform.processor(),
        "torch_threads": torch_threads,
    }
    title = (
        f"backend {backend.name} ({backend.model}); encoder {encoder.name}; {args.n} calls "
        f"({int(times['ok'].sum())} ok); {machine['cpu_count']} CPUs, load {machine['load_average_1_5_15']}"
    )
    print(profile.format_table(rows, title))
    if args.out:
        Path(args.out).write_text(json.dumps({"title": title, "rows": rows, "machine": machine}, indent=2) + "\n")
        print(f"wrote {args.out}")
    if args.write_config:
        t = rows[-1]
        print(f"wrote {profile.write_latency_config(args.write_config, t['median_ms'] / 1e3, t['p95_ms'] / 1e3)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
