"""Fetch reaches just above a box standing on a table: the table top is a plane, the box an oriented box.

The table top is the half-space z >= 0.55 m in front of the robot (a plane: every link sphere stays
above it, the arm cannot reach under the table), the box 0.2 m on each side stands on it, turned
0.3 rad about the vertical, and the goal is 0.1 m above the box's top. The cost is the paper's
(docs/method.md, 'The problem'), so the problem differs from fetch_reach only by its two obstacles and its goal.
"""

import numpy as np

from toolkit import Box, Plane, Problem, Robot

TABLE_HEIGHT = 0.55  # m
BOX_CENTER = np.array([0.75, 0.05, TABLE_HEIGHT + 0.1])
BOX_SIZE = np.array([0.2, 0.2, 0.2])
YAW = 0.3  # rad, the box turned about the vertical
GOAL = BOX_CENTER + np.array([0.0, 0.0, 0.2])  # 0.1 m above the box's top


def box_rotation(yaw: float = YAW) -> np.ndarray:
    c, s = np.cos(yaw), np.sin(yaw)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def make_problem(goal=GOAL, T=4.0, dt=0.01, q0=None, table_height=TABLE_HEIGHT, box_center=BOX_CENTER,
                 box_size=BOX_SIZE, **overrides):
    robot = Robot.load("fetch")
    obstacles = [Plane(normal=[0, 0, 1], offset=table_height), Box(box_center, box_size, rotation=box_rotation())]
    return Problem(robot, goal=goal, T=T, dt=dt, q0=q0, obstacles=obstacles, **overrides)
