"""experiments/make_docs.py: the docs are what the result files say, and no measured number in
them is typed by hand."""

import importlib.util
import json
import re
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
_spec = importlib.util.spec_from_file_location("make_docs", ROOT / "experiments" / "make_docs.py")
make_docs = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(make_docs)

BLOCKS = ((make_docs.README_BEGIN, make_docs.README_END), (make_docs.DEVIATIONS_BEGIN, make_docs.DEVIATIONS_END),
          (make_docs.EVIDENCE_BEGIN, make_docs.EVIDENCE_END))


def test_docs_are_up_to_date(monkeypatch):
    monkeypatch.setattr(sys, "argv", ["make_docs.py", "--check"])
    assert make_docs.main() == 0, "run python experiments/make_docs.py"


def test_no_hand_typed_percentage_outside_generated_blocks():
    generated = {"results.md", "performance.md"}  # whole pages written by make_docs
    for path in [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]:
        if path.name in generated:
            continue
        text = path.read_text()
        for begin, end in BLOCKS:
            while begin in text and end in text:
                head, rest = text.split(begin, 1)
                text = head + rest.split(end, 1)[1]
        # a confidence level ("95 %") is a setting, not a measurement
        found = [m for m in re.findall(r"\d+(?:\.\d+)? ?%", text) if not m.startswith("95")]
        assert not found, f"{path.name}: measured numbers typed by hand: {found[:5]}"


def test_tune_evidence_averages_over_seeds(tmp_path, monkeypatch):
    rows = lambda *xs: [dict(success_rate=s, collision_rate=c, shield_rate=r) for s, c, r in xs]  # noqa: E731
    entry = dict(name="x", steps=2000, seeds=[0, 1],
                 bands={"short": {"alone": rows((1.0, 0.0, 0.0), (0.9, 0.1, 0.0)),
                                  "shield": rows((1.0, 0.0, 0.02), (1.0, 0.0, 0.04))}})
    (tmp_path / "tune_office.json").write_text(json.dumps({"entries": [entry]}))
    monkeypatch.setattr(make_docs, "RESULTS", tmp_path)
    where, what = make_docs.measured(("tune", "x"))
    assert where == "`tune_office.json` x"
    assert what == ("3-15 m: alone 95.0 % (100 / 90) / 5.0 % collided, + shield 100.0 % (3.0 % replaced) "
                    "(2 seed(s), 2,000 steps)")
    assert make_docs.measured(("tune", "missing"))[1] == make_docs.NR


def test_lead_at_equal_steps():
    pt = lambda steps, s: {"env_steps": steps, "success_rate": s}  # noqa: E731
    brax = [pt(0, 0.01), pt(10, 0.1), pt(20, 0.1), pt(30, 0.1)]
    assert make_docs.lead_from_steps(brax, [pt(0, 0.01), pt(10, 0.05), pt(20, 0.2), pt(30, 0.3)]) == "20"
    assert make_docs.lead_from_steps(brax, [pt(0, 0.01), pt(10, 0.2), pt(20, 0.05), pt(30, 0.3)]) == "30"
    assert make_docs.lead_from_steps(brax, [pt(0, 0.01), pt(10, 0.2), pt(20, 0.2), pt(30, 0.05)]) == "never"
    assert make_docs.lead_from_steps(brax, [pt(0, 0.01), pt(10, 0.2), pt(20, 0.2), pt(30, 0.2)]).endswith("(the first point)")


def test_paper_studies_count_the_shipped_specs_cells_and_show_the_claims_verdicts(tmp_path, monkeypatch):
    monkeypatch.setattr(make_docs, "RESULTS", tmp_path)
    spec = next(s for s, _, _ in make_docs.paper_studies() if s.name == "encoders")
    (tmp_path / "ablate_encoders" / "cells" / "stale__indoor__0000000000").mkdir(parents=True)
    (tmp_path / "ablate_encoders" / "cells" / "stale__indoor__0000000000" / "result.json").write_text("{}")
    # a cell of another config
    assert "| 0 of 15 | 5 | 100 |" in "\n".join(make_docs.paper_studies_section(make_docs.paper_studies()))
    cdir = tmp_path / "ablate_encoders" / "cells" / spec.cells()[0].cell_id
    cdir.mkdir(parents=True)
    (cdir / "result.json").write_text("{}")
    claim = dict(text="The PQC beats the MLP", env="indoor", paper_points=9.0, improvement_points=-2.0,
                 ci_points=[-6.5, 2.5], n_seeds=1, verdict="disagrees with the paper's size (+9 above our interval)")
    (tmp_path / "ablate_encoders" / "summary.json").write_text(json.dumps({"claims": [claim]}))
    studies = make_docs.paper_studies()
    text = "\n".join(make_docs.paper_studies_section(studies))
    assert "| 1 of 15 | 5 | 100 |" in text
    assert ("| encoders | The PQC beats the MLP | indoor | +9 | -2.0 [-6.5, +2.5] (1 of 5 seeds) | "
            "disagrees with the paper's size (+9 above our interval) |") in text
    assert "ablate_encoders" not in "\n".join(make_docs.stale_section(studies))  # a fresh study is not stale
