"""The paper's example: the Fetch arm reaches (0.81, -0.05, 0.80) m, no constraint but the model's limits."""

from toolkit import Problem, Robot


def make_problem(**overrides):
    robot = Robot.load("fetch")
    options = dict(goal=[0.81, -0.05, 0.80], T=5.0, dt=0.001, q0=None)
    options.update(overrides)
    return Problem(robot, **options)
