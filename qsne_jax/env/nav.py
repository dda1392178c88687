"""The navigation POMDP of the paper (2.1) over batched MJX Husky worlds.

A Brax environment (``brax.envs.base.Env``, registered per world as ``qsne_<world>``:
``brax.envs.get_environment("qsne_office")``): ``reset(key) -> State`` and
``step(state, action) -> State`` on one environment; batch with ``jax.vmap`` (or Brax's training
wrappers, with ``env/wrappers.BraxAutoReset`` for fresh starts). Brax's ``State`` carries
``pipeline_state`` (the MJX data plus episode bookkeeping, so Brax's wrappers can cache and
restore it), ``obs``, ``reward``, ``done``, ``metrics`` and ``info``. ``info["terminated"]``
(goal or collision) and ``info["truncated"]`` (horizon) are kept apart; ``done`` is their OR as
float32, as Brax expects. This env does not reset itself: ``env/wrappers.py`` ``BatchedAutoReset``
draws a fresh start/goal and keeps the final observation.

Observation (725,) float32:
  [0:720]  degraded ranges (m), ray i at 2*pi*i/720 CCW from forward (sim/lidar.py); null rays
           read ``NULL_RANGE_M`` (-1); valid rays lie in [0, 30].
  [720:725] odometry d_t. ``env.odom_frame = "body"`` (default, paper contribution 4):
           [dx_body, dy_body, dphi, v, w] with (dx_body, dy_body) the goal displacement in the
           robot frame (m), dphi = atan2(dy_body, dx_body) the goal bearing (rad), (v, w) the
           achieved body velocities of the last step. ``"world"``: [x, y, yaw, v, w].
           With ``env.goal_input = "waypoint"`` the displacement and bearing are those of a
           waypoint ~2 m ahead on the shortest path to the goal (``target_xy``), not the goal's.
           Both are computed from the pose estimate of ``env.localisation`` (``estimate``): the
           true pose, wheel odometry dead-reckoned from the start ("odometry",
           ``SimState.odom_pose``), or a particle filter on the static map fed that odometry and
           the degraded scan ("amcl", ``SimState.filter``, sim/localiser.py).

Reward (``step_reward``): +10 within 0.5 m of the goal; else -10 on collision; else -0.01 - 0.5 * 1[d_t >= d_{t-1}]
(the paper) + env.reward_progress_per_m * (d_{t-1} - d_t) (0 in the paper, see below).
d_t is the progress distance of ``env.progress_distance``: the straight line to the goal
("euclidean", the paper) or the geodesic distance, the shortest collision-free path on the
static grid ("geodesic", not in the paper; ``sim/geodesic.py``), read by bilinear interpolation
of a precomputed field of the episode's goal cell. Success (within goal_radius_m) and the
``info`` distances are Euclidean in both modes.

Goals. Every layout has a fixed set of ``GOAL_CELLS`` (256) goal cells, every 16th of the world's
``free_cells_m`` (those are sorted row-major, so a stride spreads them over the whole map; the
first 256 would all lie at the bottom). ``reset`` draws goals from them in both modes, so the
evaluation trials are the same whichever distance shapes the reward; the geodesic fields exist
for those goals only. ``reset_to`` with any goal uses the field of the nearest goal cell when the
goal lies within ``GOAL_SNAP_M`` (one field cell, 0.25 m) of it, else the straight line
(``SimState.goal_index`` = -1).
Collision is geometric contact of the chassis with any obstacle (MJX contacts, penetration
distance < 0) at any physics substep of the control step; MJX evaluates contacts on the pose at
the start of each substep, so the pose reached at the very end of a step is checked at the start
of the next one.
"""

from __future__ import annotations

import dataclasses
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from qsne_jax.config import Config, EnvConfig, EnvSections, env_sections, load_config, with_overrides
from qsne_jax.obs_layout import OBS_SIZE
from qsne_jax.sim import geodesic, lidar, localiser, model, odometry, worlds
from qsne_jax.sim.mjx_quiet import mjx

# after mjx_quiet: brax.envs imports mujoco.mjx, whose Warp message that module holds back
from brax import envs as brax_envs  # noqa: E402
from brax.envs.base import Env, State  # noqa: E402
from qsne_jax.sim.degrade import degrade

ACTION_SIZE = 2
GOAL_CELLS = 256  # goal cells per layout (the geodesic fields: L x 256 x Hc x Wc floats)
GOAL_SNAP_M = geodesic.COARSE_CELL_M  # reset_to: a goal this close to a goal cell uses its field
TRAIN_HORIZON_BASE_STEPS = 100  # env.train_horizon_per_m: steps every training episode gets
CLEARANCE_SAFE_M = 0.5  # env.reward_clearance: charged below this chassis clearance
WAYPOINT_CELLS = 8  # env.goal_input "waypoint": 8 descent moves of 0.25-0.35 m, ~2-2.8 m ahead
WAYPOINT_GOAL_M = 0.5  # ... and the goal itself once the waypoint is this close to it by path


@jax.tree_util.register_dataclass
@dataclasses.dataclass
class SimState:
    """Everything of one episode that evolves: the MJX data and the bookkeeping."""

    data: mjx.Data
    rng: jax.Array
    layout: jax.Array  # () int32, which layout of the world
    goal_xy: jax.Array  # (2,)
    goal_index: jax.Array  # () int32 goal cell of the geodesic field; -1: none (straight line)
    prev_progress_m: jax.Array  # () d_{t-1}, the progress distance (env.progress_distance)
    path_length_m: jax.Array  # ()
    t: jax.Array  # () int32 control steps into the episode
    # () cap on the start-goal distance of the episodes this env starts next: the training
    # curriculum's level (train/ppo.py), world.start_goal_max_m without one
    goal_max_m: jax.Array
    # () int32 step at which this episode truncates: env.horizon, or in training episodes (those
    # reset under a cap) with env.train_horizon_per_m > 0 the shorter ``train_horizon`` limit
    t_limit: jax.Array
    # (3,) wheel odometry dead-reckoned from the start pose (env.localisation "odometry" and
    # "amcl"), and the particle filter ("amcl"); None otherwise (no leaves, so the states and
    # checkpoints of true-pose runs keep their structure)
    odom_pose: jax.Array | None = None
    filter: localiser.FilterState | None = None

    def replace(self, **kw: Any) -> "SimState":
        return dataclasses.replace(self, **kw)


def wrap_angle(a: jax.Array) -> jax.Array:
    return (a + jnp.pi) % (2 * jnp.pi) - jnp.pi


def goal_cells(w: worlds.World) -> np.ndarray:
    """(GOAL_CELLS, 2) float32 the layout's goal cells: every (F // GOAL_CELLS)-th free cell.
    ``free_cells_m`` is a uniform sample sorted row-major, so the stride spreads the goals over
    the whole map (each takes one of 256 consecutive bands of the sample)."""
    stride = len(w.free_cells_m) // GOAL_CELLS
    return np.ascontiguousarray(w.free_cells_m[::stride][:GOAL_CELLS])


class WorldArrays:
    """Static per-layout arrays of one world name, stacked over L layouts."""

    def __init__(self, ws: list[worlds.World]):
        boxes = np.stack([w.boxes for w in ws])  # (L, N, 5)
        # Boxes that are axis-aligned in every layout go to the LiDAR's cheap AABB path.
        aligned = np.all(boxes[:, :, 4] == 0.0, axis=0)
        self.aabbs = jnp.asarray(np.concatenate([boxes[:, aligned, :2] - boxes[:, aligned, 2:4],
                                                 boxes[:, aligned, :2] + boxes[:, aligned, 2:4]], axis=2))
        self.boxes = jnp.asarray(boxes[:, ~aligned])  # (L, N_rotated, 5)
        self.posts = jnp.asarray(np.stack([w.posts for w in ws]))  # (L, M, 3)
        self.free_cells = jnp.asarray(np.stack([w.free_cells_m for w in ws]))  # (L, F, 2)
        self.goal_cells_np = np.stack([goal_cells(w) for w in ws])  # (L, G, 2)
        self.goal_cells = jnp.asarray(self.goal_cells_np)
        mv = [w.movers for w in ws]
        self.mover_kind = np.asarray(mv[0].kind)  # same structure in every layout
        self.mover_a = jnp.asarray(np.stack([m.a_m for m in mv]).reshape(len(ws), -1, 2))
        self.mover_b = jnp.asarray(np.stack([m.b_m for m in mv]).reshape(len(ws), -1, 2))
        self.mover_speed = jnp.asarray(np.stack([m.speed_mps for m in mv]).reshape(len(ws), -1))
        self.mover_phase = jnp.asarray(np.stack([m.phase for m in mv]).reshape(len(ws), -1))
        self.mover_size = jnp.asarray(np.stack([m.size_m for m in mv]).reshape(len(ws), -1, 2))


def mover_poses(wa: WorldArrays, layout: jax.Array, time_s: jax.Array) -> jax.Array:
    """(K, 3) x, y, heading of the moving obstacles of ``layout`` at ``time_s``: each shuttles
    between its end points at constant speed."""
    a, b = wa.mover_a[layout], wa.mover_b[layout]
    seg = b - a
    length = jnp.maximum(jnp.linalg.norm(seg, axis=-1), 1e-6)
    s = (wa.mover_phase[layout] * 2 * length + wa.mover_speed[layout] * time_s) % (2 * length)
    frac = jnp.where(s < length, s, 2 * length - s) / length
    xy = a + seg * frac[:, None]
    heading = jnp.arctan2(seg[:, 1], seg[:, 0])
    return jnp.concatenate([xy, heading[:, None]], axis=1)


class NavEnv(Env):
    """QSNE navigation in one named world (``cfg.world``), ``cfg.world.num_layouts`` layouts.
    ``cfg``: a whole config or its ``EnvSections``; the env keeps only those (``self.cfg``)."""

    def __init__(self, cfg: Config | EnvSections):
        self.cfg = cfg = env_sections(cfg)
        w = cfg.world
        if cfg.sim.ctrl_dt_s < cfg.sim.sim_dt_s:
            raise ValueError("sim.ctrl_dt_s must be at least sim.sim_dt_s")
        self.n_substeps = int(round(cfg.sim.ctrl_dt_s / cfg.sim.sim_dt_s))
        if abs(self.n_substeps * cfg.sim.sim_dt_s - cfg.sim.ctrl_dt_s) > 1e-9:
            raise ValueError("sim.ctrl_dt_s must be a whole multiple of sim.sim_dt_s")
        if w.num_layouts < 1:
            raise ValueError("world.num_layouts must be >= 1")
        self.worlds = [
            worlds.build_world(w.name, w.seed + i, cell_m=w.grid_cell_m, clearance_m=w.clearance_m)
            for i in range(w.num_layouts)
        ]
        self.mx, self.layouts = model.build_layouts(self.worlds, cfg.sim)
        self.data0 = mjx.make_data(self.mx)
        self.arrays = WorldArrays(self.worlds)
        self.n_movers = len(self.arrays.mover_kind)
        self._car = jnp.asarray(self.arrays.mover_kind == 1)
        mocap_bodies = np.nonzero(np.asarray(self.mx.body_mocapid) >= 0)[0]
        self._mover_z = float(np.asarray(self.mx.body_pos)[mocap_bodies[0], 2]) if self.n_movers else 0.0
        # (L, G, Hc, Wc) geodesic distance from each coarse cell to each goal cell, built only
        # when the reward or the waypoint uses it (~0.7 s of one core per office layout; memoised per world
        # content in geodesic.goal_fields_cached). uint16 codes x geo_step_m (office: ~1.5 mm):
        # a jitted step closes over this array and XLA embeds it in the compiled program, so
        # bytes cost cache size (office, 4 layouts: 39 MB, float32 would be 79); not compile time:
        # passed as an argument instead, the training chunk compiled in the same 25-28 s.
        self.geo_fields, self.geo_step_m = None, 1.0
        # (L, H, W) the particle filter's likelihood field per layout (its static map)
        self.loc_fields = None
        if cfg.env.localisation == "amcl":
            self.amcl = localiser.AMCL_SETTINGS[cfg.env.amcl]
            self.loc_fields = jnp.asarray(np.stack([
                localiser.log_likelihood_field(wd.occupancy, wd.cell_m, self.amcl, cfg.lidar.range_max_m)
                for wd in self.worlds]))
        if cfg.env.progress_distance == "geodesic" or cfg.env.goal_input == "waypoint":
            fields = np.stack([
                geodesic.goal_fields_cached(wd.occupancy, wd.cell_m, g)
                for wd, g in zip(self.worlds, self.arrays.goal_cells_np)
            ])
            codes, self.geo_step_m = geodesic.quantize(fields)
            self.geo_fields = jnp.asarray(codes)

    # --- Brax Env protocol -------------------------------------------------------------------

    @property
    def observation_size(self) -> int:
        return OBS_SIZE

    @property
    def action_size(self) -> int:
        return ACTION_SIZE

    @property
    def backend(self) -> str:
        return "mjx"

    @property
    def dt(self) -> float:
        return self.cfg.sim.ctrl_dt_s

    # --- geometry ----------------------------------------------------------------------------

    def obstacles(self, layout: jax.Array, time_s: jax.Array) -> tuple[jax.Array, jax.Array, jax.Array]:
        """All obstacles at ``time_s`` as (aabbs (N, 4), oriented boxes (K + cars, 5),
        circles (M + pedestrians, 3)), the LiDAR's inputs."""
        wa = self.arrays
        boxes, circles = wa.boxes[layout], wa.posts[layout]
        if self.n_movers:
            pose = mover_poses(wa, layout, time_s)
            size = wa.mover_size[layout]
            kind = wa.mover_kind
            cars = np.nonzero(kind == 1)[0]
            peds = np.nonzero(kind == 0)[0]
            car_boxes = jnp.concatenate([pose[cars, :2], size[cars], pose[cars, 2:3]], axis=1)
            ped_circles = jnp.concatenate([pose[peds, :2], size[peds, :1]], axis=1)
            boxes = jnp.concatenate([boxes, car_boxes])
            circles = jnp.concatenate([circles, ped_circles])
        return wa.aabbs[layout], boxes, circles

    def _mocap(self, data: mjx.Data, layout: jax.Array, time_s: jax.Array) -> mjx.Data:
        if not self.n_movers:
            return data
        pose = mover_poses(self.arrays, layout, time_s)
        z = jnp.full((self.n_movers, 1), self._mover_z)
        half = pose[:, 2] / 2
        quat = jnp.stack([jnp.cos(half), jnp.zeros_like(half), jnp.zeros_like(half), jnp.sin(half)], 1)
        return data.replace(mocap_pos=jnp.concatenate([pose[:, :2], z], 1), mocap_quat=quat)

    def scan(self, pose: jax.Array, layout: jax.Array, time_s: jax.Array) -> jax.Array:
        """(720,) clean ranges from robot pose (3,) [x, y, yaw]."""
        aabbs, boxes, circles = self.obstacles(layout, time_s)
        return lidar.cast(pose, aabbs, boxes, circles, self.cfg.lidar.range_max_m, self.cfg.lidar.num_rays)

    def progress_distance(self, layout: jax.Array, goal_index: jax.Array, goal_xy: jax.Array, xy: jax.Array) -> jax.Array:
        """() d_t of the progress reward at robot position ``xy`` (2,): the straight line to
        ``goal_xy`` (2,), or with ``env.progress_distance = "geodesic"`` the field of goal cell
        ``goal_index`` of ``layout`` read by bilinear interpolation (the straight line where
        ``goal_index`` is -1)."""
        euclid = jnp.linalg.norm(goal_xy - xy)
        if self.cfg.env.progress_distance == "euclidean":
            return euclid
        field = self.geo_fields[layout, jnp.maximum(goal_index, 0)]
        geo = geodesic.bilinear(field, xy, geodesic.COARSE_CELL_M, self.geo_step_m)
        return jnp.where(goal_index >= 0, geo, euclid)

    def target_xy(self, layout: jax.Array, goal_index: jax.Array, goal_xy: jax.Array, xy: jax.Array) -> jax.Array:
        """(2,) the point d_t's goal offset and bearing refer to (``env.goal_input``): the goal,
        or the waypoint ``WAYPOINT_CELLS`` cells down the goal's geodesic field from ``xy``; the
        goal itself once the waypoint is within ``WAYPOINT_GOAL_M`` of it by path, or without
        a field (``goal_index`` -1)."""
        if self.cfg.env.goal_input == "goal":
            return goal_xy
        field = self.geo_fields[layout, jnp.maximum(goal_index, 0)]
        way, code = geodesic.descend(field, xy, geodesic.COARSE_CELL_M, WAYPOINT_CELLS)
        near = code.astype(jnp.float32) * self.geo_step_m <= WAYPOINT_GOAL_M
        return jnp.where((goal_index >= 0) & ~near, way, goal_xy)

    def goal_index_of(self, layout: jax.Array, goal_xy: jax.Array) -> jax.Array:
        """() int32 the goal cell of ``layout`` nearest to ``goal_xy`` (2,) if it is within
        ``GOAL_SNAP_M``, else -1."""
        d = jnp.linalg.norm(self.arrays.goal_cells[layout] - goal_xy, axis=1)
        i = jnp.argmin(d).astype(jnp.int32)
        return jnp.where(d[i] <= GOAL_SNAP_M, i, jnp.int32(-1))

    def _observe(self, sim: SimState, vel_body: jax.Array, key: jax.Array, key_filter: jax.Array):
        """The observation of ``sim``'s pose, and ``sim`` with its particle filter updated by the
        new scan (``env.localisation`` "amcl")."""
        cfg = self.cfg
        pose = robot_pose(sim.data)
        time_s = sim.t * cfg.sim.ctrl_dt_s
        clean = self.scan(pose, sim.layout, time_s)
        ranges, valid = degrade(key, clean, cfg.degrade, cfg.lidar.range_max_m)
        if sim.filter is not None:
            sim = sim.replace(filter=localiser.update(key_filter, sim.filter, sim.odom_pose, ranges,
                                                      self.loc_fields[sim.layout], self.worlds[0].cell_m, self.amcl,
                                                      cfg.lidar.range_max_m, cfg.lidar.num_rays))
        est = self.estimate(sim, pose)
        if cfg.env.odom_frame == "body":
            target = self.target_xy(sim.layout, sim.goal_index, sim.goal_xy, est[:2])
            odom = jnp.concatenate([goal_in_body(est, target), vel_body])
        else:
            odom = jnp.concatenate([est[:2], wrap_angle(est[2:3]), vel_body])
        return jnp.concatenate([ranges, odom]), clean, valid, pose, sim

    def estimate(self, sim: SimState, pose: jax.Array) -> jax.Array:
        """(3,) the pose d_t's goal part is computed from (``env.localisation``); ``pose`` (3,)
        the true one."""
        if sim.filter is not None:
            return sim.filter.estimate
        return pose if sim.odom_pose is None else sim.odom_pose

    def dead_reckon(self, sim: SimState, pose0: jax.Array, pose1: jax.Array) -> jax.Array | None:
        """(3,) the odometry pose after the true motion ``pose0`` -> ``pose1`` (3,) each, the
        drift model of sim/odometry.py at ``env.odom_drift_scale``; None with the true pose."""
        if sim.odom_pose is None:
            return None
        drift = odometry.scaled(odometry.DEFAULT_DRIFT, self.cfg.env.odom_drift_scale)
        # a key of its own, folded from this step's: the other draws stay those of a true-pose run
        z = jax.random.normal(jax.random.fold_in(sim.rng, 1), (4,))
        d = odometry.measured_motion(odometry.relative(pose0, pose1, jnp), drift, z, jnp)
        return odometry.compose(sim.odom_pose, d, jnp)

    # --- reset / step ------------------------------------------------------------------------

    def train_horizon(self, progress0_m: jax.Array) -> jax.Array:
        """() int32 time limit of a training episode whose start is ``progress0_m`` from its goal
        (progress distance): TRAIN_HORIZON_BASE_STEPS + env.train_horizon_per_m steps per metre,
        at most env.horizon; env.horizon when train_horizon_per_m is 0."""
        e = self.cfg.env
        if e.train_horizon_per_m <= 0:
            return jnp.int32(e.horizon)
        steps = jnp.ceil(TRAIN_HORIZON_BASE_STEPS + e.train_horizon_per_m * progress0_m)
        return jnp.minimum(steps, e.horizon).astype(jnp.int32)

    def goal_range_m(self, goal_max_m: jax.Array | None = None) -> tuple[jax.Array, jax.Array]:
        """(lo, hi) start-goal distance: the world's [start_goal_min_m, start_goal_max_m], or
        under a curriculum cap c below the max: hi = c, lo = min(start_goal_min_m, c / 2)."""
        w = self.cfg.world
        if goal_max_m is None:
            return jnp.float32(w.start_goal_min_m), jnp.float32(w.start_goal_max_m)
        hi = jnp.minimum(goal_max_m, w.start_goal_max_m)
        lo = jnp.where(hi >= w.start_goal_max_m, w.start_goal_min_m, jnp.minimum(w.start_goal_min_m, 0.5 * hi))
        return lo, hi

    def sample_start_goal(self, key: jax.Array, layout: jax.Array,
                          goal_max_m: jax.Array | None = None) -> tuple[jax.Array, jax.Array, jax.Array]:
        """Start pose (3,) from the layout's reachable free cells, goal (2,) and its index ()
        int32 among the layout's goal cells, the goal at a start-goal distance (straight line)
        in ``goal_range_m(goal_max_m)`` where one of 64 candidate goal cells allows it (else the
        candidate nearest to that range)."""
        lo, hi = self.goal_range_m(goal_max_m)
        cells = self.arrays.free_cells[layout]
        goals = self.arrays.goal_cells[layout]
        k_s, k_yaw, k_g = jax.random.split(key, 3)
        start = cells[jax.random.randint(k_s, (), 0, cells.shape[0])]
        cand = jax.random.randint(k_g, (64,), 0, goals.shape[0])
        d = jnp.linalg.norm(goals[cand] - start, axis=1)
        miss = jnp.maximum(lo - d, 0.0) + jnp.maximum(d - hi, 0.0)
        goal_index = cand[jnp.argmin(miss)].astype(jnp.int32)  # argmin: the first one in range
        yaw = jax.random.uniform(k_yaw, (), minval=-jnp.pi, maxval=jnp.pi)
        return jnp.concatenate([start, yaw[None]]), goals[goal_index], goal_index

    def reset(self, rng: jax.Array, goal_max_m: jax.Array | None = None) -> State:
        """A new episode: random layout, start pose and goal (within the curriculum cap
        ``goal_max_m`` () when given, which the new state keeps)."""
        k_layout, k_sg, k_rest = jax.random.split(rng, 3)
        layout = jax.random.randint(k_layout, (), 0, self.cfg.world.num_layouts)
        start, goal, goal_index = self.sample_start_goal(k_sg, layout, goal_max_m)
        return self.reset_to(k_rest, start, goal, layout, goal_index, goal_max_m)

    def reset_to(self, rng: jax.Array, start: jax.Array, goal_xy: jax.Array, layout: jax.Array | int = 0,
                 goal_index: jax.Array | int | None = None, goal_max_m: jax.Array | None = None) -> State:
        """A new episode from a given start pose (3,) [x, y, yaw] and goal (2,) in ``layout``
        (scripted trials, tests). ``goal_index`` names the goal cell whose geodesic field shapes
        the reward (-1: the straight line); None looks it up (``goal_index_of``). ``goal_max_m``:
        the curriculum cap the state carries on (default world.start_goal_max_m)."""
        k_obs, k_next = jax.random.split(rng)
        layout = jnp.asarray(layout, jnp.int32)
        start = jnp.asarray(start, jnp.float32)
        goal = jnp.asarray(goal_xy, jnp.float32)
        if goal_index is None:
            goal_index = self.goal_index_of(layout, goal)
        goal_index = jnp.asarray(goal_index, jnp.int32)
        data = self.data0.replace(qpos=start, qvel=jnp.zeros(3))
        data = self._mocap(data, layout, jnp.float32(0.0))
        zero = jnp.float32(0.0)
        progress0_m = self.progress_distance(layout, goal_index, goal, start[:2])
        sim = SimState(
            data=data,
            rng=k_next,
            layout=layout,
            goal_xy=goal,
            goal_index=goal_index,
            prev_progress_m=progress0_m,
            path_length_m=zero,
            t=jnp.int32(0),
            goal_max_m=jnp.asarray(self.cfg.world.start_goal_max_m if goal_max_m is None else goal_max_m, jnp.float32),
            t_limit=jnp.int32(self.cfg.env.horizon) if goal_max_m is None else self.train_horizon(progress0_m),
            odom_pose=None if self.cfg.env.localisation == "true" else start,
            filter=localiser.init(jax.random.fold_in(rng, 2), start, self.amcl) if self.loc_fields is not None else None,
        )
        obs, clean, valid, pose, sim = self._observe(sim, jnp.zeros(2), k_obs, jax.random.fold_in(rng, 3))
        false = jnp.bool_(False)
        info = dict(
            clean_scan=clean,
            valid=valid,
            pose=pose,
            goal=goal,
            collision=false,
            success=false,
            terminated=false,
            truncated=false,
            path_length_m=zero,
            episode_steps=jnp.int32(0),
        )
        if sim.odom_pose is not None:
            info["pose_estimate"] = self.estimate(sim, pose)
        metrics = dict(success=zero, collision=zero)
        return State(sim, obs, zero, zero, metrics, info)

    def step(self, state: State, action: jax.Array) -> State:
        cfg = self.cfg
        sim = state.pipeline_state
        k_slip, k_obs, k_next = jax.random.split(sim.rng, 3)
        v = jnp.clip(action[0], 0.0, cfg.sim.max_v_mps)
        w = jnp.clip(action[1], -cfg.sim.max_w_radps, cfg.sim.max_w_radps)
        slip = 1.0 + cfg.sim.slip_std * jax.random.normal(k_slip, (2,))
        vel_body = jnp.stack([v, w]) * slip
        m = model.with_layout(self.mx, self.layouts, sim.layout)
        t0_s = sim.t * cfg.sim.ctrl_dt_s

        def substep(data, i):
            yaw = data.qpos[2]
            qvel = jnp.stack([vel_body[0] * jnp.cos(yaw), vel_body[0] * jnp.sin(yaw), vel_body[1]])
            return model.advance(m, self._mocap(data, sim.layout, t0_s + i * cfg.sim.sim_dt_s), qvel)

        data, dists = jax.lax.scan(substep, sim.data, jnp.arange(self.n_substeps))
        # Exact tracking: the commanded body velocity is the achieved one (``model.advance``
        # computes no contact response: a contact ends the episode).
        data = data.replace(qvel=jnp.zeros(3))
        collision = jnp.min(dists) < 0.0
        pose = robot_pose(data)
        dist = jnp.linalg.norm(sim.goal_xy - pose[:2])
        success = dist < cfg.env.goal_radius_m
        e = cfg.env
        progress_m = self.progress_distance(sim.layout, sim.goal_index, sim.goal_xy, pose[:2])
        reward = step_reward(e, progress_m, sim.prev_progress_m, success, collision)
        step_len = jnp.linalg.norm(pose[:2] - robot_pose(sim.data)[:2])
        new_sim = sim.replace(
            data=data,
            rng=k_next,
            prev_progress_m=progress_m,
            path_length_m=sim.path_length_m + step_len,
            t=sim.t + 1,
            odom_pose=self.dead_reckon(sim, robot_pose(sim.data), pose),
        )
        obs, clean, valid, pose, new_sim = self._observe(new_sim, vel_body, k_obs, jax.random.fold_in(sim.rng, 2))
        if e.reward_clearance:
            near = jnp.maximum(0.0, 1.0 - chassis_clearance_m(clean) / CLEARANCE_SAFE_M)
            reward = reward + jnp.where(success | collision, 0.0, e.reward_clearance * near)
        terminated = success | collision
        truncated = (new_sim.t >= sim.t_limit) & ~terminated
        info = dict(
            state.info,
            clean_scan=clean,
            valid=valid,
            pose=pose,
            goal=sim.goal_xy,
            collision=collision,
            success=success,
            terminated=terminated,
            truncated=truncated,
            path_length_m=new_sim.path_length_m,
            episode_steps=new_sim.t,
        )
        if new_sim.odom_pose is not None:
            info["pose_estimate"] = self.estimate(new_sim, pose)
        # keep keys a wrapper added (Brax's EpisodeWrapper adds "reward" and expects it back)
        metrics = dict(state.metrics, success=success.astype(jnp.float32), collision=collision.astype(jnp.float32))
        done = (terminated | truncated).astype(jnp.float32)
        return State(new_sim, obs, reward.astype(jnp.float32), done, metrics, info)


def step_reward(e: EnvConfig, dist_m: jax.Array, prev_dist_m: jax.Array, success: jax.Array, collision: jax.Array) -> jax.Array:
    """Paper 2.1: +reward_goal at the goal, else reward_collision on contact, else
    reward_step + reward_no_progress * 1[d_t >= d_{t-1}] + reward_progress_per_m * (d_{t-1} - d_t).
    The last term is not in the paper (0 there): shaping by the potential -k d (up to the
    discount), which pays for approach in proportion and sums to k (d_0 - d_T) over an episode,
    so it cannot be farmed; unlike the indicator it does not charge for turning on the spot.
    d is the progress distance (``NavEnv.progress_distance``: straight line or geodesic) in both
    progress terms. Scalars or any common shape."""
    shaping = e.reward_step + e.reward_no_progress * (dist_m >= prev_dist_m) + e.reward_progress_per_m * (prev_dist_m - dist_m)
    return jnp.where(success, e.reward_goal, jnp.where(collision, e.reward_collision, shaping))


def chassis_clearance_m(clean_m: jax.Array) -> jax.Array:
    """() distance (m) from the chassis capsule (``model.chassis_clearance_m``) to the nearest
    return of a clean scan (720,) (ray i at 2 pi i / 720 from the LiDAR at the body origin)."""
    return model.chassis_clearance_m(lidar.scan_points(clean_m))


def robot_pose(data: mjx.Data) -> jax.Array:
    """(3,) x, y, yaw (wrapped to [-pi, pi)) of the Husky base from its planar joints."""
    return jnp.stack([data.qpos[0], data.qpos[1], wrap_angle(data.qpos[2])])


def goal_in_body(pose: jax.Array, goal_xy: jax.Array) -> jax.Array:
    """(3,) [dx_body, dy_body, bearing_rad] of the goal seen from ``pose`` (3,)."""
    d = goal_xy - pose[:2]
    c, s = jnp.cos(pose[2]), jnp.sin(pose[2])
    dx, dy = c * d[0] + s * d[1], -s * d[0] + c * d[1]
    return jnp.stack([dx, dy, jnp.arctan2(dy, dx)])


def brax_env(world: str, cfg: Config | None = None, overrides: tuple[str, ...] | list[str] = ()) -> NavEnv:
    """The env Brax's registry builds for ``qsne_<world>``: ``cfg`` (default: the defaults
    ``qsne train`` runs) with ``overrides`` ("section.key=value") in world ``world``."""
    base = load_config(None) if cfg is None else cfg
    return NavEnv(with_overrides(base, [*overrides, f"world.name={world}"]))


for _world in worlds.WORLD_NAMES:
    brax_envs.register_environment(f"qsne_{_world}", lambda _w=_world, **kw: brax_env(_w, **kw))
