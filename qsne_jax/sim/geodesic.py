"""Geodesic (shortest collision-free path) distance fields to a fixed set of goals (host side).

Used by the reward (``env.progress_distance = "geodesic"``): a straight-line potential pays for
driving into the wall between the robot and a goal in the next room; the geodesic one pays for
driving to the door. And, with ``env.goal_input = "waypoint"``, by the observation: ``descend``
walks the field downhill from the robot to a waypoint on the shortest path (the global plan a
local planner follows). Both are privileged: the static map and the true pose.

Grids. The world's static occupancy is the fine grid (``cell_m``, 0.1 m; cell (i, j) centred at
((j+.5)c, (i+.5)c)). The fields live on a coarse grid of ``coarse_cell_m`` (0.25 m) with the
same convention, (Hc, Wc) = ceil(world size / coarse_cell_m) (rows, cols).

Traversable cells: coarse cells whose centre is farther than ``radius_m`` (0.35 m: the Husky
capsule's 0.335 m half-width plus a little) from every static obstacle. The clearance is the
Euclidean distance transform of the FINE grid (distance to the nearest occupied fine-cell centre),
read at the coarse centres by bilinear interpolation: downsampling the occupancy first could drop
a 0.2 m wall that falls between 0.25 m centres and let paths leak through it.

Distances: Dijkstra (scipy ``csgraph.dijkstra``, one row per goal) on the traversable cells with
16 neighbours (the 8 king moves and the 8 knight moves (1, 2)): an 8-connected grid measures
octile distance, up to 8.2 % longer than the straight line depending on the direction (so the
reward per metre would vary by 8 % with heading); 16 neighbours bring that to 2.7 %. A knight
move needs both cells it passes between to be traversable, so it cannot cut a corner; a king
move between two cells with > 0.35 m clearance cannot touch an obstacle (its points are within
0.18 m of an end). Each goal is a virtual source joined to the traversable centres of its
bilinear stencil by their Euclidean distances, so the interpolated field is ~0 at the goal point
itself, not at the nearest grid node.

Only the traversable cells connected to some goal are kept. Every other cell (obstacles, the
0.35 m margin, closed-off pockets) takes the value of its nearest kept cell plus the Euclidean
distance to it, so the field is finite and continuous-ish everywhere inside the world: a robot
whose centre is in the margin (it can be, down to 0.335 m) still sees a sensible potential. A cell
that cannot reach a goal at all (a kept component without that goal) gets ``unreachable_m``: the
largest reachable distance of the set plus the world's diagonal, finite and of the world's scale,
never inf/NaN.
"""

from __future__ import annotations

import hashlib
from collections import OrderedDict

import jax
import jax.numpy as jnp
import numpy as np
from scipy import ndimage, sparse
from scipy.sparse.csgraph import connected_components, dijkstra

COARSE_CELL_M = 0.25
RADIUS_M = 0.35  # Husky collision capsule radius 0.335 m (sim/model.py) plus 1.5 cm

# (di, dj, length in cells, intermediate cells that must be traversable): half the 16
# neighbourhood; the other half are the reverse edges.
_MOVES = (
    (0, 1, 1.0, ()),
    (1, 0, 1.0, ()),
    (1, 1, np.sqrt(2.0), ()),
    (1, -1, np.sqrt(2.0), ()),
    (1, 2, np.sqrt(5.0), ((0, 1), (1, 1))),
    (2, 1, np.sqrt(5.0), ((1, 0), (1, 1))),
    (1, -2, np.sqrt(5.0), ((0, -1), (1, -1))),
    (2, -1, np.sqrt(5.0), ((1, 0), (1, -1))),
)


def coarse_shape(occupancy_shape: tuple[int, int], cell_m: float, coarse_cell_m: float) -> tuple[int, int]:
    """(Hc, Wc) of the coarse grid over a fine grid of ``occupancy_shape`` (H, W)."""
    h_m, w_m = occupancy_shape[0] * cell_m, occupancy_shape[1] * cell_m
    return int(np.ceil(h_m / coarse_cell_m - 1e-9)), int(np.ceil(w_m / coarse_cell_m - 1e-9))


def clearance_m(occupancy: np.ndarray, cell_m: float, coarse_cell_m: float) -> np.ndarray:
    """(Hc, Wc) distance (m) from each coarse centre to the nearest occupied fine-cell centre."""
    fine = ndimage.distance_transform_edt(~occupancy) * cell_m  # (H, W)
    hc, wc = coarse_shape(occupancy.shape, cell_m, coarse_cell_m)
    # coarse centre (I, J) in fine index coordinates (fine centre (i, j) sits at index (i, j))
    fi = (np.arange(hc) + 0.5) * coarse_cell_m / cell_m - 0.5
    fj = (np.arange(wc) + 0.5) * coarse_cell_m / cell_m - 0.5
    ii, jj = np.meshgrid(fi, fj, indexing="ij")
    return ndimage.map_coordinates(fine, [ii, jj], order=1, mode="nearest")


def traversable(occupancy: np.ndarray, cell_m: float, coarse_cell_m: float = COARSE_CELL_M,
                radius_m: float = RADIUS_M) -> np.ndarray:
    """(Hc, Wc) bool coarse cells whose centre has more than ``radius_m`` to every obstacle."""
    return clearance_m(occupancy, cell_m, coarse_cell_m) > radius_m


def _edges(trav: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Undirected edges (flat cell indices a, b and length in cells) of the 16-neighbourhood
    over the traversable cells, each listed once."""
    h, w = trav.shape
    ii, jj = np.nonzero(trav)
    rows, cols, lens = [], [], []
    for di, dj, length, via in _MOVES:
        ni, nj = ii + di, jj + dj
        ok = (ni >= 0) & (ni < h) & (nj >= 0) & (nj < w)
        ok[ok] = trav[ni[ok], nj[ok]]
        for vi, vj in via:
            mi, mj = ii + vi, jj + vj
            inside = (mi >= 0) & (mi < h) & (mj >= 0) & (mj < w)
            ok &= inside
            ok[ok] = trav[mi[ok], mj[ok]]
        rows.append(ii[ok] * w + jj[ok])
        cols.append(ni[ok] * w + nj[ok])
        lens.append(np.full(int(ok.sum()), length))
    return np.concatenate(rows), np.concatenate(cols), np.concatenate(lens)


def _stencil(xy: np.ndarray, coarse_cell_m: float, shape: tuple[int, int]) -> tuple[np.ndarray, np.ndarray]:
    """The 4 coarse cells (rows, cols), each (N, 4), around points ``xy`` (N, 2): the cells
    bilinear interpolation reads."""
    u = xy[:, 0] / coarse_cell_m - 0.5
    v = xy[:, 1] / coarse_cell_m - 0.5
    j0 = np.clip(np.floor(u).astype(int), 0, shape[1] - 2)
    i0 = np.clip(np.floor(v).astype(int), 0, shape[0] - 2)
    di = np.array([0, 0, 1, 1])
    dj = np.array([0, 1, 0, 1])
    return i0[:, None] + di, j0[:, None] + dj


def goal_fields(
    occupancy: np.ndarray,
    cell_m: float,
    goals_xy: np.ndarray,
    coarse_cell_m: float = COARSE_CELL_M,
    radius_m: float = RADIUS_M,
) -> np.ndarray:
    """(G, Hc, Wc) float32 geodesic distance (m) from every coarse cell centre to each of the
    ``goals_xy`` (G, 2) (world frame, m), for a robot of half-width ``radius_m`` in the static
    ``occupancy`` (H, W) bool at ``cell_m``. Finite everywhere (see the module docstring)."""
    goals_xy = np.asarray(goals_xy, np.float64).reshape(-1, 2)
    n_goals = len(goals_xy)
    trav = traversable(occupancy, cell_m, coarse_cell_m, radius_m)
    hc, wc = trav.shape
    n = hc * wc
    a, b, length = _edges(trav)

    # Keep the traversable components that hold a goal's stencil cell.
    grid = sparse.coo_matrix((length, (a, b)), shape=(n, n)).tocsr()
    _, label = connected_components(grid, directed=False)
    si, sj = _stencil(goals_xy, coarse_cell_m, (hc, wc))
    centres = np.stack([(sj + 0.5) * coarse_cell_m, (si + 0.5) * coarse_cell_m], -1)  # (G, 4, 2)
    link = trav[si, sj]  # (G, 4) which stencil cells a goal joins
    # a goal with no traversable stencil cell (too close to an obstacle) joins its nearest
    # traversable cell instead
    _, near = ndimage.distance_transform_edt(~trav, return_indices=True)
    for g in np.nonzero(~link.any(1))[0]:
        ci, cj = near[0, si[g, 0], sj[g, 0]], near[1, si[g, 0], sj[g, 0]]
        si[g], sj[g], link[g] = ci, cj, [True, False, False, False]
        centres[g] = [(cj + 0.5) * coarse_cell_m, (ci + 0.5) * coarse_cell_m]
    if not trav.any():
        raise ValueError("no traversable cell: the robot fits nowhere in this world")
    keep_labels = np.unique(label[(si * wc + sj)[link]])
    keep = trav & np.isin(label, keep_labels).reshape(hc, wc)

    # Directed graph: grid edges both ways (in metres) plus one source node per goal with
    # out-edges only, so no path passes through another goal's source.
    src_g, src_cell = np.nonzero(link)
    src_w = np.linalg.norm(centres[src_g, src_cell] - goals_xy[src_g], axis=1)
    src_flat = (si * wc + sj)[src_g, src_cell]
    rows = np.concatenate([a, b, n + src_g])
    cols = np.concatenate([b, a, src_flat])
    wts = np.concatenate([length * coarse_cell_m, length * coarse_cell_m, np.maximum(src_w, 1e-9)])
    graph = sparse.coo_matrix((wts, (rows, cols)), shape=(n + n_goals, n + n_goals)).tocsr()
    dist = dijkstra(graph, directed=True, indices=n + np.arange(n_goals))[:, :n]  # (G, n)
    dist = dist.reshape(n_goals, hc, wc)

    # Fill every cell outside the kept set from its nearest kept cell.
    fill_m, (ni, nj) = ndimage.distance_transform_edt(~keep, sampling=coarse_cell_m, return_indices=True)
    field = dist[:, ni, nj] + fill_m[None]
    reachable = np.isfinite(field)
    top = field[reachable].max() if reachable.any() else 0.0
    unreachable_m = top + np.hypot(hc * coarse_cell_m, wc * coarse_cell_m)
    return np.where(reachable, field, unreachable_m).astype(np.float32)


_CACHE: OrderedDict[tuple, np.ndarray] = OrderedDict()
_CACHE_SIZE = 16  # fields of one layout: 256 x 120 x 160 float32 (office) is 20 MB


def goal_fields_cached(
    occupancy: np.ndarray,
    cell_m: float,
    goals_xy: np.ndarray,
    coarse_cell_m: float = COARSE_CELL_M,
    radius_m: float = RADIUS_M,
) -> np.ndarray:
    """``goal_fields`` memoised in this process by the content of its inputs (a world is built
    deterministically from (name, seed, cell, clearance), so rebuilding an env reuses them).
    The returned array is shared: do not write to it."""
    occupancy = np.ascontiguousarray(occupancy, bool)
    goals = np.ascontiguousarray(goals_xy, np.float64)
    digest = hashlib.sha1(occupancy.tobytes() + goals.tobytes()).hexdigest()
    key = (digest, occupancy.shape, goals.shape, float(cell_m), float(coarse_cell_m), float(radius_m))
    if key in _CACHE:
        _CACHE.move_to_end(key)
        return _CACHE[key]
    field = goal_fields(occupancy, cell_m, goals, coarse_cell_m, radius_m)
    field.setflags(write=False)
    _CACHE[key] = field
    while len(_CACHE) > _CACHE_SIZE:
        _CACHE.popitem(last=False)
    return field


def clear_cache() -> None:
    """Forget the memoised fields (a timing that must include building them)."""
    _CACHE.clear()


def quantize(fields: np.ndarray) -> tuple[np.ndarray, float]:
    """Fields (..., Hc, Wc) float (m) as uint16 fixed point: (codes, step_m) with value =
    code * step_m, step_m = max / 65535 (office: ~1.5 mm, 1-2 % of one control step's approach).
    Half the bytes of float32 at a resolution float16 cannot give: float16 steps by 3 cm
    between 32 and 64 m."""
    top = float(np.max(fields))
    step_m = max(top, 1e-6) / 65535.0
    return np.round(np.asarray(fields, np.float64) / step_m).astype(np.uint16), step_m


def bilinear(field: jnp.ndarray, xy: jnp.ndarray, coarse_cell_m: float, step_m: float = 1.0) -> jnp.ndarray:
    """() value of ``field`` (Hc, Wc) at ``xy`` (2,) (m) by bilinear interpolation between the
    coarse cell centres (jittable; points beyond the outermost centres take the edge values).
    Exact at the centres, linear along the grid lines between them. ``step_m`` scales integer
    codes (``quantize``) to metres."""
    hc, wc = field.shape
    u = xy[0] / coarse_cell_m - 0.5
    v = xy[1] / coarse_cell_m - 0.5
    j0 = jnp.clip(jnp.floor(u), 0, wc - 2).astype(jnp.int32)
    i0 = jnp.clip(jnp.floor(v), 0, hc - 2).astype(jnp.int32)
    fu = jnp.clip(u - j0, 0.0, 1.0)
    fv = jnp.clip(v - i0, 0.0, 1.0)
    f00, f01 = field[i0, j0].astype(jnp.float32), field[i0, j0 + 1].astype(jnp.float32)
    f10, f11 = field[i0 + 1, j0].astype(jnp.float32), field[i0 + 1, j0 + 1].astype(jnp.float32)
    return step_m * ((1 - fv) * ((1 - fu) * f00 + fu * f01) + fv * ((1 - fu) * f10 + fu * f11))


# The 8 king moves of ``descend`` (row, col): a cell off the goal always has a strictly lower
# king neighbour (a knight-move predecessor's two intermediate cells are traversable and lower).
_KING = np.array([(-1, -1), (-1, 0), (-1, 1), (0, -1), (0, 1), (1, -1), (1, 0), (1, 1)], np.int32)


def descend(field: jnp.ndarray, xy: jnp.ndarray, coarse_cell_m: float, steps: int) -> tuple[jnp.ndarray, jnp.ndarray]:
    """Greedy descent of ``field`` (Hc, Wc) from the coarse cell holding ``xy`` (2,) (m):
    ``steps`` moves, each to the lowest of the 8 neighbours when it is lower than the current
    cell (else stay: the goal's cell, or a local minimum). Returns (xy (2,) of the reached
    cell's centre, its field value in codes ()). Jittable (a fixed-length loop). Never climbs, so
    it cannot cross a wall: every cell of the wall band is higher than the free cells it
    borders on the same side."""
    hc, wc = field.shape
    cell = jnp.stack([jnp.floor(xy[1] / coarse_cell_m), jnp.floor(xy[0] / coarse_cell_m)]).astype(jnp.int32)
    cell = jnp.clip(cell, 0, jnp.array([hc - 1, wc - 1]))
    king = jnp.asarray(_KING)

    def move(_, c):
        nb = jnp.clip(c + king, 0, jnp.array([hc - 1, wc - 1]))
        vals = field[nb[:, 0], nb[:, 1]]
        k = jnp.argmin(vals)
        return jnp.where(vals[k] < field[c[0], c[1]], nb[k], c)

    cell = jax.lax.fori_loop(0, steps, move, cell)
    centre = (cell[::-1].astype(jnp.float32) + 0.5) * coarse_cell_m
    return centre, field[cell[0], cell[1]]
