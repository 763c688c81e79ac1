"""Cost terms: residuals r of the stage state and control, each weighted, l = 1/2 w ||r||^2.

A term is stated once and read by every solver (the NumPy planner, the generated C, Ipopt, the
export): :meth:`toolkit.Problem.add_cost` binds it to a weight, a stage ("running": summed over the
stages with the step dt, ``1/2 dt w(t_i) ||r(x_i, u_i)||^2``; "terminal": once, ``1/2 w ||r(x_N)||^2``)
and optionally a time profile (w(t_i) = weight * profile(t_i / T); the paper's ramps are profiles).

Each builder returns a :class:`TermSpec`: a function of the stage's CasADi symbols (:class:`Stage`)
and the term's named runtime parameters, which are data, not constants (a goal, a rotation, a
via-point): one compiled solver serves every value (:meth:`toolkit.Problem.with_params`). A
parameter shared by name between terms (the paper's running goal pull and its terminal goal) is
one parameter.

Orientation. ``ee_orientation`` uses the rotation error's SO(3) logarithm, r = log(R_goal^T R(q))
(a 3-vector: angle times axis). It is the geodesic error (|r| is the angle between the two frames),
its Jacobian at the goal is the frame's angular Jacobian (full rank: Gauss-Newton converges
quadratically there), and it is made smooth at the goal by writing theta / sin(theta) as a series
in sin^2 below 1e-6 (the closed form's derivative is 0/0 at the goal). The cheaper vee(E - E^T) / 2
= sin(theta) axis would flatten at 90 degrees (its gradient vanishes there) and reverse beyond.
"""

from __future__ import annotations

import inspect
import math
from dataclasses import dataclass, field
from typing import Callable

import casadi as ca
import numpy as np

from .. import checks
from ..checks import array


@dataclass
class Stage:
    """The CasADi symbols a term's residual is stated in: state x (for a kinematic problem the joint
    positions q), control u (None at the terminal stage), the reference path's x_ref and u_ref at
    the stage, the problem's joint goal q_goal, the robot (for its kinematics), and u_prev, the
    previous stage's control (a problem with a control-change term remembers it in its state:
    Problem.n_memory; None otherwise)."""

    x: ca.SX
    u: ca.SX | None
    x_ref: ca.SX
    u_ref: ca.SX
    q_goal: ca.SX
    robot: object
    u_prev: ca.SX | None = None

    @property
    def q(self):
        """The joint positions: the state's first nq entries (all of it for a kinematic problem)."""
        return self.x[:self.robot.nq]


@dataclass
class TermSpec:
    """A residual ``residual(stage, **params)`` with the defaults of its named runtime parameters;
    ``running_only``: it reads the control; ``reads_joint_goal``: it reads the problem's joint goal;
    ``frame_goal``: (frame, position parameter, rotation parameter) of a frame goal that the joint
    goal is found from (IK); ``profile``: a profile the term brings, ("at", t) for a via-point;
    ``waypoint``: (frame, position parameter) of a via-point that the initial paths pass through;
    ``previous_control``: it reads the previous stage's control (Stage.u_prev)."""

    name: str
    residual: Callable
    params: dict = field(default_factory=dict)
    running_only: bool = False
    reads_joint_goal: bool = False
    frame_goal: tuple | None = None
    profile: tuple | None = None
    waypoint: tuple | None = None
    previous_control: bool = False


def _position(robot, frame, x):
    return robot.fk(frame)(x)[0]


def _rotation(robot, frame, x):
    return robot.fk(frame)(x)[1]


def _matrix(v):
    """The 3x3 SX matrix of 9 row-major numbers (CasADi reshapes column-major)."""
    return ca.reshape(v, 3, 3).T


def log3(R):
    """The SO(3) logarithm of a rotation matrix (CasADi SX), smooth at the identity (module docstring)."""
    v = 0.5 * ca.vertcat(R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1])  # sin(theta) axis
    c = 0.5 * (R[0, 0] + R[1, 1] + R[2, 2] - 1)                                      # cos(theta)
    s2 = ca.sumsqr(v)
    s = ca.sqrt(ca.fmax(s2, 1e-300))
    # theta / sin(theta) = asin(s) / s near theta = 0: 1 + s^2 / 6 + 3 s^4 / 40 (error < 1e-19 at 1e-6)
    scale = ca.if_else(s2 < 1e-6, 1 + s2 / 6 + 3 * s2 ** 2 / 40, ca.atan2(s, c) / s)
    return scale * v


def ee_position(p_goal, frame: str | None = None, param: str | None = None) -> TermSpec:
    """r = p_frame(q) - p_goal (m): the frame's origin (default the end effector) at ``p_goal``
    (world, m), a runtime parameter named ``param`` (default "goal", or "<frame>_goal")."""
    name = param or ("goal" if frame is None else f"{frame}_goal")
    p_goal = array(p_goal, (3,), f"{name} (ee_position goal)")

    def residual(stage, **p):
        return _position(stage.robot, frame, stage.q) - p[name]

    return TermSpec("ee_position" if frame is None else f"position[{frame}]", residual, {name: p_goal},
                    frame_goal=(frame, name, None))


def ee_orientation(R_goal, frame: str | None = None, param: str | None = None) -> TermSpec:
    """r = log(R_goal^T R_frame(q)) (rad): the frame's rotation at ``R_goal`` (3x3, world), a runtime
    parameter of 9 numbers (row-major) named ``param`` (default "R_goal", or "<frame>_R_goal")."""
    name = param or ("R_goal" if frame is None else f"{frame}_R_goal")
    data = checks.rotation(R_goal, f"{name} (ee_orientation goal)").ravel()  # row-major

    def residual(stage, **p):
        return log3(_matrix(p[name]).T @ _rotation(stage.robot, frame, stage.q))

    return TermSpec("ee_orientation" if frame is None else f"orientation[{frame}]", residual, {name: data},
                    frame_goal=(frame, None, name))


def ee_pose(p_goal, R_goal, frame: str | None = None, position_param: str | None = None,
            rotation_param: str | None = None) -> TermSpec:
    """r = (p_frame(q) - p_goal, log(R_goal^T R_frame(q))): position and orientation in one residual
    (one weight: metres and radians weighed alike)."""
    pos, rot = ee_position(p_goal, frame, position_param), ee_orientation(R_goal, frame, rotation_param)

    def residual(stage, **p):
        return ca.vertcat(pos.residual(stage, **p), rot.residual(stage, **p))

    return TermSpec("ee_pose" if frame is None else f"pose[{frame}]", residual, {**pos.params, **rot.params},
                    frame_goal=(frame, pos.frame_goal[1], rot.frame_goal[2]))


def frame_position(frame: str, p_goal, param: str | None = None) -> TermSpec:
    """ee_position for any frame of the model."""
    return ee_position(p_goal, frame=frame, param=param)


def posture(q=None, param: str | None = None) -> TermSpec:
    """r = q - q_target (rad). Without ``q``: the problem's joint goal (the paper's terminal joint
    term, which resolves the redundancy), else ``q``, a runtime parameter ("posture" by default)."""
    if q is None:
        return TermSpec("posture", lambda stage: stage.q - stage.q_goal, reads_joint_goal=True)
    name = param or "posture"

    def residual(stage, **p):
        return stage.q - p[name]

    return TermSpec("posture", residual, {name: np.asarray(q, float).ravel().copy()})


def reference() -> TermSpec:
    """r = x - x_ref(t_i): tracking of the problem's reference path (``Problem(x_ref=...)``)."""
    return TermSpec("reference", lambda stage: stage.x - stage.x_ref)


def control() -> TermSpec:
    """r = u: control effort (for a kinematic problem, joint velocity)."""
    return TermSpec("control", lambda stage: stage.u, running_only=True)


def control_change() -> TermSpec:
    """r = u_i - u_{i-1}: the change of the control from one stage to the next (for a kinematic problem
    the joint velocity's, dt times the acceleration), u_{-1} the control that held the arm at x0:
    0 for kinematic and acceleration-level problems, RNEA(q0, v0, 0) at the torque level
    (Problem.previous_control_at_start).

    A running term of two stages' controls: the problem remembers the previous control in its state,
    x = (x_dynamics, u_prev) with u_prev+ = u (Problem.n_memory), so that every solver reads it as a
    stage cost of (x_i, u_i); the state's dynamics part is what terms, constraints and results show
    of x (Problem.nx_dynamics columns of xs first)."""
    return TermSpec("control_change", lambda stage: stage.u - stage.u_prev, running_only=True, previous_control=True)


def control_tracking() -> TermSpec:
    """r = u - u_ref(t_i): deviation of the control from the reference path's (the paper's w_du)."""
    return TermSpec("control_tracking", lambda stage: stage.u - stage.u_ref, running_only=True)


def via_point(p, t: float, frame: str | None = None, param: str | None = None) -> TermSpec:
    """r = p_frame(q(t)) - p at the stage nearest time ``t`` (s) alone: a running term whose profile is
    1 / dt at that stage and 0 elsewhere, so its cost is 1/2 w ||r||^2 once."""
    t = float(t)
    if not math.isfinite(t) or t < 0:
        raise ValueError(f"via_point time t must be a finite number of seconds >= 0, got {t}")
    spec = ee_position(p, frame, param or "via")
    spec.name = "via_point"
    spec.frame_goal = None
    spec.profile = ("at", t)
    spec.waypoint = (frame, param or "via")
    return spec


def state(x_target, param: str = "x_target") -> TermSpec:
    """r = x - x_target: the whole state (for a second-order problem positions and velocities, as
    Crocoddyl's ResidualModelState), a runtime parameter named ``param``."""
    data = np.asarray(x_target, float).ravel()
    if not np.all(np.isfinite(data)):
        raise ValueError(f"state: x_target must be finite numbers, got {x_target!r}")
    return TermSpec("state", lambda stage, **p: stage.x - p[param], params={param: data})


def gravity_compensation() -> TermSpec:
    """r = u - g(q): the torque beyond gravity's (a torque-level problem's control regulariser)."""
    return TermSpec("gravity_compensation", lambda stage: stage.u - stage.robot.gravity()(stage.q), running_only=True)


def custom(fn: Callable, name: str = "custom", params: dict | None = None) -> TermSpec:
    """A residual of your own: ``fn(x)`` or ``fn(x, u)`` (CasADi SX of the stage state and control) and
    the named runtime parameters of ``params`` (their defaults) as keywords, returning an SX vector
    or scalar."""
    if not callable(fn):
        raise ValueError(f"a custom cost term must be a callable fn(x[, u], **params), got {fn!r}")
    params = checks.param_defaults(params)
    positional = _positional(fn, set(params), f"custom term {name!r}")
    if positional not in (1, 2):
        raise ValueError(f"custom term {name!r}: fn must take x or (x, u) before its parameters, "
                         f"it takes {positional} positional argument(s)")

    def residual(stage, **p):
        args = (stage.x,) if positional == 1 else (stage.x, stage.u)
        return fn(*args, **{k: p[k] for k in params})

    return TermSpec(name, residual, params, running_only=positional == 2)


def _positional(fn, keywords, owner) -> int:
    """The number of positional parameters of fn beyond those named in ``keywords`` (``owner``: the
    term or constraint named in the error)."""
    try:
        sig = inspect.signature(fn)
    except (TypeError, ValueError):
        return 2
    parameters = sig.parameters.values()
    if not any(p.kind == p.VAR_KEYWORD for p in parameters):
        missing = keywords - {p.name for p in parameters}
        if missing:
            raise ValueError(f"{owner}: fn takes no argument named {', '.join(sorted(missing))} (one of its params)")
    return len([p for p in parameters if p.kind in (p.POSITIONAL_ONLY, p.POSITIONAL_OR_KEYWORD)
                and p.default is p.empty and p.name not in keywords])
