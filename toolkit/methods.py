"""The paper's methods over both backends: an initial path, then (for the optimal ones) the projected iLQR.

The dispatcher sits above the NumPy planner (:mod:`toolkit.planner`) and the generated C backend
(:mod:`toolkit.codegen`), which do not import it. On fine grids the optimal methods start from a
solve on a coarser grid (:mod:`toolkit.planner.coarse`, option ``coarse_dt``). The optimal methods
solve ``problem.with_reference(initial path)``: the returned result carries that problem as
``result.problem`` so that Ipopt can be run on the very same problem. A solve that ends outside the
rows (a local infeasibility) is run once more from the other optimal method's initial path, on the
same problem (``_restart``).
"""

from __future__ import annotations

import time

import numpy as np

from .planner import coarse
from .planner.ilqr import ILQROptions, ProjectedILQR, clearance_tolerances, failed_at_x0, input_row_tolerances
from .outcome import classify
from .planner.methods import METHODS, initial_path
from .result import CONVERGED, INFEASIBLE_START, Result

BACKENDS = ("python", "c")


def plan(problem, method: str = "optimal-adapt", backend: str = "c", coarse_dt: float | None = coarse.COARSE_DT,
         **options) -> Result:
    """Plan with ``method``. options: fields of :class:`ILQROptions`.

    ``backend``: ``"c"`` (default: the generated C solver, :class:`toolkit.codegen.CSolver`; its build
    time is in ``result.info["build_time_s"]``) or ``"python"`` (the NumPy reference, :class:`ProjectedILQR`).

    ``coarse_dt``: the coarse start (:mod:`.coarse`): the optimal methods first solve the problem on a
    grid of step <= coarse_dt (the largest whole multiple of dt that divides the horizon) and start the
    solve on the problem's own grid from that solution. None or 0: no coarse start; nor when dt >
    coarse_dt / 2. The result is the fine solve's; ``result.info`` has the coarse solve's factor, dt,
    status, iterations, history and time (included in ``solve_time``).
    """
    if method not in METHODS:
        raise ValueError(f"unknown method {method!r}; methods are: {', '.join(METHODS)}")
    if backend not in BACKENDS:
        raise ValueError(f"unknown backend {backend!r}; backends are: {', '.join(BACKENDS)}")
    settings = ILQROptions.from_options(options, f"method {method!r}")  # checked before any work
    problem.q_goal  # the joint goal, solved now if not given: the initial paths and the solver's options read it
    factor = coarse.factor(problem.N, problem.dt, coarse_dt)
    # the coarse start prolongs a kinematic path (x+ = x + dt u); other dynamics start on the fine grid
    factor = 1 if method == "adapt" or not problem.kinematic else factor
    coarse_problem = problem.coarsened(factor) if factor > 1 else None
    solver = coarse_solver = None
    if backend == "c":
        from .codegen import CSolver

        # built (or loaded from the cache) outside the timing; dt is compiled in, so each grid has its
        # own. The adapt method uses the library's Adapt loop, the one inside Optimal-Adapt.
        solver = CSolver(problem, settings)
        coarse_solver = CSolver(coarse_problem, settings) if coarse_problem else None
    t0 = time.perf_counter()
    xs_ref, us_ref = initial_path(problem, method, loop=solver.adapt_loop if solver else None,
                                  closed_loop=solver.closed_loop if solver else None)
    if not (np.all(np.isfinite(xs_ref)) and np.all(np.isfinite(us_ref))):
        return _diverged_initial_path(problem, method, backend, xs_ref, time.perf_counter() - t0)
    solved = problem.with_reference(xs_ref, us_ref)
    path_time = time.perf_counter() - t0
    if method == "adapt":
        if solver is not None:  # evaluated by the C kernels, as the optimal methods' results are
            solver.problem = solved
            cost, violation = solver.evaluate(xs_ref, us_ref)
        else:
            cost, violation = solved.cost(xs_ref, us_ref), solved.max_violation(xs_ref, us_ref)
        result = Result(xs=xs_ref, us=us_ref, cost=cost, status=CONVERGED, iterations=0, solve_time=path_time,
                        max_violation=violation, ee_error=solved.ee_error(xs_ref), method=method, backend=backend)
    else:
        xs_init, us_init, coarse_info, coarse_time = xs_ref, us_ref, {}, 0.0
        if coarse_problem:
            t1 = time.perf_counter()
            coarse_solved = coarse_problem.with_reference(*coarse.restrict(xs_ref, us_ref, factor))
            rc = _solve(coarse_solver, coarse_solved, settings, coarse_solved.x_ref, coarse_solved.u_ref)
            xs_init, us_init = coarse.prolong(problem.q0, problem.dt, rc.us, factor)
            coarse_time = time.perf_counter() - t1
            coarse_info = {"coarse_factor": factor, "coarse_dt": coarse_solved.dt, "coarse_N": coarse_solved.N,
                           "coarse_status": rc.status, "coarse_iterations": rc.iterations,
                           "coarse_cost": rc.cost, "coarse_time_s": coarse_time, "coarse_history": rc.history}
        result = _solve(solver, solved, settings, xs_init, us_init)
        result.solve_time += path_time + coarse_time
        result.info["initial_path_time_s"] = path_time
        result.info.update(coarse_info)
        if result.status not in (CONVERGED, INFEASIBLE_START) and not feasible(solved, result, settings):
            result = _restart(solver, solved, settings, method, result)
        result.method = method
    classify(solved, result, settings)  # the end point against the frame goals: goal_not_reached
    goal_info = problem.joint_goal_info
    result.info["joint_goal"] = goal_info
    if goal_info.get("source") == "ik":
        result.info["joint_goal_reached"] = goal_info["reached"]
        result.info["joint_goal_error_m"] = goal_info["error_m"]
    result.problem = solved
    result.reference = (xs_ref, us_ref)
    return result


def _diverged_initial_path(problem, method, backend, xs_ref, path_time) -> Result:
    """Status ``failed``: the method's initial path is not finite (a second-order leg's closed-loop
    rollout can diverge with its torques at the efforts: on a tiago at dt = 12 ms the velocities grew
    to 1e279 by stage 68), so there is no reference to track and no iterate (:func:`failed_at_x0`,
    on the problem tracking x0); the other optimal method's path may still be finite."""
    at_rest = np.tile(problem.x0, (problem.N + 1, 1)), np.zeros((problem.N, problem.nu))
    solved = problem.with_reference(*at_rest)
    result = failed_at_x0(solved, xs_ref, f"the {method} initial path", path_time, method, backend)
    result.problem = solved
    return result


def feasible(problem, result, settings) -> bool:
    """Every row of stages 1..N (the mixed rows of stages 0..N-1) holds within its tolerance
    (ILQROptions.tol_joint, tol_obstacle), as the solver's own test of a converged iterate."""
    xs, us = result.xs, result.us
    if problem.nc and np.any(-problem.clearances(xs[1:]) > clearance_tolerances(problem, settings)):
        return False
    if problem.ni and np.any(-problem.input_row_values(xs, us) > input_row_tolerances(problem, settings)):
        return False
    return bool(np.all(np.abs(us) - problem.control_limit <= settings.tol_joint))


def _restart(solver, problem, settings, method, first) -> Result:
    """An optimal method's solve that ended outside the rows, from the other method's initial path.

    From an initial path through an obstacle the iteration can end at a stationary point of the
    violation, a local infeasibility the merit cannot leave (a panda case held its elbow 9.5 cm
    inside a sphere, the penalty weight raised to 6e4); the other initial path, on the same problem
    (the same reference), starts elsewhere. The second solve's result is taken if it is converged or
    feasible; ``result.info["restart"]`` says what the first ended with (or, kept, what the second did)."""
    other = "optimal-lqr" if method == "optimal-adapt" else "optimal-adapt"
    t0 = time.perf_counter()
    xs_init, us_init = initial_path(problem, other, loop=solver.adapt_loop if solver else None,
                                    closed_loop=solver.closed_loop if solver else None)
    path_time = time.perf_counter() - t0
    second = _solve(solver, problem, settings, xs_init, us_init)
    second.solve_time += path_time
    if second.status == CONVERGED or feasible(problem, second, settings):
        info = {"from": f"the {other} initial path", "first_status": first.status, "first_cost": first.cost,
                "first_max_violation": first.max_violation, "first_iterations": first.iterations}
        second.solve_time += first.solve_time
        second.info.update({"initial_path_time_s": path_time, "restart": info})
        return second
    first.solve_time += second.solve_time
    first.info["restart"] = {"from": f"the {other} initial path", "status": second.status, "cost": second.cost,
                             "max_violation": second.max_violation, "kept": "the first solve's result"}
    return first


def _solve(solver, problem, settings, xs_init, us_init) -> Result:
    """The projected iLQR on ``problem``: the C solver given (same generated code; the reference is
    runtime data) or, without one, the NumPy reference."""
    if solver is not None:
        solver.problem = problem
        return solver.solve(xs_init, us_init)
    return ProjectedILQR(problem, settings).solve(xs_init, us_init)
