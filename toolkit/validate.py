"""Planner against ground truth: the same problem solved by the planner and by Ipopt, side by side."""

from __future__ import annotations

import numpy as np

from .reference import solve_ipopt
from .solve import solve


def validate(problem, method: str = "optimal-adapt", backend: str | None = None, **options) -> dict:
    """Solve with ``method``, then with Ipopt on the very problem it solved (its reference path
    included), warm-started from the same initial path. Returns the comparison as a dict; the two
    results are under the keys ``planner_result`` and ``ipopt_result`` (not JSON)."""
    planner = solve(problem, method=method, backend=backend, **options)
    solved = getattr(planner, "problem", problem)
    ipopt = solve_ipopt(solved, warm_start=getattr(planner, "reference", None))
    gap = (planner.cost - ipopt.cost) / abs(ipopt.cost) if ipopt.cost else float("nan")
    return {
        "planner": planner.to_json(solved),
        "ipopt": ipopt.to_json(solved),
        "cost_gap": gap,
        "max_state_diff": float(np.max(np.abs(planner.xs - ipopt.xs))),
        "speedup": ipopt.solve_time / planner.solve_time if planner.solve_time > 0 else float("inf"),
        "planner_result": planner,
        "ipopt_result": ipopt,
        "problem": solved,
    }


def json_part(report: dict) -> dict:
    """The JSON-serialisable part of a validate report."""
    return {k: v for k, v in report.items() if k not in ("planner_result", "ipopt_result", "problem")}
