"""The runner end to end on a tiny spec with real training (2 variants x the lab world x 2 seeds
x 2 trials of the tests' TINY_TRAIN shape, on the defaults, and 2 more at the long band): the trials are
paired by index, the report is written, a rerun trains nothing, a cell whose result was lost
resumes from its checkpoint and reproduces its trials exactly, and one whose long-band trials are
missing gets them from its checkpoint without training. The second variant changes only the step budget (3 -> 4 PPO
updates), so both cells run one compiled program: compiling is what this test would otherwise
spend its time on, and a network change is not what it checks."""

import csv
import json

import pytest

from qsne_jax.ablate.runner import run_study
from qsne_jax.ablate.spec import load_spec


@pytest.fixture(scope="module")
def study(tmp_path_factory, tiny_train):
    tmp = tmp_path_factory.mktemp("ablate_tiny")
    p = tmp / "ablate_tiny.toml"
    p.write_text(f"""
[study]
name = "tiny"
set = {json.dumps(tiny_train)}
eval_set = ["env.horizon=60"]  # short evaluation episodes: this test checks bookkeeping, not skill
seeds = "0-1"
trials = 2
long_trials = 2
worlds = ["lab"]
baseline = "qsne"
[variants.qsne]
[variants.long]
ppo.total_steps = 128
""")
    spec = load_spec(p)
    out = tmp / "out"
    done = run_study(spec, out, log=lambda s: None)
    return spec, out, done


def _rows(path):
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


def test_tiny_study_trials_are_paired_and_reported(study):
    _, out, done = study
    assert len(done["ok"]) == 2 and not done["failed"]
    rows = _rows(out / "trials.csv")
    # 2 variants x 2 seeds x 2 trials, each in both columns (the defaults fuse scans: the policy
    # alone and the policy + shield), at the config's distances and at the long band
    assert len(rows) == 2 * 2 * 2 * 2 * 2 and sorted({r["shield"] for r in rows}) == ["False", "True"]
    assert sorted({r["band"] for r in rows}) == ["", "long"]
    script = {}
    for r in rows:
        s = (r["layout"], r["start_x_m"], r["start_y_m"], r["goal_x_m"], r["goal_y_m"])
        script.setdefault((r["band"], r["trial"]), set()).add(s)
        assert int(r["steps"]) <= 60
    # one script per band and trial index, shared by both variants and both seeds; the trials differ
    assert all(len(s) == 1 for s in script.values()) and len(set.union(*script.values())) == 4

    def dist(band):
        return [((float(r["goal_x_m"]) - float(r["start_x_m"])) ** 2 + (float(r["goal_y_m"]) - float(r["start_y_m"])) ** 2)
                ** 0.5 for r in rows if r["band"] == band]

    # the lab (12 x 15 m) has few pairs 15 m apart: the goal is the candidate nearest to the band
    assert min(dist("long")) > max(dist("")) or min(dist("long")) > 10.0
    for name in ("table.md", "summary.json", "polar.png", "curves_lab.png"):
        assert (out / name).stat().st_size > 0
    res = {json.loads((out / "cells" / c / "result.json").read_text())["variant"]: c for c in done["ok"]}
    pqc = json.loads((out / "cells" / res["qsne"] / "result.json").read_text())
    assert pqc["params"]["encoder"] == 6 * 4 * 2 and pqc["env_steps_per_seed"] == 96 and pqc["update"] == 3
    from qsne_jax.provenance import provenance

    # the commit that trained and evaluated the cell, and the study's at its start
    assert pqc["provenance"]["commit"] == provenance()["commit"] and len(pqc["provenance"]["commit"]) == 40
    assert json.loads((out / "study.json").read_text())["provenance"]["commit"] == provenance()["commit"]
    longer = json.loads((out / "cells" / res["long"] / "result.json").read_text())
    assert longer["env_steps_per_seed"] == 128 and longer["update"] == 4
    curves = json.loads((out / "cells" / res["long"] / "curves.json").read_text())
    assert set(curves) == {"0", "1"} and curves["0"]["step"] == [32.0, 64.0, 96.0, 128.0]
    table = (out / "table.md").read_text()
    assert "| lab | long |" in table and "| lab | long | success | McNemar exact |" in table
    assert "| lab, 15-40 m | long |" in table and "and 2 at the long band" in table


def test_rerun_skips_finished_cells_and_a_lost_result_resumes(study, monkeypatch):
    spec, out, _ = study
    from qsne_jax.train import loop

    calls = []
    real = loop.train

    def counting(cfg, seeds, out_dir, resume=False, **kw):
        calls.append(resume)
        return real(cfg, seeds, out_dir, resume=resume, **kw)

    monkeypatch.setattr(loop, "train", counting)
    done = run_study(spec, out, log=lambda s: None, report=False)
    assert calls == [] and len(done["skipped"]) == 2
    cid = next(c.cell_id for c in spec.cells() if c.variant == "long")
    cdir = out / "cells" / cid
    before = _rows(cdir / "trials.csv")
    # as if killed during the second chunk of 2 updates: the last checkpoint is update 2 and
    # there is no result (the resume below then runs update 3 alone, a short chunk, then 4)
    assert sorted(p.name for p in (cdir / "run" / "checkpoints").iterdir()) == ["ckpt_2.npz", "ckpt_4.npz"]
    for f in ("result.json", "run/checkpoints/ckpt_4.npz"):
        (cdir / f).unlink()
    # an interrupted training (train() returns after checkpointing) leaves the cell unfinished
    monkeypatch.setattr(loop, "train", lambda *a, **kw: counting(*a, **dict(kw, max_updates=1)))
    with pytest.raises(KeyboardInterrupt):
        run_study(spec, out, log=lambda s: None, report=False)
    assert calls == [True] and not (cdir / "result.json").exists()
    monkeypatch.setattr(loop, "train", counting)
    done = run_study(spec, out, log=lambda s: None)
    assert calls == [True, True] and done["ok"] == [cid]
    # resumed training is bit-identical, so are the deterministic trials
    assert _rows(cdir / "trials.csv") == before
    # the training time is the run's own account: the first part's up to its kept checkpoint
    # plus the two resumed parts', not only what the last process timed
    from qsne_jax.train import checkpoint

    meta = {p.name: checkpoint.read_meta(p) for p in (cdir / "run" / "checkpoints").iterdir()}
    first_s = meta["ckpt_2.npz"]["train_wall_s"]
    assert first_s > 0 and meta["ckpt_4.npz"]["train_wall_s"] > meta["ckpt_3.npz"]["train_wall_s"] > first_s
    assert json.loads((cdir / "result.json").read_text())["train_wall_s"] == meta["ckpt_4.npz"]["train_wall_s"]


def test_a_finished_cell_gets_missing_long_band_trials_without_training(study, monkeypatch):
    spec, out, _ = study
    from qsne_jax.train import loop

    monkeypatch.setattr(loop, "train", lambda *a, **kw: pytest.fail("trained a finished cell"))
    cid = next(c.cell_id for c in spec.cells() if c.variant == "qsne")
    cdir = out / "cells" / cid
    before = _rows(cdir / "trials_long.csv")
    assert len(before) == 2 * 2 * 2  # seeds x trials x columns
    (cdir / "long.json").unlink()  # as if the spec had just asked for the long band
    done = run_study(spec, out, log=lambda s: None, report=False)
    assert done["ok"] == [cid] and len(done["skipped"]) == 1
    assert _rows(cdir / "trials_long.csv") == before  # the same checkpoint, the same trials
    assert json.loads((cdir / "long.json").read_text())["trials"] == 2


def test_a_cell_stopped_before_its_first_checkpoint_is_unfinished_not_failed(study, tmp_path, monkeypatch):
    from qsne_jax.ablate.cells import run_cell
    from qsne_jax.train import loop

    spec, _, _ = study
    cell = spec.cells()[0]

    def stopped_at_once(cfg, seeds, out_dir, resume=False, **kw):  # Ctrl-C during the first chunk
        out_dir.mkdir(parents=True)
        (out_dir / "config.json").write_text("{}")
        return out_dir

    monkeypatch.setattr(loop, "train", stopped_at_once)
    with pytest.raises(KeyboardInterrupt):
        run_cell(cell.to_json(), str(tmp_path))
    assert not (tmp_path / "cells" / cell.cell_id / "error.txt").exists()
