"""The observation layout module against what the env emits, and no other module spelling the
layout as a literal."""

import ast
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from qsne_jax import obs_layout as ol
from qsne_jax.env.nav import NavEnv, goal_in_body
from conftest import paper_config

PKG = Path(__file__).resolve().parent.parent / "qsne_jax"


def test_env_observation_has_the_declared_layout():
    cfg = paper_config(["world.name=lab", "sim.slip_std=0.0"])
    env = NavEnv(cfg)
    st = jax.jit(env.reset)(jax.random.key(0))
    st = jax.jit(env.step)(st, jnp.array([0.4, 0.3]))
    obs = np.asarray(st.obs)
    assert obs.shape == (ol.OBS_SIZE,) == (env.observation_size,)
    scan = np.asarray(ol.scan(st.obs))
    valid = np.asarray(st.info["valid"])
    assert scan.shape == (ol.NUM_RAYS,)
    np.testing.assert_array_equal(scan >= 0, valid)  # nulls only where the ray dropped
    # the velocity slot holds the achieved body speeds (no slip here: the command)
    np.testing.assert_allclose(np.asarray(ol.velocity(st.obs)), [0.4, 0.3], rtol=1e-6)
    # the goal slot: the goal in the robot frame from the true pose (goal_input "goal")
    want = np.asarray(goal_in_body(st.info["pose"], st.info["goal"]))
    np.testing.assert_allclose(np.asarray(st.obs[ol.GOAL]), want, rtol=1e-5, atol=1e-5)
    assert len(ol.odometry_channels(cfg.env.odom_frame)) == ol.ODOM_SIZE == np.asarray(ol.odometry(st.obs)).shape[0]


def test_no_module_spells_the_layout_as_a_number():
    found = []
    for path in PKG.rglob("*.py"):
        if path.name == "obs_layout.py":
            continue
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.Constant) and type(node.value) is int and node.value in (ol.NUM_RAYS, ol.OBS_SIZE):
                found.append(f"{path.relative_to(PKG)}:{node.lineno}")
    assert not found, found
