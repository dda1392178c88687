"""The cache shipped in the package: what training uses unless a config names another."""

import numpy as np

from qsne_jax.agent import semantic as agent_sem
from qsne_jax.agent.semantic_cache import default_cache_path, load_cache
from qsne_jax.llm_cache.parse import parse_response
from qsne_jax.llm_cache.prompt import prompt_hash


def test_shipped_cache_is_rules_plus_minilm_and_consistent():
    path = default_cache_path()
    assert path.stat().st_size < 5e6  # a few MB at most
    c = load_cache(path)  # checks shapes, dtypes and the arrays' sha256
    m = c.manifest
    assert m["backend"] == "rules" and "stands in for an LLM" in m["note"]
    assert m["encoder"].startswith("all-MiniLM-L6-v2") and m["embed_dim"] == 384
    assert m["k"] == 1024 and m["key_dim"] == agent_sem.KEY_DIM
    assert m["prompt_hash"] == prompt_hash(m["prompt_template"])
    for cond in ("noise", "flicker", "both"):
        assert cond in m["degradation"]
    ok = ~c.failed
    np.testing.assert_allclose(np.linalg.norm(c.embeddings[ok], axis=1), 1.0, atol=1e-4)
    assert np.all(c.embeddings[c.failed] == 0)
    for i in range(0, 1024, 61):
        f = parse_response(str(c.texts[i]))
        assert (f["sector"], f["distance"], f["action"]) == (c.field_sector[i], c.field_distance[i], c.field_action[i])
