"""Map metrics against hand-computed grids; registration recovers a known rigid offset; the
mapping-time rule."""

import numpy as np

from qsne_jax.mapping import metrics

CELL = 0.1


def test_gt_surface_of_a_block():
    occ = np.zeros((6, 7), bool)
    occ[1:5, 1:6] = True  # 4 x 5 block: 3 x 2 interior... surface = 20 - 6 = 14 cells
    s = metrics.gt_surface(occ)
    assert s.sum() == 14
    assert not s[2, 2] and not s[3, 4] and s[1, 1] and s[4, 5]
    full = np.ones((3, 3), bool)  # grid border counts as occupied: no surface
    assert not metrics.gt_surface(full).any()


def test_scores_hand_computed():
    gt = np.zeros((10, 10), bool)
    gt[2, 2:8] = True  # 6 cells
    prob = np.full((10, 10), 0.5)
    prob[2, 2:6] = 0.9  # 4 TP
    prob[7, 7] = 0.8  # 1 FP, at distance sqrt(5^2 + 0) = 0.5 m from (2, 7)
    prob[2, 6] = 0.65  # not > theta_occ: FN
    sc = metrics.score_map(prob, gt, CELL, registration=False)
    assert (sc.tp, sc.fp, sc.fn) == (4, 1, 2)
    assert np.isclose(sc.accuracy, 2 * 4 / (2 * 4 + 1 + 2))
    assert np.isclose(sc.completeness, 4 / 6)
    assert np.isclose(sc.error_m, (0 * 4 + 0.5) / 5)
    empty = metrics.score_map(np.zeros((10, 10)), gt, CELL, registration=False)
    assert empty.tp == 0 and empty.completeness == 0 and np.isnan(empty.error_m)


def _l_room():
    gt = np.zeros((80, 100), bool)
    gt[10, 10:90] = gt[70, 10:60] = True
    gt[10:71, 10] = gt[10:40, 89] = True
    gt[40, 60:90] = gt[40:71, 60] = True
    gt[25:30, 30:36] = True
    return gt


def test_registration_recovers_known_offset():
    gt = _l_room()
    pts = np.stack(np.nonzero(gt)[::-1], 1) * CELL + CELL / 2
    h, w = gt.shape
    c = np.array([w * CELL / 2, h * CELL / 2])
    th, t = np.deg2rad(2.0), np.array([0.3, -0.2])
    # the estimated map is the ground truth moved by the inverse offset
    R = np.array([[np.cos(-th), -np.sin(-th)], [np.sin(-th), np.cos(-th)]])
    moved = (pts - t - c) @ R.T + c
    est = np.zeros_like(gt)
    j, i = np.floor(moved / CELL).astype(int).T
    est[i, j] = True
    before = metrics.score_map(est.astype(float), gt, CELL, registration=False)
    reg = metrics.register(est, gt, CELL)
    assert abs(reg.dx_m - 0.3) < 0.06 and abs(reg.dy_m + 0.2) < 0.06, reg
    assert abs(reg.dtheta_rad - th) < np.deg2rad(0.5), reg
    after = metrics.score_map(est.astype(float), gt, CELL)
    assert before.accuracy < 0.2, before
    assert after.accuracy > 0.8, after


def test_mapping_time():
    dt = 0.2  # 5 Hz
    ch = np.zeros(200, int)
    ch[:40] = 5  # changes until step 39 (7.8 s), then quiet for 160 steps (32 s)
    assert metrics.mapping_time(ch, dt) == (39 * dt, True)
    ch[100] = 1  # a change at 20 s: the quiet run 40..99 is 12 s < 15 s; the next starts at 101
    assert metrics.mapping_time(ch, dt) == (100 * dt, True)
    ch[150] = 1  # 101..149 is 9.8 s and 151..199 is 9.8 s: never converges
    assert metrics.mapping_time(ch, dt) == (200 * dt, False)
    assert metrics.mapping_time(ch, dt, tol_cells=1) == (39 * dt, True)
    # the tolerant variant: at most k changes in the whole 15 s window
    assert metrics.mapping_time(ch, dt, max_window_changes=0) == (200 * dt, False)  # = strict
    assert metrics.mapping_time(ch, dt, max_window_changes=1) == (39 * dt, True)  # ch[100] tolerated
    assert metrics.mapping_time(ch, dt, max_window_changes=10) == (38 * dt, True)  # 5 + 1 left in it
