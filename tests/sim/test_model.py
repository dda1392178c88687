"""sim/model.advance against MuJoCo's own mjx.step on the same model: the same poses and contact
distances up to the first contact, in a world with moving obstacles."""

import jax
import jax.numpy as jnp
import numpy as np

from qsne_jax.env.nav import NavEnv
from qsne_jax.sim import model
from qsne_jax.sim.mjx_quiet import mjx
from conftest import paper_config


def test_advance_is_mjx_step_until_a_contact():
    env = NavEnv(paper_config(["world.name=parking", "world.num_layouts=1"]))  # cars and pedestrians
    m = model.with_layout(env.mx, env.layouts, jnp.int32(0))
    start = np.asarray(env.arrays.free_cells[0][0])
    data0 = env.data0.replace(qpos=jnp.array([start[0], start[1], 0.3]))
    dt = float(env.mx.opt.timestep)

    def drive(step_fn):
        def sub(d, i):
            qvel = jnp.stack([1.5 * jnp.cos(d.qpos[2]), 1.5 * jnp.sin(d.qpos[2]), 0.4 * jnp.sin(0.05 * i)])
            d = env._mocap(d, jnp.int32(0), i * dt)
            return step_fn(d, qvel)

        return jax.jit(lambda d: jax.lax.scan(sub, d, jnp.arange(400)))(data0)

    def reference(d, qvel):
        d = mjx.step(m, d.replace(qvel=qvel))
        return d, (d.qpos, jnp.min(d._impl.contact.dist, initial=jnp.inf))

    def ours(d, qvel):
        d, dist = model.advance(m, d, qvel)
        return d, (d.qpos, dist)

    _, (q_ref, dist_ref) = drive(reference)
    _, (q, dist) = drive(ours)
    q_ref, dist_ref, q, dist = map(np.asarray, (q_ref, dist_ref, q, dist))
    hit = np.nonzero(dist_ref < 0)[0]
    assert hit.size, "the drive never touched an obstacle"
    first = hit[0]
    assert first > 20  # it drove a while first
    # the substep that finds the contact reports it alike; only its pose differs (mjx.step's
    # solver pushes the chassis back out, which advance leaves alone: the episode ends there)
    np.testing.assert_allclose(q[:first], q_ref[:first], rtol=0, atol=1e-5)
    np.testing.assert_allclose(dist[:first + 1], dist_ref[:first + 1], rtol=0, atol=1e-5)
    assert dist[first] < 0 and not np.allclose(q[first], q_ref[first], atol=1e-3)
    # and the pose really moved as commanded: qpos + qvel dt per substep, 1.5 m/s forward
    step_m = np.linalg.norm(np.diff(q[:first, :2], axis=0), axis=1)
    np.testing.assert_allclose(step_m, 1.5 * dt, rtol=1e-4)
