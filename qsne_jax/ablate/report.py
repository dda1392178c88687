"""The report of a study from its finished cells: trials.csv, summary.json, table.md and the
figures (polar plots per environment as the paper's Figure 12, learning curves per variant).

Polar normalisation (Figure 12): over all environments and variants of the study, a
higher-is-better metric (success) is v / max; a lower-is-better one (path length, time to goal,
collisions) is (max - v) / (max - min) (1 at the best value seen, 0 at the worst; 1 when all are
equal). A mean that does not exist (no successful trial: no path length or time) is drawn at 0.
"""

from __future__ import annotations

import csv
import json
import math
import warnings
from pathlib import Path

import numpy as np

from qsne_jax.evaluate import stats
from qsne_jax.ablate.cells import TRIAL_FIELDS, is_finished, long_done, write_atomic, write_trials
from qsne_jax.ablate.spec import LONG_LABEL, Cell, Spec, env_label

# (metric, column title, scale, decimals)
PAPER_COLUMNS = (
    ("success", "Success Rate (%)", 100.0, 0),
    ("path_length_m", "Path Length (m)", 1.0, 1),
    ("time_to_goal_s", "Time to Goal (s)", 1.0, 0),
    ("collisions", "Collisions/Trial", 1.0, 2),
)
CONTINUOUS = tuple(c for c in PAPER_COLUMNS if c[0] in ("path_length_m", "time_to_goal_s"))
TESTED = ("success", "path_length_m", "time_to_goal_s", "collisions")
POLAR_AXES = (("success", "Success ↑", True), ("path_length_m", "Length ↓", False),
              ("time_to_goal_s", "Time to Goal ↓", False), ("collisions", "Collisions ↓", False))


def _num(v: str):
    if v in ("True", "False"):
        return v == "True"
    if v == "":  # a metric the cell's rows did not have
        return float("nan")
    try:
        f = float(v)
    except ValueError:
        return v
    return int(f) if f.is_integer() and "." not in v and "e" not in v.lower() and v.lower() != "nan" else f


def read_trials(path: Path) -> list[dict]:
    with open(path, newline="") as f:
        return [{k: _num(v) for k, v in r.items()} for r in csv.DictReader(f)]


def collect(cells: list[Cell], out: Path) -> tuple[list[dict], dict[str, dict], dict[str, dict]]:
    """Trial rows, results and curves of the finished ``cells`` (a spec's: cells of other specs
    or budgets in the same folder are ignored)."""
    rows, results, curves = [], {}, {}
    for c in cells:
        cdir = out / "cells" / c.cell_id
        if not is_finished(cdir):
            continue
        rows += read_trials(cdir / "trials.csv")
        if c.long_trials and long_done(cdir, c.long_trials):
            rows += [dict(r, band="long") for r in read_trials(cdir / "trials_long.csv")]
        results[c.cell_id] = json.loads((cdir / "result.json").read_text())
        curves[c.cell_id] = json.loads((cdir / "curves.json").read_text()) if (cdir / "curves.json").is_file() else {}
    for r in rows:
        r["env"] = env_label(r["train_world"], r["world"], r.get("band", ""))
        # cells evaluated before the shield column existed: the policy as it was run
        r.setdefault("shield", False)
        r.setdefault("shield_rate", 0.0)
        r.setdefault("timeout", not r["success"] and not r["collisions"])
    return rows, results, curves


def _groups(rows: list[dict], variants: list[str]) -> tuple[list[str], dict]:
    envs = list(dict.fromkeys(r["env"] for r in rows))
    g: dict[tuple[str, str], list[dict]] = {}
    for r in rows:
        g.setdefault((r["env"], r["variant"]), []).append(r)
    return envs, g


def summarize(spec: Spec, rows: list[dict]) -> dict:
    """The headline (``describe``, ``tests``) is the policy alone (shield off); ``columns`` puts
    it beside the policy + shield (Wilson intervals of the pooled trials, the replacement rate)."""
    columns = {}
    for r in rows:
        columns.setdefault(f"{r['env']}|{r['variant']}", {}).setdefault("shield" if r["shield"] else "alone", []).append(r)
    columns = {k: {col: dict(success=stats.wilson(sum(bool(r["success"]) for r in rs), len(rs)),
                             collided=stats.wilson(sum(r["collisions"] > 0 for r in rs), len(rs)),
                             shield_rate=stats.describe(r["shield_rate"] for r in rs))
                   for col, rs in v.items()} for k, v in columns.items()}
    rows = [r for r in rows if not r["shield"]]
    variants = list(spec.variants)
    envs, g = _groups(rows, variants)
    desc, tests = {}, []
    for env in envs:
        for v in variants:
            rs = g.get((env, v))
            if not rs:
                continue
            by_seed: dict[int, list[dict]] = {}
            for r in rs:
                by_seed.setdefault(r["seed"], []).append(r)
            per_seed = {str(k): dict(success=float(np.mean([bool(r["success"]) for r in x])),
                                     collided=float(np.mean([r["collisions"] > 0 for r in x])))
                        for k, x in sorted(by_seed.items())}
            desc[f"{env}|{v}"] = dict(env=env, variant=v, seeds=len(by_seed),
                                      trials=len({r["trial"] for r in rs}), per_seed=per_seed,
                                      **stats.summarize(rs))
        base = g.get((env, spec.baseline))
        for v in variants:
            if v == spec.baseline or not base or (env, v) not in g:
                continue
            for m in TESTED:
                for t in stats.compare(g[(env, v)], base, m):
                    tests.append(dict(env=env, variant=v, baseline=spec.baseline, **t))
    return {"describe": desc, "tests": tests, "seed_tests": seed_tests(spec, envs, g), "envs": envs,
            "variants": variants, "columns": columns, "claims": claim_verdicts(spec, envs, g)}


SEED_TESTED = ("success", "collided")


def seed_tests(spec: Spec, envs: list[str], g: dict) -> list[dict]:
    """Each variant against the baseline in success and collided, the policy alone: the
    seed-cluster bootstrap (``stats.seed_bootstrap``: seeds drawn, then trials within them, pairs
    by (seed, trial)), its minimum detectable difference, and Holm's adjustment over the study's
    whole table of these tests (every env, variant and metric). Pooled-trial tests (``tests``)
    treat a network's trials as independent draws; this one is as wide as the seeds disagree."""
    out = []
    for env in envs:
        base = g.get((env, spec.baseline))
        for v in spec.variants:
            if v == spec.baseline or not base or (env, v) not in g:
                continue
            rows = [with_collided(rs) for rs in (g[(env, v)], base)]
            shared = {(r["seed"], r["trial"]) for r in rows[1]}
            a = [r for r in rows[0] if (r["seed"], r["trial"]) in shared]  # a finished variant seed the baseline lacks: left out
            if not a:
                continue
            for m in SEED_TESTED:
                out.append(dict(env=env, variant=v, baseline=spec.baseline, **stats.seed_bootstrap(a, rows[1], m)))
    stats.add_holm(out)
    return out


def with_collided(rows: list[dict]) -> list[dict]:
    """The rows with ``collided`` (0/1): whether the trial had a collision."""
    return [dict(r, collided=float(r["collisions"] > 0)) for r in rows]


VERDICT_LEVEL = 0.05


def claim_verdicts(spec: Spec, envs: list[str], g: dict) -> list[dict]:
    """Each of the spec's claims in each environment row it covers: the claimed better variant
    minus the other, the policy alone, by the seed-cluster bootstrap (``stats.seed_bootstrap``,
    pairs by seed and trial), Holm's adjustment over the claims' tests, and a verdict:

    - "agrees" / "disagrees": the Holm-adjusted p is below ``VERDICT_LEVEL`` and the difference
      points the claimed way / the other way ("agrees in direction" where the paper gives a size
      our 95 % interval excludes);
    - "disagrees with the paper's size": no significant difference, and the paper's
      improvement lies above our interval (an effect that large would have shown);
    - "cannot tell at this size": otherwise, with the difference this size detects beside it,
      or because the other variant is too near the ceiling (0 collided, 100 % success) for the
      paper's improvement to fit;
    - "not run yet": a variant has no finished cell for the row."""
    out = []
    for c in spec.claims:
        for env in envs:
            a, b = g.get((env, c.variant)), g.get((env, c.than))
            world = (a or b or [{}])[0].get("world")
            if c.worlds and world not in c.worlds:
                continue
            row = dict(claim=c.name, text=c.text, env=env, variant=c.variant, than=c.than, metric=c.metric,
                       paper_points=c.points(world))
            shared = {(r["seed"], r["trial"]) for r in b} if b else set()
            a = [r for r in with_collided(a or []) if (r["seed"], r["trial"]) in shared]
            if not a:
                out.append(dict(row, verdict="not run yet"))
                continue
            out.append(dict(row, **claim_test(a, with_collided(b), c.metric)))
    judge(out)
    return out


def claim_test(a: list[dict], b: list[dict], metric: str) -> dict:
    """The improvement of rows ``a`` over rows ``b`` in ``metric`` (success up, collided down), in
    points, by ``stats.seed_bootstrap``: what ``verdict`` reads, less the Holm p (``judge``)."""
    sign = 1.0 if metric == "success" else -1.0  # improvement = sign x (a - b)
    t = stats.seed_bootstrap(a, b, metric)
    lo, hi = sorted(sign * 100 * x for x in t["ci"])
    rate_b = float(np.mean([r[metric] for r in b]))
    return dict(improvement_points=sign * 100 * t["diff"], ci_points=[lo, hi], p=t["p"],
                mdd_points=100 * t["mdd_baseline"], room_points=100 * (1 - rate_b) if sign > 0 else 100 * rate_b,
                n_seeds=t["n_seeds"], n_trials=t["n_trials"])


def judge(claims: list[dict]) -> None:
    """Holm over the claims that were tested (those with ``p``), then each one's ``verdict``."""
    tested = [r for r in claims if "p" in r]
    stats.add_holm(tested)
    for r in tested:
        r["verdict"] = verdict(r)


def verdict(r: dict) -> str:
    """A claim's verdict (``claim_verdicts``) from its test: paper_points (None: no size claimed),
    ci_points, improvement_points, p_holm, room_points, mdd_points."""
    pts, (lo, hi) = r["paper_points"], r["ci_points"]
    if r["p_holm"] < VERDICT_LEVEL:
        if r["improvement_points"] < 0:
            return "disagrees"
        return "agrees" if pts is None or lo <= pts <= hi else f"agrees in direction, not in size (paper {pts:+g})"
    if pts is not None and pts > 0 and r["room_points"] < pts:
        return f"cannot tell at this size: {r['room_points']:.1f} points from the ceiling, the paper's {pts:+g} cannot fit"
    if pts is not None and pts > hi:
        return f"disagrees with the paper's size ({pts:+g} above our interval)"
    if r["mdd_points"] > 0:
        return f"cannot tell at this size (it detects {r['mdd_points']:.1f} points)"
    return "cannot tell at this size (the other variant has no spread to size it from)"


def _pm(d: dict, scale: float, dec: int) -> str:
    if d["n"] == 0:
        return "n/a"
    return f"{d['mean'] * scale:.{dec}f} ± {d['std'] * scale:.{dec}f}"


def _ci(d: dict, scale: float, dec: int) -> str:
    if d["n"] < 2:
        return "n/a" if d["n"] == 0 else f"{d['mean'] * scale:.{dec}f} (n=1)"
    return f"{d['mean'] * scale:.{dec}f} [{d['ci_low'] * scale:.{dec}f}, {d['ci_high'] * scale:.{dec}f}]"


def _throughput(curves: dict) -> float:
    """Median env steps/s per seed over the logged updates after the first chunk (which pays the
    compile); NaN without a log. ``curves``: {seed: {"steps_per_s": [...]}}."""
    v = []
    for c in curves.values():
        x = [y for y in c.get("steps_per_s", [])[1:] if y is not None]
        v += x
    return float(np.median(v)) if v else math.nan


def by_variant(results: dict[str, dict], curves: dict[str, dict]) -> list[tuple[dict, dict]]:
    """(result, curves) per (variant, training world), pooling the cells a ``seeds_per_cell``
    study splits it into (first-seen order): per-seed entries and curves side by side, the
    training time summed (what the variant cost), the rest from its first cell."""
    merged: dict[tuple[str, str], tuple[dict, dict]] = {}
    for cid, r in results.items():
        key = (r["variant"], r["world"])
        if key not in merged:
            merged[key] = (dict(r, per_seed=dict(r.get("per_seed", {}))), dict(curves.get(cid, {})))
            continue
        m, c = merged[key]
        m["per_seed"].update(r.get("per_seed", {}))
        m["train_wall_s"] += r["train_wall_s"]
        c.update(curves.get(cid, {}))
    return list(merged.values())


def _extras(spec: Spec, results: dict[str, dict], curves: dict[str, dict]) -> list[str]:
    thr = f"{spec.success_threshold:.0%}"
    head = ["Variant", "Train world", "Env steps/seed", "Train time (min, incl. compile)",
            "Throughput (env steps/s/seed)", "Encoder params",
            f"Steps to {thr} (seeds reaching)", f"Early entropy (nats, ≤{spec.early_steps} steps)"]
    lat = any("latency" in r for r in results.values())
    if lat:
        head.append("Inference latency (ms, batch-1 act, median [p95])")
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for r, curve in by_variant(results, curves):
        ps = r.get("per_seed", {})
        reach = [v["steps_to_threshold"] for v in ps.values() if v["steps_to_threshold"] is not None
                 and math.isfinite(v["steps_to_threshold"])]
        s80 = f"{np.mean(reach):,.0f} ({len(reach)}/{len(ps)})" if reach else f"n/a (0/{len(ps)})"
        ent = [v["early_entropy_nats"] for v in ps.values() if v["early_entropy_nats"] is not None
               and math.isfinite(v["early_entropy_nats"])]
        ent_s = f"{np.mean(ent):.2f} ± {np.std(ent, ddof=1) if len(ent) > 1 else 0.0:.2f}" if ent else "n/a"
        tp = _throughput(curve)
        row = [r["variant"], r["world"], f"{r.get('env_steps_per_seed', 0):,}", f"{r['train_wall_s'] / 60:.1f}",
               "n/a" if not math.isfinite(tp) else f"{tp:,.0f}", str(r.get("params", {}).get("encoder", "?")),
               s80, ent_s]
        if lat:
            la = r.get("latency")
            row.append(f"{la['median_ms']:.2f} [{la['p95_ms']:.2f}]" if la else "-")
        lines.append("| " + " | ".join(row) + " |")
    return lines


def _detectable(mdd: float) -> str:
    # a baseline at 0 or 100 % in every seed has no spread to read a detectable difference from
    return f"{100 * mdd:.1f}" if mdd > 0 else "n/a (baseline without spread)"


def format_table(spec: Spec, summ: dict, results: dict, failed: dict, missing: list[Cell],
                 curves: dict | None = None) -> str:
    d = summ["describe"]
    per_cell = spec.seeds_per_cell or len(spec.seeds)
    out = [f"# Study `{spec.name}`" + (f" — paper: {spec.paper}" if spec.paper else ""), ""]
    if spec.description:
        out += [spec.description, ""]
    out += [f"Budget: **{spec.budget}**" + (f" ({spec.budget_description})" if spec.budget_description else "")
            + f"; seeds {list(spec.seeds)}; {spec.trials} trials per world per seed (trial i = the same "
            "start/goal/noise script for every variant and seed)"
            + (f", and {spec.long_trials} at the long band (start and goal {LONG_LABEL} apart: the rows "
               f"'<world>, {LONG_LABEL}')" if spec.long_trials else "")
            + "; deterministic policy; the config's degradation.",
            f"Overrides for every cell: `{' '.join(spec.set) or '(none)'}`.", ""]
    out += ["## The policy alone and the policy + shield (pooled trials, Wilson 95 %)", "",
            "The policy alone: the network's command drives (the headline, and every table below). With the "
            "shield: the safety shield (agent/shield.py) between the network and the wheels, on the same trials.", "",
            "| Environment | Variant | Success alone | Collided alone | Success + shield | Collided + shield | "
            "Commands replaced |", "|---|---|---|---|---|---|---|"]

    def wil(w):
        return f"{100 * w['rate']:.1f} [{100 * w['low']:.1f}, {100 * w['high']:.1f}]"

    for env in summ["envs"]:
        for v in summ["variants"]:
            c = summ.get("columns", {}).get(f"{env}|{v}", {})
            if "alone" in c:
                sh = c.get("shield")
                out.append(f"| {env} | {v} | {wil(c['alone']['success'])} | {wil(c['alone']['collided'])} | "
                           + (f"{wil(sh['success'])} | {wil(sh['collided'])} | {100 * sh['shield_rate']['mean']:.1f} % |"
                              if sh else "n/a | n/a | n/a |"))
    out += ["", "## Navigation, the policy alone (paper layout: mean ± std over seeds × trials)", "",
            "| Environment | Variant | " + " | ".join(c[1] for c in PAPER_COLUMNS) + " | Seeds × trials |",
            "|" + "---|" * (len(PAPER_COLUMNS) + 3)]
    for env in summ["envs"]:
        for v in summ["variants"]:
            x = d.get(f"{env}|{v}")
            if x:
                out.append(f"| {env} | {v} | " + " | ".join(_pm(x[m], s, k) for m, _, s, k in PAPER_COLUMNS)
                           + f" | {x['seeds']} × {x['trials']} |")
    out += ["", ("Path length and time to goal are over successful trials only (n below). Collisions per "
            "trial are 0 or 1: an episode ends at its first contact (the env's definition), so this is the "
            "fraction of trials that collided, not a count of contacts."), "",
            "## 95 % confidence intervals of the continuous means (Student t, n − 1 d.f.)", "",
            "The rates' intervals are the Wilson ones above: a t interval on 0/1 outcomes can leave [0, 1].", "",
            "| Environment | Variant | " + " | ".join(c[1] for c in CONTINUOUS)
            + " | n (path/time) | Trigger rate | Staleness (s) |",
            "|" + "---|" * (len(CONTINUOUS) + 5)]
    for env in summ["envs"]:
        for v in summ["variants"]:
            x = d.get(f"{env}|{v}")
            if x:
                ns = "/".join(str(x[m]["n"]) for m, *_ in CONTINUOUS)
                out.append(f"| {env} | {v} | " + " | ".join(_ci(x[m], s, k) for m, _, s, k in CONTINUOUS)
                           + f" | {ns} | {_pm(x['trigger_rate'], 1, 3)} | {_pm(x['staleness_s'], 1, 2)} |")
    out += ["", "## Per seed (success % / collided %, seeds in order)", "",
            "| Environment | Variant | Seeds | Success per seed | Collided per seed |", "|---|---|---|---|---|"]
    for env in summ["envs"]:
        for v in summ["variants"]:
            x = d.get(f"{env}|{v}")
            if x:
                ps = x["per_seed"]
                out.append(f"| {env} | {v} | {', '.join(ps)} | " + " / ".join(f"{100 * p['success']:.0f}" for p in ps.values())
                           + " | " + " / ".join(f"{100 * p['collided']:.0f}" for p in ps.values()) + " |")
    out += ["", "## Training and cost", ""] + _extras(spec, results, curves or {})
    if summ.get("seed_tests"):
        out += ["", f"## Against `{spec.baseline}`, seeds as clusters (the policy alone)", "",
                ("Variant - baseline: the seed-cluster bootstrap (seeds drawn with replacement, then trials within "
                 "each drawn seed, the same draws for both; pairs by seed and trial), its 95 % interval, the "
                 "two-sided p, Holm's adjustment over every test of this table, and the difference this size "
                 "can detect (80 % power, 5 % level) from the baseline's own spread over seeds and trials, as "
                 "if the two were independent (`mdd_baseline`; pairing detects less where the two agree trial "
                 "by trial): a difference below it is not evidence of no effect."), "",
                "| Environment | Variant | Metric | Difference (points) [95 %] | p | p (Holm) | Detectable (points) | Seeds × trials |",
                "|---|---|---|---|---|---|---|---|"]
        for t in summ["seed_tests"]:
            out.append(f"| {t['env']} | {t['variant']} | {t['metric']} | {100 * t['diff']:+.1f} "
                       f"[{100 * t['ci'][0]:+.1f}, {100 * t['ci'][1]:+.1f}] | {stats.fmt_p(t['p'])} | "
                       f"{stats.fmt_p(t['p_holm'])} | {_detectable(t['mdd_baseline'])} | {t['n_seeds']} × {t['n_trials']} |")
    if summ.get("claims"):
        out += ["", "## The paper's claims (the policy alone)", "",
                ("The claimed better variant minus the other, as an improvement (success: up; collided: down), "
                 "by the seed-cluster bootstrap with its 95 % interval; p Holm-adjusted over the claims; the "
                 f"verdict at the {VERDICT_LEVEL:g} level (`report.claim_verdicts`)."), "",
                "| Claim | Environment | Better / than | Metric | Paper (points) | Ours (points) [95 %] | p (Holm) | Verdict |",
                "|---|---|---|---|---|---|---|---|"]
        for r in summ["claims"]:
            paper = "-" if r["paper_points"] is None else f"{r['paper_points']:+g}"
            ours = "-" if "ci_points" not in r else (f"{r['improvement_points']:+.1f} [{r['ci_points'][0]:+.1f}, "
                                                     f"{r['ci_points'][1]:+.1f}] ({r['n_seeds']} × {r['n_trials']})")
            ph = stats.fmt_p(r["p_holm"]) if "p_holm" in r else "-"
            out.append(f"| {r['text']} | {r['env']} | {r['variant']} / {r['than']} | {r['metric']} | {paper} | "
                       f"{ours} | {ph} | {r['verdict']} |")
    out += ["", f"## Paired tests against `{spec.baseline}` over pooled trials (pairs: world, seed, trial)", "",
            ("Two-sided. `paired t` = scipy.stats.ttest_rel (the paper's test); `McNemar exact` = binomial test "
            "on discordant pairs (binary metrics); `Wilcoxon signed-rank` = scipy.stats.wilcoxon (continuous). "
            "Path length and time are paired only where both variants succeeded."), "",
            "| Environment | Variant | Metric | Test | Statistic | p | Pairs | Seeds | Mean (variant) | Mean (baseline) | Note |",
            "|" + "---|" * 11]
    for t in summ["tests"]:
        stat = "n/a" if not math.isfinite(t["statistic"]) else f"{t['statistic']:.3g}"
        ma = "n/a" if not math.isfinite(t["mean_a"]) else f"{t['mean_a']:.3g}"
        mb = "n/a" if not math.isfinite(t["mean_b"]) else f"{t['mean_b']:.3g}"
        out.append(f"| {t['env']} | {t['variant']} | {t['metric']} | {t['test']} | {stat} | {stats.fmt_p(t['p'])} | "
                   f"{t['n_pairs']} | {t['n_seeds']} | {ma} | {mb} | {t['note']} |")
    if failed or missing:
        out += ["", "## Cells not in this report", ""]
        out += [f"- FAILED `{cid}`: {err} (see cells/{cid}/error.txt)" for cid, err in failed.items()]
        unfinished: dict[tuple[int, ...], list[str]] = {}
        for c in missing:
            if c.cell_id not in failed:
                unfinished.setdefault(c.seeds, []).append(c.cell_id)
        for seeds, cids in unfinished.items():
            out.append(f"- not finished, seeds {list(seeds)}: " + ", ".join(f"`{cid}`" for cid in cids))
    pooled = f" (a variant's {len(spec.seed_groups())} cells pooled; train time summed)" if per_cell < len(spec.seeds) else ""
    out += ["", f"Seeds per cell: {per_cell}{pooled}. Every trial is in `trials.csv`; numbers in `summary.json`."]
    return "\n".join(out) + "\n"


def polar_scores(summ: dict) -> dict[str, dict[str, list[float]]]:
    """{env: {variant: [score per POLAR_AXES]}} normalised over all envs and variants."""
    d = summ["describe"]
    vals = {m: [x[m]["mean"] for x in d.values() if math.isfinite(x[m]["mean"])] for m, *_ in POLAR_AXES}
    out: dict[str, dict[str, list[float]]] = {}
    for x in d.values():
        sc = []
        for m, _, higher in POLAR_AXES:
            v, allv = x[m]["mean"], vals[m]
            if not math.isfinite(v) or not allv:
                sc.append(0.0)
            elif higher:
                sc.append(v / max(allv) if max(allv) > 0 else 0.0)
            else:
                lo, hi = min(allv), max(allv)
                sc.append((hi - v) / (hi - lo) if hi > lo else 1.0)
        out.setdefault(x["env"], {})[x["variant"]] = sc
    return out


def plot_polar(summ: dict, path: Path) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    scores = polar_scores(summ)
    envs = list(scores)
    n = max(1, len(envs))
    cols = min(4, n)
    rows = math.ceil(n / cols)
    fig = plt.figure(figsize=(4.0 * cols, 4.0 * rows))
    ang = np.linspace(0, 2 * np.pi, len(POLAR_AXES), endpoint=False)
    colors = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    for i, env in enumerate(envs):
        ax = fig.add_subplot(rows, cols, i + 1, projection="polar")
        for j, v in enumerate(summ["variants"]):
            if v not in scores[env]:
                continue
            s = scores[env][v]
            ax.plot(np.r_[ang, ang[0]], np.r_[s, s[0]], color=colors[j % len(colors)], label=v, lw=1.8)
            ax.fill(np.r_[ang, ang[0]], np.r_[s, s[0]], color=colors[j % len(colors)], alpha=0.12)
        ax.set_xticks(ang)
        ax.set_xticklabels([a[1] for a in POLAR_AXES], fontsize=8)
        ax.set_ylim(0, 1.05)
        ax.set_yticks([0.25, 0.5, 0.75, 1.0])
        ax.set_yticklabels([])
        ax.set_title(env, fontsize=10)
    handles, labels = fig.axes[0].get_legend_handles_labels() if fig.axes else ([], [])
    fig.legend(handles, labels, loc="lower center", ncol=min(4, len(labels) or 1), fontsize=8)
    fig.suptitle("Normalised means\n(1 = best seen in the study; lower-is-better axes inverted)", fontsize=9)
    fig.tight_layout(rect=(0, 0.07, 1, 0.92))
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def plot_curves(spec: Spec, results: dict, curves: dict, out: Path) -> list[Path]:
    """One PNG per training world: success rate, episodic return and policy entropy against
    env steps, a line per variant (mean over seeds), band from min to max over seeds."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    panels = (("success_rate", "training success rate", 100.0), ("episodic_return", "episodic return", 1.0),
              ("entropy", "policy entropy (nats)", 1.0))
    paths = []
    worlds = list(dict.fromkeys(r["world"] for r in results.values()))
    for w in worlds:
        fig, axes = plt.subplots(len(panels), 1, figsize=(7.5, 8.0), sharex=True)
        for r, curve in by_variant(results, curves):
            if r["world"] != w or not curve:
                continue
            seeds = [c for c in curve.values() if c["step"]]
            if not seeds:
                continue
            n = min(len(c["step"]) for c in seeds)
            x = np.asarray(seeds[0]["step"][:n], float)
            for ax, (k, title, scale) in zip(axes, panels):
                y = np.array([[np.nan if v is None else v for v in c[k][:n]] for c in seeds], float) * scale
                # an all-NaN column (no seed ended an episode in that update) stays NaN, unwarned
                with warnings.catch_warnings(action="ignore", category=RuntimeWarning):
                    m, lo, hi = np.nanmean(y, 0), np.nanmin(y, 0), np.nanmax(y, 0)
                (line,) = ax.plot(x, m, label=f"{r['variant']} ({len(seeds)} seeds)", lw=1.5)
                ax.fill_between(x, lo, hi, color=line.get_color(), alpha=0.15)
                ax.set_ylabel(title)
        axes[-1].set_xlabel("environment steps per seed")
        axes[0].legend(fontsize=8)
        axes[0].set_title(f"{spec.name}: learning curves on {w} (mean over seeds, band min..max)")
        fig.tight_layout()
        p = out / f"curves_{w}.png"
        fig.savefig(p, dpi=110)
        plt.close(fig)
        paths.append(p)
    return paths


def write_report(spec: Spec, out: str | Path, failed: dict | None = None) -> dict:
    """Write trials.csv, summary.json, table.md and the figures; returns the summary."""
    out = Path(out)
    cells = spec.cells()
    rows, results, curves = collect(cells, out)
    missing = [c for c in cells if c.cell_id not in results]
    failed = dict(failed or {})
    for c in missing:  # failures of earlier invocations are still failures
        err = out / "cells" / c.cell_id / "error.txt"
        if c.cell_id not in failed and err.is_file():
            failed[c.cell_id] = err.read_text().strip().splitlines()[-1]
    # band: "long", or blank (the config's own)
    write_trials(out / "trials.csv", rows, TRIAL_FIELDS + ("band",))
    summ = summarize(spec, rows)
    summ.update(cells=results, missing=[c.cell_id for c in missing], failed=failed, spec=spec.summary())
    write_atomic(out / "summary.json", json.dumps(summ, indent=2, default=float))
    write_atomic(out / "table.md", format_table(spec, summ, results, failed, missing, curves))
    if rows:
        plot_polar(summ, out / "polar.png")
        plot_curves(spec, results, curves, out)
    return summ
