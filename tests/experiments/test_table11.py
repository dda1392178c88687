"""experiments/table11.py on constructed trial rows: the seed-cluster differences against QSNE,
Holm over the table, the verdicts of the paper's claims on its three sites pooled, the cells of
an earlier call kept, and a method whose seeds cannot pair with QSNE's refused."""

import importlib.util
import json
import sys
from pathlib import Path
from types import SimpleNamespace

import pytest

from conftest import paper_config
from qsne_jax.baselines.run import MODES

_SCRIPT = Path(__file__).resolve().parents[2] / "experiments" / "table11.py"
_spec = importlib.util.spec_from_file_location("table11", _SCRIPT)
table11 = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(table11)

TRIALS = 10


def _rows(seeds, ok, **extra):
    return [dict(seed=s, trial=t, success=ok(s, t), path_length_m=5.0, time_to_goal_s=9.0, collisions=int(not ok(s, t)),
                 timeout=False, steps=90, **extra) for s in seeds for t in range(TRIALS)]


def _setup(tmp_path, monkeypatch, seeds_of, success_of):
    """Fake run folders and evaluations: method -> its seeds and its success(seed, trial)."""
    runs = {m: tmp_path / m for m in ("qsne", "lstm", "risk")}
    for d in runs.values():
        (d / "checkpoints").mkdir(parents=True, exist_ok=True)
    names = {runs["qsne"]: "QSNE", runs["lstm"]: "LSTM-TD3", runs["risk"]: "perceived-risk DRL"}
    calls = []
    monkeypatch.setattr(table11, "RESULTS", tmp_path)
    monkeypatch.setattr(table11, "enable_compilation_cache", lambda: None)

    def load_runs(dirs):
        name = names[Path(dirs[0])]
        algorithm = {"QSNE": "ppo", "LSTM-TD3": "lstm_td3", "perceived-risk DRL": "risk_td3"}[name]
        return paper_config([f"algorithm={algorithm}"]), seeds_of[name], {"name": name}, 3

    def evaluate_columns(cfg, seeds, params, trials):
        calls.append((params["name"], cfg.world.name))
        ok = success_of[params["name"]]
        return _rows(seeds, ok, shield=False) + _rows(seeds, ok, shield=True, shield_rate=0.02)

    def run_baseline(cfg, trials):
        calls.append(("SLAM Toolbox", cfg.world.name))
        return SimpleNamespace(rows=[dict({k: v for k, v in r.items() if k != "seed"}, final_mode=MODES[0])
                                     for r in _rows([0], success_of["SLAM Toolbox"])])

    monkeypatch.setattr(table11, "load_runs", load_runs)
    monkeypatch.setattr(table11, "evaluate_columns", evaluate_columns)
    monkeypatch.setattr(table11, "run_baseline", run_baseline)
    argv = ["table11.py", "--qsne", str(runs["qsne"]), "--lstm-td3", str(runs["lstm"]), "--risk-td3", str(runs["risk"]),
            "--trials", str(TRIALS), "--worlds", "indoor", "outdoor", "parking"]
    monkeypatch.setattr(sys, "argv", argv)
    return calls


def test_differences_holm_and_verdicts(tmp_path, monkeypatch):
    success = {"QSNE": lambda s, t: t < 5,
               "LSTM-TD3": lambda s, t: False,                # QSNE +50 points on every seed
               "perceived-risk DRL": lambda s, t: t < 5,      # no difference at all
               "SLAM Toolbox": lambda s, t: t % 2 == 0}       # the stack, one run: as often, other trials
    calls = _setup(tmp_path, monkeypatch, {m: [0, 1, 2] for m in ("QSNE", "LSTM-TD3", "perceived-risk DRL")}, success)
    table11.main()
    out = json.loads((tmp_path / "table11.json").read_text())
    tests = {(t["world"], t["method"], t["metric"]): t for t in out["tests"]}
    assert len(tests) == 3 * 3 * 2  # worlds x methods x (success, collided)
    t = tests[("indoor", "LSTM-TD3", "success")]
    assert t["diff"] == 0.5 and t["n_seeds"] == 3 and t["n_trials"] == TRIALS  # paired by seed and trial
    assert tests[("indoor", "LSTM-TD3", "collided")]["diff"] == -0.5  # QSNE collides less
    slam = tests[("parking", "SLAM Toolbox", "success")]
    assert slam["diff"] == 0.0 and slam["mcnemar_pooled_p"] == 1.0  # by trial: 2 x 3 seeds discordant each way
    assert tests[("outdoor", "perceived-risk DRL", "success")]["diff"] == 0.0
    ps = sorted(t["p"] for t in out["tests"])
    assert max(t["p_holm"] for t in out["tests"]) <= 1.0 and min(t["p_holm"] for t in out["tests"]) >= ps[0]
    verdicts = {v["method"]: v for v in out["verdicts"]}
    assert verdicts["LSTM-TD3"]["verdict"] == "agrees in direction, not in size (paper +17)"
    assert verdicts["perceived-risk DRL"]["verdict"] == "disagrees with the paper's size (+11 above our interval)"
    assert verdicts["SLAM Toolbox"]["improvement_points"] == 0.0
    md = (tmp_path / "table11.md").read_text()
    assert "| indoor | LSTM-TD3 | 0 [0, 11] |" in md  # Wilson: 0 of 30 is not the empty interval a t gives
    assert "| indoor | QSNE | 50 [33, 67] |" in md and "2.0 % replaced" in md
    # a second call keeps every cell: nothing is evaluated again
    n = len(calls)
    table11.main()
    assert len(calls) == n


def test_unpaired_seeds_are_refused(tmp_path, monkeypatch):
    yes = lambda s, t: True  # noqa: E731
    _setup(tmp_path, monkeypatch, {"QSNE": [0, 1, 2], "LSTM-TD3": [0, 1], "perceived-risk DRL": [0, 1, 2]},
           {"QSNE": yes, "LSTM-TD3": yes, "perceived-risk DRL": yes, "SLAM Toolbox": yes})
    with pytest.raises(SystemExit, match="LSTM-TD3 has seeds \\[0, 1\\]: it must have QSNE's"):
        table11.main()
