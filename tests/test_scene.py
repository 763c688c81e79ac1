"""The shelf scene: its boards within the arm's reach, the start clear, the goals seeded, reachable and clear."""

import numpy as np
import pytest

from toolkit import scene
from toolkit.output import link_sphere_centres


def test_shelf_is_in_front_of_the_robot_within_reach_and_the_start_is_clear():
    boxes = scene.obstacles("shelf")
    assert [o.kind for o in boxes] == ["box"] * 5 == ["box"] * len(scene.OBSTACLE_NAMES["shelf"])
    shoulder = np.array([0.15, 0.0, 0.79])  # shoulder lift joint at home (base_link)
    for o in boxes:
        assert o.center[0] > 0.5  # in front of the robot
        # the nearest point of each board is within the arm's reach from the shoulder lift (0.81 m to
        # the wrist roll joint, about 1 m to the fingertips)
        assert o.signed_distance(shoulder) < 1.0
    table, right, left, middle, back = boxes
    assert np.isclose(table.center[2] + table.edges[2] / 2, scene.TABLE_TOP)
    assert right.center[1] < left.center[1] and middle.center[2] == scene.SHELF_MIDDLE
    assert back.center[0] > middle.center[0]
    p = scene.make_problem(scene.EXAMPLE_GOAL, 0.01, "shelf")
    rows = np.array(p.constraint_kinds) == "obstacle"
    assert rows.sum() == len(p.link_spheres) * 5
    assert p.clearances(p.q0)[rows].min() > 0.1


def test_goals_are_seeded_in_the_regions_reachable_and_clear():
    goals = scene.make_goals(7, seed=5, scene="shelf")
    np.testing.assert_array_equal(goals, scene.make_goals(7, seed=5, scene="shelf"))
    assert not np.array_equal(goals, scene.make_goals(7, seed=6, scene="shelf"))
    np.testing.assert_array_equal(goals[0], scene.EXAMPLE_GOAL)
    regions = list(scene.GOAL_REGIONS)
    # the later goals cycle through the lower compartment, the upper one and the table
    assert [scene.region_of(g) for g in goals[1:]] == [regions[k % 3] for k in range(6)]
    # a prefix of a longer sequence: a resumed run with more goals keeps the first ones
    np.testing.assert_array_equal(goals[:4], scene.make_goals(4, seed=5, scene="shelf"))
    for goal in goals:
        ok, q = scene.goal_is_clear(goal, "shelf")
        assert ok
        p = scene.make_problem(goal, 0.01, "shelf")
        assert np.linalg.norm(link_sphere_centres(p, q)[-1] - goal) < 0.3  # the last sphere is near the hand
        assert np.linalg.norm(np.array(p.robot.fk()(q)[0]).ravel() - goal) < 1e-5
        rows = np.array(p.constraint_kinds) == "obstacle"
        assert p.clearances(q)[rows].min() >= scene.GOAL_CLEARANCE


def test_goal_inside_a_board_is_refused_and_unknown_scene():
    inside_the_middle_board = [0.9, -0.4, scene.SHELF_MIDDLE]
    assert scene.goal_is_clear(inside_the_middle_board, "shelf")[0] is False
    assert scene.goal_is_clear(inside_the_middle_board, "free")[0] is True
    with pytest.raises(ValueError, match="unknown scene 'kitchen'; scenes are: free, shelf"):
        scene.obstacles("kitchen")
    with pytest.raises(ValueError, match="goals must be >= 1"):
        scene.make_goals(0, 0, "shelf")


def test_the_shelf_trials_problems():
    """experiments.SETTINGS["shelf"]: the optimal methods plan toward the window's joint goal, at the
    drives' velocity limits, with link spheres padded by 1 cm (the trials' clearances are the true
    spheres'); the Adapt row keeps the paper's problem; free space is as first reproduced."""
    from toolkit.reproduce.experiments import make_problem, obstacle_clearance, padding_of
    from toolkit.simulate import drive_velocity_limit

    goal, joint = scene.EXAMPLE_GOAL, 0  # the paper's example, shoulder pan held to +-0.1 rad
    optimal = make_problem(goal, 0.01, joint, scene="shelf", method="optimal-adapt")
    adapt = make_problem(goal, 0.01, joint, scene="shelf", method="adapt")
    assert optimal.lower[joint] <= optimal.q_goal[joint] <= optimal.upper[joint]
    assert abs(adapt.q_goal[joint] - adapt.q0[joint]) > 0.5  # the IK without the window
    assert np.linalg.norm(np.array(optimal.robot.fk()(optimal.q_goal)[0]).ravel() - goal) < 1e-5
    np.testing.assert_allclose(optimal.velocity_limit, drive_velocity_limit(optimal.robot, 0.05))
    assert optimal.velocity_limit[0] < 0.4 < adapt.velocity_limit[0] == optimal.robot.velocity_limit[0]
    assert padding_of(optimal) == pytest.approx(0.01) and padding_of(adapt) == 0.0
    rows = np.array(optimal.constraint_kinds) == "obstacle"
    qs = np.vstack([optimal.q0, optimal.q_goal])
    np.testing.assert_allclose(optimal.clearances(qs)[:, rows], adapt.clearances(qs)[:, rows] - 0.01, atol=1e-12)
    assert obstacle_clearance(optimal, qs) == pytest.approx(obstacle_clearance(adapt, qs), abs=1e-12)
    free = make_problem(goal, 0.01, joint, scene="free", method="optimal-adapt")
    assert abs(free.q_goal[joint] - free.q0[joint]) > 0.5
    np.testing.assert_array_equal(free.velocity_limit, free.robot.velocity_limit)
