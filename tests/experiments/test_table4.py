"""experiments/table4.py: a second call keeps the cells an earlier one wrote for the same run
folder and protocol (not run again), and the .md says when its cells scored different trainings."""

import importlib.util
import json
import sys
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

from conftest import paper_config

_SCRIPT = Path(__file__).resolve().parents[2] / "experiments" / "table4.py"
_spec = importlib.util.spec_from_file_location("table4", _SCRIPT)
table4 = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(table4)


def _rows(n, ok, **extra):
    return [dict(seed=0, trial=t, success=ok(t), path_length_m=5.0, time_to_goal_s=9.0, collisions=0, steps=90,
                 timeout=not ok(t), loc_error_mean_m=0.1, loc_error_final_m=0.1, loc_jump_max_m=0.0, **extra)
            for t in range(n)]


def test_cells_of_an_earlier_call_are_kept_and_trainings_are_told_apart(tmp_path, monkeypatch):
    params = {"w": np.zeros(3, np.float32)}
    calls = []
    monkeypatch.setattr(table4, "RESULTS", tmp_path)
    monkeypatch.setattr(table4, "enable_compilation_cache", lambda: None)
    site = {"site": ["world.name=lab"], "elsewhere": [], "noisier": ["world.name=lab", "degrade.noise_std_m=3.0"]}
    monkeypatch.setattr(table4, "load_runs",
                        lambda runs: (paper_config(site.get(Path(runs[0]).name, [])), [0], params, 7))

    def policy(cfg, seeds, p, trials):
        calls.append(("policy", cfg.world.name, cfg.env.localisation))
        return _rows(trials, lambda t: True, shield=False) + _rows(trials, lambda t: True, shield=True, shield_rate=0.1)

    def stack(cfg, trials):
        calls.append(("stack", cfg.world.name, cfg.baseline.localisation))
        return SimpleNamespace(rows=_rows(trials, lambda t: t % 2 == 0))

    monkeypatch.setattr(table4, "evaluate_columns", policy)
    monkeypatch.setattr(table4, "run_baseline", stack)
    argv = ["table4.py", "--run", str(tmp_path / "run"), "--worlds", "lab", "--sources", "true", "--bindings", "--trials", "4"]
    monkeypatch.setattr(sys, "argv", argv)
    table4.main()
    assert calls == [("policy", "lab", "true"), ("stack", "lab", "env")]
    # a second call with one more source: the first cell is kept, only the new one runs
    monkeypatch.setattr(sys, "argv", argv[:6] + ["true", "amcl_paper"] + argv[7:])
    params["w"] = np.ones(3, np.float32)  # the run folder retrained in between
    table4.main()
    assert calls[2:] == [("policy", "lab", "amcl"), ("stack", "lab", "env")]
    out = json.loads((tmp_path / "table4.json").read_text())
    assert list(out["cells"]) == ["lab/true", "lab/amcl_paper"]
    d = [out["cells"][k]["policy_digest"] for k in ("lab/true", "lab/amcl_paper")]
    assert d[0] != d[1] and d[0] == table4.digest({"w": np.zeros(3, np.float32)})
    assert f"from 2 trainings of the run folder (same config and seeds; parameter digests {', '.join(sorted(d))})" \
        in (tmp_path / "table4.md").read_text()
    # the stack wins trials 0 and 2 of 4 alike; the policy all four: 2 discordant pairs
    assert out["cells"]["lab/true"]["policy_vs_stack"]["pooled"]["p"] == 0.5
    # and the policy minus the stack by the seed-cluster bootstrap: +50 points, Holm over 4 tests
    tests = table4.seed_tests(out["cells"])
    assert set(tests) == {(k, c) for k in ("lab/true", "lab/amcl_paper") for c in ("alone", "shield")}
    assert all(t["diff"] == 0.5 and t["p_holm"] >= t["p"] for t in tests.values())
    assert "| lab | true | QSNE policy alone | 100 [51, 100] |" in (tmp_path / "table4.md").read_text()
    assert "+50.0 [" in (tmp_path / "table4.md").read_text()
    # a policy trained in the world joins the finished cells: only it runs, against their stack rows
    monkeypatch.setattr(sys, "argv", argv[:6] + ["true", "amcl_paper"] + argv[7:] + ["--run-there", "lab", str(tmp_path / "site")])
    table4.main()
    assert calls[4:] == [("policy", "lab", "true"), ("policy", "lab", "amcl")]
    out = json.loads((tmp_path / "table4.json").read_text())
    assert out["cells"]["lab/true"]["there"]["vs_stack"]["pooled"]["p"] == 0.5
    assert len(table4.seed_tests(out["cells"])) == len(out["tests"]) == 8  # the tests are in the result file too
    md = (tmp_path / "table4.md").read_text()
    assert "Trained on lab: `" in md and "| lab | true | QSNE trained on lab, alone | 100 [51, 100] |" in md
    table4.main()  # kept: nothing runs again
    assert len(calls) == 6
    # a "site" policy trained elsewhere, or on other trials, cannot pair with the stack's rows
    for name, why in (("elsewhere", "was trained on office"), ("noisier", "its degrade settings differ")):
        monkeypatch.setattr(sys, "argv", sys.argv[:-1] + [str(tmp_path / name)])
        with pytest.raises(SystemExit, match=why):
            table4.main()
    assert len(calls) == 6


def test_run_there_needs_a_world_of_the_table_and_a_run(monkeypatch):
    for extra in (["--run-there", "office", "runs/x"], ["--run-there", "lab"]):
        monkeypatch.setattr(sys, "argv", ["table4.py", "--worlds", "lab", *extra])
        with pytest.raises(SystemExit, match="--run-there takes a world of --worlds and its run folders"):
            table4.main()
    monkeypatch.setattr(sys, "argv", ["table4.py", "--worlds", "lab", "--run-there", "lab", "a", "--run-there", "lab", "b"])
    with pytest.raises(SystemExit, match="one policy per world"):
        table4.main()
