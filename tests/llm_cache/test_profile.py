"""profile-llm's stage timing and the config writer."""

import tomllib

import numpy as np
import pytest

from qsne_jax.config import load_config
from qsne_jax.llm_cache.backends import RulesBackend
from qsne_jax.llm_cache.sentence_encoders import HashingEncoder
from qsne_jax.llm_cache.profile import STAGES, format_table, profile_calls, summarise, write_latency_config
from qsne_jax.llm_cache.situations import synthetic_situations


def test_profile_rules_backend():
    s = synthetic_situations(seed=0, n_per_condition=10)
    t = profile_calls(s, RulesBackend(), HashingEncoder(), n=20)
    assert all(t[k].shape == (20,) for k in STAGES)
    assert t["ok"].all()
    np.testing.assert_allclose(t["total"], sum(t[k] for k in STAGES))
    rows = summarise(t)
    assert [r["stage"] for r in rows] == list(STAGES) + ["total"]
    assert all(r["p95_ms"] >= r["median_ms"] > 0 for r in rows)
    assert "round trip" in format_table(rows)


def test_write_latency_config_new_file_loads(tmp_path):
    p = write_latency_config(tmp_path / "lat.toml", 0.25, 0.9)
    cfg = load_config(p)
    assert cfg.semantic.latency_median_s == pytest.approx(0.25)
    assert cfg.semantic.latency_p95_s == pytest.approx(0.9)


def test_write_latency_config_edits_in_place(tmp_path):
    p = tmp_path / "exp.toml"
    p.write_text('# my run\n[ppo]\nlr = 1e-4\n\n[semantic]\nmode = "sync"\nlatency_median_s = 0.619\n\n[log]\nout_dir = "x"\n')
    write_latency_config(p, 0.24, 0.5)
    d = tomllib.loads(p.read_text())
    assert d["ppo"]["lr"] == 1e-4 and d["log"]["out_dir"] == "x"
    assert d["semantic"] == {"mode": "sync", "latency_median_s": 0.24, "latency_p95_s": 0.5}
    assert p.read_text().startswith("# my run\n")
    # A steady backend (p95 == median) still gives a valid log-normal: p95 is nudged up.
    write_latency_config(p, 0.01, 0.01)
    d = tomllib.loads(p.read_text())["semantic"]
    assert d["latency_p95_s"] > d["latency_median_s"] == 0.01


def test_write_latency_config_refuses_non_toml(tmp_path):
    p = tmp_path / "bad.toml"
    p.write_text("this is = = not toml")
    with pytest.raises(tomllib.TOMLDecodeError):
        write_latency_config(p, 0.2, 0.3)
