"""build -> save -> load -> lookup, resuming, failures, and the CLI on a small synthetic set.

Uses the hashing encoder (named explicitly: it is for tests only) so that no PyTorch is needed."""

import json

import numpy as np
import pytest

from qsne_jax.agent import semantic as agent_sem
from qsne_jax.agent.semantic_cache import load_cache
from qsne_jax.llm_cache.backends import Answer, RulesBackend
from qsne_jax.llm_cache.build import build_cache, default_answers_path
from qsne_jax.llm_cache.sentence_encoders import HashingEncoder, make_encoder
from qsne_jax.llm_cache.parse import parse_response
from qsne_jax.llm_cache.prompt import make_query
from qsne_jax.llm_cache.rules import describe
from qsne_jax.llm_cache.situations import synthetic_situations

K = 24


@pytest.fixture(scope="module")
def situations():
    return synthetic_situations(seed=1, n_per_condition=80)


class CountingRules(RulesBackend):
    """Rules, counting calls, failing on chosen prompts (a flaky LLM)."""

    def __init__(self, fail_every: int = 0):
        self.calls = 0
        self.fail_every = fail_every

    def query(self, q):
        self.calls += 1
        if self.fail_every and self.calls % self.fail_every == 0:
            return Answer("", False, "simulated failure", 3, 0.0)
        return super().query(q)


def test_roundtrip_and_lookup(situations, tmp_path):
    out = tmp_path / "cache.npz"
    rep = build_cache(situations, RulesBackend(), HashingEncoder(), out, k=K, seed=0, degradation="synthetic", progress=False, log=lambda *a: None)
    assert rep.k == K and rep.n_failed == 0
    c = load_cache(out)
    m = c.manifest
    assert m["backend"] == "rules" and "stands in for an LLM" in m["note"]
    assert m["encoder"].startswith("hashing-384 (TEST ONLY")
    assert m["k"] == K and m["key_dim"] == agent_sem.KEY_DIM and m["embed_dim"] == 384
    assert len(m["prompt_hash"]) == 64 and "Describe potential obstacles" in m["prompt_template"]
    assert c.prototypes.shape == (K, agent_sem.KEY_DIM) and not c.failed.any()

    # Lookup with the agent's own function: each prototype finds itself, and a situation
    # finds the entry whose text was written for its cell.
    idx = np.asarray(agent_sem.nearest_prototype(c.prototypes, c.prototypes))
    np.testing.assert_array_equal(idx, np.arange(K))
    enc = HashingEncoder()
    for i in range(0, len(situations), 37):
        j = int(agent_sem.nearest_prototype(situations.keys[i], c.prototypes))
        d2 = ((c.prototypes - situations.keys[i]) ** 2).sum(1)
        assert j == int(np.argmin(d2))
        np.testing.assert_allclose(c.embeddings[j], enc.encode([str(c.texts[j])])[0], atol=1e-6)
        assert parse_response(str(c.texts[j]))["action"] == str(c.field_action[j])


def test_resume_skips_finished_answers_and_retries_failed(situations, tmp_path):
    out = tmp_path / "c.npz"
    flaky = CountingRules(fail_every=4)
    r1 = build_cache(situations, flaky, HashingEncoder(), out, k=K, progress=False, log=lambda *a: None)
    assert r1.n_failed == K // 4 and flaky.calls == K
    c = load_cache(out)
    assert c.failed.sum() == K // 4
    assert np.all(c.embeddings[c.failed] == 0.0)  # the paper's fallback
    assert all(t == "" for t in c.texts[c.failed])
    assert set(c.field_action[c.failed]) == {"unknown"}
    lines = default_answers_path(out).read_text().splitlines()
    assert len(lines) == K and sum(not json.loads(l)["ok"] for l in lines) == K // 4

    # Restart: only the failed prompts are asked again.
    steady = CountingRules()
    r2 = build_cache(situations, steady, HashingEncoder(), out, k=K, progress=False, log=lambda *a: None)
    assert steady.calls == K // 4 and r2.n_resumed == K - K // 4 and r2.n_failed == 0
    # And a torn last line (a build killed mid-write) does not break the next restart.
    with open(default_answers_path(out), "a") as fh:
        fh.write('{"key": "abc", "ok": tr')
    again = CountingRules()
    build_cache(situations, again, HashingEncoder(), out, k=K, progress=False, log=lambda *a: None)
    assert again.calls == 0


def test_prompt_is_written_from_a_real_situation(situations):
    # The describer sees a collected situation; the rules text for it is stable.
    q = make_query(situations.situation(0))
    assert describe(q.situation) == describe(situations.situation(0))
    assert "null percentages" in q.prompt


def test_encoder_is_never_chosen_silently():
    with pytest.raises(ValueError):
        make_encoder("")
    with pytest.raises(TypeError):
        make_encoder()  # no default


def test_cli_build_and_info(tmp_path, capsys):
    from qsne_jax.cli import main

    out = tmp_path / "cli.npz"
    assert main(["build-cache", "--situations", "synthetic", "--situations-n", "240", "--k", str(K),
                 "--encoder", "hashing", "--out", str(out), "--no-progress", "--seed", "1"]) == 0
    assert main(["cache-info", str(out), "--examples", "2"]) == 0
    text = capsys.readouterr().out
    assert f"K = {K} prototypes" in text and "failures: 0 of" in text and "stands in for an LLM" in text
    assert "examples:" in text
