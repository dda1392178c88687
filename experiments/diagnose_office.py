"""Why does the learner stall? Short single-seed runs of PPO-LSTM on office, each changing one
setting of configs/ppo_lstm.toml (without scan fusion, the waypoint and the shield, which this diagnosis
led to: ``REFERENCE``), and how their policies behave: success / collision / time-out,
mean commanded speed, steps of the successful trials, path length of the timed-out ones, at
start-goal distances of 3-4 m (inside the curriculum's first level, <= 4 m, where every run
trained) and at the paper's 3-15 m, for
the deterministic and the sampled policy. Trials are the validation trials (keys 20000 + i), not
the reported ones. One seed per setting: differences of 10-15 points are within seed noise.

    python experiments/diagnose_office.py [--settings base clean ...] [--steps 400000] [--trials 64]

Runs go to runs/diagnose_office/<setting> (a folder that already holds a finished run is
evaluated, not retrained); ``EVAL_ONLY`` settings evaluate another setting's run under extra
evaluation overrides. Writes experiments/results/diagnose_office.json.
"""

import argparse
import json
import os
import platform
import sys
from pathlib import Path

import jax
import numpy as np

from qsne_jax.agent.semantic_cache import load_tables
from qsne_jax.compile_cache import enable_compilation_cache
from qsne_jax.config import load_config, replace, with_overrides
from qsne_jax.env.nav import NavEnv
from qsne_jax.evaluate.trials import VALIDATION_KEY_BASE, run_trials
from qsne_jax.logs.mcap_read import run_train_metrics
from qsne_jax.train import checkpoint
from qsne_jax.train.loop import train
from qsne_jax.train.run_folder import load_params
from qsne_jax.train.ppo import num_updates

ROOT = Path(__file__).resolve().parent.parent
RESULTS = ROOT / "experiments" / "results"

# The reference every setting changes: configs/ppo_lstm.toml as it was when the diagnosis was
# made, i.e. without the three settings it led to (the defaults now turn them on).
REFERENCE = ["agent.scan_fusion_scans=0", "env.goal_input=goal", "agent.shield=false"]
SETTINGS = {
    "base": [],
    "clean": ["degrade.condition=clean"],  # perfect LiDAR: what perception costs
    "step05": ["env.reward_step=-0.05"],  # 5x the time penalty
    "odom": ["agent.odometry_input=true"],  # goal and speeds straight into the LSTM
    "way": ["env.goal_input=waypoint"],  # the observed goal is a waypoint on the shortest path
    "g998": ["ppo.gamma=0.998"],  # a crash 300 steps away is not discounted to nothing
    "clr": ["env.reward_clearance=-0.1"],  # dense charge near obstacles
    "thz": ["env.train_horizon_per_m=50"],  # training episodes end after 100 + 50 steps/m
    "recon1": ["ppo.recon_coef=1.0"],  # 10x the weight of the clean-scan reconstruction
    "fuse3": ["agent.scan_fusion_scans=3"],  # the network reads the median of the last 3 scans
    "fuse3way": ["agent.scan_fusion_scans=3", "env.goal_input=waypoint"],  # ... and steers at the waypoint
}
# Second round: what still fails on the committed base (fusion + waypoint, i.e. fuse3way); each
# setting changes one thing of it. "q_*" train the full QSNE (PQC + semantic) on that base.
FW = SETTINGS["fuse3way"]
QSNE = ["agent.encoder=pqc", "semantic.mode=async"]
SETTINGS.update({
    "fw_clr": FW + ["env.reward_clearance=-0.1"],  # dense charge near obstacles (clean scan)
    "fw_col30": FW + ["env.reward_collision=-30.0"],  # a crash costs 3x the goal
    "fw_k4": FW[1:] + ["agent.scan_fusion_scans=4"],  # median of the last 4 scans
    "q_fw": QSNE + FW,
    "q_fw_odom": QSNE + FW + ["agent.odometry_input=true"],  # goal and speeds straight into the LSTM
    "fw_shield": FW + ["agent.shield=true"],  # trained and evaluated with the safety shield
    # Third round: the variants on the committed base (fusion + waypoint + shield + odometry input)
    "q_fws": QSNE + FW + ["agent.odometry_input=true", "agent.shield=true"],  # full QSNE
    "p_fws": ["agent.encoder=pqc"] + FW + ["agent.odometry_input=true", "agent.shield=true"],  # PQC, no semantic
    "l_fws": ["semantic.mode=async"] + FW + ["agent.shield=true"],  # LLM embeddings, no PQC
})
# Evaluation only: a trained setting's policy under other evaluation overrides (no training).
EVAL_ONLY = {
    "fuse3way+shield": ("fuse3way", ["agent.shield=true"]),  # the shield added at evaluation only
    "q_fw_odom+shield": ("q_fw_odom", ["agent.shield=true"]),
}


def behaviour(cfg, params, trials: int, goal_max_m: float, deterministic: bool) -> dict:
    c = replace(cfg, world={"start_goal_max_m": goal_max_m})
    ep = run_trials(c, NavEnv(c), params, load_tables(c), trials, record=False, deterministic=deterministic,
                    key_base=VALIDATION_KEY_BASE)
    act = ep.active
    v = (ep.cmd_vel[..., 0] * act).sum(0) / np.maximum(act.sum(0), 1)
    timeout = ~ep.success & ~ep.collision

    def mean(x, where):
        return float(x[where].mean()) if where.any() else None

    return dict(success=float(ep.success.mean()), collision=float(ep.collision.mean()), timeout=float(timeout.mean()),
                mean_speed_mps=float(v.mean()), steps_success=mean(ep.steps, ep.success),
                steps_collision=mean(ep.steps, ep.collision), path_timeout_m=mean(ep.path_length_m, timeout))


def training_summary(run_dir: Path) -> dict:
    m = run_train_metrics(run_dir)["/train/seed0/metrics"]
    return dict(final_curriculum_cap_m=float(m["curriculum_goal_max_m"][-1]),
                episodes_per_update_last20=float(np.mean(m["episodes"][-20:])),
                success_rate_last20=float(np.nanmean(m["success_rate"][-20:])))


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--settings", nargs="+", default=list(SETTINGS) + list(EVAL_ONLY))
    ap.add_argument("--steps", type=int, default=400_000)
    ap.add_argument("--trials", type=int, default=64)
    args = ap.parse_args()
    enable_compilation_cache()
    out_path = RESULTS / "diagnose_office.json"
    out = json.loads(out_path.read_text()) if out_path.exists() else {}
    out.update(command="python experiments/diagnose_office.py " + " ".join(sys.argv[1:]),
               machine=dict(cpu=platform.processor() or platform.machine(), cores=os.cpu_count(), jax=jax.__version__),
               protocol=dict(world="office", base_config="configs/ppo_lstm.toml", seed=0, env_steps=args.steps,
                             trials=args.trials, trial_keys=f"{VALIDATION_KEY_BASE} + i"))
    out.setdefault("settings", {})
    for name in args.settings:
        source, eval_set = EVAL_ONLY.get(name, (name, []))
        cfg = load_config(ROOT / "configs" / "ppo_lstm.toml", REFERENCE + SETTINGS[source] + [f"ppo.total_steps={args.steps}"])
        run_dir = ROOT / "runs" / "diagnose_office" / source
        last = checkpoint.latest(run_dir)
        if last is None or checkpoint.read_meta(last)["update"] < num_updates(cfg):
            train(cfg, [0], run_dir, resume=last is not None)
            if load_params(run_dir)[3] < num_updates(cfg):  # SIGTERM / Ctrl-C: train() checkpointed and returned
                raise SystemExit(f"{name}: training was interrupted; rerun to resume (nothing written)")
        cfg_run, _, params, update = load_params(run_dir)
        cfg_run = with_overrides(cfg_run, eval_set)
        p = jax.tree.map(lambda x: x[0], params)
        res = dict(overrides=SETTINGS[source], eval_overrides=eval_set, update=update, training=training_summary(run_dir))
        for gmax in (4.0, 15.0):
            for det in (True, False):
                res[f"goals_3_{gmax:.0f}m_{'deterministic' if det else 'sampled'}"] = behaviour(cfg_run, p, args.trials, gmax, det)
        out["settings"][name] = res
        d4, d15 = res["goals_3_4m_deterministic"], res["goals_3_15m_deterministic"]
        print(f"{name:8s} 3-4 m: {d4['success']:.0%} succ {d4['collision']:.0%} coll, {d4['mean_speed_mps']:.2f} m/s | "
              f"3-15 m: {d15['success']:.0%} succ {d15['collision']:.0%} coll | cap {res['training']['final_curriculum_cap_m']}",
              flush=True)
        RESULTS.mkdir(parents=True, exist_ok=True)
        out_path.write_text(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()
