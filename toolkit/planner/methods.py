"""The paper's methods by name, their initial paths (the methods themselves, over both backends, are
:func:`toolkit.methods.plan`).

- ``adapt``: the adaptive initial path alone (design §2).
- ``optimal-adapt``: the projected constrained iLQR with the Adapt path as initial nominal and as
  the tracked reference (the paper's method).
- ``optimal-lqr``: the same solver and cost with the velocity-LQR path (design §6).
"""

from __future__ import annotations

from .adapt import adapt_path
from .lqr import lqr_path

METHODS = ("optimal-adapt", "optimal-lqr", "adapt")


def initial_path(problem, method: str, loop=None):
    """(xs, us) of the initial path of ``method`` toward the problem's joint goal.

    loop: the Adapt simulation loop (default NumPy; the C backend passes its own)."""
    if method in ("adapt", "optimal-adapt"):
        path = adapt_path(problem.robot, problem.q0, problem.q_goal, T=problem.T, dt=problem.dt, loop=loop)
        return path.xs, path.us
    if method == "optimal-lqr":
        return lqr_path(problem.q0, problem.q_goal, problem.N, problem.dt, u_max=problem.velocity_limit)
    raise ValueError(f"unknown method {method!r}; methods are: {', '.join(METHODS)}")
