"""The rollout kernel against a plain Python loop of the same three pieces."""

import jax.numpy as jnp
import numpy as np

from qsne_jax.env.rollout import rollout


def test_kernel_is_the_python_loop_of_act_step_record():
    # a toy env: the state is a position, the action a velocity; the caller counts steps and
    # freezes the state once it passes 10 (what the episode runner does at an episode's end)
    def act(u, s, x):
        return u, 0.5 * s + x, s * x

    def env_step(s, a):
        return s + a

    def record(u, s, a, aux, nxt):
        kept = jnp.where(s > 10.0, s, nxt)
        return kept, u + 1, (s, a, aux, nxt)

    xs = jnp.array([1.0, 2.0, 0.5, 3.0, 1.0, 2.0])
    (s_end, n), (s_t, a_t, aux_t, nxt_t) = rollout(act, env_step, record, jnp.float32(1.0), 0, xs)

    s, want = 1.0, []
    for x in np.asarray(xs):
        a, aux = 0.5 * s + x, s * x
        nxt = s + a
        want.append((s, a, aux, nxt))
        s = s if s > 10.0 else nxt
    np.testing.assert_allclose(np.stack([s_t, a_t, aux_t, nxt_t], 1), np.array(want), rtol=1e-6)
    assert float(s_end) == np.float32(s) and int(n) == 6
    assert float(s_end) < float(nxt_t[-1])  # frozen: the last step's result was not carried


def test_length_without_xs():
    (s, u), out = rollout(lambda u, s, x: (u, 1.0, None), lambda s, a: s + a,
                          lambda u, s, a, aux, nxt: (nxt, u, s), jnp.float32(0.0), (), length=4)
    np.testing.assert_array_equal(out, [0.0, 1.0, 2.0, 3.0])
    assert float(s) == 4.0
