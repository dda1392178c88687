"""MJCF for a Clearpath Husky A200 in a world, built in code, and the batched MJX model.

The Husky (0.99 x 0.67 m, 50 kg) is a planar base: slide x, slide y, hinge yaw. Its collision
proxy is one horizontal capsule (radius 0.335 m, 0.99 m tip to tip): MJX collides capsules with
boxes and with capsules, unlike boxes with cylinders. The capsule is 0.67 m wide and 0.99 m
long like the footprint but rounds its corners off (at most ~0.1 m at each corner); the
rectangle is a visual geom only. Static obstacles are boxes and vertical capsules ("posts")
1.5 m tall; moving obstacles are mocap bodies. Only robot-vs-obstacle pairs can collide
(robot contype 1 / conaffinity 0, obstacles contype 0 / conaffinity 1), so MJX generates no
obstacle-obstacle pairs; ``max_geom_pairs`` keeps only the nearest pairs per collision
function.

Several layouts of one world share the model structure; ``Layouts`` holds the per-layout
geometry fields that are swapped into the model inside ``jit`` (``with_layout``).
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import mujoco
import numpy as np

from qsne_jax.config import SimConfig
from qsne_jax.sim.mjx_quiet import mjx
from qsne_jax.sim.worlds import World

HUSKY_LENGTH_M = 0.99
HUSKY_WIDTH_M = 0.67
HUSKY_MASS_KG = 50.0
CHASSIS_RADIUS_M = HUSKY_WIDTH_M / 2
CHASSIS_HALF_LEN_M = HUSKY_LENGTH_M / 2 - CHASSIS_RADIUS_M
CHASSIS_Z_M = 0.25
LIDAR_HEIGHT_M = 0.5  # sensor plane above the ground
OBSTACLE_HEIGHT_M = 1.5
ROBOT_BODY = "husky"
# Fields that differ between layouts of one world.
_LAYOUT_FIELDS = ("geom_pos", "geom_quat", "geom_size", "geom_rbound", "geom_aabb")


def _quat_z(yaw: float) -> str:
    return f"{np.cos(yaw / 2):.9g} 0 0 {np.sin(yaw / 2):.9g}"


def world_mjcf(world: World, cfg: SimConfig) -> str:
    """The MJCF text of ``world`` with the Husky at the origin."""
    h = OBSTACLE_HEIGHT_M
    geoms = []
    for i, (cx, cy, hx, hy, yaw) in enumerate(world.boxes):
        geoms.append(
            f'<geom name="box{i}" type="box" pos="{cx:.9g} {cy:.9g} {h / 2}" quat="{_quat_z(yaw)}"'
            f' size="{hx:.9g} {hy:.9g} {h / 2}" contype="0" conaffinity="1" condim="1" material="obs"/>'
        )
    for i, (cx, cy, r) in enumerate(world.posts):
        geoms.append(
            f'<geom name="post{i}" type="capsule" pos="{cx:.9g} {cy:.9g} {h / 2}" size="{r:.9g} {h / 2}"'
            ' contype="0" conaffinity="1" condim="1" material="obs"/>'
        )
    movers = []
    mv = world.movers
    for k in range(len(mv)):
        if mv.kind[k] == 1:
            g = (f'<geom type="box" size="{mv.size_m[k, 0]:.9g} {mv.size_m[k, 1]:.9g} 0.75"'
                 ' contype="0" conaffinity="1" condim="1" material="mover"/>')
        else:
            g = (f'<geom type="capsule" size="{mv.size_m[k, 0]:.9g} 0.75"'
                 ' contype="0" conaffinity="1" condim="1" material="mover"/>')
        movers.append(f'<body name="mover{k}" mocap="true" pos="{mv.a_m[k, 0]:.9g} {mv.a_m[k, 1]:.9g} 0.75">{g}</body>')
    r, hl = CHASSIS_RADIUS_M, CHASSIS_HALF_LEN_M
    return f"""<mujoco model="husky_{world.name}_{world.seed}">
  <compiler angle="radian"/>
  <option timestep="{cfg.sim_dt_s}" gravity="0 0 0"/>
  <custom><numeric name="max_geom_pairs" data="8"/></custom>
  <asset>
    <material name="obs" rgba="0.6 0.6 0.6 1"/>
    <material name="mover" rgba="0.9 0.4 0.1 1"/>
    <material name="husky" rgba="0.95 0.8 0.1 1"/>
  </asset>
  <worldbody>
    {chr(10).join(geoms)}
    {chr(10).join(movers)}
    <body name="{ROBOT_BODY}" pos="0 0 {CHASSIS_Z_M}">
      <joint name="x" type="slide" axis="1 0 0" damping="0"/>
      <joint name="y" type="slide" axis="0 1 0" damping="0"/>
      <joint name="yaw" type="hinge" axis="0 0 1" damping="0"/>
      <geom name="chassis" type="capsule" fromto="{-hl} 0 0 {hl} 0 0" size="{r}" mass="{HUSKY_MASS_KG}"
            contype="1" conaffinity="0" condim="1" material="husky"/>
      <geom name="footprint" type="box" size="{HUSKY_LENGTH_M / 2} {HUSKY_WIDTH_M / 2} 0.2"
            contype="0" conaffinity="0" group="3" mass="0" material="husky"/>
      <site name="lidar" pos="0 0 {LIDAR_HEIGHT_M - CHASSIS_Z_M}"/>
    </body>
  </worldbody>
</mujoco>"""


def advance(m: mjx.Model, data: mjx.Data, qvel: jax.Array) -> tuple[mjx.Data, jax.Array]:
    """One physics substep of the velocity-controlled base: MJX kinematics and collision at the
    current pose, then the pose moves by ``qvel`` (3,) [vx, vy, yaw rate] x ``m.opt.timestep``.

    Returns the advanced data and () the smallest contact distance at the pose it started from
    (negative: penetration), as ``mjx.step`` reports it. Wherever no contact is active this is
    ``mjx.step`` on this model: no gravity, damping or actuators, so the acceleration is zero
    and its Euler integrator gives qpos + qvel dt (``tests/sim/test_model.py`` checks a drive
    against it; ``mjx.step`` leaves a float32 residue of its Coriolis term on the yaw joint,
    ~1e-6 N m where the true value is 0, which this step does not have). The constraint solver
    and the mass matrix are skipped: they only act on a contact, and a contact ends the episode
    (the pose the episode ends at is then the unresolved one). Skipping them cut the env step's compile from 11 s to 4 s and its physics
    from 2.7 to 1.7 ms (office, 32 envs, 2 substeps; a scratch A/B on the 2-core VM)."""
    data = mjx.collision(m, mjx.kinematics(m, data.replace(qvel=qvel)))
    dist = jnp.min(data._impl.contact.dist, initial=jnp.inf)
    dt = m.opt.timestep
    return data.replace(qpos=data.qpos + qvel * dt, time=data.time + dt), dist


def chassis_clearance_m(points_xy: jax.Array) -> jax.Array:
    """(...) distance (m) from the chassis capsule (segment +-CHASSIS_HALF_LEN_M on the body x
    axis, radius CHASSIS_RADIUS_M, the robot's one collision geom) to the nearest of the
    body-frame points (..., P, 2); negative inside the capsule."""
    x, y = points_xy[..., 0], points_xy[..., 1]
    return jnp.min(jnp.hypot(jnp.maximum(jnp.abs(x) - CHASSIS_HALF_LEN_M, 0.0), y), axis=-1) - CHASSIS_RADIUS_M


def build_mj_model(world: World, cfg: SimConfig) -> mujoco.MjModel:
    return mujoco.MjModel.from_xml_string(world_mjcf(world, cfg))


class Layouts(NamedTuple):
    """Per-layout geometry of one world: each field (L, ngeom, ...)."""

    geom_pos: jax.Array
    geom_quat: jax.Array
    geom_size: jax.Array
    geom_rbound: jax.Array
    geom_aabb: jax.Array


def build_layouts(worlds: list[World], cfg: SimConfig) -> tuple[mjx.Model, Layouts]:
    """The MJX model of ``worlds[0]`` and the stacked geometry of every layout.

    All worlds must be seeds of one name (same structure)."""
    models = [build_mj_model(w, cfg) for w in worlds]
    ngeom = {m.ngeom for m in models}
    if len(ngeom) != 1:
        raise ValueError("layouts of one batch must share a structure (same world name)")
    mx = mjx.put_model(models[0])
    layouts = Layouts(*(jnp.asarray(np.stack([getattr(m, f) for m in models])) for f in _LAYOUT_FIELDS))
    return mx, layouts


def with_layout(mx: mjx.Model, layouts: Layouts, index: jax.Array) -> mjx.Model:
    """The model with layout ``index``'s geometry (usable under vmap over ``index``)."""
    return mx.tree_replace({f: getattr(layouts, f)[index] for f in _LAYOUT_FIELDS})
