"""Offline side of the paper's LLM (section 2.5): build the semantic cache the agent reads.

Host code, not jitted (except k-means). The pipeline, module by module:

  situations.py  observations (N, 725) -> agent's sector summary (N, 36), odometry (N, 5) and
                 situation key (N, 38); synthetic scans for tests; collect.py gathers them from
                 env rollouts over the worlds x degradation conditions (noise, flicker, both).
  kmeans.py      k-means++ seeding + jitted Lloyd -> K prototype keys (default 1024).
  prompt.py      the paper's prompt template (body-frame goal; all-null sectors print "null"),
                 its sha256, and the 12 sector names.
  backends.py    ``rules`` (offline default) and ``openai`` (chat-completions over http.client:
                 GPT-4o, Ollama, llama.cpp server, vLLM), retries, backoff, rate limit.
  rules.py       the ``rules`` describer. IT STANDS IN FOR AN LLM: a deterministic set of rules
                 that writes sentences like "Obstacle cluster on right-front at 2-3 m; recommend
                 slight left turn." Results with a rules cache are results with these rules,
                 not with GPT-4o; the manifest of such a cache says so in its "note".
  parse.py       regex parsing of any answer into (sector, distance band, action).
  encoders.py    all-MiniLM-L6-v2 (384-d; the 'semantic' extra); a hashing encoder for tests
                 only, never a default.
  build.py       the whole build, resumable through a JSONL sidecar of finished answers.
  profile.py     per-stage latency (paper Table 2) and writing it into a config.
  commands.py    the bodies of ``qsne build-cache``, ``qsne cache-info``, ``qsne profile-llm``.

The file format and its loader are the agent's: ``qsne_jax.agent.semantic_cache``.
"""
