"""The eight named worlds, built deterministically from (name, seed).

A world is host-side numpy data: static boxes and vertical posts inside outer walls, scripted
moving obstacles, the static occupancy grid (ground truth for mapping) and the reachable free
cells that start/goal pairs are drawn from. ``sim/model.py`` turns it into an MJX model and
``sim/lidar.py`` casts rays against the same arrays.

Frames: world x right, y up, origin at the bottom-left corner; the world spans
[0, size_m[0]] x [0, size_m[1]]. Boxes are (cx, cy, half_x, half_y, yaw_rad); posts are
(cx, cy, radius_m), vertical capsules in MJX. Every obstacle is taller than the LiDAR plane, so
the 2-D scan sees exactly what the robot can hit (low debris would be invisible to a 2-D scan).

Every seed of one world name has the same number of boxes, posts and movers (MJX batches models
of one structure), so one batch may hold many layouts: a generator that places fewer items pads
with tiny boxes buried inside the outer wall (never seen, never reached).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy import ndimage

from qsne_jax.config import ConfigError

WALL_T_M = 0.2  # outer and interior wall thickness
ROBOT_RADIUS_M = 0.6  # circumscribed radius of the 0.99 x 0.67 m Husky footprint
MAX_FREE_CELLS = 4096  # candidate start/goal cells kept per layout


@dataclass(frozen=True)
class Movers:
    """Scripted moving obstacles: each shuttles between ``a`` and ``b`` at ``speed_mps``.

    kind 0: pedestrian (circle of radius size[0]); kind 1: car (box of half extents size,
    heading along its path). All arrays have leading dim K.
    """

    kind: np.ndarray  # (K,) int32
    a_m: np.ndarray  # (K, 2)
    b_m: np.ndarray  # (K, 2)
    speed_mps: np.ndarray  # (K,)
    phase: np.ndarray  # (K,) in [0, 1): where on the path it is at t = 0
    size_m: np.ndarray  # (K, 2) radius (and 0) for pedestrians, half extents for cars

    def __len__(self) -> int:
        return len(self.kind)


@dataclass(frozen=True)
class World:
    name: str
    seed: int
    size_m: tuple[float, float]
    boxes: np.ndarray  # (N, 5) float32 cx, cy, half_x, half_y, yaw_rad
    posts: np.ndarray  # (M, 3) float32 cx, cy, radius_m
    movers: Movers
    cell_m: float
    occupancy: np.ndarray  # (H, W) bool, static obstacles only; cell (i, j) centre at ((j+.5)c, (i+.5)c)
    free_cells_m: np.ndarray  # (MAX_FREE_CELLS, 2) float32 candidate start/goal positions


WORLD_NAMES = (
    "office",
    "construction",
    "agriculture",
    "inspection",
    "indoor",
    "outdoor",
    "parking",
    "lab",
)

DESCRIPTIONS = {
    "office": "rooms off a narrow hallway, desks and cabinets (Clearpath office world)",
    "construction": "debris piles, partial walls, supply stacks, columns",
    "agriculture": "barn, fence lines with gaps, solar panel rows",
    "inspection": "pipeline, solar farm, bridge channel, cave corridor (flattened terrain)",
    "indoor": "real-site office: desks, cabinets, narrow corridors",
    "outdoor": "real-site building front: trees, pillars, planters",
    "parking": "parked cars, moving cars 5-10 m/s and crossing pedestrians",
    "lab": "small lab for the mapping experiments: benches, cabinets",
}

SIZES_M = {
    "office": (40.0, 30.0),
    "construction": (50.0, 40.0),
    "agriculture": (60.0, 60.0),
    "inspection": (100.0, 80.0),
    "indoor": (15.0, 20.0),
    "outdoor": (20.0, 20.0),
    "parking": (25.0, 25.0),
    "lab": (12.0, 15.0),
}


class _Builder:
    """Accumulates obstacles; ``place_*`` retries random positions that overlap nothing."""

    def __init__(self, name: str, seed: int):
        self.w, self.h = SIZES_M[name]
        self.rng = np.random.default_rng([seed, WORLD_NAMES.index(name)])
        self.boxes: list[tuple[float, float, float, float, float]] = []
        self.posts: list[tuple[float, float, float]] = []
        self.keepout: list[tuple[float, float, float, float]] = []  # x0, y0, x1, y1 lanes
        t = WALL_T_M
        self.box(self.w / 2, t / 2, self.w / 2, t / 2)
        self.box(self.w / 2, self.h - t / 2, self.w / 2, t / 2)
        self.box(t / 2, self.h / 2, t / 2, self.h / 2)
        self.box(self.w - t / 2, self.h / 2, t / 2, self.h / 2)

    def box(self, cx, cy, hx, hy, yaw=0.0):
        # A quarter-turn box is an axis-aligned one with swapped extents: store it as such, since
        # the LiDAR casts axis-aligned boxes without a division per ray.
        quarter = yaw / (np.pi / 2)
        if abs(quarter - round(quarter)) < 1e-9:
            if round(quarter) % 2:
                hx, hy = hy, hx
            yaw = 0.0
        self.boxes.append((cx, cy, hx, hy, yaw))

    def post(self, cx, cy, r):
        self.posts.append((cx, cy, r))

    def wall(self, x0, y0, x1, y1, doors=(), t=WALL_T_M):
        """Axis-aligned wall from (x0, y0) to (x1, y1) with door gaps [(centre, width)] measured
        along the wall from its start."""
        horizontal = abs(y1 - y0) < 1e-9
        length = abs(x1 - x0) if horizontal else abs(y1 - y0)
        cuts = sorted((c - wd / 2, c + wd / 2) for c, wd in doors)
        s = 0.0
        for a, b in cuts + [(length, length)]:
            if a - s > 1e-6:
                mid, half = (s + a) / 2, (a - s) / 2
                if horizontal:
                    self.box(min(x0, x1) + mid, y0, half, t / 2)
                else:
                    self.box(x0, min(y0, y1) + mid, t / 2, half)
            s = b

    def _free(self, cx, cy, r) -> bool:
        if not (r + 0.3 < cx < self.w - r - 0.3 and r + 0.3 < cy < self.h - r - 0.3):
            return False
        for bx, by, hx, hy, _ in self.boxes[4:]:
            if abs(cx - bx) < hx + r and abs(cy - by) < hy + r:
                return False
        for px, py, pr in self.posts:
            if (cx - px) ** 2 + (cy - py) ** 2 < (pr + r) ** 2:
                return False
        return True

    def _spot(self, region, r, tries=60):
        x0, y0, x1, y1 = region
        for _ in range(tries):
            cx, cy = self.rng.uniform(x0, x1), self.rng.uniform(y0, y1)
            if self._free(cx, cy, r):
                return cx, cy
        return cx, cy  # crowded: overlap is allowed (static geoms never collide with each other)

    def place_box(self, region, hx, hy, yaw=None, gap=0.9):
        yaw = self.rng.uniform(0, np.pi) if yaw is None else yaw
        r = np.hypot(hx, hy)
        cx, cy = self._spot(region, r + gap)
        self.box(cx, cy, hx, hy, yaw)

    def place_post(self, region, r, gap=0.9):
        cx, cy = self._spot(region, r + gap)
        self.post(cx, cy, r)

    def u(self, a, b):
        return float(self.rng.uniform(a, b))


# --- the generators: fixed item counts per name, positions from the seed ---------------------


def _office(b: _Builder):
    w, h = b.w, b.h
    hall_y0, hall_y1 = 13.6, 15.4  # 1.8 m wide hallway: narrow for a 0.67 m wide robot
    b.wall(0, hall_y0, w, hall_y0, doors=[(x, 1.4) for x in (5, 15, 25, 35)])
    b.wall(0, hall_y1, w, hall_y1, doors=[(x, 1.4) for x in (4, 12, 21, 29, 37)])
    for x in (10, 20, 30):
        b.wall(x, WALL_T_M, x, hall_y0, doors=[(b.u(3, 10), 1.2)])
    for x in (8, 16, 24, 33):
        b.wall(x, hall_y1, x, h - WALL_T_M, doors=[(b.u(3, 10), 1.2)])
    rooms_low = [(0.5, 0.5, 9.5, 13.0), (10.5, 0.5, 19.5, 13.0), (20.5, 0.5, 29.5, 13.0), (30.5, 0.5, 39.5, 13.0)]
    rooms_up = [(0.5, 16, 7.5, 29.5), (8.5, 16, 15.5, 29.5), (16.5, 16, 23.5, 29.5), (24.5, 16, 32.5, 29.5), (33.5, 16, 39.5, 29.5)]
    for room in rooms_low + rooms_up:
        for _ in range(3):
            b.place_box(room, 0.8, 0.4, yaw=float(b.rng.choice([0.0, np.pi / 2])))  # desks
        b.place_box(room, 0.3, 0.25, yaw=0.0)  # cabinet
    for room in rooms_low[:3]:
        b.place_post(room, 0.25)  # plants


def _construction(b: _Builder):
    area = (2, 2, b.w - 2, b.h - 2)
    for _ in range(8):  # partial walls
        length = b.u(4, 10)
        if b.rng.random() < 0.5:
            x, y = b.u(3, b.w - 3 - length), b.u(3, b.h - 3)
            b.wall(x, y, x + length, y)
        else:
            x, y = b.u(3, b.w - 3), b.u(3, b.h - 3 - length)
            b.wall(x, y, x, y + length)
    for _ in range(6):  # debris piles: clusters of small rotated boxes
        cx, cy = b._spot(area, 1.5)
        for _ in range(4):
            b.box(cx + b.u(-1, 1), cy + b.u(-1, 1), b.u(0.2, 0.5), b.u(0.2, 0.5), b.u(0, np.pi))
    for _ in range(10):  # supplies
        b.place_box(area, b.u(0.4, 1.0), b.u(0.4, 1.0), yaw=0.0)
    for i in range(3):  # column grid
        for j in range(3):
            b.post(b.w * (i + 1) / 4, b.h * (j + 1) / 4, 0.3)


def _agriculture(b: _Builder):
    # barn with a door on each long side
    bx0, by0 = b.u(5, 12), b.u(38, 45)
    bw, bh = 16.0, 10.0
    b.wall(bx0, by0, bx0 + bw, by0, doors=[(bw / 2, 3.0)])
    b.wall(bx0, by0 + bh, bx0 + bw, by0 + bh, doors=[(bw / 2, 3.0)])
    b.wall(bx0, by0, bx0, by0 + bh)
    b.wall(bx0 + bw, by0, bx0 + bw, by0 + bh)
    for _ in range(4):
        b.place_box((bx0 + 1, by0 + 1, bx0 + bw - 1, by0 + bh - 1), 0.6, 0.6, yaw=0.0, gap=0.5)
    # fence line: posts with gaps
    fy = b.u(28, 32)
    for k in range(24):
        x = 3 + k * 2.2
        if k % 6 != 3:
            b.post(x, fy, 0.08)
    # solar panel rows with aisles
    for row in range(6):
        y = 4 + row * 3.5
        b.box(b.w * 0.62, y, 14.0, 0.5, 0.0)
    for _ in range(8):
        b.place_post((2, 2, 30, 26), 0.3)  # trees / poles


def _inspection(b: _Builder):
    # pipeline across the map with crossing gaps
    py = b.u(38, 42)
    b.wall(2, py, b.w - 2, py, doors=[(b.u(10, 25), 3.0), (50, 3.0), (b.u(70, 90), 3.0)], t=0.6)
    # solar farm
    for row in range(8):
        b.box(75.0, 8 + row * 3.0, 18.0, 0.5, 0.0)
    # bridge: a 3 m channel between two rails over the "water"
    bx = b.u(30, 45)
    b.box(bx, 60.0, 8.0, 0.2, 0.0)
    b.box(bx, 63.4, 8.0, 0.2, 0.0)
    # cave / mine corridor: two walls with a bend
    b.wall(6, 50, 6, 75)
    b.wall(8.5, 52, 8.5, 75)
    b.wall(6, 50, 20, 50)
    b.wall(8.5, 52, 20, 52)
    for _ in range(20):
        b.place_post((2, 2, b.w - 2, b.h - 2), b.u(0.3, 1.0))  # rocks
    for _ in range(8):
        b.place_box((2, 2, 60, 36), b.u(0.5, 1.5), b.u(0.5, 1.5))  # equipment


def _indoor(b: _Builder):
    b.wall(0, 8, b.w, 8, doors=[(3, 1.2), (11, 1.2)])
    b.wall(0, 9.6, b.w, 9.6, doors=[(4, 1.2), (12, 1.2)])  # 1.4 m corridor
    b.wall(7.5, 9.6, 7.5, b.h, doors=[(4, 1.1)])
    b.wall(7.5, 0, 7.5, 8, doors=[(5, 1.1)])
    for room in [(0.5, 0.5, 7, 7.5), (8, 0.5, 14.5, 7.5), (0.5, 10, 7, 19.5), (8, 10, 14.5, 19.5)]:
        for _ in range(3):
            b.place_box(room, 0.7, 0.35, yaw=0.0, gap=0.8)  # desks
        b.place_box(room, 0.25, 0.45, yaw=0.0, gap=0.8)  # filing cabinet
        b.place_post(room, 0.25, gap=0.8)  # chairs


def _outdoor(b: _Builder):
    b.box(b.w / 2, b.h - 1.5, 8.0, 1.3)  # building front
    for _ in range(14):
        b.place_post((1, 1, b.w - 1, b.h - 3.5), b.u(0.15, 0.4))  # trees
    for _ in range(4):
        b.place_box((1, 1, b.w - 1, b.h - 3.5), 0.3, 0.3, yaw=0.0)  # pillars
    for _ in range(5):
        b.place_box((1, 1, b.w - 1, b.h - 3.5), b.u(0.4, 0.9), b.u(0.3, 0.5))  # planters


def _parking(b: _Builder):
    # four rows of parked cars with two driving lanes between them
    rows_y = (3.0, 8.5, 16.5, 22.0)
    for y in rows_y:
        for k in range(8):
            if b.rng.random() < 0.8:  # some bays empty
                b.box(2.5 + k * 2.8, y, 0.9, 2.25)
            else:  # empty bay: an out-of-the-way stand-in keeps the box count fixed
                b.box(WALL_T_M / 2, WALL_T_M / 2, 0.05, 0.05, 0.0)
    for _ in range(3):
        b.place_post((1, 10.5, b.w - 1, 14.5), 0.2, gap=0.5)  # light poles on the island edge
    b.keepout.extend([(0, 11.0, b.w, 14.0)])  # the main lane carries the moving cars


def _lab(b: _Builder):
    b.wall(0, 9, 8, 9, doors=[(2, 1.2)])
    b.wall(8, 9, 8, b.h)
    for _ in range(4):
        b.place_box((0.5, 0.5, b.w - 0.5, 8.5), 1.0, 0.4, yaw=0.0, gap=0.9)  # benches
    for _ in range(3):
        b.place_box((0.5, 9.5, 7.5, b.h - 0.5), 0.3, 0.5, yaw=0.0, gap=0.9)  # cabinets
    b.place_post((8.5, 9.5, b.w - 0.5, b.h - 0.5), 0.3)


_GENERATORS = {
    "office": _office,
    "construction": _construction,
    "agriculture": _agriculture,
    "inspection": _inspection,
    "indoor": _indoor,
    "outdoor": _outdoor,
    "parking": _parking,
    "lab": _lab,
}


def _movers(name: str, b: _Builder) -> Movers:
    if name != "parking":
        z = np.zeros((0,))
        return Movers(z.astype(np.int32), z.reshape(0, 2), z.reshape(0, 2), z, z, z.reshape(0, 2))
    rng = b.rng
    kind, a, bb, speed, size = [], [], [], [], []
    for lane_y in (12.0, 13.2):  # two cars along the main lane, opposite directions
        kind.append(1)
        a.append((3.0, lane_y))
        bb.append((b.w - 3.0, lane_y))
        speed.append(rng.uniform(5.0, 10.0))
        size.append((2.25, 0.9))
    for k in rng.choice(7, 3, replace=False):  # pedestrians crossing through gaps between bays
        x = 3.9 + 2.8 * float(k)
        kind.append(0)
        a.append((x, 5.8))
        bb.append((x, 19.2))
        speed.append(rng.uniform(1.0, 1.5))
        size.append((0.3, 0.0))
    return Movers(
        np.array(kind, np.int32),
        np.array(a, np.float32),
        np.array(bb, np.float32),
        np.array(speed, np.float32),
        rng.uniform(0, 1, len(kind)).astype(np.float32),
        np.array(size, np.float32),
    )


# Fixed structure per name (the most any seed can produce, checked in build_world).
_MAX_BOXES = {"office": 68, "construction": 46, "agriculture": 20, "inspection": 32,
              "indoor": 32, "outdoor": 14, "parking": 36, "lab": 14}
_MAX_POSTS = {"office": 3, "construction": 9, "agriculture": 28, "inspection": 20,
              "indoor": 4, "outdoor": 14, "parking": 3, "lab": 1}


def rasterize(
    size_m: tuple[float, float], boxes: np.ndarray, posts: np.ndarray, cell_m: float
) -> np.ndarray:
    """(H, W) bool occupancy: a cell is occupied when its centre is inside an obstacle."""
    nx, ny = int(round(size_m[0] / cell_m)), int(round(size_m[1] / cell_m))
    xs = (np.arange(nx) + 0.5) * cell_m
    ys = (np.arange(ny) + 0.5) * cell_m
    occ = np.zeros((ny, nx), bool)
    for cx, cy, hx, hy, yaw in boxes:
        r = np.hypot(hx, hy)
        j0, j1 = np.searchsorted(xs, [cx - r, cx + r])
        i0, i1 = np.searchsorted(ys, [cy - r, cy + r])
        if j1 <= j0 or i1 <= i0:
            continue
        gx, gy = np.meshgrid(xs[j0:j1] - cx, ys[i0:i1] - cy)
        c, s = np.cos(yaw), np.sin(yaw)
        lx, ly = c * gx + s * gy, -s * gx + c * gy
        occ[i0:i1, j0:j1] |= (np.abs(lx) <= hx) & (np.abs(ly) <= hy)
    for cx, cy, r in posts:
        j0, j1 = np.searchsorted(xs, [cx - r, cx + r])
        i0, i1 = np.searchsorted(ys, [cy - r, cy + r])
        gx, gy = np.meshgrid(xs[j0:j1] - cx, ys[i0:i1] - cy)
        occ[i0:i1, j0:j1] |= gx**2 + gy**2 <= r * r
    return occ


def _free_cells(b: _Builder, occ: np.ndarray, cell_m: float, clearance_m: float, rng) -> np.ndarray:
    """Candidate start/goal positions: cells of the largest connected free region with
    ``clearance_m`` to every static obstacle and outside mover lanes. Every pair drawn from it
    is reachable for the footprint (flood fill over the clearance-eroded free space)."""
    # the fine grid: a 0.2 m wall can fall between the centres of coarser cells
    dist_m = ndimage.distance_transform_edt(~occ) * cell_m
    free = dist_m > clearance_m
    labels, n = ndimage.label(free)
    if n == 0:
        raise RuntimeError("world has no free space with the requested clearance")
    sizes = ndimage.sum(free, labels, index=np.arange(1, n + 1))
    main = labels == (1 + int(np.argmax(sizes)))
    iy, ix = np.nonzero(main)
    xy = np.stack([(ix + 0.5) * cell_m, (iy + 0.5) * cell_m], 1)
    for x0, y0, x1, y1 in b.keepout:
        inside = (xy[:, 0] > x0) & (xy[:, 0] < x1) & (xy[:, 1] > y0 - clearance_m) & (xy[:, 1] < y1 + clearance_m)
        xy = xy[~inside]
    pick = rng.choice(len(xy), MAX_FREE_CELLS, replace=len(xy) < MAX_FREE_CELLS)
    return xy[np.sort(pick)].astype(np.float32)


def build_world(
    name: str, seed: int = 0, cell_m: float = 0.1, clearance_m: float = 0.7
) -> World:
    """Build world ``name`` (one of ``WORLD_NAMES``) deterministically from ``seed``."""
    if name not in _GENERATORS:
        raise ConfigError(f"world.name = {name!r}: unknown world; valid worlds: {', '.join(WORLD_NAMES)}")
    b = _Builder(name, seed)
    _GENERATORS[name](b)
    movers = _movers(name, b)
    n_box, n_post = _MAX_BOXES[name], _MAX_POSTS[name]
    if len(b.boxes) > n_box or len(b.posts) > n_post:
        raise AssertionError(
            f"{name} seed {seed}: {len(b.boxes)} boxes / {len(b.posts)} posts exceed the fixed "
            f"structure {n_box} / {n_post}"
        )
    # Padding lives inside the bottom-left corner of the outer wall.
    pad = WALL_T_M / 4
    boxes = np.array(b.boxes + [(pad, pad, 0.02, 0.02, 0.0)] * (n_box - len(b.boxes)), np.float32)
    posts = np.array(b.posts + [(pad, pad, 0.02)] * (n_post - len(b.posts)), np.float32).reshape(-1, 3)
    occupancy = rasterize((b.w, b.h), boxes, posts, cell_m)
    free = _free_cells(b, occupancy, cell_m, clearance_m, b.rng)
    return World(
        name=name,
        seed=seed,
        size_m=(b.w, b.h),
        boxes=boxes,
        posts=posts,
        movers=movers,
        cell_m=cell_m,
        occupancy=occupancy,
        free_cells_m=free,
    )

