"""Statistics of trial rows (evaluation, studies): the one summary (``summarize``), mean +- std, Student-t 95 % confidence intervals, and paired tests
between variants on the shared trials. Every p-value carries the name of its test.

Pairing: trial ``i`` of a world is the same start/goal/noise script for every variant and seed
(``evaluate/trials.py``), so variant A and B are paired on the key (world, seed, trial): seed
``s`` of A against seed ``s`` of B, trial by trial. With S seeds and N trials that is S*N pairs
per world (the paper pairs by trial index over 10 trials).

Tests (scipy):
  * ``paired t``: ``scipy.stats.ttest_rel`` on the per-pair values, two-sided. Used by the
    paper for every metric, binary success included.
  * ``Wilcoxon signed-rank``: ``scipy.stats.wilcoxon`` (zero differences dropped, "wilcox"),
    two-sided; the non-parametric check for continuous metrics.
  * ``McNemar exact``: for a binary metric (success, collision), the two-sided binomial test
    (``scipy.stats.binomtest``, p = 1/2) on the discordant pairs; a t-test on 0/1 data with
    many ties is questionable, this is the test that fits.
Path length and time to goal exist only for successful trials, so they are paired only where
both variants succeeded (n_pairs says how many).
"""

from __future__ import annotations

import math
import warnings
from collections.abc import Iterable, Sequence

import numpy as np
from scipy import stats as st

from qsne_jax.logs.metrics import EVAL_METRICS

# metric -> (higher is better (None: neither), binary, only over successful trials), from the
# evaluation-metrics contract
METRICS = {m.name: ({1: True, -1: False}.get(m.better), m.binary, m.successes_only) for m in EVAL_METRICS}


def describe(values: Iterable[float], confidence: float = 0.95) -> dict:
    """mean, std (ddof 1), n and the Student-t confidence interval of the mean over the finite
    values: mean +- t_{(1+c)/2, n-1} * std / sqrt(n). n < 2: std 0 and no interval (NaN)."""
    x = np.asarray([float(v) for v in values], float)
    x = x[np.isfinite(x)]
    n = len(x)
    if n == 0:
        return {"mean": math.nan, "std": math.nan, "n": 0, "ci_low": math.nan, "ci_high": math.nan, "ci_half": math.nan}
    mean = float(x.mean())
    std = float(x.std(ddof=1)) if n > 1 else 0.0
    half = float(st.t.ppf((1 + confidence) / 2, n - 1) * std / math.sqrt(n)) if n > 1 else math.nan
    return {"mean": mean, "std": std, "n": n, "ci_low": mean - half, "ci_high": mean + half, "ci_half": half}


def json_ready(obj):
    """``obj`` (dicts, lists, tuples, numbers, numpy scalars) with every non-finite float as None,
    so ``json.dumps(..., allow_nan=False)`` writes strict JSON (null, not the bare NaN that JSON
    does not have)."""
    if isinstance(obj, dict):
        return {k: json_ready(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [json_ready(v) for v in obj]
    if isinstance(obj, (bool, np.bool_)):
        return bool(obj)
    if isinstance(obj, (int, np.integer)):
        return int(obj)
    if isinstance(obj, (float, np.floating)):
        return float(obj) if math.isfinite(obj) else None
    return obj


def wilson(k: int, n: int, confidence: float = 0.95) -> dict:
    """Rate k / n with its Wilson score interval (stays inside [0, 1] and is not empty at 0 or
    n, unlike a t interval on 0/1 outcomes). n = 0: NaN."""
    if n == 0:
        return {"rate": math.nan, "low": math.nan, "high": math.nan, "k": 0, "n": 0}
    z = float(st.norm.ppf((1 + confidence) / 2))
    p = k / n
    centre = (p + z * z / (2 * n)) / (1 + z * z / n)
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / (1 + z * z / n)
    return {"rate": p, "low": max(0.0, centre - half), "high": min(1.0, centre + half), "k": int(k), "n": int(n)}


def summarize(rows: list[dict], metrics: Iterable[str] = METRICS) -> dict:
    """The one summary of trial rows (evaluation, studies, mapping): ``describe`` of each metric a
    row has, over all rows, or over the successful ones for a success-only metric (``value``)."""
    return {m: describe(value(r, m) for r in rows) for m in metrics if rows and m in rows[0]}


def seed_rates(rows: list[dict]) -> list[dict]:
    """Per seed (in the order seeds first appear): success, collision and time-out rates over its
    trials and the mean steps of its successful ones (None without any); where the rows carry
    ``shield_rate``, its mean over the seed's trials too."""
    out = []
    for seed in dict.fromkeys(r["seed"] for r in rows):
        rs = [r for r in rows if r["seed"] == seed]
        succ = [r["steps"] for r in rs if r["success"]]
        out.append(dict(seed=seed, success=float(np.mean([r["success"] for r in rs])),
                        collision=float(np.mean([r["collisions"] > 0 for r in rs])),
                        timeout=float(np.mean([r["timeout"] for r in rs])),
                        steps_success_mean=float(np.mean(succ)) if succ else None))
        if "shield_rate" in rs[0]:
            out[-1]["shield_rate"] = float(np.mean([r["shield_rate"] for r in rs]))
    return out


def paired_t(a: Sequence[float], b: Sequence[float]) -> dict:
    """Two-sided paired t-test of a vs b (same length, paired by position)."""
    a, b = np.asarray(a, float), np.asarray(b, float)
    n = len(a)
    if n < 2:
        return {"test": "paired t", "statistic": math.nan, "p": math.nan, "n_pairs": n, "note": "fewer than 2 pairs"}
    d = a - b
    if np.all(d == d[0]):
        # zero variance of the differences: t is undefined (scipy gives NaN and a warning)
        note = "all pairs equal" if d[0] == 0 else "constant non-zero difference"
        return {"test": "paired t", "statistic": math.nan, "p": math.nan, "n_pairs": n, "note": f"{note}: t undefined"}
    r = st.ttest_rel(a, b)
    return {"test": "paired t", "statistic": float(r.statistic), "p": float(r.pvalue), "n_pairs": n, "note": ""}


def wilcoxon(a: Sequence[float], b: Sequence[float]) -> dict:
    """Two-sided Wilcoxon signed-rank test (zero differences dropped)."""
    a, b = np.asarray(a, float), np.asarray(b, float)
    d = a - b
    nz = int(np.count_nonzero(d))
    if len(a) == 0:
        return {"test": "Wilcoxon signed-rank", "statistic": math.nan, "p": math.nan, "n_pairs": 0, "note": "no pairs"}
    if nz == 0:
        return {"test": "Wilcoxon signed-rank", "statistic": math.nan, "p": 1.0, "n_pairs": len(a), "note": "all pairs equal"}
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        r = st.wilcoxon(a, b, zero_method="wilcox")
    return {"test": "Wilcoxon signed-rank", "statistic": float(r.statistic), "p": float(r.pvalue), "n_pairs": len(a),
                "note": f"{nz} non-zero differences"}


def column_report(rows: list[dict], trial_keys: Sequence[str]) -> dict:
    """One evaluation column's trial rows -> per-seed rates (with the shield's replacement rate),
    their mean over seeds with a Student-t CI, the pooled trials' Wilson intervals, and every
    trial's ``trial_keys`` (None for a key a row lacks)."""
    per_seed = seed_rates(rows)
    over = {k: describe([r[k] for r in per_seed]) for k in ("success", "collision", "timeout", "shield_rate")}
    pooled = {k: wilson(sum(bool(r[c]) for r in rows), len(rows))
              for k, c in (("success", "success"), ("collision", "collisions"), ("timeout", "timeout"))}
    return dict(per_seed=per_seed, over_seeds=over, pooled_wilson=pooled,
                trials=[{k: r.get(k) for k in trial_keys} for r in rows])


def mcnemar_exact(a: Sequence[bool], b: Sequence[bool]) -> dict:
    """Exact McNemar test of paired binary outcomes: binomial test of the discordant pairs.
    statistic = pairs where a is 1 and b is 0; n_discordant = all pairs where they differ."""
    a = np.asarray(a, bool)
    b = np.asarray(b, bool)
    n10 = int(np.sum(a & ~b))
    n01 = int(np.sum(~a & b))
    nd = n10 + n01
    p = 1.0 if nd == 0 else float(st.binomtest(n10, nd, 0.5, alternative="two-sided").pvalue)
    return {"test": "McNemar exact", "statistic": float(n10), "p": p, "n_pairs": len(a),
                "note": f"discordant {n10} vs {n01}"}


def mcnemar_by_trial(a: list[dict], b: list[dict]) -> dict:
    """McNemar's exact test of rows ``a``'s success against rows ``b``'s on the same trials, per
    seed of ``a`` ("seed<s>") and over all its pairs ("pooled"). Rows pair by (seed, trial) where
    ``b`` has ``a``'s seeds, else by trial alone (``b`` one deterministic run, such as a classical
    stack, paired with every seed's trial). The pooled test treats the pairs as independent;
    read it beside the per-seed ones."""
    by_seed = {r["seed"] for r in a} <= {r.get("seed") for r in b}
    ref = {(r["seed"] if by_seed else None, r["trial"]): bool(r["success"]) for r in b}

    def key(r):
        return (r["seed"] if by_seed else None, r["trial"])

    out = {}
    for seed in sorted({r["seed"] for r in a}):
        rs = [r for r in a if r["seed"] == seed and key(r) in ref]
        out[f"seed{seed}"] = mcnemar_exact([r["success"] for r in rs], [ref[key(r)] for r in rs])
    rs = [r for r in a if key(r) in ref]
    out["pooled"] = mcnemar_exact([r["success"] for r in rs], [ref[key(r)] for r in rs])
    return out


def seed_bootstrap(a: list[dict], b: list[dict], metric: str = "success", reps: int = 10_000,
                   seed: int = 0, confidence: float = 0.95) -> dict:
    """A - B in the mean of ``metric`` with the seeds as clusters: a two-stage bootstrap that
    draws seeds with replacement, then trials with replacement within each drawn seed, the same
    draws for both (pairs by (seed, trial), as ``mcnemar_by_trial``; ``b`` without ``a``'s seeds,
    one deterministic run such as a classical stack, pairs by trial with every seed). The trials of
    one trained network are not independent draws of the method, its seeds are: this interval
    is as wide as the seeds disagree, where a test over pooled trials is not.

    Returns the difference, its percentile interval, its standard error, the two-sided p (twice
    the share of draws on the far side of 0, at least 1 / (reps + 1)) and the minimum detectable
    difference at this sample size (``mdd``: (z(1 - alpha/2) + z(0.8)) x se, 80 % power). Where
    the two agree trial by trial (two 0/1 outcomes near saturation) se and ``mdd`` shrink to 0,
    which says nothing about the differences this size can detect; ``mdd_baseline`` does not:
    the same bound with sqrt(2) x the bootstrap se of B's own mean (the same draws), as if the
    two were independent samples of B's spread over seeds and trials."""
    by_seed = {r["seed"] for r in a} <= {r.get("seed") for r in b}
    ref = {(r["seed"] if by_seed else None, r["trial"]): float(r[metric]) for r in b}
    seeds = sorted({r["seed"] for r in a})
    trials = sorted({r["trial"] for r in a})
    d = np.full((len(seeds), len(trials)), np.nan)
    vb = np.full_like(d, np.nan)
    for r in a:
        k = (r["seed"] if by_seed else None, r["trial"])
        if k in ref:
            i, j = seeds.index(r["seed"]), trials.index(r["trial"])
            d[i, j], vb[i, j] = float(r[metric]) - ref[k], ref[k]
    if np.isnan(d).any():
        raise ValueError("seed_bootstrap needs every (seed, trial) of a in b")
    rng = np.random.default_rng(seed)
    s_idx = rng.integers(0, len(seeds), (reps, len(seeds)))
    t_idx = rng.integers(0, len(trials), (reps, len(seeds), len(trials)))
    draws = d[s_idx[..., None], t_idx].mean(axis=(1, 2))
    se_b = float(vb[s_idx[..., None], t_idx].mean(axis=(1, 2)).std(ddof=1))
    diff = float(d.mean())
    lo, hi = np.quantile(draws, [(1 - confidence) / 2, (1 + confidence) / 2])
    far = np.mean(draws <= 0) if diff > 0 else np.mean(draws >= 0) if diff < 0 else 0.5
    se = float(draws.std(ddof=1))
    z = st.norm.ppf(1 - (1 - confidence) / 2) + st.norm.ppf(0.8)
    return {"test": "seed-cluster bootstrap", "metric": metric, "diff": diff, "ci": [float(lo), float(hi)],
            "se": se, "p": float(min(1.0, max(2 * far, 1 / (reps + 1)))), "mdd": float(z * se),
            "mdd_baseline": float(z * math.sqrt(2) * se_b),
            "n_seeds": len(seeds), "n_trials": len(trials), "reps": reps}


def holm(pvalues: Sequence[float]) -> list[float]:
    """Holm's step-down adjustment of a table's p-values (family-wise error), in their order:
    the i-th smallest times (m - i + 1), made non-decreasing, capped at 1."""
    p = np.asarray(pvalues, float)
    order = np.argsort(p, kind="stable")
    adj = np.minimum(1.0, np.maximum.accumulate(p[order] * (len(p) - np.arange(len(p)))))
    out = np.empty_like(adj)
    out[order] = adj
    return out.tolist()


def add_holm(tests: Sequence[dict]) -> None:
    """Sets each test's ``p_holm``: ``holm`` over the ``p`` of all of them, one family."""
    for t, ph in zip(tests, holm([t["p"] for t in tests])):
        t["p_holm"] = ph


def value(row: dict, metric: str) -> float:
    """The trial's value of ``metric``; NaN for a success-only metric of a failed trial."""
    if METRICS.get(metric, (None, False, False))[2] and not row["success"]:
        return math.nan
    return float(row[metric])


def pair(rows_a: list[dict], rows_b: list[dict], metric: str) -> tuple[np.ndarray, np.ndarray, list[tuple]]:
    """Align two variants' trial rows on (world, seed, trial); values of ``metric``. Pairs with a
    non-finite value on either side (no successful trial: no path length) are dropped.
    Returns (a, b, keys) in sorted key order."""
    ka = {(r["world"], int(r["seed"]), int(r["trial"])): value(r, metric) for r in rows_a}
    kb = {(r["world"], int(r["seed"]), int(r["trial"])): value(r, metric) for r in rows_b}
    keys = sorted(k for k in ka.keys() & kb.keys() if math.isfinite(ka[k]) and math.isfinite(kb[k]))
    return np.array([ka[k] for k in keys]), np.array([kb[k] for k in keys]), keys


def compare(rows_a: list[dict], rows_b: list[dict], metric: str) -> list[dict]:
    """All tests that fit ``metric`` for variant A vs B; each dict names its test."""
    a, b, keys = pair(rows_a, rows_b, metric)
    binary = METRICS.get(metric, (None, False, False))[1]
    seeds = len({k[1] for k in keys})
    out = [paired_t(a, b)]
    out.append(mcnemar_exact(a > 0.5, b > 0.5) if binary else wilcoxon(a, b))
    for r in out:
        r.update(metric=metric, n_seeds=seeds, mean_a=float(a.mean()) if len(a) else math.nan,
                 mean_b=float(b.mean()) if len(b) else math.nan)
    return out


def trial_means(rows: list[dict], key: str, trials: int) -> np.ndarray:
    """(trials,) the per-trial mean of ``key`` over the rows' seeds, in trial order: what a paired
    test by trial compares when two methods ran different seeds on the same trials."""
    return np.array([np.mean([float(r[key]) for r in rows if r["trial"] == i]) for i in range(trials)])


def fmt_pm(summary: dict, key: str, scale: float = 1.0, spec: str = ".1f") -> str:
    """"mean ± std" of a ``summarize`` entry, "-" when it has no finite value."""
    m = summary.get(key)
    if not m or m["n"] == 0 or not np.isfinite(m["mean"]):
        return "-"
    return f"{format(m['mean'] * scale, spec)} ± {format(m['std'] * scale, spec)}"


def fmt_p(p: float) -> str:
    if not math.isfinite(p):
        return "n/a"
    return "<0.001" if p < 1e-3 else f"{p:.3f}"
