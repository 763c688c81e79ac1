"""Panda reaching across a sphere placed on the straight line from its home end-effector position to the goal."""

import numpy as np

from toolkit import Problem, Robot, Sphere

GOAL = np.array([0.45, -0.35, 0.35])
HOME_EE = np.array([0.307, 0.0, 0.487])  # panda's home end-effector position (m)


def make_problem(**overrides):
    robot = Robot.load("panda")
    midpoint = 0.5 * (HOME_EE + GOAL)
    options = dict(goal=GOAL, T=5.0, dt=0.01, q0=None, obstacles=[Sphere(center=midpoint, radius=0.08)])
    options.update(overrides)
    return Problem(robot, **options)
