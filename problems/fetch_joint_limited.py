"""The paper's constrained case: the example goal with the shoulder pan joint held to +-0.1 rad."""

from toolkit import Problem, Robot


def make_problem(**overrides):
    robot = Robot.load("fetch")
    options = dict(goal=[0.81, -0.05, 0.80], T=5.0, dt=0.001, q0=None,
                   joint_limits={"shoulder_pan_joint": (-0.1, 0.1)})
    options.update(overrides)
    return Problem(robot, **options)
