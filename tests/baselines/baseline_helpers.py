"""A numpy ray caster on an occupancy grid (the tests' independent scan source) and small maps."""

import numpy as np

from qsne_jax.sim import lidar

C = 0.05


def room(boxes=((1.0, 1.0, 1.6, 1.4), (4.2, 2.8, 4.6, 3.6))) -> np.ndarray:
    """(100, 140) bool: a 7 x 5 m room with walls and axis-aligned boxes (x0, y0, x1, y1) m."""
    occ = np.zeros((100, 140), bool)
    occ[:2] = occ[-2:] = occ[:, :2] = occ[:, -2:] = True
    for x0, y0, x1, y1 in boxes:
        occ[int(y0 / C):int(y1 / C), int(x0 / C):int(x1 / C)] = True
    return occ


def cast(occ: np.ndarray, pose, range_max_m: float = 30.0, step_m: float = 0.01) -> np.ndarray:
    """(720,) ranges from ``pose`` (3,) to the first occupied cell, ``range_max_m`` without one."""
    ang = pose[2] + np.asarray(lidar.ray_angles_rad(), np.float64)
    r = np.arange(step_m, 12.0, step_m)
    x = pose[0] + r[None] * np.cos(ang)[:, None]
    y = pose[1] + r[None] * np.sin(ang)[:, None]
    i, j = np.floor(y / C).astype(int), np.floor(x / C).astype(int)
    out = (i < 0) | (j < 0) | (i >= occ.shape[0]) | (j >= occ.shape[1])
    hit = out | occ[np.clip(i, 0, occ.shape[0] - 1), np.clip(j, 0, occ.shape[1] - 1)]
    first = np.where(hit.any(1), np.argmax(hit, axis=1), -1)
    return np.where(first >= 0, r[np.maximum(first, 0)], range_max_m)
