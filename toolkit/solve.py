"""One entry point for every method: ``toolkit.solve(problem, method=..., backend=...)``."""

from __future__ import annotations

from .result import Result

PLANNER_METHODS = ("optimal-adapt", "optimal-lqr", "adapt")
METHODS = PLANNER_METHODS + ("ipopt",)


def solve(problem, method: str = "optimal-adapt", backend: str | None = None, **options) -> Result:
    """Solve ``problem`` with ``method``; returns the common :class:`~toolkit.result.Result`.

    optimal-adapt / optimal-lqr / adapt: the paper's planner, backend "c" (the generated C solver,
    default) or "python" (the NumPy reference); options are the fields of
    :class:`toolkit.planner.ilqr.ILQROptions`, e.g. constraint_mode="field".
    ipopt: direct transcription solved by Ipopt (backend "casadi"; options warm_start=(xs, us),
    ipopt={...}, trust_radius=r: every state within r rad of the warm start's).
    """
    if method == "ipopt":
        from .reference import solve_ipopt

        _check_backend(method, backend, ("casadi",))
        unknown = set(options) - {"warm_start", "ipopt", "trust_radius"}
        if unknown:
            raise TypeError(f"unknown option(s) for method 'ipopt': {', '.join(sorted(unknown))}")
        return solve_ipopt(problem, warm_start=options.get("warm_start"), options=options.get("ipopt"),
                           trust_radius=options.get("trust_radius"))
    if method in PLANNER_METHODS:
        from .methods import plan

        _check_backend(method, backend, ("c", "python"))
        return plan(problem, method, backend=backend or "c", **options)
    raise ValueError(f"unknown method {method!r}; methods are: {', '.join(METHODS)}")


def _check_backend(method: str, backend: str | None, known: tuple[str, ...]) -> None:
    if backend is not None and backend not in known:
        raise ValueError(f"method {method!r} has backends {', '.join(known)}; got backend={backend!r}")
