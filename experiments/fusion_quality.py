"""How close the fused scan (agent/scan_fusion.py) comes to the clean one, on moving robots.

Office, the standard degradation ("both"), 64 envs from fixed reset keys driven for 200 steps
by a fixed random command sequence (v ~ U(0, 1.5) m/s, w ~ U(-1, 1) rad/s, held 10 steps);
the fusion's motion comes from the odometry speeds of the observation, as in the agent. Per
setting (scans K, the window and tolerance are scan_fusion's constants): mean |error| of
min(r, 8 m) over all rays (a null counts as 8 m, "nothing seen") and over rays whose clean
range is < 2 m, and the rate of phantom obstacles (fused < 1 m where clean > 1.5 m) and of
missed ones (fused > clean + 0.5 m where clean < 1.5 m). Writes results/fusion_quality.json.

    python experiments/fusion_quality.py
"""

from __future__ import annotations

import json
import pathlib
import platform
import time

import jax
import jax.numpy as jnp

from qsne_jax import obs_layout
from qsne_jax.agent import scan_fusion
from qsne_jax.config import load_config
from qsne_jax.env.nav import NavEnv
from qsne_jax.env.rollout import rollout

NEAR_M = 8.0
ENVS, STEPS, HOLD = 64, 200, 10
OUT = pathlib.Path(__file__).parent / "results" / "fusion_quality.json"


def run(num_scans: int) -> dict:
    cfg = load_config("base")
    env = NavEnv(cfg)
    k_cmd = jax.random.key(3)
    u = jax.random.uniform(k_cmd, (STEPS // HOLD, ENVS, 2))
    cmds = jnp.repeat(jnp.stack([1.5 * u[..., 0], 2.0 * u[..., 1] - 1.0], -1), HOLD, axis=0)

    def episode(key, cmd):
        st = env.reset(key)
        fs = scan_fusion.init_state(num_scans)

        def act(u, st, a):  # the scripted command of the step; the fusion reads the scan before it
            fs, first = u
            obs = st.obs
            if num_scans:
                fs, fused = scan_fusion.step(fs, obs_layout.scan(obs), obs_layout.velocity(obs), first, cfg.sim.ctrl_dt_s)
            else:
                fused = obs_layout.scan(obs)
            return (fs, first), a, fused

        def record(u, st, a, fused, nxt):
            return nxt, (u[0], jnp.bool_(False)), (fused, st.info["clean_scan"], ~st.info["terminated"])

        _, out = rollout(act, env.step, record, st, (fs, jnp.bool_(True)), cmd)
        return out

    keys = jax.random.split(jax.random.key(11), ENVS)
    fused, clean, alive = jax.jit(jax.vmap(episode, (0, 1)))(keys, cmds)
    # count a step only while its episode has not ended (a crash freezes nothing: drop it)
    alive = jnp.cumprod(alive, axis=1).astype(bool)[..., None] & jnp.ones_like(clean, bool)
    near = lambda r: jnp.where(r >= 0, jnp.minimum(r, NEAR_M), NEAR_M)
    err = jnp.abs(near(fused) - near(clean))
    close = alive & (clean < 2.0)
    mean = lambda x, m: float(jnp.sum(jnp.where(m, x, 0)) / jnp.maximum(jnp.sum(m), 1))
    phantom = (fused >= 0) & (fused < 1.0) & (clean > 1.5)
    missed = ((fused < 0) | (fused > clean + 0.5)) & (clean < 1.5)
    return dict(
        scans=num_scans,
        mean_abs_err_m=mean(err, alive),
        mean_abs_err_close_m=mean(err, close),
        phantom_rate=mean(phantom, alive & (clean > 1.5)),
        missed_rate=mean(missed, alive & (clean < 1.5)),
        samples=int(jnp.sum(alive[..., 0])),
    )


def main() -> None:
    rows = []
    for k in (0, 1, 2, 3, 4):
        t0 = time.time()
        row = run(k)
        row["wall_s"] = round(time.time() - t0, 1)
        rows.append(row)
        print(json.dumps(row))
    OUT.parent.mkdir(exist_ok=True)
    OUT.write_text(json.dumps(dict(
        machine=f"{platform.machine()} {jax.devices()[0].platform}, jax {jax.__version__}",
        envs=ENVS, steps=STEPS, window_rays=scan_fusion.WINDOW_RAYS, inlier_tol_m=scan_fusion.INLIER_TOL_M,
        rows=rows), indent=1))
    print("wrote", OUT)


if __name__ == "__main__":
    main()
