"""Panda places its gripper at a pose: a position and an orientation goal at the end of the horizon.

The gripper starts pointing down (home) and must arrive at (0.45, -0.35, 0.35) m pointing down and
turned 90 degrees about the vertical, as for a grasp across a narrow object. The cost: control effort
(running), the position and the orientation (terminal, the orientation's residual the SO(3) log
of R_goal^T R) and a small pull toward the joint goal (terminal), which resolves the redundancy.
The joint goal is the IK of the pose (position and orientation together).
"""

import numpy as np

from toolkit import Problem, Robot, terms

GOAL = np.array([0.45, -0.35, 0.35])
R_GOAL = np.array([[0.0, -1.0, 0.0],   # home's gripper (x forward, z down) turned 90 degrees about z
                   [-1.0, 0.0, 0.0],
                   [0.0, 0.0, -1.0]])


def make_problem(goal=GOAL, R_goal=R_GOAL, T=2.0, dt=0.01, q0=None, w_position=1e4, w_orientation=1e4,
                 w_control=1e-1, w_posture=1e-2):
    robot = Robot.load("panda")
    pb = Problem(robot, T=T, dt=dt, q0=q0)
    pb.add_cost(terms.control(), weight=w_control)
    pb.add_cost(terms.ee_position(goal), weight=w_position, stage="terminal")
    pb.add_cost(terms.ee_orientation(R_goal), weight=w_orientation, stage="terminal")
    pb.add_cost(terms.posture(), weight=w_posture, stage="terminal")
    return pb
