"""PQC cost per circuit: this package's JAX statevector vs PennyLane default.qubit, same run.

    python experiments/bench_pqc.py [--repeats 20] [--qubits 6] [--layers 4] [--no-pennylane]

Writes experiments/results/bench_pqc.json and prints a table. Rows: implementation, operation
(forward: <Z> of every circuit; gradient: d(sum <Z>)/d(theta, weights) by reverse-mode autodiff,
or the full Jacobian by the parameter-shift rule), JAX path (statewise: gates applied to each
state; unitary: one shared circuit unitary and one matmul for the batch; the agent picks
statewise for single circuits and small batches, ``expectations_batch`` unitary from 256 up), batch (circuits per call), median ms per call over ``repeats``
timed calls after warm-up, and microseconds per circuit. The paper reports 7.1 ms per PQC call
(PennyLane, batch 1, i7-12700H). PennyLane is the optional ``bench`` extra
(``pip install -e '.[bench]'``); without it those rows are reported as unavailable.
"""

from __future__ import annotations

import argparse
import functools
import json
import os
import platform
import statistics
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from qsne_jax.agent import pqc

OUT = Path(__file__).resolve().parent / "results" / "bench_pqc.json"


def timeit(fn, repeats: int, warmup: int = 2) -> float:
    """Median wall time of fn() in ms; fn must block until its result is ready."""
    for _ in range(warmup):
        fn()
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append((time.perf_counter() - t0) * 1e3)
    return statistics.median(times)


def bench_jax(n: int, L: int, batches: list[int], repeats: int, rng) -> list[dict]:
    rows = []
    w = jnp.asarray(rng.normal(0, 0.1, (L, n, 2)), jnp.float32)
    ps = jax.jit(jax.vmap(pqc.parameter_shift_grad, (0, None)))
    for b in batches:
        theta = jnp.asarray(rng.uniform(0, np.pi, (b, n)), jnp.float32)
        ops = []
        for method in ("statewise", "unitary"):
            fwd = jax.jit(functools.partial(pqc.expectations_batch, method=method))
            grad = jax.jit(jax.grad(lambda t, w, m=method: jnp.sum(pqc.expectations_batch(t, w, method=m)), argnums=(0, 1)))
            ops.append((method, "forward", lambda f=fwd: jax.block_until_ready(f(theta, w)), repeats))
            ops.append((method, "gradient (autodiff)", lambda g=grad: jax.block_until_ready(g(theta, w)), repeats))
        ops.append(("statewise", "gradient (parameter shift)", lambda: jax.block_until_ready(ps(theta, w)), max(3, repeats // 4)))
        for method, op, f, reps in ops:
            ms = timeit(f, reps)
            rows.append(dict(impl=f"qsne_jax {method}", op=op, batch=b, ms_per_call=ms,
                             us_per_circuit=1e3 * ms / b, repeats=reps))
            print_row(rows[-1])
    return rows


def pennylane_circuit(qml, n: int, L: int, diff_method: str | None, interface: str | None = "autograd"):
    dev = qml.device("default.qubit", wires=n)

    @qml.qnode(dev, interface=interface, diff_method=diff_method)
    def circuit(theta, w):
        # theta: (n,) or (B, n) (PennyLane parameter broadcasting), w: (L, n, 2)
        for q in range(n):
            qml.RX(theta[..., q], wires=q)
        for l in range(L):
            for q in range(n):
                qml.RX(w[l, q, 0], wires=q)
                qml.RY(w[l, q, 1], wires=q)
            for q in range(n - 1):
                qml.CNOT(wires=[q, q + 1])
        return [qml.expval(qml.PauliZ(q)) for q in range(n)]

    return circuit


def bench_pennylane(n: int, L: int, batches: list[int], repeats: int, rng) -> tuple[list[dict], dict]:
    try:
        import pennylane as qml
        from pennylane import numpy as pnp
    except ImportError as e:
        return [], {"available": False, "reason": f"pennylane not importable: {e}"}
    info = {"available": True, "version": qml.__version__, "device": "default.qubit",
            "interface": "forward: none (plain numpy, the fastest here); gradients: autograd"}
    rows = []
    w_np = rng.normal(0, 0.1, (L, n, 2))
    plain = pennylane_circuit(qml, n, L, None, None)
    bp = pennylane_circuit(qml, n, L, "backprop")
    psr = pennylane_circuit(qml, n, L, "parameter-shift")

    def stacked(circ):
        return lambda t, w: pnp.sum(pnp.stack(circ(t, w)))

    for b in batches:
        theta_np = rng.uniform(0, np.pi, (b, n)) if b > 1 else rng.uniform(0, np.pi, n)
        t_var = pnp.array(theta_np, requires_grad=True)
        w_var = pnp.array(w_np, requires_grad=True)
        reps = repeats if b == 1 else max(3, repeats // 5)
        ops = [("forward", lambda: plain(theta_np, w_np), reps),
               ("gradient (autodiff)", lambda: qml.grad(stacked(bp), argnums=[0, 1])(t_var, w_var), max(3, reps // 2))]
        if b == 1:  # parameter shift runs 2 circuits per angle: only the batch-1 row is affordable
            ops.append(("gradient (parameter shift)",
                        lambda: qml.grad(stacked(psr), argnums=[0, 1])(t_var, w_var), 3))
        for op, f, r in ops:
            ms = timeit(f, r, warmup=1)
            rows.append(dict(impl="pennylane default.qubit", op=op, batch=b, ms_per_call=ms,
                             us_per_circuit=1e3 * ms / b, repeats=r))
            print_row(rows[-1])
    # agreement on a batch
    theta = rng.uniform(0, np.pi, (16, n))
    ref = np.stack([np.array(plain(t, w_np)) for t in theta])
    ours = np.asarray(pqc.expectations_batch(jnp.asarray(theta, jnp.float32), jnp.asarray(w_np, jnp.float32)))
    info["max_abs_diff_vs_qsne_jax"] = float(np.max(np.abs(ref - ours)))
    return rows, info


def print_row(r: dict) -> None:
    print(f"{r['impl']:<28}{r['op']:<28}{r['batch']:>6}{r['ms_per_call']:>12.3f}{r['us_per_circuit']:>14.2f}", flush=True)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--repeats", type=int, default=20)
    ap.add_argument("--qubits", type=int, default=6)
    ap.add_argument("--layers", type=int, default=4)
    ap.add_argument("--batches", type=int, nargs="+", default=[1, 1024])
    ap.add_argument("--no-pennylane", action="store_true")
    ap.add_argument("--out", type=Path, default=OUT)
    args = ap.parse_args()
    rng = np.random.default_rng(0)
    print(f"{'implementation':<28}{'operation':<28}{'batch':>6}{'ms/call':>12}{'us/circuit':>14}")
    rows = bench_jax(args.qubits, args.layers, args.batches, args.repeats, rng)
    if args.no_pennylane:
        pl_rows, pl_info = [], {"available": False, "reason": "--no-pennylane"}
    else:
        pl_rows, pl_info = bench_pennylane(args.qubits, args.layers, args.batches, args.repeats, rng)
    if not pl_info["available"]:
        print(f"PennyLane: unavailable ({pl_info['reason']})")
    else:
        print(f"PennyLane {pl_info['version']} agrees with qsne_jax to {pl_info['max_abs_diff_vs_qsne_jax']:.1e}")
    result = {
        "what": "PQC cost per call and per circuit, qsne_jax statevector vs PennyLane default.qubit",
        "command": "python experiments/bench_pqc.py " + " ".join(
            f"--{k.replace('_', '-')} {v}" if not isinstance(v, list) else f"--{k} {' '.join(map(str, v))}"
            for k, v in vars(args).items() if k not in ("out", "no_pennylane")),
        "circuit": {"qubits": args.qubits, "layers": args.layers, "trainable_angles": 2 * args.qubits * args.layers},
        "timing": "median ms over `repeats` calls after warm-up (JAX: jitted, compile excluded, block_until_ready)",
        "paper_ms_per_call": 7.1,
        "machine": {"platform": platform.platform(), "processor": platform.processor(), "cpus": os.cpu_count(),
                    "load_average_1_5_15min": os.getloadavg(),
                    "jax": jax.__version__, "jax_backend": jax.default_backend()},
        "pennylane": pl_info,
        "rows": rows + pl_rows,
    }
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(result, indent=2) + "\n")
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
