"""Geodesic distance fields: against a plain Dijkstra and hand-computed paths on toy grids,
walls that must not leak, finite fills, the bilinear lookup, quantisation and the cache."""

import heapq

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from qsne_jax.sim import geodesic as geo
from qsne_jax.sim import worlds

CELL_M = 0.1
C = geo.COARSE_CELL_M


def _toy(size_m, inner_boxes):
    """(H, W) occupancy of a ``size_m`` world with 0.2 m outer walls and ``inner_boxes``."""
    w, h = size_m
    t = worlds.WALL_T_M
    outer = [(w / 2, t / 2, w / 2, t / 2, 0), (w / 2, h - t / 2, w / 2, t / 2, 0),
             (t / 2, h / 2, t / 2, h / 2, 0), (w - t / 2, h / 2, t / 2, h / 2, 0)]
    boxes = np.array(outer + list(inner_boxes), np.float32)
    return worlds.rasterize(size_m, boxes, np.zeros((0, 3), np.float32), CELL_M)


# 8 x 6 m, a 0.2 m wall at x = 4 with one 1.2 m door, y in [4.4, 5.6]
DOOR_WALL = [(4.0, 2.2, 0.1, 2.2, 0.0), (4.0, 5.8, 0.1, 0.2, 0.0)]


def _centre(i, j):
    return np.array([(j + 0.5) * C, (i + 0.5) * C])


def _cell(xy):
    return int(xy[1] / C), int(xy[0] / C)


def _reference(trav, goal_xy):
    """Plain heapq Dijkstra over the traversable cells (the 16 moves, knight moves only between
    traversable cells), started from the goal's bilinear stencil at Euclidean distances."""
    h, w = trav.shape
    moves = []
    for di, dj, length, via in geo._MOVES:
        moves.append((di, dj, length, via))
        moves.append((-di, -dj, length, tuple((-a, -b) for a, b in via)))
    dist = np.full(trav.shape, np.inf)
    si, sj = geo._stencil(np.asarray(goal_xy, float)[None], C, trav.shape)
    heap = []
    for i, j in zip(si[0], sj[0]):
        if trav[i, j]:
            d0 = float(np.linalg.norm(_centre(i, j) - goal_xy))
            heap.append((d0, i, j))
    heapq.heapify(heap)
    while heap:
        d, i, j = heapq.heappop(heap)
        if d >= dist[i, j]:
            continue
        dist[i, j] = d
        for di, dj, length, via in moves:
            ni, nj = i + di, j + dj
            if not (0 <= ni < h and 0 <= nj < w and trav[ni, nj]):
                continue
            if not all(0 <= i + a < h and 0 <= j + b < w and trav[i + a, j + b] for a, b in via):
                continue
            nd = d + length * C
            if nd < dist[ni, nj]:
                heapq.heappush(heap, (nd, ni, nj))
    return dist


def test_field_equals_plain_dijkstra_and_fills_the_rest():
    occ = _toy((8.0, 6.0), DOOR_WALL)
    goal = np.array([2.0, 2.0])
    field = geo.goal_fields(occ, CELL_M, goal[None])[0]
    trav = geo.traversable(occ, CELL_M)
    assert field.shape == trav.shape == (24, 32) and field.dtype == np.float32
    ref = _reference(trav, goal)
    kept = np.isfinite(ref)
    assert kept.sum() > 0.5 * trav.sum()  # both rooms, through the door
    np.testing.assert_allclose(field[kept], ref[kept], rtol=1e-6, atol=1e-5)
    # every other cell (walls, the robot margin): a nearest kept cell (one of the tied ones)
    # plus the straight line to it
    assert np.isfinite(field).all()
    ki, kj = np.nonzero(kept)
    for i, j in zip(*np.nonzero(~kept)):
        d = np.hypot(ki - i, kj - j) * C
        tied = d <= d.min() + 1e-9
        assert np.min(np.abs(ref[ki[tied], kj[tied]] + d[tied] - field[i, j])) < 1e-4


def _door_path_m(p, q, corner_a, corner_b, r):
    """Shortest path from p to q over the top of a 'stadium' obstacle (discs of radius r at
    corner_a and corner_b, same height, corner_a left): tangent, arc, flat top, arc, tangent."""

    def side(pt, c, up_angle_sign):
        v = pt - c
        dist = np.linalg.norm(v)
        tangent = np.sqrt(dist**2 - r**2)
        phi = np.arctan2(v[1], v[0])
        contact = phi + up_angle_sign * np.arccos(r / dist)  # contact radius angle
        arc = abs((np.pi / 2 - contact + np.pi) % (2 * np.pi) - np.pi)
        return tangent + r * arc

    return side(p, corner_a, -1) + np.linalg.norm(corner_b - corner_a) + side(q, corner_b, +1)


def test_field_behind_a_wall_goes_through_the_door():
    occ = _toy((8.0, 6.0), DOOR_WALL)
    goal = np.array([2.0, 2.0])
    field = geo.goal_fields(occ, CELL_M, goal[None])[0]
    f = jnp.asarray(field)
    # the door's lower jamb: the last occupied fine-cell centres of the wall, inflated by 0.35 m
    jamb_a, jamb_b = np.array([3.95, 4.35]), np.array([4.05, 4.35])
    for x, y in [(6.0, 2.0), (5.5, 1.0), (7.0, 3.0)]:
        q = np.array([x, y])
        want = _door_path_m(goal, q, jamb_a, jamb_b, geo.RADIUS_M)
        got = float(geo.bilinear(f, jnp.asarray(q, jnp.float32), C))
        straight = float(np.linalg.norm(q - goal))
        assert got > 1.4 * straight  # not the straight line through the wall
        # the 16-neighbour metric (within 3 %) plus up to two cells: the grid path crosses the
        # 0.5 m wide traversable strip of the door through cell centres, up to a cell away
        # from where the continuous path turns round the jamb
        assert want - 0.05 < got < 1.03 * want + 2 * C, (q, got, want)
    # on the goal's side, in the open: the straight line
    for x, y in [(3.0, 1.0), (1.0, 4.0), (3.2, 3.5)]:
        q = np.array([x, y])
        got = float(geo.bilinear(f, jnp.asarray(q, jnp.float32), C))
        straight = float(np.linalg.norm(q - goal))
        assert straight - 0.01 <= got <= 1.03 * straight + 0.01


def test_open_space_is_euclidean_to_3_percent():
    occ = _toy((10.0, 10.0), [])
    goal = np.array([5.1, 4.9])
    field = geo.goal_fields(occ, CELL_M, goal[None])[0]
    trav = geo.traversable(occ, CELL_M)
    ii, jj = np.nonzero(trav)
    d = np.hypot((jj + 0.5) * C - goal[0], (ii + 0.5) * C - goal[1])
    got = field[ii, jj]
    # never shorter than the straight line; at most the 16-neighbour metric's 2.75 % longer
    # (8 neighbours: 8.2 %) plus a few cm from the discrete start at the goal
    assert np.all(got >= d - 1e-5)
    assert np.all(got <= 1.0275 * d + 0.15)
    # the field is ~0 at the goal point itself, not at the nearest grid node
    assert float(geo.bilinear(jnp.asarray(field), jnp.asarray(goal, jnp.float32), C)) < 0.2


@pytest.mark.parametrize("wall", [
    (4.0, 3.0, 0.1, 3.0, 0.0),  # vertical, 0.2 m thick, no door
    (5.0, 5.0, 0.1, 8.0, np.pi / 4),  # diagonal (x + y = 10), 0.2 m thick, corner to corner
])
def test_thin_walls_do_not_leak(wall):
    diagonal = wall[4] != 0.0
    occ = _toy((10.0, 10.0) if diagonal else (8.0, 6.0), [wall])
    if diagonal:  # a 0.25 m grid's diagonal moves would slip through a wall sampled coarsely
        left, right = np.array([3.0, 3.0]), np.array([6.5, 6.5])
    else:
        left, right = np.array([2.0, 2.0]), np.array([6.0, 2.0])
    fields = geo.goal_fields(occ, CELL_M, np.stack([left, right]))
    assert np.isfinite(fields).all()
    unreachable = fields.max()
    near_left = float(geo.bilinear(jnp.asarray(fields[0]), jnp.asarray(left + 0.5, jnp.float32), C))
    assert near_left < 1.0
    # the other side is unreachable: a large finite value, larger than any reachable distance
    at_right = float(geo.bilinear(jnp.asarray(fields[0]), jnp.asarray(right, jnp.float32), C))
    assert at_right == pytest.approx(unreachable)
    reachable = fields[fields < unreachable]
    assert unreachable > reachable.max() + 5.0


def test_goal_without_traversable_stencil_joins_nearest_cell():
    occ = _toy((8.0, 6.0), DOOR_WALL)
    goal = np.array([3.7, 2.0])  # 0.2 m from the wall: inside the robot margin
    field = geo.goal_fields(occ, CELL_M, goal[None])[0]
    assert np.isfinite(field).all()
    assert float(geo.bilinear(jnp.asarray(field), jnp.asarray([2.0, 2.0], jnp.float32), C)) == pytest.approx(1.7, abs=0.15)


def test_bilinear_exact_at_centres_and_linear_between():
    rng = np.random.default_rng(0)
    field = rng.uniform(0, 10, (5, 7)).astype(np.float32)
    f = jnp.asarray(field)
    look = jax.jit(lambda xy: geo.bilinear(f, xy, C))
    for i in range(5):
        for j in range(7):
            assert float(look(jnp.asarray(_centre(i, j), jnp.float32))) == pytest.approx(field[i, j], abs=1e-5)
    for t in (0.1, 0.5, 0.8):
        along_x = _centre(2, 3) + [t * C, 0]
        assert float(look(jnp.asarray(along_x, jnp.float32))) == pytest.approx((1 - t) * field[2, 3] + t * field[2, 4], abs=1e-5)
        along_y = _centre(2, 3) + [0, t * C]
        assert float(look(jnp.asarray(along_y, jnp.float32))) == pytest.approx((1 - t) * field[2, 3] + t * field[3, 3], abs=1e-5)
    # inside a cell: the bilinear formula; beyond the outer centres: clamped to the edge
    u, v = 0.3, 0.6
    p = _centre(1, 1) + [u * C, v * C]
    want = (1 - v) * ((1 - u) * field[1, 1] + u * field[1, 2]) + v * ((1 - u) * field[2, 1] + u * field[2, 2])
    assert float(look(jnp.asarray(p, jnp.float32))) == pytest.approx(want, abs=1e-5)
    assert float(look(jnp.asarray([0.0, 0.0], jnp.float32))) == pytest.approx(field[0, 0], abs=1e-5)
    # integer codes scaled to metres
    codes, step = geo.quantize(field)
    assert codes.dtype == np.uint16 and np.abs(codes * step - field).max() <= step / 2 + 1e-6
    got = float(geo.bilinear(jnp.asarray(codes), jnp.asarray(p, jnp.float32), C, step))
    assert got == pytest.approx(want, abs=step)


def test_office_goal_cells_reach_each_other_and_cache():
    w = worlds.build_world("office", 0)
    goals = w.free_cells_m[::64]  # 64 spread goal cells
    fields = geo.goal_fields_cached(w.occupancy, w.cell_m, goals)
    assert fields.shape == (64, 120, 160)
    assert geo.goal_fields_cached(w.occupancy, w.cell_m, goals) is fields  # memoised
    geo.clear_cache()
    again = geo.goal_fields_cached(w.occupancy, w.cell_m, goals)
    assert again is not fields and np.array_equal(again, fields)  # rebuilt, the same
    look = jax.vmap(jax.vmap(lambda fld, xy: geo.bilinear(fld, xy, C), (None, 0)), (0, None))
    at = np.asarray(jax.jit(look)(jnp.asarray(fields), jnp.asarray(goals)))  # (a, b): goal a at goal b
    straight = np.linalg.norm(goals[:, None] - goals[None], axis=-1)
    assert np.isfinite(at).all() and at.max() < 80.0  # one connected free space, no unreachable pair
    assert np.all(at >= straight - 0.2)
    # symmetric up to the grid: the path from a to b is the path from b to a
    assert np.abs(at - at.T).max() < 0.3


def test_descend_goes_round_the_wall_through_the_door():
    """Toy door world, goal on the left, start on the right below the door: greedy descent
    never climbs, steps one king move at a time, ends at a cell next to the goal, and on its way passes
    the door's traversable strip instead of the wall."""
    occ = _toy((8.0, 6.0), DOOR_WALL)
    goal = np.array([2.0, 2.0])
    field = jnp.asarray(geo.goal_fields(occ, CELL_M, goal[None])[0])
    trav = geo.traversable(occ, CELL_M)
    start = np.array([6.0, 1.5])
    descend = jax.jit(geo.descend, static_argnums=(2, 3))
    xy, prev_v, path = start, float(geo.bilinear(field, jnp.asarray(start), C)) + 1.0, []
    for _ in range(80):
        nxt, code = descend(field, jnp.asarray(xy, jnp.float32), C, 1)
        nxt = np.asarray(nxt)
        v = float(code)
        assert v <= prev_v  # never climbs
        assert np.max(np.abs(np.array(_cell(nxt)) - np.array(_cell(xy)))) <= 1  # one king move
        path.append(nxt)
        xy, prev_v = nxt, v
    assert np.linalg.norm(xy - goal) < C  # a cell of the goal's stencil, where it stays
    # the fill of the margin (nearest kept cell + distance) may let it cut a jamb's margin,
    # never an obstacle: no cell centre on the way is occupied, and most cells are traversable
    assert not any(occ[int(p[1] / CELL_M), int(p[0] / CELL_M)] for p in path)
    assert np.mean([trav[_cell(p)] for p in path]) > 0.8
    crossing = [p for p in path if abs(p[0] - 4.0) < C]
    assert crossing and all(4.4 <= p[1] <= 5.6 for p in crossing)  # through the door
    # k moves at once is k single moves
    far, _ = descend(field, jnp.asarray(start, jnp.float32), C, 8)
    np.testing.assert_allclose(np.asarray(far), path[7], atol=1e-6)
