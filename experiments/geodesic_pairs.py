"""How often the straight line misleads: geodesic / straight-line distance of start-goal pairs,
and what the geodesic fields cost -> experiments/results/geodesic_pairs.json.

    python experiments/geodesic_pairs.py [--world office] [--layouts 4] [--pairs 20000] [--compile]

Pairs come from ``NavEnv.sample_start_goal`` (uniform layout, then start and goal as in
``reset``) for each start-goal range, the ratios over the pairs inside the range; the geodesic distance is the env's own reward potential at
the start (``env.progress_distance = "geodesic"``, sim/geodesic.py: 16-neighbour Dijkstra on a
0.25 m grid, robot half-width 0.35 m; it reads up to ~3 % + ~0.3 m long: the metric and doors
crossed through cell centres). Precompute time is measured cold (empty memo) per layout, wall
and process CPU; ``--compile`` also times jit(vmap(reset)) and jit(vmap(step)) in both modes
(the fields are embedded in the compiled program).
"""

from __future__ import annotations

import argparse
import json
import platform
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from qsne_jax.config import load_config
from qsne_jax.env.nav import NavEnv
from qsne_jax.sim import geodesic


def main(argv: list[str] | None = None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--world", default="office")
    ap.add_argument("--layouts", type=int, default=4)
    ap.add_argument("--pairs", type=int, default=20_000)
    ap.add_argument("--compile", action="store_true")
    ap.add_argument("--out", default=str(Path(__file__).resolve().parent / "results" / "geodesic_pairs.json"))
    args = ap.parse_args(argv)

    # the straight-line goal input, so only the progress distance decides whether fields are built
    base = [f"world.name={args.world}", f"world.num_layouts={args.layouts}", "env.goal_input=goal"]
    geodesic._CACHE.clear()
    t_wall, t_cpu = time.perf_counter(), time.process_time()
    env = NavEnv(load_config(None, base + ["env.progress_distance=geodesic"]))
    build = dict(wall_s=time.perf_counter() - t_wall, cpu_s=time.process_time() - t_cpu)
    t_wall = time.perf_counter()
    NavEnv(load_config(None, base + ["env.progress_distance=geodesic"]))
    build["rebuild_memoised_wall_s"] = time.perf_counter() - t_wall
    t_wall = time.perf_counter()
    NavEnv(load_config(None, base + ["env.progress_distance=euclidean"]))
    build["euclidean_build_wall_s"] = time.perf_counter() - t_wall
    per_layout = []
    for wd, g in zip(env.worlds, env.arrays.goal_cells_np):
        t_wall, t_cpu = time.perf_counter(), time.process_time()
        geodesic.goal_fields(wd.occupancy, wd.cell_m, g)
        per_layout.append(dict(wall_s=time.perf_counter() - t_wall, cpu_s=time.process_time() - t_cpu))
    out: dict = dict(
        world=args.world, layouts=args.layouts, goal_cells=int(env.geo_fields.shape[1]),
        field_shape=list(env.geo_fields.shape), field_dtype=str(env.geo_fields.dtype),
        field_mb=env.geo_fields.nbytes / 1e6, float32_mb=env.geo_fields.size * 4 / 1e6,
        step_mm=env.geo_step_m * 1e3, build=build, fields_per_layout=per_layout,
        machine=f"{platform.machine()} {platform.processor() or ''} ({jax.devices()[0].platform})".strip(),
        ranges={},
    )

    for lo, hi in ((3.0, 15.0), (1.5, 5.0)):
        e = NavEnv(load_config(None, base + ["env.progress_distance=geodesic", f"world.start_goal_min_m={lo}",
                                             f"world.start_goal_max_m={hi}"]))

        @jax.jit
        @jax.vmap
        def pair(key):
            k_l, k_sg = jax.random.split(key)
            layout = jax.random.randint(k_l, (), 0, args.layouts)
            start, goal, gi = e.sample_start_goal(k_sg, layout)
            return jnp.linalg.norm(goal - start[:2]), e.progress_distance(layout, gi, goal, start[:2])

        straight, geo = map(np.asarray, pair(jax.random.split(jax.random.PRNGKey(0), args.pairs)))
        # the sampler falls back to the candidate nearest the range when none of its 64 is in it
        inside = (straight >= lo) & (straight <= hi)
        ratio = geo[inside] / straight[inside]
        out["ranges"][f"{lo}-{hi}"] = dict(
            pairs=args.pairs, in_range=float(inside.mean()),
            frac_ratio_gt_1_5=float((ratio > 1.5).mean()), frac_ratio_gt_2=float((ratio > 2.0).mean()),
            median_ratio=float(np.median(ratio)), p90_ratio=float(np.quantile(ratio, 0.9)),
            max_ratio=float(ratio.max()),
        )

    if args.compile:
        comp = {}
        for mode in ("euclidean", "geodesic"):
            e = NavEnv(load_config(None, base + [f"env.progress_distance={mode}"]))
            keys = jax.random.split(jax.random.PRNGKey(0), 8)
            t = time.perf_counter()
            reset = jax.jit(jax.vmap(e.reset)).lower(keys).compile()
            t_reset = time.perf_counter() - t
            s = reset(keys)
            t = time.perf_counter()
            jax.jit(jax.vmap(e.step)).lower(s, jnp.zeros((8, 2))).compile()
            comp[mode] = dict(reset_compile_s=t_reset, step_compile_s=time.perf_counter() - t)
        out["compile_batch8"] = comp

    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(json.dumps(out, indent=2) + "\n")
    print(json.dumps(out, indent=2))
    return out


if __name__ == "__main__":
    main()
