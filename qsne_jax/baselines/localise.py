"""Localisation sources of the classical stack (host): ``oracle`` (the true pose, an upper
bound) and ``amcl`` (Nav2's AMCL through the ``amcl`` bindings, on the saved map, fed the
degraded scan and drifting wheel odometry).

AMCL. The bindings (PyPI ``amcl`` 0.1.2, GPL-3: the optional extra ``baselines``) wrap Nav2's
particle filter with its beam laser model; ``update`` runs the motion model, the sensor model
and a resampling every call, so updates are gated the way Nav2 gates them: only after the
odometry has moved ``update_min_d`` (0.25 m) or turned ``update_min_a`` (0.2 rad) since the last
one (and at the first scan). Between updates the estimate is the last AMCL pose moved by the
odometry since (what the map -> odom transform does on the robot). The scan goes in as
(range, bearing) pairs of its valid rays (nulls dropped; noisy ranges kept: AMCL does not know
which are noisy), max readings at the LiDAR's range. Settings (``AMCL_SETTINGS``, shared with
the jitted filter of sim/localiser.py):
  nav2   Nav2's defaults: 500-2000 particles, z_hit 0.5, z_short 0.05, z_max 0.05,
         z_rand 0.5, sigma_hit 0.2, lambda_short 0.1, 60 beams, alpha1-5 0.2, recovery
         alphas 0 (off, in Nav2 and in ROS 1's AMCL alike);
  paper  the paper's reduced robustness (3.1): max particles 100 (min 100 too: Nav2's min of
         500 would exceed it) and z_hit 0.05, the rest as nav2.
The bindings have only the beam model; Nav2's default sensor model is the likelihood field,
which the jitted filter implements. In the beam model z_hit 0.05 puts the hit term's peak at 3x
the random term (z_rand / range_max), so a particle on the right pose barely outweighs a wrong
one: with ``paper`` the bindings lose the robot within seconds even on the clean scan, at any
particle count, while 100 particles with z_hit 0.5 track it (localiser_check.json's
clean|paper rows). Their paper-settings rows therefore measure that, not the planner.
The initial pose is the trial's true start with Nav2's initial covariance (0.5 m, 0.26 rad
standard deviations), as an operator's "2D pose estimate" would set it.
"""

from __future__ import annotations

import numpy as np

from qsne_jax.errors import import_extra
from qsne_jax.sim.localiser import AMCL_SETTINGS, AmclSettings
from qsne_jax.sim.odometry import compose, relative, wrap


def import_amcl():
    return import_extra("amcl", "baselines", "the amcl localisation")


class Oracle:
    """The true pose."""

    def update(self, true_pose: np.ndarray, odom_pose: np.ndarray, ranges_m: np.ndarray) -> np.ndarray:
        return np.asarray(true_pose, np.float64)


class Amcl:
    """Nav2's AMCL on the saved ``occupancy`` (H, W) bool at ``cell_m`` (map frame = world
    frame, origin at the grid's corner), started at ``start_pose`` (3,) with the settings'
    initial covariance (the particle cloud drawn around it; ``init_pose`` overrides the
    centre, for tests of convergence from a wrong guess)."""

    def __init__(self, occupancy: np.ndarray, cell_m: float, angles_rad: np.ndarray, range_max_m: float,
                 start_pose: np.ndarray, s: AmclSettings, init_pose: np.ndarray | None = None):
        amcl = import_amcl()
        self._amcl, self.s, self.angles, self.range_max_m = amcl, s, np.asarray(angles_rad, np.float64), range_max_m
        self.pf = amcl.AMCL(s.min_particles, s.max_particles, s.alpha_slow, s.alpha_fast, amcl.MotionParameters(*s.alphas),
                            amcl.LaserParameters(s.z_hit, s.z_short, s.z_max, s.z_rand, s.sigma_hit, s.lambda_short,
                                                 s.chi_outlier, s.max_beams), "differential")
        # rows are y: cell (i, j) is list[i][j], x = j
        self.pf.set_map(amcl.create_occupancy_grid_from_list(np.where(occupancy, 100, 0).astype(int).tolist(), cell_m, 0.0, 0.0))
        p0 = np.asarray(start_pose if init_pose is None else init_pose, np.float64)
        self.pf.set_initial_pose(amcl.Vector3D(*map(float, p0)),
                                 amcl.create_diagonal_covariance(s.init_std_xy_m ** 2, s.init_std_xy_m ** 2, s.init_std_yaw_rad ** 2))
        self.pf.set_laser_pose(amcl.Vector3D(0.0, 0.0, 0.0))
        self.odom_at_update: np.ndarray | None = None
        self.pose_at_update = p0
        self.updates = 0

    def update(self, true_pose: np.ndarray, odom_pose: np.ndarray, ranges_m: np.ndarray) -> np.ndarray:
        odom_pose = np.asarray(odom_pose, np.float64)
        if self.odom_at_update is not None:
            moved = relative(self.odom_at_update, odom_pose)
            if np.hypot(moved[0], moved[1]) < self.s.update_min_d and abs(moved[2]) < self.s.update_min_a:
                return compose(self.pose_at_update, moved)
        valid = ranges_m >= 0.0
        pairs = np.stack([np.minimum(ranges_m[valid], self.range_max_m), self.angles[valid]], -1)
        a = self._amcl
        self.pf.update(a.create_laser_scan_from_list(pairs.tolist(), self.range_max_m), a.Vector3D(*map(float, odom_pose)))
        m = self.pf.get_pose_mean()
        self.pose_at_update = np.array([m.x, m.y, wrap(m.theta)])
        self.odom_at_update = odom_pose
        self.updates += 1
        return self.pose_at_update
