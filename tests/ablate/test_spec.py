"""Spec loading: validation messages, grids and named variants, budgets, stable cell ids, and
every shipped experiments/ablate_*.toml (full size and each budget)."""

import tomllib
from pathlib import Path

import pytest

from qsne_jax.ablate.spec import SpecError, _flatten, env_label, load_spec
from qsne_jax.config import load_config, to_dict

ROOT = Path(__file__).resolve().parents[2]
SPECS = sorted((ROOT / "experiments").glob("ablate_*.toml"))
PAPER_STUDIES = {"ablate_table6", "ablate_figure12", "ablate_encoders", "ablate_pqc_sweep", "ablate_odom_frame", "ablate_semantic",
                 "ablate_policy_scan"}


def _write(tmp_path, text, name="ablate_t.toml"):
    p = tmp_path / name
    p.write_text(text)
    return p


def test_unknown_config_key_is_rejected_naming_the_key_and_the_valid_ones(tmp_path):
    p = _write(tmp_path, '[study]\nworlds = ["lab"]\n[axes]\nagent.encodr = ["pqc", "mlp"]\n')
    with pytest.raises(SpecError) as e:
        load_spec(p)
    msg = str(e.value)
    assert "'agent.encodr'" in msg and "encoder" in msg and "n_qubits" in msg


def test_bad_value_unknown_spec_key_and_unknown_world(tmp_path):
    p = _write(tmp_path, '[axes]\nagent.encoder = ["pqc", "quantum"]\n')
    with pytest.raises(SpecError, match="agent.encoder = 'quantum' is not valid.*'mlp'"):
        load_spec(p)
    p = _write(tmp_path, '[study]\ntrails = 10\n[axes]\nagent.encoder = ["pqc"]\n')
    with pytest.raises(SpecError, match=r"(?s)unknown key .study.trails.*trials:"):
        load_spec(p)
    p = _write(tmp_path, '[study]\nworlds = ["moon"]\n[axes]\nagent.encoder = ["pqc"]\n')
    with pytest.raises(SpecError, match="unknown world 'moon'; valid worlds: office"):
        load_spec(p)
    p = _write(tmp_path, '[stduy]\n')
    with pytest.raises(SpecError, match="unknown spec table 'stduy'"):
        load_spec(p)
    p = _write(tmp_path, '[study]\nset = ["ppo.lrr=1"]\n[axes]\nagent.encoder = ["pqc"]\n')
    with pytest.raises(SpecError, match="'ppo.lrr'"):
        load_spec(p)


def test_grid_cells_budget_and_stable_ids(tmp_path):
    p = _write(tmp_path, """
[study]
seeds = "0-2"
trials = 4
worlds = ["lab", "indoor"]
[study.eval_worlds]
indoor = ["office"]
[axes]
agent.encoder = ["none", "pqc"]
semantic.mode = ["off", "async"]
[budgets.small]
set = ["ppo.total_steps=96"]
seeds = [0]
worlds = ["indoor"]
""")
    spec = load_spec(p)
    assert list(spec.variants) == ["encoder=none,mode=off", "encoder=none,mode=async",
                                   "encoder=pqc,mode=off", "encoder=pqc,mode=async"]
    cells = spec.cells()
    assert len(cells) == 8 and spec.baseline == "encoder=none,mode=off"
    c = next(c for c in cells if c.world == "indoor" and c.variant == "encoder=pqc,mode=async")
    cfg = c.config()
    assert (cfg.agent.encoder, cfg.semantic.mode, cfg.world.name) == ("pqc", "async", "indoor")
    assert c.eval_worlds == ("indoor", "office") and c.seeds == (0, 1, 2) and c.trials == 4
    assert [x.cell_id for x in load_spec(p).cells()] == [x.cell_id for x in cells]  # stable
    small = load_spec(p, budget="small")
    assert small.seeds == (0,) and small.worlds == ("indoor",) and small.budget == "small"
    sc = small.cells()
    assert len(sc) == 4 and sc[0].config().ppo.total_steps == 96
    assert not {x.cell_id for x in sc} & {x.cell_id for x in cells}  # another budget: other cells
    with pytest.raises(SpecError, match="unknown budget 'big'; this spec has: full, small"):
        load_spec(p, budget="big")


def test_seeds_per_cell_splits_seed_group_by_seed_group_and_shares_cells_with_a_smaller_budget(tmp_path):
    p = _write(tmp_path, """
[study]
seeds = "0-4"
seeds_per_cell = 2
worlds = ["lab"]
[variants.a]
agent.encoder = "none"
[variants.b]
agent.encoder = "mlp"
[budgets.first]
seeds = [0, 1]
""")
    spec = load_spec(p)
    assert spec.seed_groups() == [(0, 1), (2, 3), (4,)]
    # every variant of a group before the next group: a study stopped part-way holds whole groups
    assert [(c.variant, c.seeds) for c in spec.cells()] == [
        ("a", (0, 1)), ("b", (0, 1)), ("a", (2, 3)), ("b", (2, 3)), ("a", (4,)), ("b", (4,))]
    assert len({c.cell_id for c in spec.cells()}) == 6
    first = load_spec(p, budget="first").cells()
    assert [c.cell_id for c in first] == [c.cell_id for c in spec.cells()[:2]]  # the same cells
    unsplit = _write(tmp_path, p.read_text().replace("seeds_per_cell = 2\n", ""), "ablate_u.toml")
    assert [c.seeds for c in load_spec(unsplit).cells()] == [(0, 1, 2, 3, 4)] * 2
    for bad in ("0", "true", '"2"'):
        with pytest.raises(SpecError, match="study.seeds_per_cell must be a positive integer"):
            load_spec(_write(tmp_path, p.read_text().replace("seeds_per_cell = 2", f"seeds_per_cell = {bad}"), "ablate_b.toml"))


def test_long_trials_are_checked_and_leave_the_cell_ids_alone(tmp_path):
    text = """
[study]
worlds = ["lab"]
[variants.a]
agent.encoder = "none"
"""
    plain = load_spec(_write(tmp_path, text)).cells()
    longer = load_spec(_write(tmp_path, text.replace("[study]", "[study]\nlong_trials = 100"), "ablate_l.toml")).cells()
    # a spec that adds long-band trials keeps its finished cells (they get them from their checkpoints)
    assert [c.cell_id for c in longer] == [c.cell_id for c in plain]
    assert [c.long_trials for c in longer] == [100] and [c.long_trials for c in plain] == [0]
    for bad in ("-1", "true", '"100"'):
        with pytest.raises(SpecError, match="study.long_trials must be an integer >= 0"):
            load_spec(_write(tmp_path, text.replace("[study]", f"[study]\nlong_trials = {bad}"), "ablate_b.toml"))


@pytest.mark.parametrize("path", SPECS, ids=lambda p: p.name)
def test_shipped_specs_load_at_full_size_and_every_budget(path):
    spec = load_spec(path)
    assert spec.seeds == (0, 1, 2, 3, 4)
    if path.stem in PAPER_STUDIES:
        assert spec.trials == 100 and spec.claims  # 100 paired trials per world per seed, and verdicts
    for c in spec.cells():
        c.config()
    for b in tomllib.loads(path.read_text()).get("budgets", {}):
        assert load_spec(path, budget=b).cells()


@pytest.mark.parametrize("name", ["ablate_table6", "ablate_figure12"])
def test_the_four_variants_are_the_shipped_variant_configs(name):
    spec = load_spec(ROOT / "experiments" / f"{name}.toml")
    files = {"ppo_lstm": "ppo_lstm", "pqc": "pqc", "llm": "llm", "qsne": "qsne"}
    assert list(spec.variants) == list(files)
    for c in spec.cells()[:len(files) * len(spec.worlds)]:
        want = load_config(ROOT / "configs" / f"{files[c.variant]}.toml", [*spec.set, f'world.name="{c.world}"'])
        assert _flatten(to_dict(c.config())) == _flatten(to_dict(want)), (c.variant, c.world)
    assert {cl.variant for cl in spec.claims} | {cl.than for cl in spec.claims} <= set(files)


def test_all_six_studies_are_shipped():
    assert {p.stem for p in SPECS} >= PAPER_STUDIES


def test_deviation_study_undoes_each_deviation_alone_and_all_of_them_is_paper_toml():
    spec = load_spec(ROOT / "experiments" / "ablate_deviations.toml", budget="cpu")
    cells = {c.variant: c for c in spec.cells()}
    full = _flatten(to_dict(cells["full"].config()))
    assert full == _flatten(to_dict(load_config(ROOT / "configs" / "qsne.toml", [*spec.set, 'world.name="office"'])))
    undone = set()
    for name, keys in spec.variants.items():
        changed = {k for k, v in _flatten(to_dict(cells[name].config())).items() if v != full[k]}
        assert changed == set(keys), name  # every key of a variant changes the config, nothing else does
        if name not in ("full", "paper"):
            undone |= changed
    # the leave-one-outs together undo exactly what paper.toml undoes, and "paper" is paper.toml:
    # its values of those keys, and the study's overrides elsewhere (where the study pins a key
    # paper.toml sets, such as ppo.epochs, paper.toml's value wins)
    own = _flatten(to_dict(load_config(ROOT / "configs" / "paper.toml")))
    pins = [kv for kv in spec.set if kv.split("=")[0] not in spec.variants["paper"]]  # paper.toml's own win
    with_set = _flatten(to_dict(load_config(ROOT / "configs" / "paper.toml", [*pins, 'world.name="office"'])))
    paper = {k: own[k] if k in spec.variants["paper"] else v for k, v in with_set.items()}
    assert _flatten(to_dict(cells["paper"].config())) == paper
    assert undone == set(spec.variants["paper"])


def test_the_committed_deviations_study_keeps_its_cell_ids():
    """Every cell of ablate_deviations.toml (5 seeds) names a committed result folder: a config
    change that alters the ids (a new key, a retired one) would orphan all 70 results."""
    spec = load_spec(ROOT / "experiments" / "ablate_deviations.toml")
    stored = {p.name for p in (ROOT / "experiments" / "results" / "ablate_deviations" / "cells").iterdir()}
    ids = [c.cell_id for c in spec.cells()]
    assert len(ids) == 70 and set(ids) <= stored, sorted(set(ids) - stored)[:3]


def test_cli_rejects_a_bad_spec_with_exit_2_and_lists_cells(tmp_path, capsys):
    from qsne_jax.cli import main

    bad = _write(tmp_path, '[axes]\nagent.encodr = ["pqc"]\n', "ablate_bad.toml")
    assert main(["ablate", str(bad)]) == 2
    assert "spec error" in capsys.readouterr().err
    good = _write(tmp_path, '[study]\nworlds = ["lab"]\nseeds = [0, 1]\n[axes]\nagent.encoder = ["pqc", "mlp"]\n')
    assert main(["ablate", str(good), "--dry-run"]) == 0
    out = capsys.readouterr().out.splitlines()
    assert len(out) == 2 and out[0].startswith("pqc__lab__") and "seeds [0, 1]" in out[0]


def test_env_label_names_the_training_world_where_it_differs_and_the_long_band_by_its_metres():
    assert env_label("office", "office") == "office"
    assert env_label("office", "office", "short") == "office"
    assert env_label("office", "office", "long") == "office, 15-40 m"
    assert env_label("indoor", "office", "long") == "office (trained on indoor), 15-40 m"


def test_claims_are_checked_and_leave_the_cell_ids_alone(tmp_path):
    body = '[study]\nworlds = ["lab"]\n[axes]\nagent.encoder = ["pqc", "mlp"]\n'
    ids = [c.cell_id for c in load_spec(_write(tmp_path, body)).cells()]
    good = '[claims.pqc]\ntext = "PQC beats MLP"\nvariant = "pqc"\nthan = "mlp"\nmetric = "success"\npaper_points = 9\n'
    spec = load_spec(_write(tmp_path, body + good + 'worlds = ["lab"]\n'))
    (c,) = spec.claims
    assert (c.name, c.variant, c.than, c.metric, c.points("lab"), c.worlds) == ("pqc", "pqc", "mlp", "success", 9.0, ("lab",))
    (c,) = load_spec(_write(tmp_path, body + good.replace("paper_points = 9", "paper_points = {lab = 4, office = 5}"))).claims
    assert (c.points("lab"), c.points("office"), c.points("indoor")) == (4.0, 5.0, None)
    assert [x.cell_id for x in spec.cells()] == ids
    assert spec.summary()["claims"][0]["text"] == "PQC beats MLP"
    for bad, match in [(good.replace('than = "mlp"', 'than = "lstm"'), r"claims.pqc.than = 'lstm' is not a variant; variants: pqc, mlp"),
                       (good.replace('metric = "success"', 'metric = "path"'), "claims.pqc.metric = 'path'; valid: success, collided"),
                       (good.replace('text = "PQC beats MLP"\n', ""), "claims.pqc.text is required"),
                       (good.replace('than = "mlp"', 'than = "pqc"'), "variant and than are the same"),
                       (good.replace("paper_points = 9", 'paper_points = "9"'), "paper_points must be a number"),
                       (good + "size = 3\n", "unknown key 'claims.pqc.size'"),
                       (good + 'worlds = ["moon"]\n', "unknown world 'moon'"),
                       (good.replace("paper_points = 9", "paper_points = {moon = 9}"), "unknown world 'moon'")]:
        with pytest.raises(SpecError, match=match):
            load_spec(_write(tmp_path, body + bad))
