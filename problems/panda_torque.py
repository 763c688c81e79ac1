"""Crocoddyl's arm-manipulation example on the Panda, at the torque level.

x = (q, v), u = tau, v+ = v + dt ABA(q, v, tau), q+ = q + dt v+ (semi-implicit Euler, the
discretisation of Crocoddyl's IntegratedActionModelEuler), from rest at home. The end effector is
pulled to a point 0.1 m off its home position along each axis: running ee_position weight 1, state
(x - x0) weight 0.1 and control weight 0.1, terminal ee_position weight 1e3. As Crocoddyl states
it: no joint windows, no velocity or effort rows (``limits=True`` adds the model's windows, velocity
limits and efforts; ``efforts=True`` the efforts alone, Crocoddyl's BoxFDDP problem).
``toolkit.bench_crocoddyl`` states the same problem with Crocoddyl's own models.

Variants: ``dt=0.001`` (N = 1000, the issue's second grid; ``load_problem("panda_torque", dt=0.001)``,
``--set dt=0.001``); ``dynamics="acceleration"`` states the same costs with u = joint accelerations
(the control term then weighs q̈).
"""

import numpy as np

from toolkit import Problem, Robot, terms

OFFSET = np.array([0.1, 0.1, -0.1])


def make_problem(T=1.0, dt=0.01, q0=None, goal=None, limits=False, efforts=None, w_position=1.0, w_state=0.1,
                 w_control=0.1, w_terminal=1e3, dynamics="torque"):
    robot = Robot.load("panda")
    q0 = robot.home if q0 is None else np.asarray(q0, float)
    goal = np.array(robot.fk()(q0)[0]).ravel() + OFFSET if goal is None else np.asarray(goal, float)
    pb = Problem(robot, T=T, dt=dt, q0=q0, dynamics=dynamics, velocity_limits=limits,
                 effort_limits=limits if efforts is None else efforts, model_limits=limits)
    pb.add_cost(terms.ee_position(goal), weight=w_position)
    pb.add_cost(terms.state(pb.x0), weight=w_state)
    pb.add_cost(terms.control(), weight=w_control)
    pb.add_cost(terms.ee_position(goal), weight=w_terminal, stage="terminal")
    return pb
