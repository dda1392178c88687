"""Scripted exploration routes (host planning) and a jitted pure-pursuit follower.

A trained policy does not yet drive well enough to map a world, so the mapping episodes are
driven by a script: the robot visits viewpoints spread over the world's reachable free space and
then stands still, while the agent's network runs along on the degraded scans (``record.py``).

Planning (``plan_route``) on the world's 0.1 m static grid:
  * drivable cells: distance to every static obstacle > ``clearance_m`` (0.45 m: the Husky is
    0.67 m wide; its 0.6 m circumscribed radius would close the 1.1-1.2 m doors of ``indoor``
    and ``lab``), the connected region holding the start; cells within ``keep_off_m`` of an
    obstacle cost more, so legs keep to the middle of corridors;
  * viewpoints: for each node of a ``spacing_m`` (4 m) lattice, the drivable cell nearest to it
    (within half a spacing);
  * tour: greedy nearest neighbour by path length from the start viewpoint; the legs are
    cheapest 8-connected paths on the drivable cells (scipy ``csgraph.dijkstra``), resampled
    at ``step_m`` (0.1 m).

Moving obstacles (``mover_coverage``): a route must not drive where the world's movers drive
(parking's main lane carries two cars at 5-10 m/s; its pedestrians cross through the gaps
between bays). Each mover shuttles at constant speed between its end points, so over time its
centre is uniform along its segment; a cell's *coverage* is the fraction of that time the
mover's footprint, inflated by ``margin_m`` (0.55 m: the Husky capsule's 0.5 m half-length plus
5 cm), covers the cell's centre, summed over movers. The planner puts no viewpoint and no start
on a covered cell (coverage > ``avoid_max``, 1 %) and charges ``avoid_weight`` (200) x coverage
per cell driven over, so a route only crosses a mover's lane where it must, and then where the
movers are rarest (parking: at the lane's ends, beside the cars' turning points).

Following (``pure_pursuit``): steer to the first path point at least ``lookahead_m`` ahead of
the last reached point, w = clip(k_w * heading error), v = v_cruise * max(cos(err), 0)^2 (turn
on the spot at sharp corners); stop at the end of the path.
"""

from __future__ import annotations

from typing import NamedTuple

import jax.numpy as jnp
import numpy as np
from scipy import ndimage
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import dijkstra


def drivable(occupancy: np.ndarray, cell_m: float, clearance_m: float) -> np.ndarray:
    """(H, W) bool cells with more than ``clearance_m`` to every static obstacle."""
    return ndimage.distance_transform_edt(~occupancy) * cell_m > clearance_m


def _graph(free: np.ndarray, cost: np.ndarray):
    """Symmetric 8-connected graph over the ``free`` cells (flat indices); an edge weighs its
    length (cells) times the mean ``cost`` of its end cells."""
    h, w = free.shape
    ii, jj = np.nonzero(free)
    rows, cols, wts = [], [], []
    for di, dj, c in [(0, 1, 1.0), (1, 0, 1.0), (1, 1, np.sqrt(2)), (1, -1, np.sqrt(2))]:
        ni, nj = ii + di, jj + dj
        ok = (ni < h) & (nj >= 0) & (nj < w)
        ok[ok] = free[ni[ok], nj[ok]]
        rows.append(ii[ok] * w + jj[ok])
        cols.append(ni[ok] * w + nj[ok])
        wts.append(c * 0.5 * (cost[ii[ok], jj[ok]] + cost[ni[ok], nj[ok]]))
    r, c_, wt = np.concatenate(rows), np.concatenate(cols), np.concatenate(wts)
    g = coo_matrix((wt, (r, c_)), shape=(h * w, h * w)).tocsr()
    return g + g.T


def plan_route(
    occupancy: np.ndarray,
    cell_m: float,
    start_xy_m: np.ndarray,
    clearance_m: float = 0.45,
    spacing_m: float = 4.0,
    step_m: float = 0.1,
    keep_off_m: float = 1.0,
    coverage: np.ndarray | None = None,
    avoid_weight: float = 200.0,
    avoid_max: float = 0.01,
) -> np.ndarray:
    """(P, 2) path (m) from ``start_xy_m`` through the viewpoints of the reachable free space.
    Cells closer than ``keep_off_m`` to an obstacle cost up to 3x to drive through, so paths
    keep to the middle of corridors where they can. ``coverage`` (H, W) (``mover_coverage``):
    no viewpoint on cells above ``avoid_max``, and ``avoid_weight`` x coverage extra cost."""
    dist_m = ndimage.distance_transform_edt(~occupancy) * cell_m
    free = dist_m > clearance_m
    h, w = free.shape
    labels, _ = ndimage.label(free, structure=np.ones((3, 3)))
    si, sj = int(np.floor(start_xy_m[1] / cell_m)), int(np.floor(start_xy_m[0] / cell_m))
    if not free[si, sj]:
        raise ValueError(f"start {start_xy_m} is not drivable at clearance {clearance_m} m")
    region = labels == labels[si, sj]
    ii, jj = np.nonzero(region)
    xy = np.stack([(jj + 0.5) * cell_m, (ii + 0.5) * cell_m], 1)
    if coverage is not None:
        view_ok = coverage[ii, jj] <= avoid_max
        xy_v, ii_v, jj_v = xy[view_ok], ii[view_ok], jj[view_ok]
    else:
        xy_v, ii_v, jj_v = xy, ii, jj
    views = []
    for gx in np.arange(spacing_m / 2, w * cell_m, spacing_m):
        for gy in np.arange(spacing_m / 2, h * cell_m, spacing_m):
            if len(xy_v) == 0:
                continue
            d = np.hypot(xy_v[:, 0] - gx, xy_v[:, 1] - gy)
            k = int(np.argmin(d))
            if d[k] < spacing_m / 2:
                views.append(ii_v[k] * w + jj_v[k])
    cost = 1.0 + 2.0 * np.clip(1.0 - dist_m / keep_off_m, 0.0, 1.0)
    if coverage is not None:
        cost = cost + avoid_weight * coverage
    g = _graph(region, cost)
    cur = si * w + sj
    todo = set(views) - {cur}
    cells = [cur]
    while todo:
        dist, pred = dijkstra(g, indices=cur, return_predecessors=True)
        nxt = min(todo, key=lambda v: dist[v])
        if not np.isfinite(dist[nxt]):
            break
        leg = []
        v = nxt
        while v != cur:
            leg.append(v)
            v = pred[v]
        cells.extend(leg[::-1])
        todo.discard(nxt)
        # viewpoints passed on the way count as visited
        todo -= set(leg)
        cur = nxt
    ci, cj = np.divmod(np.asarray(cells), w)
    pts = np.stack([(cj + 0.5) * cell_m, (ci + 0.5) * cell_m], 1)
    pts[0] = start_xy_m
    return resample(pts, step_m)


def route_starts(occupancy: np.ndarray, cell_m: float, n: int, clearance_m: float = 0.75, seed: int = 0,
                 exclude: np.ndarray | None = None) -> np.ndarray:
    """(n, 2) start positions: cells of the largest region with ``clearance_m`` (room to turn on
    the spot) and not in ``exclude`` (H, W bool, e.g. movers' lanes), drawn with a fixed seed and
    spread out (farthest-point order)."""
    free = drivable(occupancy, cell_m, clearance_m)
    if exclude is not None:
        free &= ~exclude
    labels, k = ndimage.label(free, structure=np.ones((3, 3)))
    sizes = ndimage.sum(free, labels, index=np.arange(1, k + 1))
    ii, jj = np.nonzero(labels == 1 + int(np.argmax(sizes)))
    xy = np.stack([(jj + 0.5) * cell_m, (ii + 0.5) * cell_m], 1)
    rng = np.random.default_rng(seed)
    picks = [int(rng.integers(len(xy)))]
    d = np.hypot(*(xy - xy[picks[0]]).T)
    for _ in range(n - 1):
        picks.append(int(np.argmax(d)))
        d = np.minimum(d, np.hypot(*(xy - xy[picks[-1]]).T))
    return xy[picks]


def mover_coverage(movers, shape: tuple[int, int], cell_m: float, margin_m: float = 0.55,
                   samples: int = 200) -> np.ndarray:
    """(H, W) float: time fraction each cell centre lies in a mover's footprint inflated by
    ``margin_m``, summed over movers (``sim.worlds.Movers``: kind 0 pedestrian circle of radius
    size[0], kind 1 car box of half extents size along its path). Zeros for a world without
    movers."""
    h, w = shape
    cov = np.zeros(shape)
    if len(movers.kind) == 0:
        return cov
    xs = (np.arange(w) + 0.5) * cell_m
    ys = (np.arange(h) + 0.5) * cell_m
    gx, gy = np.meshgrid(xs, ys)
    frac = (np.arange(samples) + 0.5) / samples
    for kind, a, b, size in zip(movers.kind, movers.a_m, movers.b_m, movers.size_m):
        a, b = np.asarray(a, float), np.asarray(b, float)
        seg = b - a
        heading = np.arctan2(seg[1], seg[0])
        c, s = np.cos(heading), np.sin(heading)
        # bounding box of the sweep, to keep the work small
        r = float(np.hypot(*size)) + margin_m
        box = ((gx > min(a[0], b[0]) - r) & (gx < max(a[0], b[0]) + r)
               & (gy > min(a[1], b[1]) - r) & (gy < max(a[1], b[1]) + r))
        px, py = gx[box], gy[box]
        hits = np.zeros(len(px))
        for f in frac:
            cx, cy = a + f * seg
            dx, dy = px - cx, py - cy
            if kind == 1:
                lx, ly = c * dx + s * dy, -s * dx + c * dy
                # rounded box: the footprint grown by margin_m in every direction
                ex = np.maximum(np.abs(lx) - size[0], 0.0)
                ey = np.maximum(np.abs(ly) - size[1], 0.0)
                inside = ex**2 + ey**2 <= margin_m**2
            else:
                inside = dx**2 + dy**2 <= (size[0] + margin_m) ** 2
            hits += inside
        cov[box] += hits / samples
    return cov


def resample(pts: np.ndarray, step_m: float) -> np.ndarray:
    """(P, 2) polyline resampled at ``step_m`` arc length (end point kept)."""
    seg = np.hypot(*np.diff(pts, axis=0).T)
    s = np.concatenate([[0.0], np.cumsum(seg)])
    if s[-1] == 0:
        return pts[:1]
    q = np.append(np.arange(0.0, s[-1], step_m), s[-1])
    return np.stack([np.interp(q, s, pts[:, 0]), np.interp(q, s, pts[:, 1])], 1)


def path_length_m(path: np.ndarray) -> float:
    return float(np.hypot(*np.diff(path, axis=0).T).sum())


class Follower(NamedTuple):
    idx: jnp.ndarray  # () int32 index of the last reached path point


def pure_pursuit(
    pose: jnp.ndarray,
    path: jnp.ndarray,
    n_valid: jnp.ndarray,
    state: Follower,
    v_cruise_mps: float = 0.8,
    w_max_radps: float = 1.0,
    k_w: float = 2.0,
    lookahead_m: float = 0.6,
    window: int = 30,
) -> tuple[jnp.ndarray, Follower]:
    """(cmd (2,) [v_mps, w_radps], new state) for pose (3,) along path (P, 2) of which the first
    ``n_valid`` points are real (the rest repeat the end)."""
    last = n_valid - 1
    ks = state.idx + jnp.arange(window)
    ks = jnp.minimum(ks, last)
    d = jnp.linalg.norm(path[ks] - pose[:2], axis=1)
    # furthest point of the window already within the lookahead circle
    within = d < lookahead_m
    reached = jnp.where(within.any(), jnp.max(jnp.where(within, ks, 0)), state.idx)
    reached = jnp.maximum(reached, state.idx)
    target = path[jnp.minimum(reached + 1, last)]
    delta = target - pose[:2]
    err = jnp.arctan2(delta[1], delta[0]) - pose[2]
    err = (err + jnp.pi) % (2 * jnp.pi) - jnp.pi
    done = (reached >= last - 1) & (jnp.linalg.norm(path[last] - pose[:2]) < 0.3)
    w = jnp.clip(k_w * err, -w_max_radps, w_max_radps)
    v = v_cruise_mps * jnp.maximum(jnp.cos(err), 0.0) ** 2
    cmd = jnp.where(done, jnp.zeros(2), jnp.stack([v, w]))
    return cmd, Follower(reached.astype(jnp.int32))
