"""The paper's methods by name, their initial paths (the methods themselves, over both backends, are
:func:`toolkit.methods.plan`).

- ``adapt``: the adaptive initial path alone (design §2).
- ``optimal-adapt``: the projected constrained iLQR with the Adapt path as initial nominal and as
  the tracked reference (the paper's method).
- ``optimal-lqr``: the same solver and cost with the velocity-LQR path (design §6).
"""

from __future__ import annotations

import numpy as np

from .adapt import adapt_path
from .lqr import lqr_path

METHODS = ("optimal-adapt", "optimal-lqr", "adapt")


def initial_path(problem, method: str, loop=None):
    """(xs, us) of the initial path of ``method`` toward the problem's joint goal, through its
    waypoints (the via-points' configurations, Problem.waypoints): one leg per waypoint, each the
    method's path from the end of the one before (at rest: the law and the LQR start there).

    loop: the Adapt simulation loop (default NumPy; the C backend passes its own)."""
    if method not in METHODS:
        raise ValueError(f"unknown method {method!r}; methods are: {', '.join(METHODS)}")
    legs = [(0, problem.q0)] + problem.waypoints() + [(problem.N, problem.q_goal)]
    xs, us = [problem.x0[None]], []
    for (k0, _), (k1, target) in zip(legs, legs[1:]):
        if k1 <= k0:  # a via-point at t = 0
            continue
        start = xs[-1][-1]
        if problem.nx != problem.nq:
            leg = _second_order_leg(problem, method, start, target, k1 - k0, loop)
        elif method == "optimal-lqr":
            leg = lqr_path(start, target, k1 - k0, problem.dt, u_max=problem.velocity_limit)
        else:
            path = adapt_path(problem.robot, start, target, T=(k1 - k0) * problem.dt, dt=problem.dt, loop=loop)
            leg = path.xs, path.us
        xs.append(leg[0][1:])
        us.append(leg[1])
    return np.vstack(xs), np.vstack(us)


def _second_order_leg(problem, method, x_start, q_target, n, loop=None):
    """A leg of the initial path of a second-order problem, x = (q, v): the kinematic Adapt path's
    positions q_i and velocities v_{i+1} = (q_{i+1} - q_i) / dt, with the accelerations
    a_i = (v_{i+1} - v_i) / dt as the controls (acceleration level) or the torques that realise them,
    tau_i = RNEA(q_i, v_i, a_i) (torque level: the semi-implicit step v+ = v + dt ABA(q, v, tau)
    then returns v_{i+1} exactly).

    The Adapt law run as a torque law on the problem's own dynamics (tau = gamma Lambda(e) + g(q))
    overshoots there: its gains are set for the estimated model's damping, which ABA has not (panda,
    1 s: joint velocities 59 rad/s past their limits); its path executed by computed torque keeps the
    kinematic path's speeds."""
    nq, dt = problem.nq, problem.dt
    if method == "optimal-lqr":
        raise NotImplementedError("optimal-lqr's initial path is a velocity LQR: not yet at the acceleration "
                                  "or torque level; use optimal-adapt")
    if problem.dynamics_kind not in ("acceleration", "torque"):
        raise NotImplementedError("the initial path of a problem with its own dynamics Function: pass one "
                                  "(Problem.with_reference) and solve with the planner directly")
    path = adapt_path(problem.robot, x_start[:nq], q_target, T=n * dt, dt=dt, loop=loop)
    v = np.vstack([x_start[nq:], path.us])
    a = np.diff(v, axis=0) / dt
    xs = np.hstack([path.xs, v])
    if problem.dynamics_kind == "acceleration":
        return xs, a
    rnea = problem.robot.rnea().map(n)
    return xs, np.array(rnea(path.xs[:-1].T, v[:-1].T, a.T)).T
