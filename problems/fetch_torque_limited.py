"""The paper's constrained case at the torque level: the example goal with the shoulder pan joint held
to +-0.1 rad, x = (q, v), u = tau (semi-implicit Euler through the toolkit's ABA), |tau| <= the URDF's
efforts, |v| <= its velocity limits (state rows).

The cost is the paper's (Problem(goal=...)); at the torque level its control term is the torque
beyond gravity's, tau - g(q) (terms.gravity_compensation), and its reference and control-tracking
terms follow the initial path's state (q, v) and torques."""

from toolkit import Problem, Robot


def make_problem(**overrides):
    robot = Robot.load("fetch")
    options = dict(goal=[0.81, -0.05, 0.80], T=5.0, dt=0.02, q0=None,
                   joint_limits={"shoulder_pan_joint": (-0.1, 0.1)}, dynamics="torque")
    options.update(overrides)
    return Problem(robot, **options)
