"""evaluate/run.py, the one evaluation path: the policy alone and the policy + shield on the
same trials, the distance bands, and the two-column summary. (Not test_run.py: pytest needs
unique basenames, and tests/baselines/test_run.py has it.)"""

import jax
import numpy as np
import pytest

from qsne_jax.agent import policy
from qsne_jax.agent.semantic_cache import load_tables
from qsne_jax.config import load_config
from qsne_jax.evaluate import run


def _params(cfg, seeds):
    tables = load_tables(cfg)
    ps = [policy.init(jax.random.PRNGKey(s), cfg, tables.embeddings.shape[1]) for s in seeds]
    return jax.tree.map(lambda *x: np.stack(x), *ps)


def test_both_columns_on_the_same_trials_and_the_summary():
    # obstacles close all round in the small lab, a fast initial command: the shield has work
    cfg = load_config(None, ["world.name=lab", "env.horizon=25", "semantic.mode=off", "agent.encoder=mlp",
                             "agent.scan_fusion_scans=3", "agent.action_dist=tanh", "agent.init_action_mean=[1.8, 0.0]",
                             "agent.clearance_input=true"])
    assert not cfg.agent.shield  # the shield column comes from the evaluation, not the config
    rows = run.evaluate_columns(cfg, [0, 1], _params(cfg, [0, 1]), trials=4)
    alone = [r for r in rows if not r["shield"]]
    shielded = [r for r in rows if r["shield"]]
    assert len(alone) == len(shielded) == 2 * 4
    assert run.split_columns(rows) == {"alone": alone, "shield": shielded}
    # the same scripts in both columns: trial i starts from the same pose towards the same goal
    key = lambda r: (r["seed"], r["trial"])
    for a, s in zip(sorted(alone, key=key), sorted(shielded, key=key)):
        assert key(a) == key(s) and (a["start_x_m"], a["goal_x_m"]) == (s["start_x_m"], s["goal_x_m"])
    assert all(r["shield_rate"] == 0.0 for r in alone)
    assert any(r["shield_rate"] > 0.0 for r in shielded)
    # driving at 1.8 m/s into the lab the network alone collides where the shield never lets it
    assert sum(r["collisions"] for r in shielded) <= sum(r["collisions"] for r in alone)
    assert sum(r["collisions"] for r in alone) > 0
    cols = run.column_summaries(rows)
    assert set(cols) == {"alone", "shield"}
    k = sum(r["success"] for r in alone)
    assert cols["alone"]["rates"]["success"]["k"] == k and cols["alone"]["rates"]["success"]["n"] == 8
    assert cols["alone"]["success"]["mean"] == pytest.approx(k / 8)
    text = run.format_summary(dict(world="lab", trials=4, seeds=[0, 1], update=0, start_goal_m=[3.0, 15.0],
                                   summary=cols["alone"], summary_shield=cols["shield"]))
    assert "policy alone" in text and "policy + shield" in text and "lab 3-15 m" in text


def test_columns_and_bands():
    cfg = load_config(None, ["world.name=lab", "agent.scan_fusion_scans=3"])
    assert set(run.shield_columns(cfg)) == {"alone", "shield"}
    assert [c.agent.shield for c in run.shield_columns(cfg).values()] == [False, True]
    # without scan fusion there is no shield to evaluate (it reads the fused scan): one column
    assert set(run.shield_columns(load_config(None, ["world.name=lab"]))) == {"alone"}
    long = run.band_config(cfg, "long")
    assert (long.world.start_goal_min_m, long.world.start_goal_max_m) == (15.0, 40.0)
    short = run.band_config(long, "short")
    assert (short.world.start_goal_min_m, short.world.start_goal_max_m) == (3.0, 15.0)
    with pytest.raises(ValueError, match="band"):
        run.band_config(cfg, "medium")
