"""Typed, frozen configuration loaded from ``configs/*.toml``.

A config file is TOML with one table per section (``[world]``, ``[ppo]``, ...). A file may
name ``extends = "qsne.toml"`` (relative to itself); its tables are merged over the base key
by key. Keys a file does not give take the dataclass defaults, which are what ``qsne train`` runs
with no config. Dotted overrides (``ppo.lr=1e-4``) are applied last. Every key is checked: an unknown
section or key, a wrongly typed value or a value outside its choices raises ``ConfigError``
naming the key and what is valid.

The dataclasses are frozen and hashable so a ``Config`` can be closed over by ``jax.jit`` as a
static argument.
"""

from __future__ import annotations

import dataclasses
import math
import tomllib
import typing
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal, get_args, get_origin, get_type_hints

from qsne_jax.errors import QsneError
from qsne_jax.obs_layout import NUM_RAYS


class ConfigError(QsneError):
    """A config file or override names an unknown key or gives a bad value."""


# The evaluation's start-goal distance bands: "short" is the protocol's, "long" nearer the
# paper's Gazebo episodes (35-90 m of path). Here, not in evaluate/, so the docs read them
# without importing JAX.
BANDS_M = {"short": (3.0, 15.0), "long": (15.0, 40.0)}


def band_label(band: str) -> str:
    """"3-15 m" for "short": how tables name a band of ``BANDS_M``."""
    return "{:g}-{:g} m".format(*BANDS_M[band])


@dataclass(frozen=True)
class WorldConfig:
    """Which world and how start/goal pairs are drawn in it."""

    name: str = "office"
    seed: int = 0
    # Distinct layouts (per-env seeds seed, seed+1, ...) that share one MJX model structure.
    num_layouts: int = 4
    start_goal_min_m: float = 3.0
    start_goal_max_m: float = 15.0
    # Free radius around start and goal cells; the Husky's circumscribed radius is ~0.6 m.
    clearance_m: float = 0.7
    grid_cell_m: float = 0.1


@dataclass(frozen=True)
class SimConfig:
    """Husky base dynamics and the MJX solver."""

    ctrl_dt_s: float = 0.1
    # 2 substeps per control step: at 2 m/s the chassis moves 0.1 m per substep, far less
    # than the >= 0.8 m it overlaps any obstacle it crosses, so no contact is skipped.
    sim_dt_s: float = 0.05
    max_v_mps: float = 2.0
    max_w_radps: float = 1.0
    # Multiplicative wheel-slip noise on achieved (v, w): v_achieved = v * (1 + N(0, slip_std)).
    slip_std: float = 0.05


@dataclass(frozen=True)
class LidarConfig:
    # Fixed: the observation layout, the agent and the logs are built for 720 rays; the key stays
    # so saved run configs load, and any other value is refused.
    num_rays: int = NUM_RAYS
    range_max_m: float = 30.0


@dataclass(frozen=True)
class DegradeConfig:
    """The paper's three degradation conditions plus clean (paper 3.1.1)."""

    condition: Literal["both", "noise", "flicker", "clean"] = "both"
    p_drop: float = 0.5
    p_noise: float = 0.5
    noise_std_m: float = 2.0


@dataclass(frozen=True)
class EnvConfig:
    horizon: int = 1500
    goal_radius_m: float = 0.5
    reward_goal: float = 10.0
    reward_collision: float = -10.0
    reward_step: float = -0.01
    # Not in the paper (-0.5 there, which charges turning on the spot more than a crash):
    # docs/deviations.md 1.
    reward_no_progress: float = 0.0
    # Not in the paper (0 there): reward per metre of approach, (d_{t-1} - d_t) * this, a
    # potential-based shaping that sums to d_0 - d_T (docs/deviations.md 1).
    reward_progress_per_m: float = 1.0
    # Not in the paper (0 there): a per-step charge for driving close to obstacles, this times
    # max(0, 1 - c / CLEARANCE_SAFE_M) with c the chassis capsule's clearance (m) to the nearest
    # return of the clean scan (env/nav.py ``chassis_clearance_m``); a dense warning before the
    # terminal collision. Privileged (clean scan), reward only.
    reward_clearance: float = 0.0
    # Not in the paper: a shorter time limit for training episodes (those the trainer resets under
    # its curriculum cap): 100 steps + this many per metre of start-goal progress distance, at most
    # horizon; 0 = horizon. Truncation is bootstrapped, so it changes which states are sampled,
    # not the objective; evaluation always runs to horizon.
    train_horizon_per_m: float = 0.0
    # Not in the paper: which distance d_t the progress terms (reward_no_progress and
    # reward_progress_per_m) measure. "euclidean": the straight line to the goal; "geodesic":
    # the shortest collision-free path on the world's static grid (sim/geodesic.py), so the
    # potential leads through doors instead of into the wall before a goal in the next room.
    # Reward only (privileged state, never observed); success and info distances stay Euclidean.
    # docs/deviations.md 2.
    progress_distance: Literal["euclidean", "geodesic"] = "geodesic"
    # "body": d_t = [dx_body, dy_body, dphi, v, w] (paper contribution 4); "world": [x, y, yaw, v, w].
    odom_frame: Literal["body", "world"] = "body"
    # What the goal offset and bearing of a body-frame d_t point at. "goal": the episode's goal
    # (the POMDP of paper 2.1, map-less). "waypoint": a point ~2 m ahead on the shortest
    # collision-free path to the goal on the static map (geodesic.descend, 8 cells of 0.25 m),
    # the goal itself once it is that close: the paper's deployment (2.2), where QSNE is the
    # local planner following move_base's global path. Privileged like that planner with a
    # perfect localiser: the static map and the true pose. "waypoint" is not in the paper's
    # network (docs/deviations.md 10).
    goal_input: Literal["goal", "waypoint"] = "waypoint"
    # The pose the goal offset and the waypoint are computed from (d_t's goal part; the reward,
    # success and the simulator always use the true pose). "true": the simulator's pose (an
    # oracle localiser). "odometry": wheel odometry integrated from the episode's start pose
    # (the goal given once, in the start frame), drifting by sim/odometry.DEFAULT_DRIFT times
    # odom_drift_scale; with goal_input "waypoint" the static map's path is read at that
    # dead-reckoned pose, with "goal" nothing of the map is used. "amcl": a particle filter on
    # the static map fed only that odometry and the degraded scan (sim/localiser.py), started
    # around the true start pose, with the settings of ``amcl``: "paper" (100 particles, z_hit
    # 0.05: the paper's reduced robustness, 3.1) or "nav2" (Nav2's defaults, 500 particles).
    localisation: Literal["true", "odometry", "amcl"] = "true"
    odom_drift_scale: float = 1.0
    amcl: Literal["paper", "nav2"] = "paper"


def pose_source(env: EnvConfig) -> str:
    """The goal input's pose source as one name: "true", "odometry_x<drift scale>" or
    "amcl_<settings>" (experiments/localise_office.py ``--sources``)."""
    if env.localisation == "odometry":
        return f"odometry_x{env.odom_drift_scale:g}"
    return f"amcl_{env.amcl}" if env.localisation == "amcl" else "true"


@dataclass(frozen=True)
class AgentConfig:
    encoder: Literal["pqc", "mlp", "fourier", "none"] = "pqc"
    n_qubits: int = 6
    n_layers: int = 4
    lstm_size: int = 128
    head_hidden: int = 64
    decoder_hidden: int = 256
    # Not in the paper ([0.1, 0.05] there): wider initial exploration (docs/deviations.md 8).
    init_std: tuple[float, float] = (0.3, 0.3)
    # Which scan the policy input sees: the degraded one or the decoder's (stop-gradient) output.
    policy_scan: Literal["raw", "corrected"] = "raw"
    # encoder "none": width of the dense layer over the raw 725-d observation.
    none_features: int = 64
    # encoder "fourier": fixed random features cos(u @ Omega + b), Omega ~ N(0, std^2), from seed.
    fourier_seed: int = 0
    fourier_std: float = 3.141592653589793
    # Bias of the policy mean head at init, (v_mps, w_radps). Not in the paper ((0, 0) there): the
    # first samples are not half clipped to standing still (docs/deviations.md 8).
    init_action_mean: tuple[float, float] = (0.5, 0.0)
    # "gaussian": the command is the raw sample, clipped by the env (the paper). "tanh" (not in
    # the paper): squashed into [0, max_v] x [-max_w, max_w] (agent/policy.py, ``command``), so
    # the deterministic mean cannot sit beyond a clip (docs/deviations.md 4).
    action_dist: Literal["gaussian", "tanh"] = "tanh"
    # Not in the paper: a robust scan input to the LSTM beside f_t, a circular 1-D conv over
    # (near-field range, validity mask) per ray (agent/scan_conv.py); "off" keeps the paper net
    # (docs/deviations.md 5).
    scan_features: Literal["off", "conv"] = "conv"
    scan_features_dim: int = 64
    # Not in the paper: the 6 normalised odometry numbers (goal offset, goal bearing as cos/sin,
    # speeds; ``encoders.odometry_features``) fed to the LSTM directly beside f_t. In the paper
    # the goal reaches the LSTM only through the encoder (PQC angles, or 6 of 726 dense inputs)
    # (docs/deviations.md 12).
    odometry_input: bool = True
    # Not in the paper: every scan input of the network reads the robust median of this many
    # consecutive degraded scans, moved into the current frame by wheel odometry
    # (agent/scan_fusion.py); 0 feeds the raw degraded scan (the paper; docs/deviations.md 9).
    scan_fusion_scans: int = 3
    # Not in the paper: the executed command is the policy's, or where its arc would bring the
    # chassis within 5 cm of the fused scan in the next 0.6 s, the nearest admissible one
    # (agent/shield.py). Needs scan fusion (the raw scan's noise would read as obstacles). Off:
    # the network drives; the shield is an optional deployment layer that every evaluation
    # reports as its second column (docs/deviations.md 11).
    shield: bool = False
    # Not in the paper: the LSTM also reads the arc clearance of each of the shield's 7 x 9 grid
    # commands held 0.6 s (agent/shield.py ``grid_clearance_m``, from the fused scan only: no
    # pose, no map), clipped to [0, 1] m: what the shield knows, given to the network
    # (docs/deviations.md 13).
    clearance_input: bool = True


@dataclass(frozen=True)
class SemanticConfig:
    mode: Literal["async", "sync", "throttled", "off"] = "async"
    trigger_every_steps: int = 10
    variance_tau_m2: float = 2.0
    throttle_s: float = 5.0
    timeout_s: float = 3.0
    # Latency model of one query (log-normal fitted to median and p95), paper Table 2.
    latency_median_s: float = 0.619
    latency_p95_s: float = 1.41
    embed_dim: int = 256
    # Empty: the cache shipped inside the package.
    cache_path: str = ""


@dataclass(frozen=True)
class PPOConfig:
    """Paper Table 3 values except where marked."""

    # What ``qsne train`` runs with no config: a few minutes of a 2-core CPU. The protocol's
    # budget is each variant's file's (configs/qsne.toml: 2e6).
    total_steps: int = 102_400
    # Not in the paper (16 x 128, 10 epochs x 4 minibatches there): 32 envs x 64 steps, 3 epochs
    # x 8 minibatches of whole sequences (docs/deviations.md 6).
    num_envs: int = 32
    rollout_steps: int = 64
    epochs: int = 3
    num_minibatches: int = 8
    lr: float = 3e-4
    lr_decay: bool = False
    gamma: float = 0.99
    gae_lambda: float = 0.95
    clip_eps: float = 0.2
    vf_coef: float = 0.5
    # Not in the paper (0.01 there): no entropy bonus (docs/deviations.md 8).
    ent_coef: float = 0.0
    recon_coef: float = 0.1
    # Not in the paper (all 720 there): the reconstruction loss of each minibatch on this many
    # rays drawn at random, an unbiased estimate of the all-ray mean at a fraction of the
    # decoder's cost (its 256 x 720 output layer is the learner's largest matmul;
    # docs/deviations.md 7).
    recon_rays: int = 90
    max_grad_norm: float = 0.5
    # Not in the paper: the shield as a teacher. Each rollout step the shield checks the policy's
    # deterministic command (its mean) on the fused scan, whether or not the shield drives; where
    # it would replace it, this times the squared distance between that command and the shield's
    # replacement (each axis over the command box's width) is added to the loss, averaged over
    # all steps (train/ppo.py ``shield_teacher_error``). Needs scan fusion (docs/deviations.md 14).
    shield_teacher_coef: float = 20.0
    # Not in the paper: the clearance (m) the teacher's admissible arcs keep, above the shield's
    # own (agent/shield.py MARGIN_M, 0.05 m), so the policy learns to leave the shield a margin
    # (docs/deviations.md 14).
    shield_teacher_margin_m: float = 0.15


@dataclass(frozen=True)
class CurriculumConfig:
    """Not in the paper: a curriculum on the start-goal distance of training episodes.

    Each seed starts with goals up to ``start_max_m``; once its latest ``min_episodes`` training
    episodes at the current cap (a sliding window, ``ppo.advance_curriculum``) succeeded at
    ``advance_success`` or more, the cap grows by ``step_m``, up to world.start_goal_max_m. Below the max, goals are
    drawn in [min(start_goal_min_m, cap / 2), cap] (``NavEnv.goal_range_m``). Evaluation always
    uses the world's range. docs/deviations.md 3."""

    enabled: bool = True
    start_max_m: float = 4.0
    step_m: float = 1.0
    advance_success: float = 0.5
    min_episodes: int = 32


@dataclass(frozen=True)
class LogConfig:
    out_dir: str = "runs"
    updates_per_chunk: int = 5
    checkpoint_every_updates: int = 5
    eval_trials: int = 10


@dataclass(frozen=True)
class BaselineConfig:
    """The classical navigation stack (``qsne_jax/baselines``, ``qsne baseline``)."""

    # where the stack's pose comes from: Nav2's AMCL on the saved map, online pose-graph SLAM
    # (Karto + gtsam, no prior map: slam/online.py), the true pose (an upper bound), or "env":
    # the env's own pose source (env.localisation: the same odometry draws and particle filter
    # the policy reads under that setting), so the stack and the policy can be paired on one
    # localiser
    localisation: Literal["amcl", "slam", "oracle", "env"] = "amcl"
    # AMCL's settings: the paper's reduced robustness (max particles 100, laser z_hit 0.05)
    # or Nav2's defaults (baselines/localise.py)
    amcl: Literal["paper", "nav2"] = "paper"
    # resolution of the saved map (the world's static obstacles rasterised) and the local costmap
    map_cell_m: float = 0.05
    # the global plan keeps this far from the map's obstacles (the Husky's half-width 0.335 m
    # plus a margin), falling back to 0.35 m where a passage is narrower
    plan_inflation_m: float = 0.5
    # recoveries before the stack gives up (Nav2's number_of_retries)
    max_failures: int = 6


@dataclass(frozen=True)
class TD3Config:
    """The learned baselines' off-policy learner (``train/td3_loop.py``; ``algorithm`` lstm_td3 or
    risk_td3). Defaults: the official LSTM-TD3 code's (LinghengMeng/LSTM-TD3, CLI defaults) where
    it gives one; ``configs/risk_td3.toml`` sets the perceived-risk code's."""

    total_steps: int = 800_000
    num_envs: int = 16
    # LSTM-TD3's max_hist_len: the (observation, previous action) pairs its memory re-reads
    hist_len: int = 5
    # transitions the replay holds per seed (over all envs; the official 1e6)
    buffer_size: int = 1_000_000
    batch_size: int = 100
    # uniform random actions for the first start_steps env steps (per seed, over all envs)
    start_steps: int = 10_000
    # no learner steps before this many env steps
    update_after: int = 1_000
    # env steps per env between learner bursts (the official update_every)
    update_every: int = 50
    # learner steps per env transition (the official 1: after update_every steps, as many learner
    # steps); with num_envs envs a burst of update_every learner steps is 1 / num_envs
    updates_per_step: float = 1.0
    gamma: float = 0.99
    polyak: float = 0.995
    actor_lr: float = 1e-3
    critic_lr: float = 1e-3
    # Gaussian exploration noise on the normalised action (the box mapped to [-1, 1]^2)
    act_noise: float = 0.1
    target_noise: float = 0.2
    noise_clip: float = 0.5
    policy_delay: int = 2
    # Not in either code (they read their own robots' scans): the 720-ray degraded scan as every
    # (720 / scan_beams)-th ray, a null read as scan_range_m (ROS's inf -> range_max), clipped
    # to scan_range_m and divided by it
    scan_beams: int = 72
    scan_range_m: float = 10.0
    # the perceived-risk reward's penalty applies above this collision probability
    risk_cp_threshold: float = 0.4


@dataclass(frozen=True)
class Config:
    seed: int = 0
    # "ppo": the QSNE agent (train/ppo.py); "lstm_td3" / "risk_td3": the learned baselines of
    # Table 11 (train/td3_loop.py, section [td3])
    algorithm: Literal["ppo", "lstm_td3", "risk_td3"] = "ppo"
    world: WorldConfig = field(default_factory=WorldConfig)
    sim: SimConfig = field(default_factory=SimConfig)
    lidar: LidarConfig = field(default_factory=LidarConfig)
    degrade: DegradeConfig = field(default_factory=DegradeConfig)
    env: EnvConfig = field(default_factory=EnvConfig)
    agent: AgentConfig = field(default_factory=AgentConfig)
    semantic: SemanticConfig = field(default_factory=SemanticConfig)
    ppo: PPOConfig = field(default_factory=PPOConfig)
    curriculum: CurriculumConfig = field(default_factory=CurriculumConfig)
    log: LogConfig = field(default_factory=LogConfig)
    baseline: BaselineConfig = field(default_factory=BaselineConfig)
    td3: TD3Config = field(default_factory=TD3Config)

    @property
    def train_steps(self) -> int:
        """Env steps per seed a training run takes: its algorithm's ``total_steps``."""
        return self.ppo.total_steps if self.algorithm == "ppo" else self.td3.total_steps


# ---------------------------------------------------------------------------------------------
# Loading and validation


@dataclass(frozen=True)
class EnvSections:
    """What the navigation env reads of a config, and nothing more: its world, simulation,
    LiDAR, degradation and POMDP sections (``env/nav.py``: ``NavEnv`` keeps only these, so no
    agent or learner setting can reach the env)."""

    world: WorldConfig
    sim: SimConfig
    lidar: LidarConfig
    degrade: DegradeConfig
    env: EnvConfig


def env_sections(cfg: "Config | EnvSections") -> EnvSections:
    """The ``EnvSections`` of a config (itself when it is one already)."""
    return _sections(EnvSections, cfg)


@dataclass(frozen=True)
class AgentSections:
    """What the QSNE agent (``agent/policy.py`` and the encoders it builds) reads of a config:
    its own sections, and the env's settings that fix what an observation means (the LiDAR's
    range, the command limits and step, the odometry frame). Its functions take a ``Config`` and
    keep only these (``agent_sections``), so no learner or world setting can reach the network."""

    agent: AgentConfig
    semantic: SemanticConfig
    sim: SimConfig
    lidar: LidarConfig
    env: EnvConfig


def agent_sections(cfg: "Config | AgentSections") -> AgentSections:
    """The ``AgentSections`` of a config (itself when it is one already)."""
    return _sections(AgentSections, cfg)


def _sections(kind: type, cfg: Any) -> Any:
    if isinstance(cfg, kind):
        return cfg
    return kind(**{f.name: getattr(cfg, f.name) for f in dataclasses.fields(kind)})


def _describe(tp: Any) -> str:
    if get_origin(tp) is Literal:
        return "one of " + ", ".join(repr(a) for a in get_args(tp))
    if get_origin(tp) is tuple:
        return "a list of " + ", ".join(_describe(a) for a in get_args(tp))
    return getattr(tp, "__name__", str(tp))


def _coerce(key: str, value: Any, tp: Any) -> Any:
    """Check ``value`` against the annotation ``tp``; return it in the dataclass's type."""
    origin = get_origin(tp)
    if origin is Literal:
        if value not in get_args(tp):
            raise ConfigError(f"{key} = {value!r} is not valid: expected {_describe(tp)}")
        return value
    if origin is tuple:
        args = get_args(tp)
        if not isinstance(value, (list, tuple)) or len(value) != len(args):
            raise ConfigError(f"{key} = {value!r}: expected {_describe(tp)} ({len(args)} items)")
        return tuple(_coerce(f"{key}[{i}]", v, a) for i, (v, a) in enumerate(zip(value, args)))
    if tp is bool:
        if not isinstance(value, bool):
            raise ConfigError(f"{key} = {value!r}: expected true or false")
        return value
    if tp is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(f"{key} = {value!r}: expected an integer")
        return value
    if tp is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ConfigError(f"{key} = {value!r}: expected a number")
        if not math.isfinite(value):
            raise ConfigError(f"{key} = {value!r}: expected a finite number")
        return float(value)
    if tp is str:
        if not isinstance(value, str):
            raise ConfigError(f"{key} = {value!r}: expected a string")
        return value
    raise TypeError(f"unsupported config annotation {tp!r} for {key}")


# Valid ranges of numeric keys: (lowest, highest, lowest excluded). A key not named here only
# has its type checked.
_POS, _NONNEG, _PROB = (0.0, None, True), (0.0, None, False), (0.0, 1.0, False)
_COUNT = (1, None, False)
_BOUNDS: dict[str, tuple[float | None, float | None, bool]] = {
    "world.num_layouts": _COUNT, "world.start_goal_min_m": _NONNEG, "world.start_goal_max_m": _POS,
    "world.clearance_m": _NONNEG, "world.grid_cell_m": _POS,
    "sim.ctrl_dt_s": _POS, "sim.sim_dt_s": _POS, "sim.max_v_mps": _POS, "sim.max_w_radps": _POS,
    "sim.slip_std": _NONNEG,
    "env.train_horizon_per_m": _NONNEG, "lidar.range_max_m": _POS, "lidar.num_rays": (NUM_RAYS, NUM_RAYS, False),
    "degrade.p_drop": _PROB, "degrade.p_noise": _PROB, "degrade.noise_std_m": _NONNEG,
    "env.horizon": _COUNT, "env.goal_radius_m": _POS,
    "agent.n_layers": _COUNT, "agent.lstm_size": _COUNT, "agent.head_hidden": _COUNT,
    "agent.decoder_hidden": _COUNT, "agent.none_features": _COUNT, "agent.scan_features_dim": _COUNT,
    "agent.scan_fusion_scans": (0, 8, False), "agent.init_std[0]": _POS, "agent.init_std[1]": _POS,
    "semantic.trigger_every_steps": _COUNT, "semantic.variance_tau_m2": _NONNEG, "semantic.throttle_s": _NONNEG,
    "semantic.timeout_s": _POS, "semantic.latency_median_s": _POS, "semantic.latency_p95_s": _POS,
    "semantic.embed_dim": _COUNT,
    "ppo.total_steps": _COUNT, "ppo.num_envs": _COUNT, "ppo.rollout_steps": _COUNT, "ppo.epochs": _COUNT,
    "ppo.num_minibatches": _COUNT, "ppo.lr": _POS, "ppo.gamma": _PROB, "ppo.gae_lambda": _PROB,
    "ppo.clip_eps": _POS, "ppo.vf_coef": _NONNEG, "ppo.ent_coef": _NONNEG, "ppo.recon_coef": _NONNEG,
    "ppo.shield_teacher_coef": _NONNEG, "ppo.shield_teacher_margin_m": _NONNEG,
    "ppo.recon_rays": (1, NUM_RAYS, False), "ppo.max_grad_norm": _POS,
    "curriculum.start_max_m": _POS, "curriculum.step_m": _POS, "curriculum.advance_success": _PROB,
    "curriculum.min_episodes": (0, None, False),
    "baseline.map_cell_m": _POS, "baseline.plan_inflation_m": _POS, "baseline.max_failures": (0, None, False),
    "td3.total_steps": _COUNT, "td3.num_envs": _COUNT, "td3.hist_len": _COUNT, "td3.buffer_size": _COUNT,
    "td3.batch_size": _COUNT, "td3.start_steps": (0, None, False), "td3.update_after": (0, None, False),
    "td3.update_every": _COUNT, "td3.updates_per_step": _POS, "td3.gamma": _PROB, "td3.polyak": _PROB,
    "td3.actor_lr": _POS, "td3.critic_lr": _POS, "td3.act_noise": _NONNEG, "td3.target_noise": _NONNEG,
    "td3.noise_clip": _NONNEG, "td3.policy_delay": _COUNT, "td3.scan_beams": (1, NUM_RAYS, False),
    "td3.scan_range_m": _POS, "td3.risk_cp_threshold": _PROB,
    "log.updates_per_chunk": _COUNT, "log.checkpoint_every_updates": _COUNT, "log.eval_trials": _COUNT,
}


def _check_range(key: str, value: Any) -> None:
    bounds = _BOUNDS.get(key)
    if bounds is None or not isinstance(value, (int, float)):
        return
    lo, hi, lo_open = bounds
    if (lo is not None and (value <= lo if lo_open else value < lo)) or (hi is not None and value > hi):
        want = (f"> {lo}" if lo_open else f">= {lo}") if hi is None else f"in [{lo}, {hi}]"
        raise ConfigError(f"{key} = {value!r} is out of range: expected a value {want}")


def _build(cls: type, data: dict[str, Any], prefix: str) -> Any:
    hints = get_type_hints(cls)
    names = [f.name for f in dataclasses.fields(cls)]
    kwargs = {}
    for key, value in data.items():
        dotted = f"{prefix}{key}"
        if key not in hints:
            raise ConfigError(
                f"unknown config key {dotted!r}; valid keys here: {', '.join(names)}"
            )
        tp = hints[key]
        if dataclasses.is_dataclass(tp):
            if not isinstance(value, dict):
                raise ConfigError(f"{dotted} must be a table of keys: {_field_names(tp)}")
            kwargs[key] = _build(tp, value, dotted + ".")
        else:
            kwargs[key] = _coerce(dotted, value, tp)
            values = kwargs[key] if isinstance(kwargs[key], tuple) else (kwargs[key],)
            for i, v in enumerate(values):
                _check_range(f"{dotted}[{i}]" if isinstance(kwargs[key], tuple) else dotted, v)
    return cls(**kwargs)


def _field_names(cls: type) -> str:
    return ", ".join(f.name for f in dataclasses.fields(cls))


def _merge(base: dict[str, Any], over: dict[str, Any]) -> dict[str, Any]:
    out = dict(base)
    for k, v in over.items():
        if isinstance(v, dict) and isinstance(out.get(k), dict):
            out[k] = _merge(out[k], v)
        else:
            out[k] = v
    return out


def _read_toml(path: Path, seen: tuple[Path, ...] = ()) -> dict[str, Any]:
    path = path.resolve()
    if path in seen:
        raise ConfigError(f"config 'extends' cycle: {' -> '.join(str(p) for p in seen + (path,))}")
    if not path.is_file():
        raise ConfigError(f"config file not found: {path}")
    try:
        data = tomllib.loads(path.read_text())
    except tomllib.TOMLDecodeError as e:
        raise ConfigError(f"{path}: not valid TOML: {e}") from e
    parent = data.pop("extends", None)
    if parent is None:
        return data
    if not isinstance(parent, str):
        raise ConfigError(f"{path}: 'extends' must be a file name")
    return _merge(_read_toml(path.parent / parent, seen + (path,)), data)


def parse_override(text: str) -> tuple[list[str], Any]:
    """``"ppo.lr=1e-4"`` -> (["ppo", "lr"], 1e-4); the value is read as a TOML value, and a
    bare word that is not valid TOML is taken as a string (``world.name=lab``)."""
    if "=" not in text:
        raise ConfigError(f"override {text!r} must look like section.key=value")
    key, raw = text.split("=", 1)
    key = key.strip()
    try:
        value = tomllib.loads(f"v = {raw.strip()}")["v"]
    except tomllib.TOMLDecodeError:
        value = raw.strip()
    return key.split("."), value


def from_dict(data: dict[str, Any]) -> Config:
    cfg = _build(Config, data, "")
    w = cfg.world
    if w.start_goal_min_m > w.start_goal_max_m:
        raise ConfigError(f"world.start_goal_min_m ({w.start_goal_min_m}) must not exceed "
                          f"world.start_goal_max_m ({w.start_goal_max_m})")
    if cfg.env.goal_input == "waypoint" and cfg.env.odom_frame != "body":
        raise ConfigError('env.goal_input = "waypoint" needs env.odom_frame = "body" (a world-frame d_t has no goal)')
    if not (cfg.env.odom_drift_scale >= 0.0 and math.isfinite(cfg.env.odom_drift_scale)):
        raise ConfigError(f"env.odom_drift_scale ({cfg.env.odom_drift_scale}) must be a finite number >= 0")
    if cfg.agent.shield and cfg.agent.scan_fusion_scans == 0:
        raise ConfigError("agent.shield needs agent.scan_fusion_scans > 0 (on the raw scan its noise reads as obstacles)")
    if cfg.ppo.shield_teacher_coef > 0 and cfg.agent.scan_fusion_scans == 0:
        raise ConfigError("ppo.shield_teacher_coef > 0 needs agent.scan_fusion_scans > 0 (the shield reads the fused scan)")
    if cfg.agent.clearance_input and cfg.agent.scan_fusion_scans == 0:
        raise ConfigError("agent.clearance_input needs agent.scan_fusion_scans > 0 (on the raw scan its noise reads as obstacles)")
    t = cfg.td3
    if t.buffer_size <= t.batch_size:
        raise ConfigError(f"td3.buffer_size ({t.buffer_size}) must exceed td3.batch_size ({t.batch_size})")
    if t.buffer_size < 2 * t.num_envs:
        raise ConfigError(f"td3.buffer_size ({t.buffer_size}) must hold at least 2 steps of td3.num_envs ({t.num_envs})")
    if NUM_RAYS % t.scan_beams:
        raise ConfigError(f"td3.scan_beams ({t.scan_beams}) must divide the {NUM_RAYS} rays")
    p = cfg.ppo
    if p.num_envs % p.num_minibatches:
        raise ConfigError(f"ppo.num_envs ({p.num_envs}) must be divisible by ppo.num_minibatches "
                          f"({p.num_minibatches}): minibatches are whole env sequences")
    return cfg


def parse_seeds(text: str) -> list[int]:
    """"0-4" -> [0, 1, 2, 3, 4]; "0,3,7" -> [0, 3, 7] (``--seeds``, a study's seeds)."""
    out: list[int] = []
    try:
        for part in str(text).split(","):
            part = part.strip()
            if "-" in part:
                a, b = part.split("-", 1)
                out.extend(range(int(a), int(b) + 1))
            elif part:
                out.append(int(part))
    except ValueError:
        out = []
    if not out or len(set(out)) != len(out):
        raise ConfigError(f"bad seeds {text!r}: give e.g. 0-4 or 0,3,7 (no repeats)")
    return out


# The shipped configs (the repository's top-level configs/ links here), found from any folder.
CONFIG_DIR = Path(__file__).resolve().parent / "configs"


def config_path(path: str | Path) -> Path:
    """``path`` if it names a file; else a shipped config of that name (``qsne.toml`` or
    ``qsne``), so ``--config qsne.toml`` works from any working directory."""
    p = Path(path)
    if p.is_file():
        return p
    for name in (p.name, p.name + ".toml"):
        if p.parent == Path(".") and (CONFIG_DIR / name).is_file():
            return CONFIG_DIR / name
    raise ConfigError(f"config file not found: {p.resolve()} (shipped configs: "
                      f"{', '.join(sorted(q.stem for q in CONFIG_DIR.glob('*.toml')))})")


# Keys that stored runs may hold and no config has any more, with the one value every stored run
# had: ``from_stored`` drops them so an older run folder still loads (a TOML or --set naming one is
# refused like any unknown key), and a study cell's id still hashes them (``ablate/spec.Cell.key``)
# so finished cells keep their ids. sim.solver_*: MJX's constraint solver, which the env's step
# no longer runs (``sim/model.advance``: it acted only on a contact, which ends the episode).
RETIRED = {"sim": {"solver_iterations": 1, "solver_ls_iterations": 4, "solver_tolerance": 1e-4}}
# Keys added after study cells were stored, with the value under which the code behaves as it did
# before the key existed: a cell's id leaves a key out while it holds that value
# (``ablate/spec.Cell.key``), so adding a key does not orphan finished cells.
ADDED = {"agent": {"clearance_input": False}, "ppo": {"shield_teacher_coef": 0.0, "shield_teacher_margin_m": 0.05},
         "env": {"localisation": "true", "odom_drift_scale": 1.0, "amcl": "paper"}}


def from_stored(data: dict[str, Any]) -> Config:
    """The config a stored ``to_dict`` describes (a run folder's ``config.json``, a study
    cell's resolved config), written by this version or an older one."""
    data = {k: dict(v) if isinstance(v, dict) else v for k, v in data.items()}
    for section, keys in RETIRED.items():
        if isinstance(data.get(section), dict):
            data[section] = {k: v for k, v in data[section].items() if k not in keys}
    # a key the stored config predates ran with its ADDED value, whatever today's default is
    for section, keys in ADDED.items():
        if isinstance(data.get(section), dict):
            data[section] = {**keys, **data[section]}
    return from_dict(data)


def load_config(path: str | Path | None = None, overrides: typing.Sequence[str] = ()) -> Config:
    """Load ``path`` (``config_path``: a file, or a shipped config by name; with its
    ``extends`` chain) and apply dotted ``overrides``.

    ``path=None`` gives the dataclass defaults, which are what ``qsne train`` runs with no
    config: the full QSNE on office at a CPU-sized budget, the paper's values except the fields
    whose comment says "not in the paper" (docs/deviations.md); ``configs/paper.toml`` lists
    the paper's values of those."""
    data = _read_toml(config_path(path)) if path is not None else {}
    return from_dict(_apply_overrides(data, overrides))


def with_overrides(cfg: Config, overrides: typing.Sequence[str]) -> Config:
    """``cfg`` with dotted ``overrides`` ("section.key=value") applied, validated."""
    return from_dict(_apply_overrides(to_dict(cfg), overrides))


def _apply_overrides(data: dict[str, Any], overrides: typing.Sequence[str]) -> dict[str, Any]:
    for text in overrides:
        keys, value = parse_override(text)
        node = data
        for k in keys[:-1]:
            node = node.setdefault(k, {})
            if not isinstance(node, dict):
                raise ConfigError(f"override {text!r}: {k!r} is not a section")
        node[keys[-1]] = value
    return data


def to_dict(cfg: Any) -> dict[str, Any]:
    """Plain dict (tuples as lists) for writing TOML/JSON next to a run."""

    def conv(v: Any) -> Any:
        if dataclasses.is_dataclass(v):
            return {f.name: conv(getattr(v, f.name)) for f in dataclasses.fields(v)}
        if isinstance(v, tuple):
            return [conv(x) for x in v]
        return v

    return conv(cfg)


def replace(cfg: Config, **sections: Any) -> Config:
    """``replace(cfg, ppo={"lr": 1e-4})``: a copy with some section keys changed (validated)."""
    data = to_dict(cfg)
    data = _merge(data, sections)
    return from_dict(data)
