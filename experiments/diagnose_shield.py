"""Where would the shield step in? The policy drives alone (shield off) on validation trials
(keys 20000 + i, never reported); at every step the shield is asked what it would do with the
policy's deterministic command on the fused scan the network read, and the steps where it would
replace the command are described: the clearance (m) the policy's own arc keeps, the clearance of
standing still (the robot already close to something), how far the replacement is from the
command (normalised command plane), the speed asked for, and whether the trial ended in success
or a collision.

    python experiments/diagnose_shield.py --run runs/learn_office_drive2e6/qsne [--band short]
        [--trials 100] [--name qsne_drive2e6]

Adds (or replaces) entry NAME in experiments/results/diagnose_shield.json.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from qsne_jax import obs_layout
from qsne_jax.agent import policy, shield
from qsne_jax.agent.semantic_cache import load_tables
from qsne_jax.compile_cache import enable_compilation_cache
from qsne_jax.config import replace
from qsne_jax.env.episodes import Controller
from qsne_jax.env.nav import NavEnv
from qsne_jax.evaluate.run import band_config
from qsne_jax.evaluate.stats import json_ready
from qsne_jax.evaluate.trials import VALIDATION_KEY_BASE, evaluator
from qsne_jax.provenance import provenance
from qsne_jax.train.run_folder import load_params

ROOT = Path(__file__).resolve().parent.parent
OUT = ROOT / "experiments" / "results" / "diagnose_shield.json"


def probing_controller(cfg, tables) -> Controller:
    """The deterministic policy (shield off) with the shield's verdict on each command in aux:
    ``would`` (N,) it would replace it, ``clear_cmd_m`` / ``clear_still_m`` (N,) the arc
    clearance of the command and of standing still, ``dist`` (N,) the normalised distance to
    the replacement, ``v_mps`` (N,) the speed asked for."""
    s = cfg.sim

    def act(params, carry, state, first, key):
        carry, out = policy.act_batch(params, tables, carry, state.obs, first, key, cfg, deterministic=True)
        cmd, scan = out.action_exec, obs_layout.scan(out.obs_net)
        safe, would = policy.shield_batch(out.obs_net, cmd, cfg)
        clear = jax.vmap(lambda sc, c: shield.arc_clearance_m(shield.obstacle_points(sc), jnp.stack([c, jnp.zeros(2)])))(scan, cmd)
        dist = jnp.sqrt(jnp.sum(((safe - cmd) / jnp.array([s.max_v_mps, s.max_w_radps])) ** 2, axis=-1))
        return carry, cmd, dict(would=would, clear_cmd_m=clear[:, 0], clear_still_m=clear[:, 1],
                                dist=dist, v_mps=cmd[:, 0])

    return Controller(lambda n: policy.init_carry(cfg, (n,)), act)


def quantiles(x: np.ndarray) -> dict:
    if x.size == 0:
        return dict(n=0)
    q = np.quantile(x, [0.1, 0.25, 0.5, 0.75, 0.9])
    return dict(n=int(x.size), p10=float(q[0]), p25=float(q[1]), median=float(q[2]), p75=float(q[3]), p90=float(q[4]))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--run", required=True, help="a PPO run folder")
    ap.add_argument("--band", default="short", choices=["short", "long"])
    ap.add_argument("--trials", type=int, default=100)
    ap.add_argument("--name", help="entry name (default: the run folder's name and the band)")
    args = ap.parse_args()
    enable_compilation_cache()
    cfg, seeds, params, update = load_params(args.run)
    cfg = replace(band_config(cfg, args.band), agent={"shield": False})
    env, tables = NavEnv(cfg), load_tables(cfg)
    run = evaluator(env, probing_controller(cfg, tables), args.trials, VALIDATION_KEY_BASE)
    per_seed, pooled = [], {k: [] for k in ("clear_cmd_m", "clear_still_m", "dist", "v_mps")}
    near, outcome = [], {"success": [0, 0], "collision": [0, 0], "timeout": [0, 0]}
    for i, seed in enumerate(seeds):
        ep = run(jax.tree.map(lambda x: x[i], params))
        x, act = ep.extra, ep.active
        would = x["would"] & act
        per_seed.append(dict(seed=seed, steps=int(act.sum()), would_rate=float(would.sum() / max(act.sum(), 1)),
                             success=float(ep.success.mean()), collision=float(ep.collision.mean())))
        for k in pooled:
            pooled[k].append(x[k][would])
        # the robot already within the shield's margin: standing still is itself below it
        near.append((x["clear_still_m"][would] < shield.MARGIN_M).mean() if would.any() else 0.0)
        ended = np.where(ep.success, "success", np.where(ep.collision, "collision", "timeout"))
        for j in range(args.trials):
            outcome[ended[j]][0] += int(would[:, j].sum())
            outcome[ended[j]][1] += int(act[:, j].sum())
    entry = dict(
        name=args.name or f"{Path(args.run).name}_{args.band}", run=args.run, update=update, band=args.band,
        trials=args.trials, trial_keys=f"{VALIDATION_KEY_BASE} + i", seeds=seeds, margin_m=shield.MARGIN_M,
        per_seed=per_seed,
        would_rate=float(np.mean([s["would_rate"] for s in per_seed])),
        at_would_replace={k: quantiles(np.concatenate(v)) for k, v in pooled.items()},
        share_already_within_margin=float(np.mean(near)),
        would_rate_by_outcome={k: (w / n if n else None) for k, (w, n) in outcome.items()},
        steps_by_outcome={k: n for k, (_, n) in outcome.items()},
        command=" ".join(["python", "experiments/diagnose_shield.py"] + sys.argv[1:]),
        provenance=provenance(),
    )
    data = json.loads(OUT.read_text()) if OUT.exists() else {"entries": []}
    data["entries"] = [e for e in data["entries"] if e["name"] != entry["name"]] + [entry]
    data["provenance"] = entry["provenance"]  # the latest entry's
    OUT.write_text(json.dumps(json_ready(data), indent=1, allow_nan=False))
    print(json.dumps(json_ready({k: entry[k] for k in ("name", "would_rate", "at_would_replace",
                                                       "share_already_within_margin", "would_rate_by_outcome")}), indent=1))


if __name__ == "__main__":
    main()
