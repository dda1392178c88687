"""Statevector PQC vs golden values of the authors' PennyLane circuit, an independent numpy
gate-by-gate simulator, closed forms, and the parameter-shift rule."""

import functools
import itertools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from qsne_jax.agent import pqc

expectations = jax.jit(pqc.expectations, static_argnums=2)
batch = jax.jit(pqc.expectations_batch)
batch_m = jax.jit(lambda t, w, m: pqc.expectations_batch(t, w, True, m), static_argnums=2)


def golden_weights():
    l = np.arange(4)[:, None, None]
    q = np.arange(6)[None, :, None]
    k = np.arange(2)[None, None, :]
    return (0.1 * (l + 1) + 0.05 * q - 0.2 * k).astype(np.float32)


GOLDEN = [  # authors-code-notes.md, PennyLane float64
    (np.arange(1, 7) / 10, golden_weights(),
     [0.7696639128, 0.5259784727, 0.2773473289, 0.2196578315, 0.0401021707, -0.1456567819]),
    (np.zeros(6), golden_weights(),
     # The notes print <Z_3> = 0.3793173600: a dropped digit. PennyLane 0.45.1 default.qubit
     # (float64) and the numpy simulator below both give 0.3793317360 for this circuit.
     [0.8099103316, 0.6616780287, 0.5199275869, 0.3793317360, 0.1797127650, 0.0144880251]),
    (np.arange(1, 7) / 10, np.zeros((4, 6, 2), np.float32),
     [0.9510565163, 0.8090169944, 0.5877852523, 0.3090169944, 0.0, -0.25]),
]


@pytest.mark.parametrize("u,w,want", GOLDEN)
def test_golden_values_of_the_authors_circuit(u, w, want):
    got = expectations(jnp.asarray(np.pi * u, jnp.float32), jnp.asarray(w), True)
    np.testing.assert_allclose(np.asarray(got), want, atol=1e-5)


# --- independent reference: dense gate-by-gate numpy simulator, complex128 -------------------

I2 = np.eye(2)
X = np.array([[0, 1], [1, 0]], complex)
P0 = np.diag([1, 0]).astype(complex)
P1 = np.diag([0, 1]).astype(complex)


def np_rx(a):
    return np.array([[np.cos(a / 2), -1j * np.sin(a / 2)], [-1j * np.sin(a / 2), np.cos(a / 2)]])


def np_ry(a):
    return np.array([[np.cos(a / 2), -np.sin(a / 2)], [np.sin(a / 2), np.cos(a / 2)]], complex)


def full(ops):  # list of n 2x2 ops, wire 0 most significant
    return functools.reduce(np.kron, ops)


def np_gate(g, q, n):
    return full([g if i == q else I2 for i in range(n)])


def np_cnot(c, t, n):
    a = full([P0 if i == c else I2 for i in range(n)])
    b = full([P1 if i == c else (X if i == t else I2) for i in range(n)])
    return a + b


def np_circuit(theta, w, entangle=True):
    n = len(theta)
    psi = np.zeros(2**n, complex)
    psi[0] = 1
    for q in range(n):
        psi = np_gate(np_rx(theta[q]), q, n) @ psi
    for l in range(w.shape[0]):
        for q in range(n):
            psi = np_gate(np_rx(w[l, q, 0]), q, n) @ psi
            psi = np_gate(np_ry(w[l, q, 1]), q, n) @ psi
        if entangle:
            for q in range(n - 1):
                psi = np_cnot(q, q + 1, n) @ psi
    probs = np.abs(psi) ** 2
    z = np.array([[1 - 2 * ((b >> (n - 1 - q)) & 1) for q in range(n)] for b in range(2**n)])
    return probs @ z


@pytest.mark.parametrize("n,L", [(4, 2), (6, 4), (8, 6), (4, 6), (8, 2)])
def test_matches_gate_by_gate_numpy_simulator(n, L):
    rng = np.random.default_rng(n * 10 + L)
    theta = rng.uniform(0, np.pi, n)
    w = rng.normal(0, 1.0, (L, n, 2))
    got = expectations(jnp.asarray(theta, jnp.float32), jnp.asarray(w, jnp.float32), True)
    want = np_circuit(theta, w)
    np.testing.assert_allclose(np.asarray(got), want, atol=2e-5)
    # both batch paths (shared circuit unitary / gate by gate) give the same numbers
    for method in ("unitary", "statewise"):
        b = batch_m(jnp.asarray(theta[None], jnp.float32), jnp.asarray(w, jnp.float32), method)
        np.testing.assert_allclose(np.asarray(b[0]), want, atol=2e-5)


def test_cnot_chain_permutation_equals_cnot_matrices():
    for n in (4, 6):
        m = functools.reduce(lambda acc, q: np_cnot(q, q + 1, n) @ acc, range(n - 1), np.eye(2**n))
        perm = pqc.cnot_chain_perm(n)
        np.testing.assert_array_equal(np.eye(2**n)[perm], m.real)


def test_product_state_closed_form_without_cnots():
    # Each wire alone: Bloch vector (0, 0, 1) rotated by R_x(theta), then R_x(a_l), R_y(b_l).
    def rot_x(a):
        return np.array([[1, 0, 0], [0, np.cos(a), -np.sin(a)], [0, np.sin(a), np.cos(a)]])

    def rot_y(a):
        return np.array([[np.cos(a), 0, np.sin(a)], [0, 1, 0], [-np.sin(a), 0, np.cos(a)]])

    rng = np.random.default_rng(3)
    n, L = 6, 4
    theta = rng.uniform(0, np.pi, n)
    w = rng.normal(0, 1, (L, n, 2))
    want = []
    for q in range(n):
        v = rot_x(theta[q]) @ np.array([0.0, 0.0, 1.0])
        for l in range(L):
            v = rot_y(w[l, q, 1]) @ (rot_x(w[l, q, 0]) @ v)
        want.append(v[2])
    got = expectations(jnp.asarray(theta, jnp.float32), jnp.asarray(w, jnp.float32), False)
    np.testing.assert_allclose(np.asarray(got), want, atol=1e-5)
    # and the simplest case: zero weights, <Z_q> = cos(theta_q)
    got0 = expectations(jnp.asarray(theta, jnp.float32), jnp.zeros((L, n, 2)), False)
    np.testing.assert_allclose(np.asarray(got0), np.cos(theta), atol=1e-6)


@pytest.mark.parametrize("n,L", [(4, 1), (6, 2)])
def test_cnot_chain_on_basis_states(n, L):
    # theta = pi * bits prepares |bits> (up to phase); with zero rotations the chain maps
    # b_q -> b_0 xor ... xor b_q (prefix parity); applied L times.
    bits = np.array(list(itertools.product([0, 1], repeat=n)))
    got = np.asarray(batch(jnp.asarray(np.pi * bits, jnp.float32), jnp.zeros((L, n, 2))))
    b = bits.copy()
    for _ in range(L):
        b = np.bitwise_xor.accumulate(b, axis=1)
    np.testing.assert_allclose(got, 1 - 2 * b, atol=1e-5)


def test_parameter_shift_equals_autodiff():
    for n, L in [(6, 4), (4, 2)]:
        rng = np.random.default_rng(n)
        theta = jnp.asarray(rng.uniform(0, np.pi, n), jnp.float32)
        w = jnp.asarray(rng.normal(0, 0.5, (L, n, 2)), jnp.float32)
        ps_theta, ps_w = jax.jit(pqc.parameter_shift_grad)(theta, w)
        ad_theta, ad_w = jax.jit(jax.jacrev(pqc.expectations, argnums=(0, 1)))(theta, w)
        assert ps_w.shape == (n, L, n, 2) and ps_theta.shape == (n, n)
        np.testing.assert_allclose(np.asarray(ps_w), np.asarray(ad_w), atol=1e-5)
        np.testing.assert_allclose(np.asarray(ps_theta), np.asarray(ad_theta), atol=1e-5)
        assert float(jnp.max(jnp.abs(ad_w))) > 1e-2  # not trivially zero


def test_vmap_and_batch_agree_with_single_calls():
    rng = np.random.default_rng(5)
    theta = jnp.asarray(rng.uniform(0, np.pi, (5, 6)), jnp.float32)
    w = jnp.asarray(rng.normal(0, 0.3, (4, 6, 2)), jnp.float32)
    vm = jax.jit(jax.vmap(pqc.expectations, (0, None)))(theta, w)
    b = batch_m(theta, w, "unitary")
    one = expectations(theta[3], w, True)
    np.testing.assert_allclose(np.asarray(vm), np.asarray(b), atol=1e-6)
    np.testing.assert_allclose(np.asarray(b[3]), np.asarray(one), atol=1e-6)


def test_wire_inputs_mapping():
    u = jnp.arange(6.0) / 10  # front, right, rear, left, rho, beta
    np.testing.assert_allclose(np.asarray(pqc.wire_inputs(u, 6)), np.asarray(u))
    np.testing.assert_allclose(np.asarray(pqc.wire_inputs(u, 4)), [0.0, 0.1, 0.3, 0.5])
    np.testing.assert_allclose(np.asarray(pqc.wire_inputs(u, 8)), [0, 0.1, 0.2, 0.3, 0.4, 0.5, 0, 0])
    with pytest.raises(ValueError):
        pqc.wire_inputs(u, 5)
