"""experiments/localise_office.py: ``--runs`` evaluates the given run folders (pooled) in place of
the tag's, only the pose source differs between the true-pose rows and an estimate's (same
trials, paired), and a band run later keeps the band written before."""

import importlib.util
import json
import sys
from pathlib import Path

import numpy as np
import pytest

from conftest import paper_config

_SCRIPT = Path(__file__).resolve().parents[2] / "experiments" / "localise_office.py"
_spec = importlib.util.spec_from_file_location("localise_office", _SCRIPT)
localise_office = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(localise_office)


def _rows(seeds, trials, ok, shield):
    return [dict(seed=s, trial=t, success=ok(s, t), collisions=0, timeout=not ok(s, t), steps=90,
                 shield=shield, shield_rate=0.1 if shield else 0.0, path_length_m=5.0,
                 loc_error_mean_m=0.2, loc_error_final_m=0.3) for s in seeds for t in range(trials)]


def test_runs_are_pooled_the_pose_source_alone_differs_and_bands_accumulate(tmp_path, monkeypatch):
    seen, calls = [], []

    def load_runs(dirs):
        seen.append([Path(d).name for d in dirs])
        return paper_config(), [3, 4], {"w": np.zeros(2)}, 9

    def evaluate(cfg, seeds, params, trials):
        calls.append((cfg.env.localisation, cfg.world.start_goal_min_m, trials))
        # the estimate loses trial 0 of every seed that the true pose wins
        ok = (lambda s, t: True) if cfg.env.localisation == "true" else (lambda s, t: t != 0)
        return _rows(seeds, trials, ok, False) + _rows(seeds, trials, ok, True)

    monkeypatch.setattr(localise_office, "RESULTS", tmp_path)
    monkeypatch.setattr(localise_office, "enable_compilation_cache", lambda: None)
    monkeypatch.setattr(localise_office, "load_runs", load_runs)
    monkeypatch.setattr(localise_office, "evaluate_columns", evaluate)
    base = ["localise_office.py", "--tag", "_t", "--runs", str(tmp_path / "a"), str(tmp_path / "b"),
            "--sources", "odometry_x1"]
    monkeypatch.setattr(sys, "argv", base + ["--trials", "0", "--long-trials", "4"])
    localise_office.main()
    assert seen == [["a", "b"]]
    assert calls == [("true", 15.0, 4), ("odometry", 15.0, 4)]  # the long band only
    out = json.loads((tmp_path / "localise_office_t.json").read_text())
    v = out["variants"]["qsne"]
    assert v["seeds"] == [3, 4] and v["update"] == 9 and len(v["run"]) == 2
    alone = v["long"]["odometry_x1"]["alone"]
    assert [s["success"] for s in alone["per_seed"]] == [0.75, 0.75]
    # 2 discordant pairs, both for the true pose: exact two-sided p = 2 * 0.5^2
    assert alone["against_true_pose"]["pooled"]["p"] == pytest.approx(0.5)
    # the short band later: the long band's rows stay
    monkeypatch.setattr(sys, "argv", base + ["--trials", "4", "--long-trials", "0"])
    localise_office.main()
    out = json.loads((tmp_path / "localise_office_t.json").read_text())
    assert set(out["variants"]["qsne"]) >= {"short", "long"}
    assert out["protocol"]["trials"] == 4 and out["protocol"]["long_trials"] == 4
    assert calls[2:] == [("true", 3.0, 4), ("odometry", 3.0, 4)]


def test_runs_name_one_variant(tmp_path, monkeypatch):
    monkeypatch.setattr(sys, "argv", ["localise_office.py", "--variants", "qsne", "pqc", "--runs", str(tmp_path)])
    with pytest.raises(SystemExit, match="one variant"):
        localise_office.main()
