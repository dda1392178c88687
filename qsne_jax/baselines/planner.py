"""Global planner of the classical stack: NavFn's scheme on the saved map (host, numpy).

The potential is the geodesic distance to the goal over the map inflated by the footprint
(``sim/geodesic.goal_fields``: Dijkstra with 16 neighbours on a ``PLAN_CELL_M`` grid whose cells
keep ``inflation_m`` to every occupied map cell); the plan is the steepest 8-neighbour descent
of that potential from the robot's estimated position to the goal's cell, so replanning from a
new estimate is one more descent, not another Dijkstra. NavFn differs in its potential (a
quadratic wavefront) and its gradient interpolation, not in what it computes.

The inflation is the Husky capsule's half-width plus a margin. Where the goal cannot be reached
with that margin (a doorway narrower than 2 x 0.5 m), the plan is made with the collision
radius alone (``geodesic.RADIUS_M``); where it cannot be reached even then, the trial is
"unreachable": ``Plan.reachable`` is False and the stack stands still (no search, no hang).
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
from scipy import ndimage

from qsne_jax.sim import geodesic

PLAN_CELL_M = 0.1
_KING = geodesic._KING


SNAP_M = 0.6  # a start or goal this close to the plan's free space joins it (the robot may
# stand inside the inflation margin: its capsule needs only 0.335 m)


class Plan(NamedTuple):
    field_m: np.ndarray  # (Hc, Wc) potential, m to the goal along the inflated map
    cell_m: float
    goal_xy: np.ndarray  # (2,)
    inflation_m: float  # the radius the potential was built with
    free: np.ndarray  # (Hc, Wc) bool, the free cells connected to the goal (all False: unreachable)
    near: np.ndarray  # (2, Hc, Wc) int, per cell the nearest ``free`` cell (row, col)
    near_m: np.ndarray  # (Hc, Wc) distance (m) to it


def cell_of(shape: tuple[int, int], cell_m: float, xy: np.ndarray) -> tuple[int, int]:
    h, w = shape
    return (int(np.clip(np.floor(xy[1] / cell_m), 0, h - 1)), int(np.clip(np.floor(xy[0] / cell_m), 0, w - 1)))


def _snap(free: np.ndarray, near: np.ndarray, near_m: np.ndarray, cell: tuple[int, int]) -> tuple[int, int] | None:
    if not free.any() or near_m[cell] > SNAP_M:
        return None
    return int(near[0][cell]), int(near[1][cell])


def make_plan(occupancy: np.ndarray, occ_cell_m: float, start_xy: np.ndarray, goal_xy: np.ndarray,
              inflation_m: float) -> Plan:
    """The potential to ``goal_xy`` (2,) on ``occupancy`` (H, W) bool at ``occ_cell_m``
    (cell (i, j) centred at ((j+.5)c, (i+.5)c)) with ``inflation_m``; with the collision
    radius instead where ``start_xy`` cannot reach the goal with it; an unreachable plan (no
    free cell) where it cannot even then."""
    goal_xy = np.asarray(goal_xy, np.float64)
    for radius in (inflation_m, geodesic.RADIUS_M):
        trav = geodesic.traversable(occupancy, occ_cell_m, PLAN_CELL_M, radius)
        labels, _ = ndimage.label(trav, structure=np.ones((3, 3), bool))
        dist, near = ndimage.distance_transform_edt(~trav, return_indices=True)
        g = _snap(trav, near, dist * PLAN_CELL_M, cell_of(trav.shape, PLAN_CELL_M, goal_xy))
        s = _snap(trav, near, dist * PLAN_CELL_M, cell_of(trav.shape, PLAN_CELL_M, start_xy))
        if g is None or s is None or labels[g] != labels[s]:
            continue
        free = labels == labels[g]
        field = geodesic.goal_fields(occupancy, occ_cell_m, goal_xy[None], PLAN_CELL_M, radius)[0]
        dist, near = ndimage.distance_transform_edt(~free, return_indices=True)
        return Plan(field, PLAN_CELL_M, goal_xy, radius, free, near, dist * PLAN_CELL_M)
    shape = geodesic.coarse_shape(occupancy.shape, occ_cell_m, PLAN_CELL_M)
    return Plan(np.zeros(shape, np.float32), PLAN_CELL_M, goal_xy, geodesic.RADIUS_M, np.zeros(shape, bool),
                np.zeros((2,) + shape, int), np.full(shape, np.inf))


def _descend_cells(field: np.ndarray, start: tuple[int, int], max_steps: int) -> list[tuple[int, int]]:
    """Steepest 8-neighbour descent of ``field`` from ``start`` (row, col) until no neighbour is
    lower (the goal's cell)."""
    h, w = field.shape
    cells = [start]
    i, j = start
    for _ in range(max_steps):
        nb = np.clip(np.array([i, j]) + _KING, 0, [h - 1, w - 1])
        vals = field[nb[:, 0], nb[:, 1]]
        k = int(np.argmin(vals))
        if vals[k] >= field[i, j]:
            break
        i, j = int(nb[k, 0]), int(nb[k, 1])
        cells.append((i, j))
    return cells


def path_from(plan: Plan, xy: np.ndarray) -> tuple[np.ndarray, bool]:
    """The global path from ``xy`` (2,): (P, 2) cell centres from the free cell nearest the
    robot down to the goal's cell, then the goal point itself; and whether there is one (False:
    the goal is unreachable or the robot is off the free space; the path is then ``xy``)."""
    start = _snap(plan.free, plan.near, plan.near_m, cell_of(plan.field_m.shape, plan.cell_m, xy))
    if start is None:
        return np.asarray(xy, np.float64)[None], False
    cells = _descend_cells(plan.field_m, start, plan.field_m.size)
    pts = (np.asarray(cells, np.float64)[:, ::-1] + 0.5) * plan.cell_m
    return np.concatenate([pts, plan.goal_xy[None]], 0), True


def lookahead(path: np.ndarray, xy: np.ndarray, distance_m: float) -> tuple[np.ndarray, int]:
    """The point ``distance_m`` along ``path`` (P, 2) past its point nearest to ``xy`` (or the
    path's end), and the index of that nearest point."""
    near = int(np.argmin(np.hypot(*(path - xy).T)))
    seg = np.hypot(*np.diff(path[near:], axis=0).T)
    along = np.concatenate([[0.0], np.cumsum(seg)])
    k = int(np.searchsorted(along, distance_m))
    return path[min(near + k, len(path) - 1)], near
