"""Planner against ground truth: the same problem solved by the planner and by Ipopt, side by side,
each timed as a user times it (the wall time of the public call) and apart (set-up, solve)."""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from .result import Result
from .solve import solve


@dataclass(frozen=True)
class Timing:
    """Seconds one side of the comparison took.

    ``wall``: the public call ``toolkit.solve(...)`` end to end; ``solve``: the solver's own timer
    (``Result.solve_time``); ``setup``: what comes before the solve. For Ipopt that is the NLP's
    construction (``info["build_time_s"]``); for the planner, everything of the call outside its solve
    timer: the joint goal, the code generation and the compiled library's lookup (or its compilation,
    the first time), the coarse grid's problem."""

    setup: float
    solve: float
    wall: float

    def to_json(self) -> dict:
        return {"setup_s": self.setup, "solve_s": self.solve, "wall_s": self.wall}


@dataclass(frozen=True)
class ValidationReport:
    """The planner's and Ipopt's results on ``problem`` (the problem the planner solved, its reference
    path included), how far apart they are, and how long each took."""

    problem: object
    planner: Result
    ipopt: Result
    planner_time: Timing
    ipopt_time: Timing

    @property
    def cost_gap(self) -> float:
        """(J_planner - J_ipopt) / |J_ipopt|."""
        return (self.planner.cost - self.ipopt.cost) / abs(self.ipopt.cost) if self.ipopt.cost else float("nan")

    @property
    def max_state_diff(self) -> float:
        """max |x_planner - x_ipopt| over stages and states (rad)."""
        return float(np.max(np.abs(self.planner.xs - self.ipopt.xs)))

    @property
    def speedup_solve(self) -> float:
        """Ipopt's solve time over the planner's: the solvers alone."""
        return _ratio(self.ipopt_time.solve, self.planner_time.solve)

    @property
    def speedup_wall(self) -> float:
        """Ipopt's wall time over the planner's: each call with its set-up."""
        return _ratio(self.ipopt_time.wall, self.planner_time.wall)

    def to_json(self) -> dict:
        return {"planner": self.planner.to_json(self.problem), "ipopt": self.ipopt.to_json(self.problem),
                "cost_gap": self.cost_gap, "max_state_diff": self.max_state_diff,
                "time": {"planner": self.planner_time.to_json(), "ipopt": self.ipopt_time.to_json()},
                "speedup_solve": self.speedup_solve, "speedup_wall": self.speedup_wall}


def validate(problem, method: str = "optimal-adapt", backend: str | None = None, **options) -> ValidationReport:
    """Solve with ``method``, then with Ipopt on the very problem it solved (its reference path
    included), warm-started from the same initial path. The planner goes first: what the two share
    and the first call computes (the problem's joint goal) is charged to the planner."""
    t0 = time.perf_counter()
    planner = solve(problem, method=method, backend=backend, **options)
    planner_wall = time.perf_counter() - t0
    solved = planner.problem if planner.problem is not None else problem
    t0 = time.perf_counter()
    ipopt = solve(solved, method="ipopt", warm_start=planner.reference)
    ipopt_wall = time.perf_counter() - t0
    return ValidationReport(
        problem=solved, planner=planner, ipopt=ipopt,
        planner_time=Timing(setup=planner_wall - planner.solve_time, solve=planner.solve_time, wall=planner_wall),
        ipopt_time=Timing(setup=ipopt.info["build_time_s"], solve=ipopt.solve_time, wall=ipopt_wall))


def _ratio(numerator: float, denominator: float) -> float:
    return numerator / denominator if denominator > 0 else float("inf")
