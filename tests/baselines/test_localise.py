import sys

import numpy as np
import pytest

from baseline_helpers import C, cast, room
from qsne_jax.baselines import localise
from qsne_jax.errors import MissingExtra
from qsne_jax.sim import lidar
from qsne_jax.sim.odometry import wrap

ANG = np.asarray(lidar.ray_angles_rad(), np.float64)


def test_missing_extra_names_it(monkeypatch):
    monkeypatch.setitem(sys.modules, "amcl", None)  # what an absent package looks like to import
    with pytest.raises(MissingExtra, match=r"\.\[baselines\]"):
        localise.import_amcl()


def test_amcl_converges_in_a_room_from_a_wrong_guess():
    pytest.importorskip("amcl", reason="optional extra 'baselines' (Nav2's AMCL bindings) not installed")
    occ = room()
    true = np.array([2.5, 2.0, 0.3])
    guess = true + np.array([0.3, 0.0, 0.2])  # 0.3 m and 0.2 rad off
    s = localise.AMCL_SETTINGS["nav2"]
    pf = localise.Amcl(occ, C, ANG, 30.0, true, s, init_pose=guess)
    odom = true.copy()  # perfect odometry in its own frame: the error is all in the guess
    # drive a loop of 0.1 m steps turning slowly; AMCL updates every 0.25 m
    for _ in range(30):
        est = pf.update(true, odom, cast(occ, true))
        step = np.array([0.1 * np.cos(true[2]), 0.1 * np.sin(true[2]), 0.05])
        true, odom = true + step, odom + np.array([0.1 * np.cos(odom[2]), 0.1 * np.sin(odom[2]), 0.05])
    est = pf.update(true, odom, cast(occ, true))
    assert pf.updates >= 10  # gated: 3 m in 0.25 m steps, plus the first
    assert np.hypot(*(est[:2] - true[:2])) < 0.1
    assert abs(wrap(est[2] - true[2])) < 0.05


def test_amcl_update_gate_moves_the_estimate_by_odometry():
    pytest.importorskip("amcl", reason="optional extra 'baselines' (Nav2's AMCL bindings) not installed")
    occ = room()
    pose = np.array([2.5, 2.0, 0.0])
    pf = localise.Amcl(occ, C, ANG, 30.0, pose, localise.AMCL_SETTINGS["paper"])
    est0 = pf.update(pose, pose, cast(occ, pose))
    assert pf.updates == 1
    moved = pose + np.array([0.1, 0.0, 0.0])  # below update_min_d: no filter update
    est1 = pf.update(moved, moved, cast(occ, moved))
    assert pf.updates == 1
    np.testing.assert_allclose(est1[:2] - est0[:2], [0.1 * np.cos(est0[2]), 0.1 * np.sin(est0[2])], atol=1e-9)


def test_oracle_is_the_true_pose():
    p = np.array([1.0, 2.0, 0.5])
    np.testing.assert_array_equal(localise.Oracle().update(p, p + 1, np.zeros(720)), p)
