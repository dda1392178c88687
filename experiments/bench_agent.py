"""Agent step latency at batch 1 per component (like paper Table 1), parameter counts per variant,
and the semantic trigger rate under the paper's degradation.

    python experiments/bench_agent.py [--repeats 500] [--prototypes 1024] [--embed-in 384]

Writes experiments/results/bench_agent.json and prints tables. Every component is jitted on its
own and timed at batch 1 (median and p90 of ``repeats`` calls after warm-up, block_until_ready,
compile excluded); "full act" is the whole ``policy.act_batch`` step (semantic step, network,
sampling) as one jitted call, which is what a rollout or a robot runs. The per-component times
each include one jit dispatch (the "dispatch floor" row), so they add up to more than the fused
step. The paper's Table 1: 19.4 ms per step on board (PPO-LSTM 8.2, decoder 4.1, PQC 7.1 ms).

The semantic cache is the packaged one (qsne_jax/data/semantic_cache.npz) when it exists, else
(or with --synthetic) random prototypes and embeddings of the given sizes: the lookup cost
depends only on the sizes. The trigger rate is measured on a static 10 m x 10 m room
scan degraded by ``cfg.degrade`` (paper: both noise and dropout), 8 episodes of 300 steps.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from qsne_jax import obs_layout
from qsne_jax.agent import aggregate as agg
from qsne_jax.agent import nn, policy, pqc, semantic, semantic_cache
from qsne_jax.config import Config, load_config, replace

OUT = Path(__file__).resolve().parent / "results" / "bench_agent.json"


PAPER_VARIANTS = ("ppo_lstm", "pqc", "llm", "qsne")

def timeit(fn, repeats: int, warmup: int = 20) -> tuple[float, float, float]:
    """(median, p10, p90) wall time of fn() in ms. On a shared 2-core machine the median moves
    with other load; p10 is close to the uncontended cost."""
    for _ in range(warmup):
        fn()
    t = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        t.append((time.perf_counter() - t0) * 1e3)
    t.sort()
    return statistics.median(t), t[int(0.1 * (len(t) - 1))], t[int(0.9 * (len(t) - 1))]


def room_scan() -> np.ndarray:
    ang = np.arange(agg.NUM_RAYS) * 2 * np.pi / agg.NUM_RAYS
    return (5.0 / np.maximum(np.abs(np.cos(ang)), np.abs(np.sin(ang)))).astype(np.float32)


def example_obs(cfg: Config, key) -> jnp.ndarray:
    from qsne_jax.sim.degrade import degrade

    ranges, _ = degrade(key, jnp.asarray(room_scan()), cfg.degrade, cfg.lidar.range_max_m)
    return jnp.concatenate([ranges, jnp.array([4.0, 1.5, np.arctan2(1.5, 4.0), 0.5, 0.1], jnp.float32)])


def bench_components(cfg: Config, tables, repeats: int) -> list[dict]:
    e_in = tables.embeddings.shape[1]
    params = jax.jit(policy.init, static_argnums=(1, 2))(jax.random.key(0), cfg, e_in)
    obs = example_obs(cfg, jax.random.key(1))
    scan, d = obs_layout.scan(obs), obs_layout.odometry(obs)
    carry = policy.init_carry(cfg, (1,))
    key = jax.random.key(2)
    sem_state = semantic.init_state()
    sem_out = semantic.SemanticOut(*(jnp.asarray(x) for x in (3, True, False, False, False, False)))
    h = jnp.full((cfg.agent.lstm_size,), 0.1)
    lstm_state = nn.LSTMState(h, h)
    u = agg.aggregate(scan, d, cfg.lidar.range_max_m)
    theta = agg.encoding_angles(pqc.wire_inputs(u, cfg.agent.n_qubits))
    x = jnp.zeros((policy.lstm_input_dim(cfg),))
    act = policy.jit_act_batch(cfg)
    reset = jnp.zeros((1,), bool)

    comps = [
        ("dispatch floor (jit of x + 1)", jax.jit(lambda v: v + 1.0), (d,)),
        # the act step moves ~60 buffers (params, carry, outputs): this row is that fixed cost,
        # and a yardstick of how loaded the shared machine is during the run
        ("carry round trip (13-leaf AgentCarry identity)",
         jax.jit(lambda c: jax.tree_util.tree_map(lambda a: a + 0, c)), (carry,)),
        ("aggregation (sectors, trimmed means, goal)", jax.jit(lambda s, dd: agg.aggregate(s, dd, cfg.lidar.range_max_m)), (scan, d)),
        ("PQC (6 qubits, 4 layers)", jax.jit(pqc.expectations), (theta, params["encoder"]["weights"])),
        ("semantic step (summary, gate, key, lookup)",
         jax.jit(lambda st, o, k, tb: semantic.semantic_step(st, o, jnp.asarray(False), k, tb, cfg)),
         (sem_state, obs, key, tables)),
        ("semantic projection (E -> 256)", jax.jit(policy.semantic_embedding), (params, tables, sem_out)),
        ("LSTM(128) step", jax.jit(nn.lstm_apply), (params["lstm"], lstm_state, x)),
        ("policy + value heads", jax.jit(policy.heads), (params, h)),
        ("scan decoder (128 -> 256 -> 720)", jax.jit(lambda p, hh: policy.decoder(p, hh, cfg.lidar.range_max_m)), (params, h)),
        ("full act (one jitted step)", act, (params, tables, carry, obs[None], reset, key)),
    ]
    rows = []
    for name, f, args in comps:
        jax.block_until_ready(f(*args))
        med, p10, p90 = timeit(lambda: jax.block_until_ready(f(*args)), repeats)
        rows.append({"component": name, "median_ms": med, "p10_ms": p10, "p90_ms": p90})
        print(f"  {name:<46}{med:>10.4f}{p10:>10.4f}{p90:>10.4f}", flush=True)
    return rows


def bench_variants(cfg: Config, tables, repeats: int, batches=(1, 16)) -> list[dict]:
    rows = []
    e_in = tables.embeddings.shape[1]
    for name in PAPER_VARIANTS:
        # a variant is its config file's encoder and semantic mode, here on the bench's config
        v = load_config(name)
        c = replace(cfg, agent={"encoder": v.agent.encoder}, semantic={"mode": v.semantic.mode})
        params = jax.jit(policy.init, static_argnums=(1, 2))(jax.random.key(0), c, e_in)
        counts = policy.param_count(c, e_in)
        row = {"variant": name, "encoder": c.agent.encoder, "semantic": c.semantic.mode,
               "params_total": counts["total"], "params": counts}
        for b in batches:
            obs = jnp.broadcast_to(example_obs(c, jax.random.key(1)), (b, obs_layout.OBS_SIZE))
            carry = policy.init_carry(c, (b,))
            act = policy.jit_act_batch(c)
            args = (params, tables, carry, obs, jnp.zeros((b,), bool), jax.random.key(2))
            jax.block_until_ready(act(*args))
            med, p10, p90 = timeit(lambda: jax.block_until_ready(act(*args)), repeats)
            row[f"act_b{b}_median_ms"], row[f"act_b{b}_p10_ms"], row[f"act_b{b}_p90_ms"] = med, p10, p90
        rows.append(row)
        print(f"  {name:<10}{c.agent.encoder:<9}{c.semantic.mode:<8}{counts['total']:>10,d}"
              + "".join(f"{row[f'act_b{b}_median_ms']:>10.4f}{row[f'act_b{b}_p10_ms']:>9.4f}" for b in batches), flush=True)
    return rows


def trigger_rates(cfg: Config) -> list[dict]:
    scans = jnp.broadcast_to(jnp.asarray(room_scan()), (300, 8, agg.NUM_RAYS))
    rows = []
    for cond in ("clean", "both"):
        for mode in ("async", "sync", "throttled"):
            c = replace(cfg, degrade={"condition": cond}, semantic={"mode": mode})
            r = semantic.measure_trigger_rate(jax.random.key(0), scans, c)
            r.update(condition=cond, mode=mode)
            rows.append(r)
            print(f"  {cond:<7}{mode:<10}{r['gate_rate']:>10.3f}{r['variance_rate']:>10.3f}"
                  f"{r['issued_per_s']:>12.2f}{r['valid_fraction']:>10.3f}{r['held_fraction']:>10.3f}", flush=True)
    return rows


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--repeats", type=int, default=500)
    ap.add_argument("--prototypes", type=int, default=1024)
    ap.add_argument("--embed-in", type=int, default=384)
    ap.add_argument("--synthetic", action="store_true", help="synthetic cache even if the packaged one exists")
    ap.add_argument("--out", type=Path, default=OUT)
    args = ap.parse_args()
    cfg = Config()  # full QSNE (pqc encoder, async semantic), paper degradation
    cache_info = {"source": "synthetic", "prototypes": args.prototypes, "embed_in_dim": args.embed_in}
    tables = semantic.synthetic_tables(0, args.prototypes, args.embed_in)
    if not args.synthetic:
        try:
            tables = semantic_cache.load_tables(cfg)
            cache_info = {"source": str(semantic_cache.default_cache_path().name), "prototypes": int(tables.prototypes.shape[0]),
                          "embed_in_dim": int(tables.embeddings.shape[1])}
        except semantic_cache.CacheError as e:
            print(f"no packaged cache ({e}); using a synthetic one")
    print(f"semantic cache: {cache_info}")

    print(f"batch-1 latency per component, full QSNE (ms)        {'median':>10}{'p10':>10}{'p90':>10}")
    comps = bench_components(cfg, tables, args.repeats)
    print(f"\nvariants: parameters, act latency (ms)       {'params':>10}{'b=1 med':>10}{'p10':>9}{'b=16 med':>10}{'p10':>9}")
    variants = bench_variants(cfg, tables, max(50, args.repeats // 2))
    print(f"\nsemantic trigger rate (room scan)  {'gate':>10}{'variance':>10}{'queries/s':>12}{'e valid':>10}{'held':>10}")
    trig = trigger_rates(cfg)

    floor = comps[0]["median_ms"]
    parts = [r for r in comps[2:-1]]
    dominant = max(parts, key=lambda r: r["median_ms"])
    result = {
        "what": "batch-1 agent step latency per component, act latency and parameters per variant, trigger rates",
        "command": f"python experiments/bench_agent.py --repeats {args.repeats}"
                   + (f" --synthetic --prototypes {args.prototypes} --embed-in {args.embed_in}" if args.synthetic else ""),
        "timing": "median / p10 / p90 ms of `repeats` calls after warm-up; each component jitted alone (includes one dispatch); the machine is shared, see load_average",
        "paper_table1_ms": {"ppo_lstm_policy_value": 8.2, "decoder": 4.1, "pqc": 7.1, "total_on_board": 19.4},
        "target_ms_per_step": 0.5,
        "semantic_cache": cache_info,
        "machine": {"platform": platform.platform(), "cpus": os.cpu_count(), "jax": jax.__version__,
                    "load_average_1_5_15min": os.getloadavg(),
                    "jax_backend": jax.default_backend()},
        "components": comps,
        "dispatch_floor_ms": floor,
        "carry_round_trip_ms": comps[1]["median_ms"],
        "dominant_component": {"component": dominant["component"], "median_ms": dominant["median_ms"],
                               "above_floor_ms": dominant["median_ms"] - floor},
        "variants": variants,
        "trigger_rates": trig,
    }
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(result, indent=2) + "\n")
    print(f"\nfull act {comps[-1]['median_ms']:.3f} ms median, {comps[-1]['p10_ms']:.3f} ms p10 (target 0.5 ms); largest component: "
          f"{dominant['component']} {dominant['median_ms']:.3f} ms (dispatch floor {floor:.3f} ms)")
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
