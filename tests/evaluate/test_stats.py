"""Statistics against scipy and hand values on fixed numbers; pairing by (world, seed, trial)."""

import math
import random

import numpy as np
import pytest
from scipy import stats as st

from qsne_jax.evaluate import stats

A = [1.0, 2.0, 3.0, 4.0, 5.0]
B = [1.5, 1.8, 3.9, 4.1, 6.0]


def test_describe_student_t_interval():
    d = stats.describe(A + [float("nan")])  # NaN (no value) is left out
    assert d["n"] == 5 and d["mean"] == 3.0
    assert d["std"] == pytest.approx(math.sqrt(2.5))
    # t_{0.975, 4} = 2.776445105 (tables); half-width = t * s / sqrt(n)
    assert d["ci_half"] == pytest.approx(2.776445105 * math.sqrt(2.5) / math.sqrt(5), rel=1e-8)
    assert (d["ci_low"], d["ci_high"]) == pytest.approx((3.0 - d["ci_half"], 3.0 + d["ci_half"]))
    # the paper's rule of thumb: n = 10 -> half-width ~ 0.72 std
    ten = stats.describe(np.arange(10.0))
    assert ten["ci_half"] / ten["std"] == pytest.approx(st.t.ppf(0.975, 9) / math.sqrt(10)) and \
        abs(ten["ci_half"] / ten["std"] - 0.715) < 0.001
    one = stats.describe([2.0])
    assert one["n"] == 1 and one["std"] == 0.0 and math.isnan(one["ci_half"])


def test_paired_t_matches_scipy_and_hand_formula():
    r = stats.paired_t(A, B)
    ref = st.ttest_rel(A, B)
    assert r["test"] == "paired t" and r["n_pairs"] == 5
    assert r["statistic"] == pytest.approx(ref.statistic) and r["p"] == pytest.approx(ref.pvalue)
    d = np.subtract(A, B)
    t = d.mean() / (d.std(ddof=1) / math.sqrt(5))
    assert r["statistic"] == pytest.approx(t)
    assert r["p"] == pytest.approx(2 * st.t.sf(abs(t), 4))
    same = stats.paired_t(A, A)
    assert math.isnan(same["p"]) and "all pairs equal" in same["note"]


def test_wilcoxon_matches_scipy():
    r = stats.wilcoxon(A, B)
    ref = st.wilcoxon(A, B)
    assert r["test"] == "Wilcoxon signed-rank"
    assert r["statistic"] == pytest.approx(ref.statistic) and r["p"] == pytest.approx(ref.pvalue)


def test_mcnemar_exact_on_discordant_pairs():
    # pairs: 3 both succeed, 1 only a, 6 only b, 2 neither
    a = [1, 1, 1, 1, 0, 0, 0, 0, 0, 0, 0, 0]
    b = [1, 1, 1, 0, 1, 1, 1, 1, 1, 1, 0, 0]
    r = stats.mcnemar_exact(a, b)
    # two-sided exact binomial on 7 discordant pairs, 1 vs 6: 2 * (C(7,0) + C(7,1)) / 2^7
    assert r["test"] == "McNemar exact" and r["statistic"] == 1.0
    assert r["p"] == pytest.approx(2 * (1 + 7) / 2**7)
    assert r["note"] == "discordant 1 vs 6" and r["n_pairs"] == 12
    assert stats.mcnemar_exact([1, 0], [1, 0])["p"] == 1.0


def test_mcnemar_by_trial_pairs_by_seed_and_trial_or_by_trial_alone():
    pol = [dict(seed=s, trial=t, success=ok) for s, oks in ((0, [1, 1, 0, 1]), (1, [0, 1, 0, 0])) for t, ok in enumerate(oks)]
    stack = [dict(trial=t, success=ok) for t, ok in enumerate([0, 1, 1, 0])]  # one run, no seeds
    r = stats.mcnemar_by_trial(pol, stack)
    # seed 0 vs the stack: trials 0 and 3 only the policy, trial 2 only the stack -> 2 vs 1
    assert r["seed0"]["note"] == "discordant 2 vs 1" and r["seed0"]["n_pairs"] == 4
    assert r["seed1"]["note"] == "discordant 0 vs 1"
    assert r["pooled"]["note"] == "discordant 2 vs 2" and r["pooled"]["n_pairs"] == 8
    # against rows with the same seeds, (seed, trial) pairs: here identical outcomes
    same = stats.mcnemar_by_trial(pol, [dict(r) for r in pol])
    assert same["pooled"]["note"] == "discordant 0 vs 0" and same["pooled"]["p"] == 1.0


def _rows(variant, values, success=None, drop=()):
    rows = []
    for i, v in enumerate(values):
        seed, trial = divmod(i, 3)
        if (seed, trial) in drop:
            continue
        rows.append({"variant": variant, "world": "lab", "seed": seed, "trial": trial, "path_length_m": v,
                         "success": True if success is None else success[i], "collisions": 0})
    return rows


def test_pairing_is_by_world_seed_trial_not_row_order():
    a = _rows("a", [1, 2, 3, 4, 5, 6])
    b = _rows("b", [10, 20, 30, 40, 50, 60], drop={(1, 2)})  # b lacks seed 1 trial 2
    random.Random(0).shuffle(b)
    x, y, keys = stats.pair(a, b, "path_length_m")
    assert keys == [("lab", 0, 0), ("lab", 0, 1), ("lab", 0, 2), ("lab", 1, 0), ("lab", 1, 1)]
    np.testing.assert_array_equal(y, 10 * x)


def test_path_length_is_paired_only_where_both_succeeded():
    a = _rows("a", [1, 2, 3, 4, 5, 6], success=[1, 1, 0, 1, 1, 1])
    b = _rows("b", [2, 3, 4, 5, 6, 7], success=[1, 0, 1, 1, 1, 1])
    _x, _y, keys = stats.pair(a, b, "path_length_m")
    assert [k[1:] for k in keys] == [(0, 0), (1, 0), (1, 1), (1, 2)]
    tests = stats.compare(a, b, "path_length_m")
    assert [t["test"] for t in tests] == ["paired t", "Wilcoxon signed-rank"]
    assert tests[0]["n_pairs"] == 4 and tests[0]["n_seeds"] == 2
    assert [t["test"] for t in stats.compare(a, b, "success")] == ["paired t", "McNemar exact"]


def test_fmt_p():
    assert stats.fmt_p(0.0004) == "<0.001" and stats.fmt_p(0.0312) == "0.031" and stats.fmt_p(float("nan")) == "n/a"


def test_summarize_and_seed_rates_by_hand():
    rows = [dict(seed=3, trial=0, success=True, collisions=0, timeout=False, steps=40, path_length_m=5.0),
            dict(seed=3, trial=1, success=False, collisions=1, timeout=False, steps=9, path_length_m=1.0),
            dict(seed=1, trial=0, success=False, collisions=0, timeout=True, steps=99, path_length_m=2.0),
            dict(seed=1, trial=1, success=True, collisions=0, timeout=False, steps=60, path_length_m=7.0)]
    s = stats.summarize(rows)
    assert set(s) == {"success", "collisions", "timeout", "path_length_m", "steps"}  # only the metrics the rows have
    assert s["steps"]["mean"] == 52.0 and s["steps"]["n"] == 4  # over every trial
    assert s["success"]["mean"] == 0.5 and s["success"]["n"] == 4
    assert s["path_length_m"]["mean"] == 6.0 and s["path_length_m"]["n"] == 2  # successful trials only
    assert abs(s["path_length_m"]["std"] - np.sqrt(2.0)) < 1e-12
    assert stats.summarize(rows, ["steps"])["steps"]["mean"] == 52.0  # any metric by name
    assert stats.seed_rates(rows) == [
        dict(seed=3, success=0.5, collision=0.5, timeout=0.0, steps_success_mean=40.0),
        dict(seed=1, success=0.5, collision=0.0, timeout=0.5, steps_success_mean=60.0)]
    # the shield's replacement rate, where the rows carry it, is averaged per seed too
    with_rate = [dict(r, shield_rate=x) for r, x in zip(rows, (0.1, 0.3, 0.0, 0.5))]
    np.testing.assert_allclose([r["shield_rate"] for r in stats.seed_rates(with_rate)], [0.2, 0.25])


def test_trial_means_average_over_seeds_by_trial():
    rows = [dict(seed=s, trial=t, success=(s + t) % 2 == 0) for s in (0, 1, 2) for t in (0, 1)]
    np.testing.assert_allclose(stats.trial_means(rows, "success", 2), [2 / 3, 1 / 3])
    assert stats.fmt_pm(stats.summarize(rows, ["success"]), "success", 100, ".0f") == "50 ± 55"  # std (ddof 1) sqrt(0.3)
    assert stats.fmt_pm({}, "success") == "-"


def test_wilson_interval_by_hand():
    """Wilson score interval: (p + z^2 / 2n +- z sqrt(p (1 - p) / n + z^2 / 4n^2)) / (1 + z^2 / n);
    1 of 10 gives [1.8, 40.4] % (a t interval on the 0/1 outcomes would reach below 0)."""
    from qsne_jax.evaluate.stats import wilson

    r = wilson(1, 10)
    assert r["rate"] == 0.1 and (r["k"], r["n"]) == (1, 10)
    assert r["low"] == pytest.approx(0.01787, abs=1e-4) and r["high"] == pytest.approx(0.40415, abs=1e-4)
    z = 1.959963984540054
    for k, n in ((0, 20), (20, 20), (37, 100)):
        p = k / n
        c = (p + z * z / (2 * n)) / (1 + z * z / n)
        h = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / (1 + z * z / n)
        got = wilson(k, n)
        assert got["low"] == pytest.approx(max(0.0, c - h), abs=1e-12) and got["high"] == pytest.approx(min(1.0, c + h), abs=1e-12)
        assert 0.0 <= got["low"] <= p <= got["high"] <= 1.0
    assert wilson(0, 20)["high"] > 0.0 and wilson(20, 20)["low"] < 1.0  # never an empty interval
    assert math.isnan(wilson(0, 0)["rate"])


def test_json_ready_writes_strict_json():
    import json

    from qsne_jax.evaluate.stats import json_ready

    obj = {"a": float("nan"), "b": [1.0, float("inf"), np.float32(2.5), np.int64(3)], "c": (np.bool_(True), "x"),
           "d": {"e": -float("inf")}}
    text = json.dumps(json_ready(obj), allow_nan=False)
    assert json.loads(text) == {"a": None, "b": [1.0, None, 2.5, 3], "c": [True, "x"], "d": {"e": None}}


TRIAL_KEYS = ("seed", "trial", "success", "collisions", "timeout", "steps", "shield_rate", "path_length_m")


def _row(seed, trial, success, collided, shield_rate=0.0):
    return dict(seed=seed, trial=trial, success=success, collisions=int(collided),
                timeout=not success and not collided, steps=10, shield_rate=shield_rate, path_length_m=1.0)


def test_column_report_and_the_paired_test_against_the_stack():
    rows = [_row(0, 0, True, False, 0.1), _row(0, 1, False, True, 0.3), _row(0, 2, True, False, 0.2),
            _row(1, 0, False, False), _row(1, 1, True, False), _row(1, 2, True, False)]
    c = stats.column_report(rows, TRIAL_KEYS)
    assert [r["success"] for r in c["per_seed"]] == [2 / 3, 2 / 3]
    assert [r["collision"] for r in c["per_seed"]] == [1 / 3, 0.0]
    np.testing.assert_allclose([r["shield_rate"] for r in c["per_seed"]], [0.2, 0.0])
    assert c["pooled_wilson"]["success"]["k"] == 4 and c["pooled_wilson"]["success"]["n"] == 6
    assert c["pooled_wilson"]["timeout"]["k"] == 1
    # the stack succeeds on trial 0 only: seed 0 pairs (1,1), (0,0), (1,0); seed 1 (0,1), (1,0), (1,0)
    stack = [dict(trial=0, success=True), dict(trial=1, success=False), dict(trial=2, success=False)]
    t = stats.mcnemar_by_trial(c["trials"], stack)
    assert t["seed0"]["note"] == "discordant 1 vs 0" and t["seed1"]["note"] == "discordant 2 vs 1"
    assert t["pooled"]["n_pairs"] == 6 and t["pooled"]["note"] == "discordant 3 vs 1"
    np.testing.assert_allclose(t["pooled"]["p"], 0.625)  # two-sided binomial, 3 of 4 at 1/2


def test_holm_by_hand():
    # sorted 0.005, 0.01, 0.03, 0.04 times 4, 3, 2, 1 = 0.02, 0.03, 0.06, 0.04 -> running max
    assert stats.holm([0.01, 0.04, 0.03, 0.005]) == pytest.approx([0.03, 0.06, 0.06, 0.02])
    assert stats.holm([0.5, 0.9]) == pytest.approx([1.0, 1.0])


def _outcomes(success):  # (seeds, trials) 0/1 -> rows
    return [dict(seed=s, trial=t, success=bool(v)) for s, row in enumerate(success) for t, v in enumerate(row)]


def test_seed_bootstrap_limits_and_the_nested_standard_error():
    rng = np.random.default_rng(0)
    a = rng.uniform(size=(5, 100)) < 0.8
    same = stats.seed_bootstrap(_outcomes(a), _outcomes(a), reps=2000)
    assert same["diff"] == 0.0 and same["ci"] == [0.0, 0.0] and same["p"] == 1.0
    all_vs_none = stats.seed_bootstrap(_outcomes(np.ones((5, 100))), _outcomes(np.zeros((5, 100))), reps=2000)
    assert all_vs_none["diff"] == 1.0 and all_vs_none["ci"] == [1.0, 1.0] and all_vs_none["p"] == pytest.approx(1 / 2001)
    # one seed: the bootstrap of a mean of N paired differences has se ~ sd / sqrt(N)
    d = rng.uniform(size=(1, 400)) < 0.3
    one = stats.seed_bootstrap(_outcomes(d), _outcomes(np.zeros((1, 400))), reps=4000)
    assert one["se"] == pytest.approx(d.std() / 20, rel=0.1)
    assert one["mdd"] == pytest.approx((1.959964 + 0.841621) * one["se"], rel=1e-5)


def test_seed_bootstrap_is_as_wide_as_the_seeds_disagree():
    """Two seeds at 100 % and three at 60 % against a stack at 80 %: pooled McNemar sees 500
    pairs, the seed clusters see five networks that disagree, so the interval spans 0."""
    a = np.concatenate([np.ones((2, 100)), np.tile(np.arange(100) % 5 < 3, (3, 1))])
    stack = [dict(trial=t, success=bool(t % 5 < 4)) for t in range(100)]
    boot = stats.seed_bootstrap(_outcomes(a), stack, reps=4000)
    assert boot["diff"] == pytest.approx(0.76 - 0.8)
    assert boot["ci"][0] < 0 < boot["ci"][1] and boot["p"] > 0.05
    assert boot["n_seeds"] == 5 and boot["n_trials"] == 100
    with pytest.raises(ValueError, match="every"):
        stats.seed_bootstrap(_outcomes(a), stack[:50])
