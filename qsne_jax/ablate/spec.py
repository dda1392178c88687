"""Study specs: a TOML file that names a base config, the variants (a grid of axes or named
variants), the worlds, the seeds and the evaluation trials of one ablation study.

    [study]
    name = "ablation"                 # results go to experiments/results/ablate_<name>/
    paper = "Table 6, Figure 12"      # free text, copied into the report
    base = "../configs/qsne.toml"     # relative to the spec file; "" = the dataclass defaults
    set = ["ppo.total_steps=100000"]  # config overrides applied to every cell
    eval_set = []                     # overrides of the evaluation env only (default: none,
                                      # evaluation meets the training config's degradation)
    seeds = "0-4"                     # all seeds of a cell train in one vmapped program
    seeds_per_cell = 1                # optional: split the seeds into cells of this many
    trials = 10                       # evaluation trials per world per seed (paired scripts)
    long_trials = 100                 # optional: trials per world per seed at the long band too
                                      # (start and goal 15-40 m apart); not part of a cell's
                                      # identity: a finished cell gets them from its checkpoint
    worlds = ["office", "indoor"]     # a cell per (variant, training world)
    baseline = "ppo_lstm"             # paired tests compare every variant with this one
    measure = ["latency"]             # optional: "latency" (batch-1 act time; parameter counts are always recorded)
    early_steps = 30000               # window of the early-training action entropy
    success_threshold = 0.8           # "steps to 80 %" on the training curve

    [study.eval_worlds]               # optional: extra evaluation worlds per training world
    indoor = ["office"]

    [axes]                            # EITHER a grid: the cartesian product of the lists
    agent.encoder = ["none", "pqc"]
    semantic.mode = ["off", "async"]

    [variants.ppo_lstm]               # OR named variants, each a table of config keys
    agent.encoder = "none"
    semantic.mode = "off"

    [budgets.cpu]                     # optional smaller budgets, chosen with --budget cpu
    set = ["ppo.total_steps=20480"]   # appended to study.set
    seeds = "0-1"
    trials = 10
    worlds = ["office"]

    [claims.pqc_helps]                # optional: the paper's claims the report gives a verdict on
    text = "Table 6: +PQC raises success over PPO-LSTM"
    variant = "pqc"                   # the variant the paper says is better ...
    than = "ppo_lstm"                 # ... than this one
    metric = "success"                # "success" (higher is better) or "collided" (lower is)
    paper_points = 9                  # optional: the paper's improvement, percentage points,
                                      # or per world: {office = 5, inspection = 9}
    worlds = ["office"]               # optional: the report's rows of these worlds (default all)

Every config key is checked against ``qsne_jax.config`` when the spec is loaded (an unknown
key or a bad value raises ``SpecError`` naming the key and what is valid), and so is every spec
key. A cell's identity is the hash of its resolved config, seeds and evaluation worlds: a
changed spec or budget makes new cells and never reuses stale results.

``seeds_per_cell`` trades the vmapped program's throughput for finer resumption: the seeds are
split into cells of that many, run seed group by seed group (every variant of seeds 0.., then
of the next group), so a study stopped part-way holds whole seed groups, and a budget of fewer
seeds (``seeds = "0"``) shares its cells with the full one. The report pools a variant's cells.
"""

from __future__ import annotations

import dataclasses
import hashlib
import itertools
import json
import math
import re
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from qsne_jax.config import (
    Config,
    ADDED,
    RETIRED,
    ConfigError,
    band_label,
    from_stored,
    load_config,
    parse_override,
    parse_seeds,
    to_dict,
)
from qsne_jax.errors import QsneError
from qsne_jax.sim.worlds import WORLD_NAMES


class SpecError(QsneError):
    """A study spec names an unknown key or gives a bad value."""


STUDY_KEYS = {
    "name": "study name (results folder ablate_<name>)",
    "paper": "what the paper reports (free text)",
    "base": "base config TOML, relative to the spec ('' = defaults)",
    "set": "list of section.key=value overrides for every cell",
    "eval_set": "overrides of the evaluation env only (e.g. another degradation)",
    "seeds": "seeds, e.g. '0-4' or [0, 1]",
    "seeds_per_cell": "split the seeds into cells of this many (default: all in one cell)",
    "trials": "evaluation trials per world per seed",
    "long_trials": "trials per world per seed at the long band too (15-40 m; 0: none)",
    "worlds": "training worlds",
    "eval_worlds": "table: training world -> extra evaluation worlds",
    "baseline": "variant the paired tests compare against",
    "measure": "extra measurements: 'latency'",
    "early_steps": "env steps of the early-training entropy window",
    "success_threshold": "training success rate for 'steps to threshold'",
    "description": "free text",
}
TOP_KEYS = ("study", "axes", "variants", "budgets", "claims")
CLAIM_KEYS = {
    "text": "the paper's claim, in words",
    "variant": "the variant the paper says is better",
    "than": "the variant it is better than",
    "metric": "'success' (higher is better) or 'collided' (lower is better)",
    "paper_points": "the paper's improvement in percentage points, or a table world -> points (optional)",
    "worlds": "the report rows of these worlds only (optional; default every world)",
}
CLAIM_METRICS = ("success", "collided")
BUDGET_KEYS = ("set", "seeds", "trials", "worlds", "description")
MEASURES = ("latency",)


@dataclass(frozen=True)
class Cell:
    """One training job: a variant on a training world, all seeds in one vmapped program, then
    evaluation on ``eval_worlds`` (the training world first)."""

    variant: str
    world: str
    overrides: tuple[str, ...]  # base overrides + study set + the variant's keys + world
    seeds: tuple[int, ...]
    eval_worlds: tuple[str, ...]
    trials: int
    measure: tuple[str, ...]
    base: str  # absolute path or ""
    eval_set: tuple[str, ...]
    early_steps: int
    success_threshold: float
    # the config resolved when the spec was loaded (JSON): a base file edited while a study runs
    # changes neither the cells' ids nor their configs
    resolved: str = ""
    # long-band trials: not in ``key`` (the training and the short-band trials do not depend on
    # them), so a spec that adds them evaluates its finished cells again at the long band only
    long_trials: int = 0

    def config(self) -> Config:
        if self.resolved:
            return from_stored(json.loads(self.resolved))
        return load_config(self.base or None, self.overrides)

    @property
    def key(self) -> str:
        """Stable hash of everything that decides the cell's results."""
        cfg = to_dict(self.config())
        for section, old in RETIRED.items():
            cfg[section].update(old)
        for section, new in ADDED.items():
            for k, v in new.items():
                if cfg[section].get(k) == v:
                    del cfg[section][k]
        blob = json.dumps({"cfg": cfg, "seeds": list(self.seeds), "eval": list(self.eval_worlds),
                               "eval_set": list(self.eval_set),
                               "trials": self.trials, "measure": list(self.measure), "early": self.early_steps,
                               "thr": self.success_threshold}, sort_keys=True)
        return hashlib.sha256(blob.encode()).hexdigest()[:10]

    @property
    def cell_id(self) -> str:
        return f"{_slug(self.variant)}__{self.world}__{self.key}"

    def to_json(self) -> dict:
        return dataclasses.asdict(self)

    @staticmethod
    def from_json(d: dict) -> Cell:
        d = dict(d)
        for k in ("overrides", "seeds", "eval_worlds", "measure", "eval_set"):
            d[k] = tuple(d[k])
        return Cell(**d)


@dataclass(frozen=True)
class Claim:
    """One claim of the paper the report tests: ``variant`` is better than ``than`` in
    ``metric`` (by ``paper_points`` percentage points, where the paper gives a size)."""

    name: str
    text: str
    variant: str
    than: str
    metric: str
    paper_points: dict[str, float] = field(default_factory=dict)  # world -> points; "*": every world
    worlds: tuple[str, ...] = ()  # () = every world

    def points(self, world: str) -> float | None:
        """The paper's improvement in ``world`` (percentage points), None where it gives none."""
        return self.paper_points.get(world, self.paper_points.get("*"))


@dataclass(frozen=True)
class Spec:
    name: str
    path: str
    paper: str
    base: str
    set: tuple[str, ...]
    eval_set: tuple[str, ...]
    seeds: tuple[int, ...]
    trials: int
    worlds: tuple[str, ...]
    eval_worlds: dict[str, tuple[str, ...]]
    variants: dict[str, dict[str, Any]]  # name -> {dotted key: value}, in spec order
    baseline: str
    measure: tuple[str, ...] = ()
    early_steps: int = 30_000
    success_threshold: float = 0.8
    budget: str = "full"
    budget_description: str = ""
    description: str = ""
    axes: dict[str, list] = field(default_factory=dict)
    seeds_per_cell: int = 0  # 0: all seeds in one cell
    long_trials: int = 0
    claims: tuple[Claim, ...] = ()

    def seed_groups(self) -> list[tuple[int, ...]]:
        """The seeds of each cell of a variant, in run order."""
        k = self.seeds_per_cell or len(self.seeds)
        return [self.seeds[i:i + k] for i in range(0, len(self.seeds), k)]

    def cells(self) -> list[Cell]:
        """Every cell, seed group by seed group (variants, then worlds, within a group)."""
        out = []
        for group in self.seed_groups():
            for v, keys in self.variants.items():
                for w in self.worlds:
                    ov = tuple(self.set) + tuple(_override(k, x) for k, x in keys.items()) + (f'world.name="{w}"',)
                    ev = (w,) + tuple(e for e in self.eval_worlds.get(w, ()) if e != w)
                    cfg = load_config(self.base or None, ov)
                    out.append(Cell(v, w, ov, group, ev, self.trials, self.measure, self.base,
                                    self.eval_set, self.early_steps, self.success_threshold,
                                    json.dumps(to_dict(cfg), sort_keys=True), self.long_trials))
        return out

    def summary(self) -> dict:
        return {"name": self.name, "spec": self.path, "paper": self.paper, "base": self.base, "set": list(self.set),
                    "eval_set": list(self.eval_set),
                    "seeds": list(self.seeds), "seeds_per_cell": self.seeds_per_cell or len(self.seeds),
                    "trials": self.trials, "long_trials": self.long_trials, "worlds": list(self.worlds),
                    "eval_worlds": {k: list(v) for k, v in self.eval_worlds.items()},
                    "variants": self.variants, "baseline": self.baseline, "budget": self.budget,
                    "budget_description": self.budget_description, "measure": list(self.measure),
                    "claims": [dataclasses.asdict(c) for c in self.claims]}


LONG_LABEL = band_label("long")


def env_label(train_world: str, world: str, band: str = "") -> str:
    """A report's environment row: the evaluation world, its training world where they differ,
    and the long band where the trials are at it ("office", "office, 15-40 m")."""
    env = world if world == train_world else f"{world} (trained on {train_world})"
    return f"{env}, {LONG_LABEL}" if band == "long" else env


def _slug(s: str) -> str:
    return re.sub(r"[^A-Za-z0-9_.=-]+", "-", s).strip("-") or "variant"


def _override(key: str, value: Any) -> str:
    return f"{key}={json.dumps(value)}"


def _flatten(d: dict, prefix: str = "") -> dict[str, Any]:
    """{"agent": {"encoder": x}} -> {"agent.encoder": x} (TOML dotted keys arrive nested)."""
    out = {}
    for k, v in d.items():
        if isinstance(v, dict):
            out.update(_flatten(v, f"{prefix}{k}."))
        else:
            out[f"{prefix}{k}"] = v
    return out


def _spec_seeds(value: Any, where: str) -> tuple[int, ...]:
    if isinstance(value, list):
        if not value or not all(isinstance(s, int) and not isinstance(s, bool) for s in value) \
                or len(set(value)) != len(value):
            raise SpecError(f"{where}: seeds must be distinct integers, got {value!r}")
        return tuple(value)
    try:
        return tuple(parse_seeds(str(value)))
    except ConfigError as e:
        raise SpecError(f"{where}: {e}") from None


def _check_worlds(worlds: Any, where: str) -> tuple[str, ...]:
    if isinstance(worlds, str):
        worlds = [worlds]
    if not isinstance(worlds, list) or not worlds:
        raise SpecError(f"{where} must be a non-empty list of worlds: {', '.join(WORLD_NAMES)}")
    for w in worlds:
        if w not in WORLD_NAMES:
            raise SpecError(f"{where}: unknown world {w!r}; valid worlds: {', '.join(WORLD_NAMES)}")
    return tuple(worlds)


def _check_overrides(base: str, overrides: list[str], where: str) -> None:
    try:
        load_config(base or None, overrides)
    except ConfigError as e:
        raise SpecError(f"{where}: {e}") from None


def _check_set(value: Any, where: str) -> tuple[str, ...]:
    if not isinstance(value, list) or not all(isinstance(s, str) for s in value):
        raise SpecError(f"{where} must be a list of 'section.key=value' strings")
    for s in value:
        try:
            parse_override(s)
        except ConfigError as e:
            raise SpecError(f"{where}: {e}") from None
    return tuple(value)


def _claims(raw: Any, variants: dict[str, dict]) -> tuple[Claim, ...]:
    if not isinstance(raw, dict):
        raise SpecError("claims must be tables: [claims.<name>]")
    out = []
    for name, c in raw.items():
        where = f"claims.{name}"
        if not isinstance(c, dict):
            raise SpecError(f"{where} must be a table")
        for k in c:
            if k not in CLAIM_KEYS:
                valid = "\n  ".join(f"{n}: {d}" for n, d in CLAIM_KEYS.items())
                raise SpecError(f"unknown key '{where}.{k}'; valid keys:\n  {valid}")
        for k in ("text", "variant", "than", "metric"):
            if not isinstance(c.get(k), str) or not c[k]:
                raise SpecError(f"{where}.{k} is required: {CLAIM_KEYS[k]}")
        for k in ("variant", "than"):
            if c[k] not in variants:
                raise SpecError(f"{where}.{k} = {c[k]!r} is not a variant; variants: {', '.join(variants)}")
        if c["variant"] == c["than"]:
            raise SpecError(f"{where}: variant and than are the same ({c['variant']!r})")
        if c["metric"] not in CLAIM_METRICS:
            raise SpecError(f"{where}.metric = {c['metric']!r}; valid: {', '.join(CLAIM_METRICS)}")
        pts = c.get("paper_points", {})
        pts = pts if isinstance(pts, dict) else {"*": pts}
        for w, x in pts.items():
            if w != "*":
                _check_worlds([w], f"{where}.paper_points")
            if isinstance(x, bool) or not isinstance(x, (int, float)) or not math.isfinite(x):
                raise SpecError(f"{where}.paper_points must be a number of percentage points (or a table "
                                f"world -> points), got {x!r}")
        worlds = _check_worlds(c["worlds"], f"{where}.worlds") if "worlds" in c else ()
        out.append(Claim(name, c["text"], c["variant"], c["than"], c["metric"],
                         {w: float(x) for w, x in pts.items()}, worlds))
    return tuple(out)


def load_spec(path: str | Path, budget: str | None = None, extra_set: tuple[str, ...] = ()) -> Spec:
    """Read and validate a study spec; ``budget`` picks a ``[budgets.<name>]`` table and
    ``extra_set`` appends overrides (the CLI's ``--set``)."""
    path = Path(path).resolve()
    if not path.is_file():
        raise SpecError(f"spec file not found: {path}")
    try:
        raw = tomllib.loads(path.read_text())
    except tomllib.TOMLDecodeError as e:
        raise SpecError(f"{path}: not valid TOML: {e}") from None
    return spec_from_dict(raw, path, budget, extra_set)


def spec_from_dict(raw: dict, path: Path, budget: str | None = None, extra_set: tuple[str, ...] = ()) -> Spec:
    for k in raw:
        if k not in TOP_KEYS:
            raise SpecError(f"unknown spec table {k!r}; valid: {', '.join(TOP_KEYS)}")
    study = dict(raw.get("study", {}))
    for k in study:
        if k not in STUDY_KEYS:
            valid = "\n  ".join(f"{n}: {d}" for n, d in STUDY_KEYS.items())
            raise SpecError(f"unknown key 'study.{k}'; valid keys in [study]:\n  {valid}")
    name = study.get("name") or path.stem.removeprefix("ablate_")
    base = study.get("base", "")
    if base:
        bp = (path.parent / base).resolve()
        if not bp.is_file():
            raise SpecError(f"study.base: config file not found: {bp}")
        base = str(bp)
    sets = list(_check_set(study.get("set", []), "study.set"))
    eval_set = _check_set(study.get("eval_set", []), "study.eval_set")
    seeds = _spec_seeds(study.get("seeds", "0"), "study.seeds")
    trials = study.get("trials", 10)
    worlds = _check_worlds(study.get("worlds", ["office"]), "study.worlds")
    eval_raw = study.get("eval_worlds", {})
    if not isinstance(eval_raw, dict):
        raise SpecError("study.eval_worlds must be a table: training world -> list of worlds")
    eval_worlds = {_check_worlds([k], "study.eval_worlds")[0]: _check_worlds(v, f"study.eval_worlds.{k}")
                   for k, v in eval_raw.items()}
    measure = tuple(study.get("measure", ()))
    for m in measure:
        if m not in MEASURES:
            raise SpecError(f"study.measure: unknown measurement {m!r}; valid: {', '.join(MEASURES)}")

    budget_name, budget_desc = "full", ""
    if budget and budget != "full":
        budgets = raw.get("budgets", {})
        if budget not in budgets:
            raise SpecError(f"unknown budget {budget!r}; this spec has: full, {', '.join(budgets) or '(none)'}")
        b = budgets[budget]
        for k in b:
            if k not in BUDGET_KEYS:
                raise SpecError(f"unknown key 'budgets.{budget}.{k}'; valid: {', '.join(BUDGET_KEYS)}")
        sets += list(_check_set(b.get("set", []), f"budgets.{budget}.set"))
        if "seeds" in b:
            seeds = _spec_seeds(b["seeds"], f"budgets.{budget}.seeds")
        trials = b.get("trials", trials)
        if "worlds" in b:
            worlds = _check_worlds(b["worlds"], f"budgets.{budget}.worlds")
        budget_name, budget_desc = budget, b.get("description", "")
    sets += list(_check_set(list(extra_set), "--set"))
    if isinstance(trials, bool) or not isinstance(trials, int) or trials < 1:
        raise SpecError(f"study.trials must be a positive integer, got {trials!r}")
    long_trials = study.get("long_trials", 0)
    if isinstance(long_trials, bool) or not isinstance(long_trials, int) or long_trials < 0:
        raise SpecError(f"study.long_trials must be an integer >= 0, got {long_trials!r}")
    per_cell = study.get("seeds_per_cell", 0)
    if "seeds_per_cell" in study and (isinstance(per_cell, bool) or not isinstance(per_cell, int) or per_cell < 1):
        raise SpecError(f"study.seeds_per_cell must be a positive integer, got {per_cell!r}")

    if "axes" in raw and "variants" in raw:
        raise SpecError("give either [axes] (a grid) or [variants.<name>] tables, not both")
    axes = {k: v for k, v in _flatten(raw.get("axes", {})).items()}
    variants: dict[str, dict[str, Any]] = {}
    if axes:
        for k, v in axes.items():
            if not isinstance(v, list) or not v:
                raise SpecError(f"axes.{k} must be a non-empty list of values")
        keys = list(axes)
        for combo in itertools.product(*axes.values()):
            # one axis: the value names the variant; several: "key=value,key=value"
            label = str(combo[0]) if len(keys) == 1 else ",".join(
                f"{k.split('.')[-1]}={v}" for k, v in zip(keys, combo, strict=True))
            variants[label] = dict(zip(keys, combo, strict=True))
    elif "variants" in raw:
        for vname, table in raw["variants"].items():
            if not isinstance(table, dict):
                raise SpecError(f"variants.{vname} must be a table of config keys")
            variants[vname] = _flatten(table)
    else:
        raise SpecError("a spec needs [axes] or [variants.<name>] tables")
    for vname, keys in variants.items():
        for k, v in keys.items():
            if k.startswith("world.name"):
                raise SpecError(f"variant {vname!r}: vary worlds with study.worlds, not {k}")
        _check_overrides(base, sets + [_override(k, v) for k, v in keys.items()] + list(eval_set),
                         f"variant {vname!r}")
    baseline = study.get("baseline", next(iter(variants)))
    if baseline not in variants:
        raise SpecError(f"study.baseline = {baseline!r} is not a variant; variants: {', '.join(variants)}")
    claims = _claims(raw.get("claims", {}), variants)
    early = study.get("early_steps", 30_000)
    thr = float(study.get("success_threshold", 0.8))
    return Spec(name=name, path=str(path), paper=study.get("paper", ""), base=base, set=tuple(sets),
                eval_set=eval_set, seeds=seeds,
                trials=trials, worlds=worlds, eval_worlds=eval_worlds, variants=variants, baseline=baseline,
                measure=measure, early_steps=int(early), success_threshold=thr, budget=budget_name,
                budget_description=budget_desc, description=study.get("description", ""), axes=axes,
                seeds_per_cell=per_cell, long_trials=long_trials, claims=claims)
