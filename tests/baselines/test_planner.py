import numpy as np

from qsne_jax.baselines import planner

C = 0.05  # map cell (m)


def _two_rooms(door_rows=(70, 85)):
    """10 x 5 m, walls around, a wall at x = 4.9-5.1 m with a door at y = door_rows * C."""
    occ = np.zeros((100, 200), bool)
    occ[0] = occ[-1] = occ[:, 0] = occ[:, -1] = True
    occ[:, 98:102] = True
    occ[door_rows[0]:door_rows[1], 98:102] = False
    return occ


def test_path_goes_through_the_door_and_is_short():
    # door 1.5 m wide (y 2.5-4.0 m): the plan keeps the 0.5 m inflation
    occ = _two_rooms((50, 80))
    start, goal = np.array([2.0, 1.0]), np.array([8.0, 1.0])
    plan = planner.make_plan(occ, C, start, goal, 0.5)
    assert plan.inflation_m == 0.5
    path, ok = planner.path_from(plan, start)
    assert ok and np.allclose(path[-1], goal)
    crossing = path[np.argmin(np.abs(path[:, 0] - 5.0))]
    assert 2.5 + 0.5 <= crossing[1] <= 4.0 - 0.5 + 0.1  # through the door, clear of its jambs
    # hand-checked length: start -> door corner (4.9 - 0.5, 3.0) -> (5.1 + 0.5, 3.0) -> goal,
    # the shortest path around the inflated jamb; the king-move staircase adds < 8.3 %
    shortest = np.hypot(4.4 - 2.0, 3.0 - 1.0) + 1.2 + np.hypot(8.0 - 5.6, 3.0 - 1.0)
    length = np.hypot(*np.diff(path, axis=0).T).sum()
    assert shortest - 0.05 <= length <= 1.083 * shortest + 0.1
    # every path cell keeps the inflation to the walls
    wall_xy = (np.argwhere(occ)[:, ::-1] + 0.5) * C
    d = np.min(np.hypot(path[:-1, None, 0] - wall_xy[None, :, 0], path[:-1, None, 1] - wall_xy[None, :, 1]), axis=1)
    assert d.min() > 0.5 - 0.01


def test_narrow_door_falls_back_to_the_collision_radius():
    occ = _two_rooms((70, 85))  # 0.75 m: passable for the 0.67 m wide Husky, not with 0.5 m margins
    plan = planner.make_plan(occ, C, np.array([2.0, 1.0]), np.array([8.0, 1.0]), 0.5)
    assert plan.inflation_m == 0.35
    assert planner.path_from(plan, np.array([2.0, 1.0]))[1]


def test_sealed_goal_is_unreachable_not_a_hang():
    occ = _two_rooms((70, 70))  # no door
    plan = planner.make_plan(occ, C, np.array([2.0, 1.0]), np.array([8.0, 1.0]), 0.5)
    assert not plan.free.any()
    path, ok = planner.path_from(plan, np.array([2.0, 1.0]))
    assert not ok and path.shape == (1, 2)


def test_lookahead_walks_along_the_path():
    path = np.stack([np.linspace(0, 10, 101), np.zeros(101)], 1)
    point, near = planner.lookahead(path, np.array([3.02, 0.4]), 2.0)
    assert near == 30 and np.allclose(point, [5.0, 0.0])
    assert np.allclose(planner.lookahead(path, np.array([9.5, 0.0]), 2.0)[0], [10.0, 0.0])


def test_goal_inside_an_obstacle_is_unreachable():
    occ = _two_rooms((50, 80))
    occ[10:50, 150:190] = True  # a 2 x 2 m block; the goal at its centre is > 0.6 m from free space
    plan = planner.make_plan(occ, C, np.array([2.0, 1.0]), np.array([8.5, 1.5]), 0.5)
    assert not plan.free.any() and not planner.path_from(plan, np.array([2.0, 1.0]))[1]
