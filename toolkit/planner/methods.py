"""The paper's methods by name: an initial path, then (for the optimal ones) the projected iLQR.

- ``adapt``: the adaptive initial path alone (design §2).
- ``optimal-adapt``: the projected constrained iLQR with the Adapt path as initial nominal and as
  the tracked reference (the paper's method).
- ``optimal-lqr``: the same solver and cost with the velocity-LQR path (design §6).

The optimal methods solve ``problem.with_reference(initial path)``: the returned result carries that
problem as ``result.problem`` so that Ipopt can be run on the very same problem.
"""

from __future__ import annotations

import time

from ..result import CONVERGED, Result
from .adapt import adapt_path
from .ilqr import ILQROptions, ProjectedILQR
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


BACKENDS = ("python", "c")


def plan(problem, method: str = "optimal-adapt", backend: str = "c", **options) -> Result:
    """Plan with ``method``. options: fields of :class:`ILQROptions`.

    ``backend``: ``"c"`` (default: the generated C solver, :class:`toolkit.codegen.CSolver`; its build
    time is in ``result.info["build_time_s"]``) or ``"python"`` (the NumPy reference, :class:`ProjectedILQR`).
    """
    if method not in METHODS:
        raise ValueError(f"unknown method {method!r}; methods are: {', '.join(METHODS)}")
    if backend not in BACKENDS:
        raise ValueError(f"unknown backend {backend!r}; backends are: {', '.join(BACKENDS)}")
    settings = ILQROptions.from_options(options, f"method {method!r}")  # checked before any work
    solver = None
    if backend == "c" and method != "adapt":
        from ..codegen import CSolver

        solver = CSolver(problem, settings)  # built (or loaded from the cache) outside the timing
    t0 = time.perf_counter()
    xs_ref, us_ref = initial_path(problem, method, loop=solver.adapt_loop if solver else None)
    solved = problem.with_reference(xs_ref, us_ref)
    path_time = time.perf_counter() - t0
    if method == "adapt":
        result = Result(xs=xs_ref, us=us_ref, cost=solved.cost(xs_ref, us_ref), status=CONVERGED, iterations=0,
                        solve_time=path_time, max_violation=solved.max_violation(xs_ref, us_ref),
                        ee_error=solved.ee_error(xs_ref), method=method, backend="python")
    else:
        if solver is not None:
            solver.problem = solved  # same generated code; the reference path is runtime data
            result = solver.solve(xs_ref, us_ref)
        else:
            result = ProjectedILQR(solved, settings).solve(xs_ref, us_ref)
        result.method = method
        result.solve_time += path_time
        result.info["initial_path_time_s"] = path_time
    result.problem = solved
    result.reference = (xs_ref, us_ref)
    return result
