"""Statevector parameterised quantum circuit (paper 2.4), pure JAX, complex64.

Circuit on n wires, L variational layers:
  |0...0> -> RX(theta_q) on every wire (angle encoding)
          -> L x [ RX(w[l, q, 0]) then RY(w[l, q, 1]) on every wire q;
                   CNOT(0, 1), CNOT(1, 2), ..., CNOT(n-2, n-1) in that order ]
  output <Z_q> for q = 0..n-1.

Wire ordering: PennyLane's. Wire 0 is the most significant bit of the basis index
(|b_0 b_1 ... b_{n-1}> has index sum_q b_q 2^(n-1-q)); the golden values of the authors'
PennyLane circuit (tests/agent/test_pqc.py) check this.

How it is computed, and why: RX encoding of |0> is a product state, so the encoded state is a
Kronecker product of n two-vectors (no per-sample gates). The variational layers are shared by
the whole batch. Two paths, same numbers:
  statewise  each layer's rotations kron(A, C) (A: first n/2 wires, C: the rest) act on the
             state reshaped to a 2^(n/2) x 2^(n/2) matrix as A Psi C^T, then the CNOT chain is a
             fixed permutation of amplitudes. Cheapest for one circuit and small batches
             (~0.05 ms for one 6-qubit, 4-layer circuit here); ``expectations`` uses it.
  unitary    the layers' 2^n x 2^n unitaries are built once and multiplied into one circuit
             unitary; a batch then costs one (B, 2^n) x (2^n, 2^n) matmul (1.5-1.8 ms at batch
             1024 vs ~3.5 ms statewise). ``expectations_batch`` uses it from
             ``UNITARY_MIN_BATCH`` circuits up.

Inputs to wires (``wire_inputs``): the aggregate has six channels
u = [front, right, rear, left, rho, beta].
  n = 6: one channel per wire, in that order.
  n = 4: [front, right, left, beta]: drops rear (the Husky's v is in [0, 2] m/s, it never
         reverses) and rho (steering needs the bearing; the goal-reached test is the env's).
  n = 8: the six channels then two ancilla wires with u = 0 (RX(0) = I: they start in |0>);
         sitting at the end of the CNOT chain they collect correlations of all six inputs.
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np

SUPPORTED_QUBITS = (4, 6, 8)
_N4_CHANNELS = np.array([0, 1, 3, 5], dtype=np.int32)  # front, right, left, beta


def wire_inputs(u6: jnp.ndarray, n_qubits: int) -> jnp.ndarray:
    """Map the (..., 6) aggregate to (..., n_qubits) per-wire inputs (see module docstring)."""
    if n_qubits == 6:
        return u6
    if n_qubits == 4:
        return u6[..., _N4_CHANNELS]
    if n_qubits == 8:
        pad = jnp.zeros(u6.shape[:-1] + (2,), u6.dtype)
        return jnp.concatenate([u6, pad], axis=-1)
    raise ValueError(f"n_qubits must be one of {SUPPORTED_QUBITS}, got {n_qubits}")


@functools.lru_cache(maxsize=None)
def cnot_chain_perm(n: int) -> np.ndarray:
    """(2^n,) int32 index map of the CNOT chain: new_state[b] = state[perm[b]].

    CNOT(c, t) maps basis |b> to |b xor (b_c << pos(t))>; it is an involution, so as a map on
    amplitudes new[b] = old[f(b)]. Gates applied in order (0,1), (1,2), ... compose as
    perm = f_01(f_12(...f_{n-2,n-1}(b))).
    """
    idx = np.arange(2**n, dtype=np.int64)

    def bit(b, q):  # value of wire q in basis index b (wire 0 = most significant)
        return (b >> (n - 1 - q)) & 1

    perm = idx.copy()
    for c in reversed(range(n - 1)):  # innermost (applied last) first
        t = c + 1
        perm = perm ^ (bit(perm, c) << (n - 1 - t))
    return perm.astype(np.int32)


@functools.lru_cache(maxsize=None)
def z_signs(n: int) -> np.ndarray:
    """(2^n, n) float32: +1 where wire q is 0 in basis index b, -1 where it is 1."""
    b = np.arange(2**n)[:, None]
    q = np.arange(n)[None, :]
    return (1.0 - 2.0 * ((b >> (n - 1 - q)) & 1)).astype(np.float32)


def _rx(a: jnp.ndarray) -> jnp.ndarray:
    """(...,) angles -> (..., 2, 2) complex64 RX(a) = exp(-i a X / 2)."""
    c = jnp.cos(a / 2).astype(jnp.complex64)
    s = jnp.sin(a / 2).astype(jnp.complex64)
    return jnp.stack([jnp.stack([c, -1j * s], -1), jnp.stack([-1j * s, c], -1)], -2)


def _ry(a: jnp.ndarray) -> jnp.ndarray:
    """(...,) angles -> (..., 2, 2) complex64 RY(a) = exp(-i a Y / 2)."""
    c = jnp.cos(a / 2).astype(jnp.complex64)
    s = jnp.sin(a / 2).astype(jnp.complex64)
    return jnp.stack([jnp.stack([c, -s], -1), jnp.stack([s, c], -1)], -2)


_LETTERS = "abcdefghijklmnopqrstuvwxyz"


def _kron_all(mats: jnp.ndarray) -> jnp.ndarray:
    """(..., n, 2, 2) -> (..., 2^n, 2^n) Kronecker product, wire 0 the most significant factor.

    One einsum (small XLA graph, fast to compile) instead of a chain of n - 1 krons.
    """
    n = mats.shape[-3]
    rows, cols = _LETTERS[:n], _LETTERS[n : 2 * n]
    spec = ",".join(f"...{r}{c}" for r, c in zip(rows, cols)) + f"->...{rows}{cols}"
    out = jnp.einsum(spec, *[mats[..., q, :, :] for q in range(n)])
    return out.reshape(mats.shape[:-3] + (2**n, 2**n))


def circuit_unitary(weights: jnp.ndarray, entangle: bool = True) -> jnp.ndarray:
    """The variational part as one (2^n, 2^n) complex64 unitary, U = U_{L-1} ... U_0.

    Args:
      weights: (L, n, 2) rad; [..., 0] is the RX angle, [..., 1] the RY angle.
      entangle: False drops the CNOT chains (product circuit, for closed-form tests).
    """
    n_layers, n, _ = weights.shape
    rot = _ry(weights[..., 1]) @ _rx(weights[..., 0])  # (L, n, 2, 2): RX first, then RY
    layers = _kron_all(rot)  # (L, 2^n, 2^n)
    if entangle:
        layers = layers[:, cnot_chain_perm(n), :]  # CNOT chain after the rotations
    u = layers[0]
    for l in range(1, n_layers):
        u = layers[l] @ u
    return u


def encode(theta: jnp.ndarray) -> jnp.ndarray:
    """(..., n) angles -> (..., 2^n) complex64 product state  (x)_q RX(theta_q)|0>."""
    amp = jnp.stack(
        [jnp.cos(theta / 2).astype(jnp.complex64), -1j * jnp.sin(theta / 2).astype(jnp.complex64)],
        axis=-1,
    )  # (..., n, 2)
    state = amp[..., 0, :]
    for q in range(1, theta.shape[-1]):
        state = (state[..., :, None] * amp[..., q, None, :]).reshape(state.shape[:-1] + (-1,))
    return state


# Measured crossover (6 qubits, 4 layers, 2-core CPU, p10 of 300 calls): statewise 0.57 vs
# unitary 0.73 ms forward at batch 256, but 1.95 vs 1.64 ms for the gradient; unitary wins both
# from 512 (1.2 vs 1.7 ms forward).
UNITARY_MIN_BATCH = 256


def _apply_statewise(psi: jnp.ndarray, weights: jnp.ndarray, entangle: bool) -> jnp.ndarray:
    """Apply the variational layers to each state: psi (B, 2^n) -> (B, 2^n).

    A layer's rotations are kron(A, C), A the kron of the first h = n // 2 wires' 2x2 gates and
    C of the rest; on the state reshaped to a (2^h, 2^(n-h)) matrix Psi it acts as A Psi C^T.
    Two small matmuls per layer instead of n per-wire contractions: 2-3x faster here (fewer
    kernels, no transposes), and no 2^n x 2^n matrix is ever built.
    """
    n_layers, n, _ = weights.shape
    h = n // 2
    b = psi.shape[0]
    rot = _ry(weights[..., 1]) @ _rx(weights[..., 0])  # (L, n, 2, 2): RX first, then RY
    a = _kron_all(rot[:, :h])  # (L, 2^h, 2^h)
    c = _kron_all(rot[:, h:])  # (L, 2^(n-h), 2^(n-h))
    perm = cnot_chain_perm(n)
    for l in range(n_layers):
        m = jnp.einsum("ij,bjk,lk->bil", a[l], psi.reshape(b, 2**h, 2 ** (n - h)), c[l])
        psi = m.reshape(b, -1)
        if entangle:
            psi = psi[:, perm]
    return psi


def expectations_batch(
    theta: jnp.ndarray, weights: jnp.ndarray, entangle: bool = True, method: str = "auto"
) -> jnp.ndarray:
    """<Z_q> for a batch sharing one set of weights.

    Args:
      theta: (B, n) encoding angles in rad.
      weights: (L, n, 2) rad.
      method: "unitary" (one shared 2^n x 2^n circuit unitary, one matmul for the batch),
        "statewise" (layers applied to each state), or "auto": unitary from
        ``UNITARY_MIN_BATCH`` circuits up (B is static, so this is a trace-time choice).
    Returns:
      (B, n) float32 in [-1, 1].
    """
    if method == "auto":
        method = "unitary" if theta.shape[0] >= UNITARY_MIN_BATCH else "statewise"
    psi0 = encode(theta)
    if method == "unitary":
        psi = psi0 @ circuit_unitary(weights, entangle).T  # row-vector form of psi' = U psi
    elif method == "statewise":
        psi = _apply_statewise(psi0, weights, entangle)
    else:
        raise ValueError(f"method must be auto, unitary or statewise, got {method!r}")
    probs = jnp.real(psi) ** 2 + jnp.imag(psi) ** 2
    return probs @ z_signs(theta.shape[-1])


def expectations(theta: jnp.ndarray, weights: jnp.ndarray, entangle: bool = True) -> jnp.ndarray:
    """<Z_q> of one circuit: theta (n,), weights (L, n, 2) -> (n,) float32.

    The statewise path (the cheap one for one circuit and, under ``jax.vmap``, for the small
    per-step batches of acting and of sequence replay). For one large batch sharing
    the weights call ``expectations_batch``. Differentiable by autodiff in both arguments.
    """
    return expectations_batch(theta[None, :], weights, entangle, method="statewise")[0]


def parameter_shift_grad(theta: jnp.ndarray, weights: jnp.ndarray) -> tuple[jnp.ndarray, jnp.ndarray]:
    """Jacobians of <Z> by the parameter-shift rule (paper 2.4), exact for RX / RY gates:

      d<Z_i>/d a = ( <Z_i>(a + pi/2) - <Z_i>(a - pi/2) ) / 2  for every gate angle a.

    Every encoding angle theta_q drives exactly one RX, and every weight one RX or RY, so the
    rule applies to each directly. 2 (n + 2 L n) circuits, evaluated as one batch per set.

    Args:
      theta: (n,) encoding angles; weights: (L, n, 2).
    Returns:
      d_theta: (n_out=n, n) with [i, q] = d<Z_i>/d theta_q;
      d_weights: (n, L, n, 2) with [i, l, q, k] = d<Z_i>/d w[l, q, k].
    """
    n = theta.shape[0]
    shift = jnp.pi / 2
    # Encoding angles: shifts share the weights, so one batched call.
    eye = jnp.eye(n, dtype=theta.dtype)
    plus = expectations_batch(theta[None, :] + shift * eye, weights)  # (n_shift, n_out)
    minus = expectations_batch(theta[None, :] - shift * eye, weights)
    d_theta = ((plus - minus) / 2).T  # (n_out, n)
    # Weights: each shifted weight set is its own circuit unitary.
    m = weights.size
    basis = jnp.eye(m, dtype=weights.dtype).reshape((m,) + weights.shape)
    f = jax.vmap(lambda w: expectations(theta, w))
    dw = (f(weights[None] + shift * basis) - f(weights[None] - shift * basis)) / 2  # (m, n_out)
    d_weights = dw.T.reshape((n,) + weights.shape)
    return d_theta, d_weights
