"""What a trained TD3 baseline's deterministic actor does: per seed, the commands it executes over
validation trials (keys 20000 + i, the tuning keys, never the evaluation keys 10000 + i) and how
saturated its tanh is (the actor's output before the tanh at every trial's first step; past
|z| ~ 4 the tanh's slope, 1 - tanh(z)^2, is below 1e-3 and the actor's gradient vanishes).

    python experiments/diagnose_td3.py [--runs runs/learn_office_td3/lstm_td3 ...] [--trials 20] [--tag _x]

Writes experiments/results/diagnose_td3<tag>.json.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from qsne_jax.compile_cache import enable_compilation_cache
from qsne_jax.env import episodes
from qsne_jax.env.nav import NavEnv
from qsne_jax.agent import td3_features
from qsne_jax.evaluate.trials import trial_runner
from qsne_jax.train import td3_loop
from qsne_jax.train.run_folder import load_params

ROOT = Path(__file__).resolve().parent.parent
KEY_BASE = 20_000


def diagnose(run_dir: Path, trials: int) -> dict:
    cfg, seeds, params, update = load_params(run_dir)
    if cfg.algorithm == "ppo":
        raise SystemExit(f"{run_dir} is a PPO run; this script reads TD3 actors")
    env = NavEnv(cfg)
    start = episodes.trial_states(env, trials, KEY_BASE)
    carry = td3_loop.init_act_carry(cfg, trials)
    _, feat, _, _ = td3_features.features(carry.feat, start.obs, jnp.ones(trials, bool), cfg)
    preact = jax.vmap(td3_loop.nets(cfg).actor_preact, (None, 0, 0, 0, 0))
    out = {"run": str(run_dir), "algorithm": cfg.algorithm, "update": update, "seeds": {}}
    go = trial_runner(cfg, env, None, trials, record=False, key_base=KEY_BASE)
    for i, seed in enumerate(seeds):
        p = jax.tree.map(lambda x: x[i], params)
        ep = go(p)
        cmd = ep.cmd_vel[ep.active]  # (steps, 2) executed [v_mps, w_radps]
        z = np.asarray(preact(p, feat, carry.hist_obs, carry.hist_act, carry.hist_mask))
        out["seeds"][str(seed)] = {
            "v_mps": {"mean": float(cmd[:, 0].mean()), "std": float(cmd[:, 0].std())},
            "w_radps": {"mean": float(cmd[:, 1].mean()), "std": float(cmd[:, 1].std())},
            "share_v_below_0.05_mps": float((cmd[:, 0] < 0.05).mean()),
            "preact_first_step": {name: [float(np.min(z[:, j])), float(np.median(z[:, j])), float(np.max(z[:, j]))]
                                  for j, name in enumerate(("v", "w"))},
            "share_saturated_first_step": float((np.abs(z) > 4.0).mean()),
            "success": float(ep.success.mean()), "collision": float(ep.collision.mean()),
            "path_length_m": float(ep.path_length_m.mean()),
        }
        print(run_dir.name, seed, json.dumps(out["seeds"][str(seed)]), flush=True)
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--runs", nargs="+", default=["runs/learn_office_td3/lstm_td3", "runs/learn_office_risk/risk_td3"])
    ap.add_argument("--trials", type=int, default=20)
    ap.add_argument("--tag", default="")
    args = ap.parse_args()
    enable_compilation_cache()
    t0 = time.time()
    res = {"machine": {"cpu": platform.machine(), "cores": os.cpu_count(), "jax": jax.__version__},
           "trials": args.trials, "keys": f"PRNGKey({KEY_BASE} + i)", "deterministic": True,
           "runs": [diagnose(ROOT / r, args.trials) for r in args.runs]}
    res["wall_s"] = time.time() - t0
    path = ROOT / "experiments" / "results" / f"diagnose_td3{args.tag}.json"
    path.write_text(json.dumps(res, indent=1))
    print("wrote", path)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
