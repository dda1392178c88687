"""experiments/mapping.py's Table 7: seed-level means with a t interval, the bootstrap against
PPO-LSTM, the synergy and the verdicts, on made-up route scores whose answers are known."""

import importlib.util
import sys
from pathlib import Path

import numpy as np
import pytest
from scipy import stats

_SCRIPT = Path(__file__).resolve().parents[2] / "experiments" / "mapping.py"
_spec = importlib.util.spec_from_file_location("mapping_script", _SCRIPT)
mapping = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(mapping)

GAIN = {"ppo_lstm": 0.0, "pqc": 0.10, "llm": -0.05, "qsne": 0.0}  # accuracy gain, every route


def _rows(routes=6, seeds=3):
    rng = np.random.default_rng(0)
    base = rng.uniform(0.3, 0.6, (seeds, routes))
    rows, streams = {}, {}
    for v, g in GAIN.items():
        streams[v] = {}
        for i in range(seeds):
            name = f"corrected:{v}_{i}"
            streams[v][str(i)] = name
            rows[f"{name}|gt"] = {"trials": [{"accuracy": base[i, j] + g, "completeness": 0.5,
                                              "mapping_time_tol_s": 60.0 + i} for j in range(routes)]}
    return rows, streams, base


def test_seed_means_bootstrap_synergy_and_verdicts():
    rows, streams, base = _rows()
    t = mapping.table7(rows, streams, "gt")
    acc = t["variants"]["pqc"]["accuracy"]
    seed_means = 100 * (base.mean(axis=1) + 0.10)
    half = stats.t.ppf(0.975, 2) * seed_means.std(ddof=1) / np.sqrt(3)
    assert acc["n"] == 3 and acc["mean"] == pytest.approx(seed_means.mean()) and acc["ci_half"] == pytest.approx(half)
    d = t["vs_ppo_lstm"]["pqc"]["accuracy"]  # the same gain on every route: no spread at all
    assert d["diff"] == pytest.approx(10.0) and d["ci"] == pytest.approx([10.0, 10.0])
    assert t["synergy"]["accuracy"] == pytest.approx(0.0 - 10.0 + 5.0)
    verdict = {(c["variant"], c["metric"]): c["verdict"] for c in t["claims"]}
    assert verdict[("pqc", "accuracy")] == "agrees in sign, not size"  # +10 on every route, the paper +9
    assert verdict[("llm", "accuracy")] == "disagrees (opposite sign)"  # the paper claims +6, here -5
    assert verdict[("qsne", "accuracy")] == "disagrees (claim outside CI)"  # 0, not +15
    assert t["vs_ppo_lstm"]["qsne"]["completeness"]["p_holm"] == 1.0


@pytest.mark.parametrize("diff, ci, p, claimed, want", [
    (8.0, [5.0, 11.0], 0.001, 9, "agrees"),
    (-8.0, [-11.0, -5.0], 0.001, -10, "agrees"),  # a shorter mapping time, as claimed
    (8.0, [5.0, 11.0], 0.001, -10, "disagrees (opposite sign)"),
    (1.0, [-3.0, 12.0], 0.4, 9, "cannot tell at this size"),
    (1.0, [-3.0, 5.0], 0.4, 9, "disagrees (claim outside CI)"),
])
def test_claim_verdict(diff, ci, p, claimed, want):
    assert mapping.claim_verdict(diff, ci, p, claimed) == want


def test_missing_baseline_gives_means_only():
    rows, streams, _ = _rows()
    t = mapping.table7(rows, {v: s for v, s in streams.items() if v != "ppo_lstm"}, "gt")
    assert set(t["variants"]) == {"pqc", "llm", "qsne"} and t["claims"] == [] and t["vs_ppo_lstm"] == {}


def test_bad_t7_seeds_fail_before_any_work(monkeypatch):
    monkeypatch.setattr(sys, "argv", ["mapping.py", "--t7-seeds", "-1", "--out", "/nonexistent/never-written"])
    with pytest.raises(SystemExit, match="t7-seeds"):
        mapping.main()
