"""The result every solver returns."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

# statuses shared by every method
CONVERGED = "converged"
MAX_ITERATIONS = "max_iterations"
LINE_SEARCH_FAILED = "line_search_failed"
INFEASIBLE_START = "infeasible_start"
FAILED = "failed"
# a stationary point (the solver converged) whose frame goal is missed by more than its tolerance
# (toolkit.outcome): not a success
GOAL_NOT_REACHED = "goal_not_reached"
STATIONARY = (CONVERGED, GOAL_NOT_REACHED)


@dataclass(slots=True)  # slots: an attribute that is not a declared field cannot be attached
class Result:
    """A trajectory and how it was found.

    xs (N+1, nx) states and us (N, nu) controls: x = q (rad) and u = dq/dt (rad/s) for a kinematic
    problem; x = (q, v) and u = the joint accelerations (rad/s^2) at the acceleration level, or the
    joint torques (N m) at the torque level; with a control-change term the state ends with the
    remembered control (Problem.n_memory). cost J of the problem;
    status one of converged / goal_not_reached / max_iterations / line_search_failed / infeasible_start /
    failed (goal_not_reached: converged, but a frame goal missed, toolkit.outcome; info["goal"] has the
    distance and the rows that keep it away, for every status of a problem with a frame goal);
    max_violation over stages 1..N (rad, m or rad/s); ee_error = ||p(x_N) - goal|| (m).
    history: per-iteration records (dicts), where the method has iterations.
    The planner's results also carry the problem it solved (``problem``: the one given with the
    initial path as its reference), that initial path (``reference``, (xs, us)) and the feedback
    gains K_i (``gains``, (N, nu, nx), from the iLQR); None where a method has none (Ipopt; Adapt's gains).
    """

    xs: np.ndarray
    us: np.ndarray
    cost: float
    status: str
    iterations: int
    solve_time: float
    max_violation: float
    ee_error: float
    method: str
    backend: str
    history: list[dict] = field(default_factory=list)
    info: dict = field(default_factory=dict)
    problem: object | None = field(default=None, repr=False)
    reference: tuple[np.ndarray, np.ndarray] | None = field(default=None, repr=False)
    gains: np.ndarray | None = field(default=None, repr=False)

    @property
    def success(self) -> bool:
        """Converged and, where the problem has frame goals, at them (toolkit.outcome)."""
        return self.status == CONVERGED

    @property
    def stationary(self) -> bool:
        """The solver converged (a stationary point), whether or not it reached the goal."""
        return self.status in STATIONARY

    def to_json(self, problem=None) -> dict:
        out = {"method": self.method, "backend": self.backend, "status": self.status,
               "iterations": self.iterations, "cost": self.cost, "max_violation": self.max_violation,
               "ee_error": self.ee_error, "solve_time_s": self.solve_time}
        if problem is not None:
            out.update({"N": problem.N, "nq": problem.nq, "dt": problem.dt})
        out.update({k: v for k, v in self.info.items() if isinstance(v, (str, int, float, bool))})
        if "restart" in self.info:  # toolkit.methods._restart: what the first solve ended with
            out["restart"] = {k: (float(v) if isinstance(v, (float, np.floating)) else v)
                              for k, v in self.info["restart"].items()}
        if "goal" in self.info:  # toolkit.outcome: the frame goal's distance and what keeps it away
            out["goal"] = dict(self.info["goal"])
        return out
