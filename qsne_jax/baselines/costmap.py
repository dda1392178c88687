"""Local costmap of the classical stack: Nav2's obstacle layer and inflation on the map grid
(host, numpy).

Marks live on a grid over the whole world at ``cell_m`` in the map frame (the frame of the
estimated pose, so a wrong estimate puts obstacles in the wrong place, as it does on the
robot). Each scan, at the estimated pose:
  - returns inside the chassis capsule are dropped (a footprint filter, as laser_filters'
    box filter does on a real robot: noise clipped at 0 m would otherwise put an obstacle
    inside the robot and halt it for good);
  - every valid ray clears the cells it passes through up to ``RAYTRACE_RANGE_M`` (or its
    return), null rays clear nothing (``inf_is_valid`` false);
  - every valid return within ``OBSTACLE_RANGE_M`` marks its cell.
Marks persist until a later ray clears them; ``clear`` (the "clear costmap" recovery) drops
them all. Nav2's defaults: obstacle range 2.5 m, raytrace range 3.0 m.

The planner reads the costmap through ``clearance_m``: for a batch of poses, the chassis
capsule's distance to the nearest mark (the Euclidean distance transform of a window around
the robot, read at ``AXIS_POINTS`` points along the capsule's axis, minus its radius). A
negative clearance is a collision ("lethal"); ``inflation_cost`` is Nav2's exponential decay.
"""

from __future__ import annotations

import numpy as np
from scipy import ndimage

from qsne_jax.sim import model

OBSTACLE_RANGE_M = 2.5
RAYTRACE_RANGE_M = 3.0
WINDOW_M = 8.0  # the local window the planner reads (the trajectories reach < 3.5 m)
AXIS_POINTS = 5
INFLATION_RADIUS_M = 0.55  # Nav2's inflation_radius
COST_SCALING = 3.0  # Nav2's cost_scaling_factor
LETHAL = 253.0


def capsule_axis() -> np.ndarray:
    """(AXIS_POINTS,) body-frame x of the points along the chassis capsule's axis."""
    return np.linspace(-model.CHASSIS_HALF_LEN_M, model.CHASSIS_HALF_LEN_M, AXIS_POINTS)


def inside_chassis(points_xy: np.ndarray) -> np.ndarray:
    """(P, 2) body-frame points -> (P,) bool, within the chassis capsule."""
    x = np.clip(points_xy[:, 0], -model.CHASSIS_HALF_LEN_M, model.CHASSIS_HALF_LEN_M)
    return np.hypot(points_xy[:, 0] - x, points_xy[:, 1]) < model.CHASSIS_RADIUS_M


class LocalCostmap:
    def __init__(self, size_m: tuple[float, float], cell_m: float = 0.05):
        self.cell_m = cell_m
        self.shape = (int(np.ceil(size_m[1] / cell_m)), int(np.ceil(size_m[0] / cell_m)))
        self.marks = np.zeros(self.shape, bool)
        self._window: tuple[np.ndarray, int, int] | None = None

    def clear(self) -> None:
        self.marks[:] = False
        self._window = None

    def _cells(self, xy: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        i = np.floor(xy[..., 1] / self.cell_m).astype(int)
        j = np.floor(xy[..., 0] / self.cell_m).astype(int)
        ok = (i >= 0) & (i < self.shape[0]) & (j >= 0) & (j < self.shape[1])
        return i, j, ok

    def update(self, pose: np.ndarray, ranges_m: np.ndarray, angles_rad: np.ndarray) -> None:
        """One scan: (R,) ranges (null < 0) at body-frame ``angles_rad`` (R,), taken at the
        (estimated) map-frame ``pose`` (3,)."""
        valid = ranges_m >= 0.0
        r, a = ranges_m[valid], angles_rad[valid]
        body = np.stack([r * np.cos(a), r * np.sin(a)], -1)
        keep = ~inside_chassis(body)
        r, a = r[keep], a[keep]
        th = pose[2] + a
        # clearing: samples every half cell up to the return (or the raytrace range), short of it
        reach = np.minimum(r, RAYTRACE_RANGE_M)
        steps = np.arange(0.0, RAYTRACE_RANGE_M, 0.5 * self.cell_m)
        along = steps[None, :] < (reach[:, None] - self.cell_m)
        d = np.where(along, steps[None, :], 0.0)
        pts = np.stack([pose[0] + d * np.cos(th)[:, None], pose[1] + d * np.sin(th)[:, None]], -1)[along]
        i, j, ok = self._cells(pts)
        self.marks[i[ok], j[ok]] = False
        hit = r < OBSTACLE_RANGE_M
        ends = np.stack([pose[0] + r[hit] * np.cos(th[hit]), pose[1] + r[hit] * np.sin(th[hit])], -1)
        i, j, ok = self._cells(ends)
        self.marks[i[ok], j[ok]] = True
        self._window = None

    def _distance(self, centre_xy: np.ndarray) -> tuple[np.ndarray, int, int]:
        """(window distance transform in m, row0, col0) around ``centre_xy``, cached per scan."""
        if self._window is None:
            half = int(WINDOW_M / 2 / self.cell_m)
            ci, cj, _ = self._cells(centre_xy)
            i0, j0 = max(int(ci) - half, 0), max(int(cj) - half, 0)
            win = self.marks[i0:int(ci) + half, j0:int(cj) + half]
            dist = (ndimage.distance_transform_edt(~win) * self.cell_m if win.any()
                    else np.full(win.shape, np.inf))
            self._window = (dist, i0, j0)
        return self._window

    def clearance_m(self, poses: np.ndarray, centre_xy: np.ndarray) -> np.ndarray:
        """(..., 3) map-frame poses -> (...,) the chassis capsule's clearance (m) to the marks
        (distance of its axis points' cells to the nearest marked cell minus its radius and the
        cells' half diagonals;
        ``inf`` with no mark in the window). ``centre_xy`` (2,): the robot, where the window is."""
        dist, i0, j0 = self._distance(centre_xy)
        ax = capsule_axis()
        c, s = np.cos(poses[..., 2])[..., None], np.sin(poses[..., 2])[..., None]
        x, y = poses[..., 0:1] + c * ax, poses[..., 1:2] + s * ax  # (..., A)
        i = np.floor(y / self.cell_m).astype(int) - i0
        j = np.floor(x / self.cell_m).astype(int) - j0
        inside = (i >= 0) & (i < dist.shape[0]) & (j >= 0) & (j < dist.shape[1])
        d = np.where(inside, dist[np.clip(i, 0, dist.shape[0] - 1), np.clip(j, 0, dist.shape[1] - 1)], np.inf)
        # the transform measures between cell centres: the point and the obstacle may each sit
        # half a cell diagonal off theirs, so the bound subtracts both (conservative by <= 7 cm)
        return d.min(-1) - model.CHASSIS_RADIUS_M - np.sqrt(2.0) * self.cell_m

    def window(self, centre_xy: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The marks of the local window around ``centre_xy`` (for the logs): (h, w) bool and
        its lower-left corner (2,) in m."""
        half = int(WINDOW_M / 2 / self.cell_m)
        ci, cj, _ = self._cells(centre_xy)
        i0, j0 = max(int(ci) - half, 0), max(int(cj) - half, 0)
        return self.marks[i0:int(ci) + half, j0:int(cj) + half].copy(), np.array([j0, i0]) * self.cell_m


def inflation_cost(clearance_m: np.ndarray) -> np.ndarray:
    """Nav2's inflation: LETHAL where the footprint touches a mark, 252 * exp(-k * clearance)
    within the inflation radius of the inscribed circle, 0 beyond."""
    inflated = INFLATION_RADIUS_M - model.CHASSIS_RADIUS_M
    cost = (LETHAL - 1.0) * np.exp(-COST_SCALING * np.maximum(clearance_m, 0.0))
    return np.where(clearance_m <= 0.0, LETHAL, np.where(clearance_m < inflated, cost, 0.0))
