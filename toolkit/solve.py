"""One entry point for every method: ``toolkit.solve(problem, method=..., backend=...)``."""

from __future__ import annotations

from .result import Result

METHODS = ("ipopt",)


def solve(problem, method: str = "ipopt", backend: str | None = None, **options) -> Result:
    """Solve ``problem`` with ``method``; returns the common :class:`~toolkit.result.Result`.

    ipopt: direct transcription solved by Ipopt (options: warm_start=(xs, us), ipopt={...}).
    """
    if method == "ipopt":
        from .reference import solve_ipopt

        if backend not in (None, "casadi"):
            raise ValueError(f"method 'ipopt' has only the 'casadi' backend, got backend={backend!r}")
        unknown = set(options) - {"warm_start", "ipopt"}
        if unknown:
            raise TypeError(f"unknown option(s) for method 'ipopt': {', '.join(sorted(unknown))}")
        return solve_ipopt(problem, warm_start=options.get("warm_start"), options=options.get("ipopt"))
    raise ValueError(f"unknown method {method!r}; methods are: {', '.join(METHODS)}")
