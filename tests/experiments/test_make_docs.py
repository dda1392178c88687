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
