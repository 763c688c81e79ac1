"""Coarse start of the projected iLQR (our addition to the paper's method; docs/method.md, "The coarse start").

On a fine grid (dt = 1 ms, N = 5000) most of the solver's iterations are spent far from the
optimum, where the grid's resolution buys nothing: they pull the path to the goal and find the
stages where a window holds. The same continuous problem on a grid ``factor`` times coarser costs
``factor`` times less per iteration and takes about as many iterations. So the problem is solved
first on the coarse grid, from the restriction of the initial path, and the coarse solution, each
velocity held over its block of fine stages, is the fine solver's initial nominal. Holding the
velocity passes through the coarse knots exactly and moves linearly between them, so joint windows
(boxes, convex) hold at every fine stage where they held at the knots.

The fine solve is the unchanged solver from a better start: its result is the fine problem's optimum
and meets the same stopping rule (docs/method.md, 'Stopping rule'). With joint windows its active-set search only moves
the junctions of the pinned arcs, by less than one coarse stage (2 fine iterations on Fetch); with
obstacles, whose rows are nonlinear between the knots, it takes more (7 on panda_obstacle).
"""

from __future__ import annotations

import math

import numpy as np

from .. import checks

COARSE_DT = 0.01  # s: the coarse grid's step by default (docs/method.md measures 5 to 50 ms)


def factor(N: int, dt: float, coarse_dt: float | None) -> int:
    """The coarsening factor for a horizon of N stages of dt: the largest f <= coarse_dt / dt that
    divides N and leaves at least 2 coarse stages (1: no coarse solve, also when coarse_dt is None or 0)."""
    if coarse_dt is None:
        return 1
    if not checks.is_number(coarse_dt) or coarse_dt < 0:
        raise ValueError(f"coarse_dt must be a number of seconds >= 0 (0 or None: no coarse start), got {coarse_dt!r}")
    largest = min(N // 2, int(math.floor(coarse_dt / dt * (1 + 1e-9))))
    return next((f for f in range(largest, 1, -1) if N % f == 0), 1)


def restrict(xs: np.ndarray, us: np.ndarray, factor: int):
    """(xs, us) on the grid ``factor`` times coarser: positions at the knots, velocities averaged
    over each block (for a path of x+ = x + dt u, the coarse path through the same knots)."""
    N, nq = us.shape
    return xs[::factor].copy(), us.reshape(N // factor, factor, nq).mean(axis=1)


def prolong(q0: np.ndarray, dt: float, us_coarse: np.ndarray, factor: int):
    """Fine (xs, us) from a coarse solution: each coarse velocity held over its block of ``factor``
    fine stages, xs by the fine dynamics x+ = x + dt u from q0."""
    us = np.repeat(us_coarse, factor, axis=0)
    xs = np.vstack([q0, q0 + np.cumsum(dt * us, axis=0)])
    return xs, us
