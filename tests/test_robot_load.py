"""Loading robots: the catalogue, the bundled Fetch model, and clear errors on bad input."""

import numpy as np
import pytest

from toolkit import Robot
from toolkit.cli import main
from toolkit.robot import CATALOG

FETCH_ARM = ["shoulder_pan_joint", "shoulder_lift_joint", "upperarm_roll_joint", "elbow_flex_joint",
             "forearm_roll_joint", "wrist_flex_joint", "wrist_roll_joint"]


@pytest.mark.parametrize("name", list(CATALOG))
def test_every_catalogue_robot_loads_with_home_inside_limits(name):
    robot = Robot.load(name)
    assert robot.joint_names == list(CATALOG[name].joints)
    assert robot.nq == len(robot.joint_names) == robot.home.size
    for field in ("lower", "upper", "velocity_limit", "effort_limit", "damping"):
        assert getattr(robot, field).shape == (robot.nq,)
    assert np.all((robot.lower <= robot.home) & (robot.home <= robot.upper))
    p, R = robot.fk()(robot.home)
    assert np.allclose(np.array(R).T @ np.array(R), np.eye(3), atol=1e-12)


def test_fetch_matches_the_published_figures():
    robot = Robot.load("fetch")
    assert robot.joint_names == FETCH_ARM
    assert robot.ee_frame == "gripper_link"
    assert list(robot.continuous) == [False, False, True, False, True, False, True]
    assert np.all(np.isinf(robot.lower[robot.continuous]))
    np.testing.assert_allclose(robot.damping, [1, 1, 5, 1, 5, 1, 5])
    np.testing.assert_allclose(robot.effort_limit, [33.82, 131.76, 76.94, 66.18, 29.35, 25.7, 7.36])
    np.testing.assert_allclose(robot.velocity_limit, [1.256, 1.454, 1.571, 1.521, 1.571, 2.268, 2.268])
    zero = np.zeros(7)
    # torso at 0: the shoulder pan joint sits at (0.03265, 0, 0.72601)
    p_pan, _ = robot.fk("shoulder_pan_joint")(zero)
    np.testing.assert_allclose(np.array(p_pan).ravel(), [0.03265, 0.0, 0.72601], atol=1e-12)
    # arm stretched along x: shoulder_lift to gripper is 0.97845 m, plus 0.117 from the pan joint
    p_lift, _ = robot.fk("shoulder_lift_joint")(zero)
    p_ee, _ = robot.fk()(zero)
    assert np.linalg.norm(np.array(p_ee) - np.array(p_lift)) == pytest.approx(0.97845, abs=1e-12)
    np.testing.assert_allclose(np.array(p_ee).ravel(), [0.03265 + 0.117 + 0.97845, 0.0, 0.72601 + 0.06],
                               atol=1e-12)
    # the paper's example goal is inside the reach sphere about the shoulder lift joint
    goal = np.array([0.81, -0.05, 0.80])
    assert np.linalg.norm(goal - np.array(p_lift).ravel()) < 0.97845


def test_fetch_torso_height_is_a_parameter():
    low, high = Robot.load("fetch"), Robot.load("fetch", locked={"torso_lift_joint": 0.3})
    q = low.home
    shift = np.array(high.fk()(q)[0]) - np.array(low.fk()(q)[0])
    np.testing.assert_allclose(shift.ravel(), [0, 0, 0.3], atol=1e-12)
    # the torso carries the arm: its gravity load does not enter the planned joints' torque
    np.testing.assert_allclose(np.array(high.gravity()(q)), np.array(low.gravity()(q)), atol=1e-12)


def test_urdf_path_and_joint_subset():
    path = Robot.load("fetch").urdf
    robot = Robot.load(path, joints=["shoulder_pan_joint", "elbow_flex_joint"], ee_frame="gripper_link")
    assert robot.joint_names == ["shoulder_pan_joint", "elbow_flex_joint"]
    assert robot.nq == 2


@pytest.mark.parametrize("kwargs, message", [
    (dict(name_or_path="fetchy"), "unknown robot 'fetchy'; known robots: fetch, panda"),
    (dict(name_or_path="/no/such/robot.urdf"), "URDF file not found: /no/such/robot.urdf"),
    (dict(name_or_path="fetch", joints=["elbow"]), "unknown joint 'elbow' in joints"),
    (dict(name_or_path="fetch", ee_frame="hand"), "unknown frame 'hand' for ee_frame"),
    (dict(name_or_path="fetch", locked={"torso": 0.1}), "unknown joint 'torso' in locked"),
    (dict(name_or_path="fetch", joints=FETCH_ARM + ["elbow_flex_joint"]), "elbow_flex_joint more than once"),
    (dict(name_or_path="fetch", locked={"torso_lift_joint": 0.5}), "outside its limits"),
    (dict(name_or_path="fetch", locked={"elbow_flex_joint": 0.0}), "both planned (joints) and locked"),
    (dict(name_or_path="fetch", joints=[]), "joints is empty"),
])
def test_bad_input_names_the_thing(kwargs, message):
    with pytest.raises((ValueError, FileNotFoundError)) as err:
        Robot.load(**kwargs)
    assert message in str(err.value)


def test_unknown_frame_in_fk():
    with pytest.raises(ValueError, match="unknown frame 'tool'"):
        Robot.load("fetch").fk("tool")


def test_cli_robots_lists_the_catalogue(capsys):
    assert main(["robots"]) == 0
    out = capsys.readouterr().out
    for name, dof in [("fetch", 7), ("panda", 7), ("xarm7", 7), ("talos_arm", 6), ("kinova", 6), ("ur5", 6)]:
        assert any(line.startswith(name) and f"{dof} dof" in line for line in out.splitlines()), name


def test_cli_robot_summary_and_error(capsys):
    assert main(["robot", "fetch", "--lock", "torso_lift_joint=0.1"]) == 0
    out = capsys.readouterr().out
    assert "7 planned joints" in out and "torso_lift_joint=0.1" in out
    assert main(["robot", "nosuch"]) == 2
    assert "unknown robot 'nosuch'" in capsys.readouterr().err
