"""experiments/pool_seeds.py: one variant's seeds from separate learn_office results pooled into
one t CI, and runs that are not the same experiment refused."""

import importlib.util
from pathlib import Path

import numpy as np
import pytest
from scipy import stats

_SCRIPT = Path(__file__).resolve().parents[2] / "experiments" / "pool_seeds.py"
_spec = importlib.util.spec_from_file_location("pool_seeds", _SCRIPT)
pool_seeds = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(pool_seeds)

PROTOCOL = dict(world="office", degradation="both", trials=100)


def _result(seeds, success, config=None, protocol=None):
    per = [dict(seed=s, success=x, collision=1 - x, timeout=0.0) for s, x in zip(seeds, success)]
    split = dict(per_seed=per, over_seeds={})
    v = dict(train=dict(wall_s=1.0, seeds=len(seeds)), config=config or {"td3": {"actor_lr": 3e-4}},
             eval_training_layouts=split, eval_unseen_layouts=split)
    return dict(protocol=dict(protocol or PROTOCOL, seeds=seeds), variants={"risk_td3": v})


def test_pooled_ci_is_students_t_over_all_seeds():
    out = pool_seeds.pool("risk_td3", [_result([0, 1, 2], [0.2, 0.3, 0.25]), _result([3, 4], [0.4, 0.5])], ["a", "b"])
    s = out["eval_training_layouts"]
    assert [r["seed"] for r in s["per_seed"]] == [0, 1, 2, 3, 4] and [r["source"] for r in s["per_seed"]][-1] == "b"
    x = np.array([0.2, 0.3, 0.25, 0.4, 0.5])
    half = stats.t.ppf(0.975, 4) * x.std(ddof=1) / np.sqrt(5)
    m = s["over_seeds"]["success"]
    assert m["n"] == 5 and abs(m["mean"] - x.mean()) < 1e-12 and abs(m["ci_high"] - (x.mean() + half)) < 1e-9


@pytest.mark.parametrize("second, why", [
    (_result([3], [0.4], config={"td3": {"actor_lr": 1e-3}}), "another config"),
    (_result([3], [0.4], protocol=dict(PROTOCOL, trials=10)), "protocol trials differs"),
    (_result([2], [0.4]), "seeds repeat"),
])
def test_runs_of_another_experiment_are_refused(second, why):
    with pytest.raises(SystemExit, match=why):
        pool_seeds.pool("risk_td3", [_result([0, 1, 2], [0.2, 0.3, 0.25]), second], ["a", "b"])
