"""Map metrics of paper 3.2, computed on the host (numpy / scipy).

Ground truth. The world's static occupancy grid (``World.occupancy``, cell centres inside an
obstacle) marks whole obstacle interiors, which no 2-D LiDAR can see; a SLAM map marks surfaces.
The ground-truth occupied set O is therefore the *surface* of the static grid: occupied cells
with at least one free 4-neighbour (``gt_surface``; cells outside the grid count as occupied,
so the outer face of the boundary walls is not in O). Moving obstacles are not in O.

Estimated occupied set: O_hat = {c : p(c) > theta_occ = 0.65} of the estimated map, after rigid
registration into the ground-truth frame.

Registration (``register``): the rigid transform (rotation theta about the grid centre, then
translation t) that maximises a smooth overlap score sum_c exp(-d(T c)^2 / (2 sigma^2)) over
the centres c of O_hat, with d the distance (m) to the nearest cell of O and sigma one cell; found
by brute force, a coarse grid (+-max_shift_m in 0.1 m steps, +-max_rot_deg in 1 degree steps)
then a fine grid around the best (+-0.1 m in 0.02 m, +-1 degree in 0.2 degrees) where the
candidate with the most hits (transformed centres landing in a cell of O, i.e. TP) wins and the
smooth score only breaks ties. The smooth score for the coarse search: TP is flat almost
everywhere off by more than a cell, the score still points the way; TP for the final choice:
it is the quantity F1 measures, so registration never lowers the F1 of a map in its own frame
by more than cell merging.

Metrics, all under that registration (O_hat' = cells holding a transformed centre of O_hat;
centres falling outside the grid count as false positives):
  * accuracy  = F1 = 2 TP / (2 TP + FP + FN), TP = |O_hat' & O|, FP = |O_hat' - O|,
    FN = |O - O_hat'|;
  * completeness = recall = TP / (TP + FN);
  * map error (m) = mean over the transformed centres of O_hat of the Euclidean distance to the
    nearest cell centre of O (0 for a perfect map; a spurious blob 1 m inside a room adds ~1 m
    per cell); NaN when O_hat is empty;
  * mapping time (``mapping_time``): seconds from the first scan to the step after which the
    trinary map (occupied / free / unknown, ``grid.trinary``) does not change for a 15 s window
    (checked at every scan, 10 Hz; the paper's "no occupancy change on the published map").
    The time is that of the last change before the quiet window. An episode that never has
    such a window is reported as not converged with the episode's duration (censored).
    A noisy stream flips a few cells at almost every scan, so the strict criterion rarely holds;
    ``max_window_changes`` gives the tolerant variant reported beside it (``mapping/pipeline.py``:
    fewer than 50 cells changing within the 15 s window).
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
from scipy import ndimage
from scipy.spatial import cKDTree

from qsne_jax.mapping.grid import OCC_THRESHOLD


def gt_surface(occupancy: np.ndarray) -> np.ndarray:
    """(H, W) bool: occupied cells of ``occupancy`` with a free 4-neighbour."""
    occ = np.asarray(occupancy, bool)
    cross = ndimage.generate_binary_structure(2, 1)
    interior = ndimage.binary_erosion(occ, structure=cross, border_value=1)
    return occ & ~interior


def occupied(prob: np.ndarray, theta_occ: float = OCC_THRESHOLD) -> np.ndarray:
    """(H, W) bool: p > theta_occ."""
    return np.asarray(prob) > theta_occ


class Registration(NamedTuple):
    dx_m: float
    dy_m: float
    dtheta_rad: float
    score: float  # objective at the optimum (1000 x hits + smooth score)


def _centres(mask: np.ndarray, cell_m: float) -> np.ndarray:
    i, j = np.nonzero(mask)
    return np.stack([(j + 0.5) * cell_m, (i + 0.5) * cell_m], 1)


def _transform(pts: np.ndarray, dx: np.ndarray, dy: np.ndarray, th: np.ndarray, centre: np.ndarray) -> np.ndarray:
    """pts (P, 2); dx, dy, th (K,) -> (K, P, 2): rotate about ``centre`` then shift."""
    c, s = np.cos(th)[:, None], np.sin(th)[:, None]
    px, py = pts[:, 0] - centre[0], pts[:, 1] - centre[1]
    x = c * px - s * py + centre[0] + dx[:, None]
    y = s * px + c * py + centre[1] + dy[:, None]
    return np.stack([x, y], -1)


def _lookup(field: np.ndarray, xy: np.ndarray, cell_m: float, outside: float) -> np.ndarray:
    h, w = field.shape
    j = np.floor(xy[..., 0] / cell_m).astype(np.int64)
    i = np.floor(xy[..., 1] / cell_m).astype(np.int64)
    inside = (i >= 0) & (i < h) & (j >= 0) & (j < w)
    return np.where(inside, field[np.clip(i, 0, h - 1), np.clip(j, 0, w - 1)], outside)


def _distance_m(gt: np.ndarray, cell_m: float) -> np.ndarray:
    """(H, W) distance (m) from each cell centre to the nearest ground-truth occupied centre."""
    if not gt.any():
        return np.full(gt.shape, np.inf)
    return ndimage.distance_transform_edt(~gt) * cell_m


def register(
    est_occ: np.ndarray,
    gt_occ: np.ndarray,
    cell_m: float,
    max_shift_m: float = 1.0,
    max_rot_deg: float = 5.0,
    max_points: int = 4000,
    seed: int = 0,
) -> Registration:
    """Rigid transform of ``est_occ`` (H, W) onto ``gt_occ`` (H, W) (both bool, same grid);
    see the module docstring. At most ``max_points`` estimated cells are scored (a fixed random
    subset beyond that)."""
    pts = _centres(est_occ, cell_m)
    if len(pts) == 0 or not gt_occ.any():
        return Registration(0.0, 0.0, 0.0, 0.0)
    if len(pts) > max_points:
        pts = pts[np.random.default_rng(seed).choice(len(pts), max_points, replace=False)]
    dist = _distance_m(gt_occ, cell_m)
    sigma = cell_m
    h, w = gt_occ.shape
    centre = np.array([w * cell_m / 2, h * cell_m / 2])
    far = 10.0 * cell_m

    def best(dxs, dys, ths, hits_weight):
        gx, gy, gt_ = (a.ravel() for a in np.meshgrid(dxs, dys, ths, indexing="ij"))
        score = np.empty(len(gx))
        chunk = max(1, 2_000_000 // len(pts))
        for k in range(0, len(gx), chunk):
            sl = slice(k, k + chunk)
            d = _lookup(dist, _transform(pts, gx[sl], gy[sl], gt_[sl], centre), cell_m, far)
            # hits (d == 0: the point's cell is in O) is TP up to cells merging
            score[sl] = np.exp(-0.5 * (d / sigma) ** 2).sum(1) + hits_weight * (d == 0).sum(1)
        # ties (flat score): the smallest motion wins
        cost = gx**2 + gy**2 + (gt_ * 10.0) ** 2
        order = np.lexsort((cost, -score))
        k = order[0]
        return gx[k], gy[k], gt_[k], score[k]

    step = 0.1
    n = round(max_shift_m / step)
    shifts = np.arange(-n, n + 1) * step
    rots = np.deg2rad(np.arange(-round(max_rot_deg), round(max_rot_deg) + 1, 1.0))
    dx, dy, th, _ = best(shifts, shifts, rots, 0.0)
    fine = np.arange(-5, 6) * 0.02
    fine_rot = np.deg2rad(np.arange(-5, 6) * 0.2)
    # fine stage: TP first (the F1 being measured), the smooth score breaks ties
    dx, dy, th, sc = best(dx + fine, dy + fine, th + fine_rot, 1000.0)
    return Registration(float(dx), float(dy), float(th), float(sc))


def apply_registration(est_occ: np.ndarray, reg: Registration, cell_m: float) -> tuple[np.ndarray, np.ndarray]:
    """(centres (P, 2) of ``est_occ`` moved by ``reg``, (H, W) bool O_hat' on the same grid;
    centres outside the grid are kept in the first output only)."""
    h, w = est_occ.shape
    pts = _centres(est_occ, cell_m)
    centre = np.array([w * cell_m / 2, h * cell_m / 2])
    moved = _transform(pts, np.array([reg.dx_m]), np.array([reg.dy_m]), np.array([reg.dtheta_rad]), centre)[0]
    j = np.floor(moved[:, 0] / cell_m).astype(np.int64)
    i = np.floor(moved[:, 1] / cell_m).astype(np.int64)
    inside = (i >= 0) & (i < h) & (j >= 0) & (j < w)
    grid = np.zeros((h, w), bool)
    grid[i[inside], j[inside]] = True
    return moved, grid


class MapScores(NamedTuple):
    accuracy: float  # F1 in [0, 1]
    completeness: float  # recall in [0, 1]
    error_m: float
    tp: int
    fp: int
    fn: int
    registration: Registration


def score_map(
    prob: np.ndarray,
    gt_occ: np.ndarray,
    cell_m: float,
    theta_occ: float = OCC_THRESHOLD,
    registration: bool = True,
    **register_kw,
) -> MapScores:
    """Paper 3.2 accuracy (F1), completeness (recall) and map error of an estimated map.

    Args:
      prob: (H, W) occupancy probabilities of the estimated map (same grid as ``gt_occ``).
      gt_occ: (H, W) bool ground-truth occupied set O (use ``gt_surface(world.occupancy)``).
      registration: False scores the map in its own frame (identity transform).
    """
    est = occupied(prob, theta_occ)
    reg = register(est, gt_occ, cell_m, **register_kw) if registration else Registration(0.0, 0.0, 0.0, 0.0)
    moved, est_reg = apply_registration(est, reg, cell_m)
    n_outside = int(len(moved) - _count_inside(moved, gt_occ.shape, cell_m))
    tp = int(np.sum(est_reg & gt_occ))
    fp = int(np.sum(est_reg & ~gt_occ)) + n_outside
    fn = int(np.sum(gt_occ & ~est_reg))
    f1 = 2 * tp / (2 * tp + fp + fn) if (2 * tp + fp + fn) else 1.0
    recall = tp / (tp + fn) if (tp + fn) else 1.0
    if len(moved):
        error_m = float(nearest_distance_m(moved, gt_occ, cell_m).mean())
    else:
        error_m = float("nan")
    return MapScores(f1, recall, error_m, tp, fp, fn, reg)


def _count_inside(xy: np.ndarray, shape: tuple[int, int], cell_m: float) -> int:
    h, w = shape
    j = np.floor(xy[:, 0] / cell_m)
    i = np.floor(xy[:, 1] / cell_m)
    return int(np.sum((i >= 0) & (i < h) & (j >= 0) & (j < w)))


def nearest_distance_m(xy: np.ndarray, gt_occ: np.ndarray, cell_m: float) -> np.ndarray:
    """(P,) distance (m) from points (P, 2) to the nearest cell centre of ``gt_occ`` (exact,
    via a k-d tree over the ground-truth centres, so points outside the grid are measured too)."""
    gt_pts = _centres(gt_occ, cell_m)
    if len(gt_pts) == 0:
        return np.full(len(xy), np.inf)
    d, _ = cKDTree(gt_pts).query(xy)
    return d


def mapping_time(changes: np.ndarray, dt_s: float, window_s: float = 15.0, tol_cells: int = 0,
                 max_window_changes: int | None = None) -> tuple[float, bool]:
    """Mapping time (s) of one episode and whether the map converged.

    Args:
      changes: (T,) cells whose trinary state changed at each scan (``grid.MapRun.changes``);
        step 0 is the first scan.
      window_s: quiet window that declares convergence (paper: 15 s).
      tol_cells: changes per scan still counted as "no change" (0: the paper's criterion).
      max_window_changes: if given, a window is quiet when the changes of all its scans sum to
        at most this (a tolerance on the whole window; ``tol_cells`` is then not used).
    Returns:
      (t_s, converged): t_s = step of the last scan before the first quiet window, times dt_s
      (for the strict criterion: the last change); (T * dt_s, False) when no window of
      ``window_s`` is quiet.
    """
    ch = np.asarray(changes)
    n = len(ch)
    w = round(window_s / dt_s)
    if max_window_changes is not None:
        # s[k] = sum of ch[k : k + w]; the window after step t is ch[t + 1 : t + 1 + w]
        c = np.concatenate([[0], np.cumsum(ch)])
        for t in range(n - w):
            if c[t + 1 + w] - c[t + 1] <= max_window_changes:
                return float(t * dt_s), True
        return float(n * dt_s), False
    quiet = ch <= tol_cells
    # run[k] = number of consecutive quiet steps starting at k
    run = np.zeros(n + 1, np.int64)
    for k in range(n - 1, -1, -1):
        run[k] = run[k + 1] + 1 if quiet[k] else 0
    for t in range(n - w):
        if run[t + 1] >= w:
            return float(t * dt_s), True
    return float(n * dt_s), False
