"""The jitted particle filter (sim/localiser.py) beside Nav2's AMCL (the ``amcl`` bindings,
baselines/localise.py) on the same recorded streams: the same static map (the world's 0.1 m
occupancy grid), the same scans (clean and under the standard degradation), the same drifting
wheel odometry (sim/odometry.py DEFAULT_DRIFT), the same start (the true start pose with Nav2's
initial covariance), both settings (the paper's and Nav2's). The streams are the mapping
experiment's scripted exploration routes (mapping/pipeline.py ``record_world``: pure pursuit on
the true pose, ~1 m/s, 5-15 min of driving), so neither localiser steers the robot.

Both filters differ in their sensor model (ours: the likelihood field; the bindings: Nav2's beam
model) and in particle handling (ours a fixed count, the bindings KLD-adaptive between min and
max): this is a check that ours localises as well as the reference does, not that it is the
same code.

    python experiments/localiser_check.py [--worlds office indoor outdoor parking] [--trials 3]

Writes experiments/results/localiser_check.json: per world, condition, settings and localiser
the position error (m) over every step of every trial (mean, median, p95, max), at each trial's
end, and the share of steps more than 0.5 m off; the JAX filter's time per update for a batch
of 32 envs (jitted, best of 5) with the load average.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from qsne_jax.baselines.localise import Amcl
from qsne_jax.config import load_config
from qsne_jax.evaluate.stats import json_ready
from qsne_jax.mapping.pipeline import MappingSettings, record_world
from qsne_jax.sim import lidar, localiser, odometry
from qsne_jax.sim.worlds import build_world
from qsne_jax.provenance import provenance


ROOT = Path(__file__).resolve().parent.parent
ODOM_SEED = 5000


def jax_track(field, cell_m, start, odom, ranges, s, key) -> np.ndarray:
    """(T, 3) estimates of the jitted filter along one stream: odometry (T, 3), ranges (T, 720);
    ``field`` the map's ``localiser.log_likelihood_field`` for ``s``."""
    def step(f, x):
        k, o, r = x
        f = localiser.update(k, f, o, r, field, cell_m, s, 30.0, ranges.shape[-1])
        return f, f.estimate

    f0 = localiser.init(key, jnp.asarray(start, jnp.float32), s)
    keys = jax.random.split(jax.random.fold_in(key, 1), len(odom))
    _, est = jax.lax.scan(step, f0, (keys, jnp.asarray(odom, jnp.float32), jnp.asarray(ranges, jnp.float32)))
    return np.asarray(est, np.float64)


def nav2_track(occ, cell_m, start, true, odom, ranges, s) -> np.ndarray:
    angles = np.asarray(lidar.ray_angles_rad(ranges.shape[-1]), np.float64)
    pf = Amcl(occ, cell_m, angles, 30.0, start, s)
    return np.stack([pf.update(t, o, r) for t, o, r in zip(true, odom, ranges)])


def errors(est: np.ndarray, true: np.ndarray) -> np.ndarray:
    return np.hypot(*(est[:, :2] - true[:, :2]).T)


def describe_errors(per_trial: list[np.ndarray]) -> dict:
    allv = np.concatenate(per_trial)
    return dict(mean_m=float(allv.mean()), median_m=float(np.median(allv)), p95_m=float(np.percentile(allv, 95)),
                max_m=float(allv.max()), final_m=[float(e[-1]) for e in per_trial],
                lost_share=float((allv > 0.5).mean()), steps=int(allv.size))


def time_update(field, cell_m, s) -> dict:
    """ms per jitted filter update for 32 envs (every gate open: the worst case); ``field`` the
    map's ``localiser.log_likelihood_field`` for ``s``."""
    n = 32
    f = jax.vmap(lambda k: localiser.init(k, jnp.array([5.0, 5.0, 0.0]), s))(jax.random.split(jax.random.PRNGKey(0), n))
    f = f._replace(updates=jnp.zeros(n, jnp.int32))  # the first-scan gate: a full update each call
    fn = jax.jit(jax.vmap(lambda k, f, o, r: localiser.update(k, f, o, r, field, cell_m, s, 30.0, 720)))
    args = (jax.random.split(jax.random.PRNGKey(1), n), f, jnp.zeros((n, 3)), jnp.full((n, 720), 5.0))
    jax.block_until_ready(fn(*args))
    best = min((lambda t0: (jax.block_until_ready(fn(*args)), time.perf_counter() - t0)[1])(time.perf_counter())
               for _ in range(5))
    return dict(batch=n, particles=s.min_particles, beams=s.max_beams, ms_per_update=1e3 * best,
                load_avg_1min=os.getloadavg()[0])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--worlds", nargs="+", default=["office", "indoor", "outdoor", "parking"])
    ap.add_argument("--trials", type=int, default=3)
    ap.add_argument("--out", default=str(ROOT / "experiments" / "results" / "localiser_check.json"))
    args = ap.parse_args()
    base = load_config(None)
    out = dict(command=" ".join(["python", "experiments/localiser_check.py"] + sys.argv[1:]), trials=args.trials,
               drift="DEFAULT_DRIFT", degradation="both (p_drop 0.5, p_noise 0.5, sigma 2 m)",
               start="true start pose, Nav2's initial covariance (0.5 m, 0.26 rad)",
               provenance=provenance(), worlds={})
    for world in args.worlds:
        t0 = time.time()
        rec, _, _ = record_world(base, world, [], MappingSettings(trials=args.trials, pose_modes=("gt",)))
        w = build_world(world, 0)
        # the sensor model's table depends on the map and the settings only: once per world
        fields = {sname: jnp.asarray(localiser.log_likelihood_field(w.occupancy, w.cell_m, s, 30.0))
                  for sname, s in localiser.AMCL_SETTINGS.items()}
        res = out["worlds"].setdefault(world, {})
        for cond in ("clean", "degraded"):
            for sname, s in localiser.AMCL_SETTINGS.items():
                errs = {"jax": [], "nav2": []}
                for i in range(args.trials):
                    steps = int(np.argmax(rec.route_done[i])) or rec.pose.shape[1]  # the route's end
                    true = rec.pose[i, :steps].astype(np.float64)
                    odom = odometry.drift_odometry(true, odometry.DEFAULT_DRIFT, ODOM_SEED + i)
                    ranges = rec.clean_m[i, :steps] if cond == "clean" else rec.noisy_m[i, :steps]
                    errs["jax"].append(errors(jax_track(fields[sname], w.cell_m, true[0], odom, ranges, s,
                                                        jax.random.PRNGKey(i)), true))
                    errs["nav2"].append(errors(nav2_track(w.occupancy, w.cell_m, true[0], true, odom, ranges, s), true))
                    errs.setdefault("odometry", []).append(errors(odom, true))
                res[f"{cond}|{sname}"] = {k: describe_errors(v) for k, v in errs.items()}
                line = ", ".join(f"{k} mean {v['mean_m']:.2f} p95 {v['p95_m']:.2f} m" for k, v in res[f"{cond}|{sname}"].items())
                print(f"{world} {cond} {sname}: {line}", flush=True)
        res["wall_s"] = round(time.time() - t0, 1)
        Path(args.out).write_text(json.dumps(json_ready(out), indent=1, allow_nan=False))
    out["cost"] = {name: time_update(fields[name], w.cell_m, s) for name, s in localiser.AMCL_SETTINGS.items()}
    Path(args.out).write_text(json.dumps(json_ready(out), indent=1, allow_nan=False))
    print(f"wrote {args.out}: {out['cost']}")


if __name__ == "__main__":
    main()
