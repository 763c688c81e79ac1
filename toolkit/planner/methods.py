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
    # the Adapt model's velocity is clipped where the problem's limits are below the model's (its
    # torque saturation caps it near the model's own: Problem(velocity_limits=...) below them)
    tight = problem.velocity_limit < problem.robot.velocity_limit
    v_max = np.where(tight, problem.velocity_limit, np.inf) if tight.any() else None
    xs, us = [problem.q0[None]], []
    for (k0, _), (k1, target) in zip(legs, legs[1:]):
        if k1 <= k0:  # a via-point at t = 0
            continue
        start = xs[-1][-1]
        if method == "optimal-lqr":
            leg = lqr_path(start, target, k1 - k0, problem.dt, u_max=problem.velocity_limit)
        else:
            path = adapt_path(problem.robot, start, target, T=(k1 - k0) * problem.dt, dt=problem.dt, loop=loop,
                              velocity_limit=v_max)
            leg = path.xs, path.us
        xs.append(leg[0][1:])
        us.append(leg[1])
    return np.vstack(xs), np.vstack(us)
