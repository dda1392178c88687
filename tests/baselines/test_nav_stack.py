"""The stack's recoveries and endings, driven with synthetic scans (no env)."""

import numpy as np

from baseline_helpers import C, cast, room
from qsne_jax.baselines import nav_stack
from qsne_jax.baselines.nav_stack import NavStack, StackMap
from qsne_jax.sim import lidar
from conftest import paper_config

ANG = np.asarray(lidar.ray_angles_rad(), np.float64)


def _stack(occ, start, goal, **sets):
    cfg = paper_config(["baseline.localisation=oracle"] + [f"{k}={v}" for k, v in sets.items()])
    m = StackMap(occ, C, (occ.shape[1] * C, occ.shape[0] * C))
    return NavStack(cfg, m, np.asarray(start, float), np.asarray(goal, float), ANG, odom_seed=0)


def test_boxed_in_runs_the_recoveries_then_aborts():
    # phantom returns all around at 0.45 m: the robot cannot get anywhere (DWA may still find
    # turns on the spot admissible; the progress checker then fails it every 10 s)
    occ = room(boxes=())
    st = _stack(occ, [2.0, 2.5, 0.0], [6.0, 2.5])
    ring = np.full(720, 0.45)
    modes, cmds = [], []
    for _ in range(1200):
        cmd, info = st.step(ring, np.zeros(2), np.array([2.0, 2.5, 0.0]))
        modes.append(info.mode)
        cmds.append(cmd)
    seen = list(dict.fromkeys(modes))
    assert seen == ["navigate", "clear", "spin", "wait", "aborted"]
    assert st.failures == st.cfg.baseline.max_failures + 1
    assert all(np.all(c == 0.0) for c, m in zip(cmds, modes) if m in ("wait", "aborted", "clear"))
    assert modes[-1] == "aborted"


def test_arrives_and_stops_and_unreachable_stands_still():
    occ = room(boxes=())
    st = _stack(occ, [2.0, 2.5, 0.0], [2.2, 2.5])  # the estimate is within 0.25 m of the goal
    cmd, info = st.step(cast(occ, [2.0, 2.5, 0.0]), np.zeros(2), np.array([2.0, 2.5, 0.0]))
    assert info.mode == "arrived" and np.all(cmd == 0.0)
    occ[:, 80:84] = True  # a wall across the room: the goal's side cannot be reached
    st = _stack(occ, [2.0, 2.5, 0.0], [6.0, 2.5])
    cmd, info = st.step(cast(occ, [2.0, 2.5, 0.0]), np.zeros(2), np.array([2.0, 2.5, 0.0]))
    assert info.mode == "unreachable" and np.all(cmd == 0.0)


def test_progress_checker_fails_a_robot_that_goes_nowhere():
    occ = room(boxes=())
    st = _stack(occ, [2.0, 2.5, 0.0], [6.0, 2.5])
    pose = np.array([2.0, 2.5, 0.0])  # the robot never moves, whatever it is told
    steps = int(nav_stack.PROGRESS_TIME_S / 0.1) + 2
    for _ in range(steps):
        st.step(cast(occ, pose), np.zeros(2), pose)
    assert st.failures == 1 and st.mode == "clear"
