"""Panda with a cost and a constraint of your own (the tutorial's example, docs/tutorial.md).

Own cost: keep the gripper's approach axis (the z column of its rotation) pointing down during the
motion, r = R(q)[:, 2] - (0, 0, -1), as for carrying a cup. Own constraint: the elbow (the origin of
panda_link4) stays above a height, a runtime parameter, as if a shelf board passed under it: free,
the elbow would end at 0.575 m, below the default 0.58 m, on the way to this low goal (at 0.6 m no
configuration reaches the goal: the joint goal is then the closest one that keeps the elbow up, and
the planner reports the goal out of reach). The goal and the effort are built-in terms.
"""

import casadi as ca
import numpy as np

from toolkit import Problem, Robot, terms

GOAL = np.array([0.6, 0.2, 0.15])


def make_problem(goal=GOAL, T=2.0, dt=0.01, q0=None, elbow_height=0.58, w_down=1.0):
    robot = Robot.load("panda")
    fk, elbow = robot.fk(), robot.fk("panda_link4")
    pb = Problem(robot, T=T, dt=dt, q0=q0)
    pb.add_cost(terms.control(), weight=1e-1)
    pb.add_cost(terms.ee_position(goal), weight=1e4, stage="terminal")
    pb.add_cost(terms.posture(), weight=1e-2, stage="terminal")
    pb.add_cost(lambda x, u: fk(x)[1][:, 2] - ca.DM([0, 0, -1]), weight=w_down, name="gripper_down")
    pb.add_constraint(lambda x, height: elbow(x)[0][2] - height, lower=0.0, name="elbow_above",
                      params={"height": elbow_height})
    return pb
