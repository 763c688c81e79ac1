"""Sampling-based baselines of the paper: OMPL's RRT and EST in joint space, then time-parametrised.

:func:`plan_sampling` runs the planner of the `Open Motion Planning Library <https://ompl.kavrakilab.org>`_
(``ompl.geometric.RRT`` / ``ompl.geometric.EST``; nothing here re-implements a planner) from
``problem.q0`` to a joint goal, shortcuts the path with OMPL's ``PathSimplifier`` and turns it into
the toolkit's discrete trajectory ``xs (K+1, nq)``, ``us (K, nq)`` with ``xs[i+1] = xs[i] + dt us[i]``
and ``|us| <= problem.velocity_limit``.

Planning problem (what OMPL sees)
---------------------------------
- **State space**: ``RealVectorStateSpace(nq)`` bounded by the problem's effective joint windows
  ``[problem.lower, problem.upper]``. A continuous joint (infinite limits) is bounded to
  ``q0 +- pi`` -- one full turn centred on the start, which reaches every orientation of that joint --
  widened if needed so that the joint goal is inside (the goal is *not* wrapped: the trajectory ends
  at the joint values of the goal).
- **State validity**: a state is valid iff every clearance row ``rho(q)`` of ``problem.clearance``
  (joint windows and link-sphere/obstacle pairs) is ``>= clearance_margin`` (default 0). It is
  evaluated through a preallocated CasADi buffer of ``min(rho(q))`` (common subexpressions merged
  with ``casadi.cse``: about 1-4 us a state, plus the OMPL callback).
- **Motion validity**: OMPL's default discrete motion validator. Its resolution is set in joint
  space: ``resolution`` (default 0.01 rad) is the largest Euclidean joint-space step between two
  checked states of a motion, passed to OMPL as ``setStateValidityCheckingResolution(resolution /
  maximum extent)`` (OMPL's setting is a fraction of the space's extent; 0.01 rad is about 0.08 %
  for the 7-DOF arms here, ~6x finer than MoveIt's default of 0.5 %). A joint step ``dq`` moves a
  link sphere by at most ``L |dq|`` with ``L = sqrt(sum_j r_j^2)``, ``r_j`` the sphere's distance
  to joint axis j (``L ~ 1 m`` for the Panda and Fetch arms), so between two checked states a motion
  may graze an obstacle by at most about ``L * resolution / 2 ~ 5 mm``: the states between the
  waypoints are safe to that tolerance only (OMPL's usual guarantee).
  :attr:`SamplingPlan.min_clearance` reports the smallest clearance over the sampled ``xs``; pass
  ``clearance_margin`` (e.g. 5e-3) for a strictly safe trajectory.
- **Joint goal**: ``problem.q_goal`` (IK of the end-effector goal) if it is a valid state. The IK of
  :class:`~toolkit.problem.Problem` ignores the tightened windows (``joint_limits``), so when
  ``q_goal`` is outside a window (e.g. ``fetch_joint_limited``) the goal is re-solved with
  :func:`toolkit.planner.ik.solve_ik` restricted to the problem's windows (shrunk by
  ``clearance_margin`` when it is positive), from ``q0``, with seeded restarts until the
  configuration is a valid state (``SamplingPlan.goal_source`` says which). ``q_goal=`` overrides both. The goal region is the
  joint-space ball of radius ``goal_tolerance`` (rad) around the joint goal; an exact solution that
  ends inside the ball is completed with the straight motion to the goal itself when that motion is
  valid, so the trajectory ends at the joint goal.
- **Planner settings**: OMPL's defaults (goal bias 0.05, range = 0.2 x the space's maximum extent),
  ``extension_range=`` overrides the range. ``SimpleSetup.solve(time_budget)`` stops at the first exact
  solution or at the budget.

Shortcutting
------------
``PathSimplifier(si).simplifyMax(path)`` (reduce vertices, shortcut, collapse close vertices,
repeated until no improvement; no time limit, so it is as reproducible as the planner). The
simplified path is checked by OMPL (``PathGeometric.check``) and kept only if it is valid, else the
raw path is used. Approximate paths are simplified too.

Time parametrisation
--------------------
The waypoints are joined by straight joint-space segments (the motions OMPL validated), each run
synchronously by all joints:

- ``profile="linear"`` (default, the plain baseline): constant joint velocity on a segment, of
  duration ``max_j |dq_j| / v_max_j`` (the slowest joint at its limit), rounded up to a whole number
  of steps of ``problem.dt``; the velocity jumps at the waypoints.
- ``profile="trapezoid"``: rest-to-rest trapezoidal (or triangular) speed along each segment, under
  the velocity limits and ``acceleration_limit`` (rad/s^2, scalar or per joint; default 5 rad/s^2),
  duration rounded up to whole steps by slowing the profile down uniformly. It stops at every
  waypoint.

Samples at ``t_i = i dt`` are exact points of the segments (waypoints are hit exactly), and
``us[i] = (xs[i+1] - xs[i]) / dt`` is the mean velocity over the step, so ``|us| <= v_max`` (exactly:
``us`` is clipped to the limits, which only removes floating-point rounding, <= ~1e-12 relative, so
the dynamics still hold to ~1e-14), and every sample is a convex combination of two waypoints
(inside the windows). A joint without a velocity limit (``inf``) does not constrain the duration;
a segment is at least one step long.

Reproducibility
---------------
``ompl.util.RNG.setSeed(seed + 1)`` (OMPL rejects seed 0) is called before any OMPL object is made,
so every RNG the run creates (planner, samplers, simplifier) is seeded from it; OMPL logs "Random
number generation already started" once earlier RNGs exist, but the seed generator *is* reset and
the runs are deterministic (the message is silenced here). The planners stop at the first exact
solution, so a run that solves within its budget is reproducible: the same seed gives the same
waypoints. A run that hits the time budget is not (the number of iterations depends on the clock).

OMPL versions
-------------
The code runs on the PyPI wheels of OMPL 2.0.x (nanobind bindings) and 1.7.0 (Boost.Python
bindings); the few API differences (validity-checker wrapping, state allocation) are bridged below.
The 2.0.0 / 2.0.1 wheels expose ``RRT`` but **not** ``EST`` (it is compiled into ``libompl.so`` but
has no Python binding: ompl/ompl#1419, PR #1442); ``planner="est"`` then raises
:class:`OMPLUnavailableError`. :func:`available_planners` lists what the installed OMPL offers.
"""

from __future__ import annotations

import contextlib
import functools
import math
import os
import pickle
import signal
import sys
import time
import traceback
from dataclasses import dataclass, field

import numpy as np

__all__ = ["PLANNERS", "OMPLUnavailableError", "SamplingPlan", "available_planners", "ompl_version",
           "plan_sampling", "time_parametrize"]

PLANNERS = {"rrt": "RRT", "est": "EST"}  # our name -> class of ompl.geometric
PROFILES = ("linear", "trapezoid")


class OMPLUnavailableError(RuntimeError):
    """OMPL is not installed, or its Python bindings lack the requested planner."""


@dataclass
class SamplingPlan:
    """Outcome of :func:`plan_sampling`.

    xs (K+1, nq), us (K, nq): the time-parametrised trajectory at ``dt`` (K = 0 if there is no path:
    xs = [q0]). waypoints (M, nq): the (simplified) OMPL path, first row q0; raw_waypoints: the path
    as the planner returned it. solved: OMPL found an exact solution (the path ends within
    goal_tolerance of the joint goal, and at it unless the straight motion there is invalid).
    exact: same, OMPL's word for it; approximate: OMPL returned an approximate path (ends at
    the tree state closest to the goal) -- then solved = exact = False. status: OMPL's status
    string ("Exact solution", "Approximate solution", "Timeout", "Invalid start", ...).
    planning_time: wall time of OMPL's solve (s); simplification_time: of the shortcutting (s).
    duration: execution time of the trajectory, K dt (s). n_states: vertices of the planner's graph
    (tree size), None if unavailable. path_length: joint-space length of the waypoints (rad).
    q_goal: the joint goal planned to; goal_source: "problem" (problem.q_goal), "ik_in_windows"
    (re-solved inside the joint windows) or "given" (q_goal argument); goal_distance: joint-space
    distance from the last state to q_goal (rad). min_clearance: smallest clearance row over xs
    (inf without rows). segment_durations: duration of each waypoint-to-waypoint segment (s).
    """

    planner: str
    xs: np.ndarray
    us: np.ndarray
    dt: float
    waypoints: np.ndarray
    raw_waypoints: np.ndarray
    solved: bool
    exact: bool
    approximate: bool
    status: str
    planning_time: float
    simplification_time: float
    duration: float
    n_states: int | None
    path_length: float
    q_goal: np.ndarray
    goal_source: str
    goal_distance: float
    min_clearance: float
    segment_durations: np.ndarray
    time_budget: float
    seed: int
    profile: str
    resolution: float
    ompl_version: str
    info: dict = field(default_factory=dict)

    @property
    def K(self) -> int:
        return self.us.shape[0]

    def padded(self, N: int):
        """(xs (N+1, nq), us (N, nq)) holding the last state (u = 0) after the trajectory ends.

        For comparisons on a problem's horizon; ``ValueError`` if the trajectory is longer than N steps.
        """
        if self.K > N:
            raise ValueError(f"the {self.planner.upper()} trajectory takes {self.K} steps ({self.duration:g} s), "
                             f"longer than the horizon of {N} steps")
        xs = np.vstack([self.xs, np.repeat(self.xs[-1:], N - self.K, axis=0)])
        us = np.vstack([self.us, np.zeros((N - self.K, self.xs.shape[1]))])
        return xs, us


# -- OMPL access ---------------------------------------------------------------------------------------
def _import_ompl():
    try:
        from ompl import base as ob, geometric as og, util as ou
    except ImportError as exc:  # pragma: no cover - depends on the environment
        raise OMPLUnavailableError("the sampling baselines need OMPL's Python bindings: pip install ompl") from exc
    return ob, og, ou


def ompl_version() -> str:
    """Version of the installed ``ompl`` distribution ("unknown" if it has no metadata)."""
    try:
        from importlib.metadata import version

        return version("ompl")
    except Exception:  # pragma: no cover
        return "unknown"


def _in_child(fn, *args, **kwargs):
    """Run ``fn`` in a forked child process and return its result (or raise its exception).

    The ompl 1.7.0 wheel (the only one that binds EST) crashes in its static destructors when the
    interpreter that imported it exits ("free(): invalid pointer"), which would turn a passing test
    run or CLI call into exit code 134. A forked child that ends with os._exit never runs those
    destructors, so OMPL is only ever imported in such a child.

    The child is made by ``os.fork`` itself, not by ``multiprocessing.Process``: multiprocessing
    refuses to start a child from a daemonic process ("daemonic processes are not allowed to have
    children"), and a Dask worker started by ``dask worker`` is one. That check keeps
    multiprocessing's own registry of children from being orphaned when a daemon is terminated; this
    child is no member of it: it lives for this call only and is reaped here. Its result comes back
    pickled through a pipe, read whole before the child is reaped (a result larger than the pipe's
    buffer would otherwise block the child's write forever).
    """
    read_end, write_end = os.pipe()
    pid = os.fork()
    if pid == 0:  # the child: never returns into the caller's code
        os.close(read_end)
        code = 0
        try:
            try:
                payload = pickle.dumps(("ok", fn(*args, **kwargs)))
            except BaseException as err:  # sent to the parent, re-raised there
                try:
                    payload = pickle.dumps(("error", err))
                except Exception:  # an exception that does not pickle: its text travels instead
                    payload = pickle.dumps(("error", RuntimeError(traceback.format_exc())))
            with os.fdopen(write_end, "wb") as pipe:
                pipe.write(payload)
            sys.stdout.flush()
            sys.stderr.flush()
        except BaseException:  # noqa: BLE001 - nothing may escape the child but its exit code
            code = 1
        finally:
            os._exit(code)
    os.close(write_end)
    reaped = False
    try:
        with os.fdopen(read_end, "rb") as pipe:
            payload = pipe.read()
        _, status = os.waitpid(pid, 0)
        reaped = True
    finally:
        if not reaped:  # interrupted while the child plans: do not leave it running
            os.kill(pid, signal.SIGKILL)
            os.waitpid(pid, 0)
    if not payload:
        raise OMPLUnavailableError(f"the OMPL child process died (wait status {status})")
    kind, value = pickle.loads(payload)
    if kind == "error":
        raise value
    return value


def _available_here() -> tuple[str, ...]:
    try:
        _, og, _ = _import_ompl()
    except OMPLUnavailableError:
        return ()
    return tuple(name for name, cls in PLANNERS.items() if hasattr(og, cls))


@functools.lru_cache(maxsize=None)
def available_planners() -> tuple[str, ...]:
    """The names of :data:`PLANNERS` whose OMPL class the installed bindings expose."""
    return _in_child(_available_here)


@contextlib.contextmanager
def _log_level(ou, level):
    previous = ou.getLogLevel()
    ou.setLogLevel(level)
    try:
        yield
    finally:
        ou.setLogLevel(previous)


def _new_state(ob, si, space, q):
    """An OMPL state holding q: ScopedState on the 1.7 bindings, allocated state on 2.0."""
    try:
        state = ob.State(space)  # 1.7 (Boost.Python): ScopedState
    except TypeError:
        state = si.allocState()  # 2.0 (nanobind): ob.State has no constructor
    for k, v in enumerate(q):
        state[k] = float(v)
    return state


def _raw(state):
    """The ``State *`` of a 1.7 ScopedState (what SpaceInformation's methods take); 2.0 states as they are."""
    return state.get() if hasattr(state, "get") else state


def _read_state(state, n: int) -> np.ndarray:
    return np.array([state[k] for k in range(n)], dtype=float)


def _set_validity_checker(ob, ss, fn):
    try:
        ss.setStateValidityChecker(fn)  # 2.0 takes a Python callable
    except Exception:
        ss.setStateValidityChecker(ob.StateValidityCheckerFn(fn))  # 1.7 wants the std::function wrapper


def _path_waypoints(path, n: int) -> np.ndarray:
    return np.array([_read_state(path.getState(k), n) for k in range(path.getStateCount())]).reshape(-1, n)


# -- problem pieces ----------------------------------------------------------------------------------------
def _min_clearance_evaluator(problem):
    """q -> min_c rho_c(q) through a preallocated CasADi buffer (inf when the problem has no rows)."""
    import casadi as ca

    if problem.nc == 0:
        return lambda q: math.inf
    x = ca.SX.sym("x", problem.nq)
    rho = problem.clearance(x, problem.lower, problem.upper, problem.obstacle_data, problem.param_data)
    value = ca.mmin(rho)
    if hasattr(ca, "cse"):  # CasADi >= 3.6: merge the kinematic chain shared by the link spheres (~3x faster)
        value = ca.cse(value)
    fun = ca.Function("min_clearance", [x], [value])
    buf, evaluate = fun.buffer()
    arg, res = np.zeros(problem.nq), np.zeros(1)
    buf.set_arg(0, memoryview(arg))
    buf.set_res(0, memoryview(res))

    def min_clearance(q):
        arg[:] = q
        evaluate()
        return float(res[0])

    min_clearance._keep = (fun, buf, arg, res)  # the buffer points into these
    return min_clearance


class _WindowedRobot:
    """The robot with the problem's windows as its limits (for the window-respecting IK)."""

    def __init__(self, robot, lower, upper):
        self._robot, self.lower, self.upper = robot, np.asarray(lower, float), np.asarray(upper, float)

    def __getattr__(self, name):
        return getattr(self._robot, name)


def _joint_goal(problem, q_goal, is_valid, margin: float = 0.0):
    """(joint goal, source): see the module docstring. With a clearance margin the windows of the
    re-solved IK are shrunk by it (a goal on a window's edge would be an invalid state), and its
    restarts go on until a valid configuration is found."""
    if q_goal is not None:
        q = np.asarray(q_goal, dtype=float)
        if q.shape != (problem.nq,) or not np.all(np.isfinite(q)):
            raise ValueError(f"q_goal must be {problem.nq} finite numbers, got {q_goal!r}")
        return q.copy(), "given"
    q = np.asarray(problem.q_goal, dtype=float)
    if is_valid(q):
        return q.copy(), "problem"
    from ..planner.ik import solve_ik

    from ..problem.problem import JOINT_GOAL_RESTARTS

    m = max(margin, 0.0)
    lower, upper = np.asarray(problem.lower, float) + m, np.asarray(problem.upper, float) - m
    start = np.clip(problem.q0, lower, upper)
    result = solve_ik(_WindowedRobot(problem.robot, lower, upper), problem.goal, start, respect_limits=True,
                      strict=False, restarts=JOINT_GOAL_RESTARTS, accept=is_valid)
    if result.converged and is_valid(result.q):
        return result.q.copy(), "ik_in_windows"
    return q.copy(), "problem"  # invalid: OMPL cannot reach it and returns an approximate path at best


def _bounds(problem, q_goal):
    lower = np.asarray(problem.lower, float).copy()
    upper = np.asarray(problem.upper, float).copy()
    q0 = np.asarray(problem.q0, float)
    for k in range(problem.nq):  # continuous joints: q0 +- pi, widened to hold the goal
        if not np.isfinite(lower[k]):
            lower[k] = min(q0[k] - math.pi, q_goal[k] - 1e-6)
        if not np.isfinite(upper[k]):
            upper[k] = max(q0[k] + math.pi, q_goal[k] + 1e-6)
    return lower, upper


# -- time parametrisation -----------------------------------------------------------------------------------
def time_parametrize(waypoints, velocity_limit, dt: float, profile: str = "linear", acceleration_limit=5.0):
    """Piecewise-straight joint path -> (xs (K+1, nq), us (K, nq), segment durations (s)).

    See the module docstring ("Time parametrisation"). Consecutive equal waypoints are skipped.
    """
    W = np.atleast_2d(np.asarray(waypoints, dtype=float))
    nq = W.shape[1]
    v = np.broadcast_to(np.asarray(velocity_limit, dtype=float), (nq,))
    if profile not in PROFILES:
        raise ValueError(f"unknown profile {profile!r}; profiles are: {', '.join(PROFILES)}")
    if not (np.isfinite(dt) and dt > 0):
        raise ValueError(f"dt must be a positive number of seconds, got {dt}")
    if np.any(np.isnan(v)) or np.any(v <= 0):
        raise ValueError(f"velocity limits must be > 0 (inf for none), got {v.tolist()}")
    a = np.broadcast_to(np.asarray(acceleration_limit, dtype=float), (nq,))
    if profile == "trapezoid" and (np.any(np.isnan(a)) or np.any(a <= 0)):
        raise ValueError(f"acceleration limits must be > 0 (inf for none), got {a.tolist()}")
    xs, durations = [W[0].copy()], []
    for qa, qb in zip(W[:-1], W[1:]):
        dq = qb - qa
        if not np.any(dq):
            continue
        moving = dq != 0
        # limits of the path parameter s in [0, 1]: ds/dt <= V, d2s/dt2 <= A
        V = float(np.min(v[moving] / np.abs(dq[moving])))
        A = float(np.min(a[moving] / np.abs(dq[moving])))
        trapezoid = profile == "trapezoid" and np.isfinite(V) and np.isfinite(A)
        if not trapezoid:
            t_min = 1.0 / V if np.isfinite(V) else 0.0
            t_acc = peak = 0.0
        elif V * V / A < 1.0:  # trapezoid: accelerate to V, cruise, decelerate
            t_acc, peak = V / A, V
            t_min = 2 * t_acc + (1.0 - V * t_acc) / V
        else:  # triangle: V is never reached
            t_acc = math.sqrt(1.0 / A)
            peak, t_min = A * t_acc, 2 * t_acc
        n = max(1, math.ceil(t_min / dt * (1.0 - 1e-12)))  # whole steps; 1e-12 absorbs the rounding of t_min / dt
        seg = qa + _profile(n, dt, t_min, t_acc, peak, A, trapezoid)[:, None] * dq
        seg[-1] = qb  # exact waypoint
        xs.extend(seg)
        durations.append(n * dt)
    xs = np.array(xs).reshape(-1, nq)
    # mean velocity over each step; the clip only removes rounding (<= ~1e-12 relative), so the
    # dynamics xs[i+1] = xs[i] + dt us[i] still hold to ~1e-14
    us = np.clip(np.diff(xs, axis=0) / dt, -v, v)
    return xs, us, np.array(durations)


def _profile(n, dt, t_min, t_acc, peak, A, trapezoid):
    """s(t_k), k = 1..n, of a segment run in n steps (linear, or the trapezoid slowed to n dt)."""
    if not trapezoid:
        return np.arange(1, n + 1) / n
    tau = (t_min / (n * dt)) * dt * np.arange(1, n + 1)  # profile time of the samples (factor <= 1)
    s = np.where(tau < t_acc, 0.5 * A * tau**2,
                 np.where(tau <= t_min - t_acc, 0.5 * A * t_acc**2 + peak * (tau - t_acc),
                          1.0 - 0.5 * A * np.maximum(t_min - tau, 0.0) ** 2))
    s[-1] = 1.0
    return s


# -- the planner ------------------------------------------------------------------------------------------------
def plan_sampling(problem, planner: str = "rrt", time_budget: float = 5.0, seed: int = 0,
                  goal_tolerance: float = 1e-3, shortcut: bool = True, **options) -> SamplingPlan:
    """Plan ``problem`` with OMPL's RRT or EST, shortcut, and time-parametrise (see
    :func:`_plan_sampling` for the options). OMPL runs in a forked child process (:func:`_in_child`),
    also from a daemonic process such as a Dask worker."""
    return _in_child(_plan_sampling, problem, planner, time_budget, seed, goal_tolerance, shortcut, **options)


def _plan_sampling(problem, planner: str = "rrt", time_budget: float = 5.0, seed: int = 0,
                  goal_tolerance: float = 1e-3, shortcut: bool = True, *, q_goal=None, resolution: float = 0.01,
                  clearance_margin: float = 0.0, extension_range: float | None = None, profile: str = "linear",
                  acceleration_limit=5.0, verbose: bool = False) -> SamplingPlan:
    """Plan ``problem`` with OMPL's RRT or EST, shortcut, and time-parametrise (module docstring).

    Parameters
    ----------
    problem : toolkit.Problem (q0, q_goal, windows, clearances, velocity_limit, dt).
    planner : "rrt" or "est" (case-insensitive).
    time_budget : OMPL's planning time limit, s (> 0).
    seed : non-negative integer; OMPL's global seed is ``seed + 1``.
    goal_tolerance : radius of the joint-space goal ball, rad (> 0).
    shortcut : simplify the path with ``PathSimplifier.simplifyMax``.
    q_goal : joint goal overriding ``problem.q_goal``.
    resolution : motion-checking step, rad of joint-space distance (> 0).
    clearance_margin : a state is valid iff min rho(q) >= clearance_margin (m or rad; default 0).
    extension_range : the planner's range (extension length), rad (default: OMPL's, 0.2 x maximum extent).
    profile : "linear" or "trapezoid" time parametrisation; acceleration_limit for "trapezoid".
    verbose : keep OMPL's informational log (default: warnings and errors only).

    Returns a :class:`SamplingPlan`; a planning failure is reported in it (solved=False, the
    approximate path if OMPL returned one, else xs = [q0]), never raised.

    Raises ``ValueError`` for bad arguments (unknown planner, time_budget <= 0, ...) and
    :class:`OMPLUnavailableError` if OMPL or the planner's binding is missing.
    """
    key = str(planner).lower() if isinstance(planner, str) else planner
    if key not in PLANNERS:
        raise ValueError(f"unknown planner {planner!r}; known planners are: {', '.join(PLANNERS)}")
    time_budget = _positive_number(time_budget, "time_budget")
    goal_tolerance = _positive_number(goal_tolerance, "goal_tolerance")
    resolution = _positive_number(resolution, "resolution")
    if extension_range is not None:
        extension_range = _positive_number(extension_range, "extension_range")
    try:
        clearance_margin = float(clearance_margin)
    except (TypeError, ValueError):
        raise ValueError(f"clearance_margin must be a number, got {clearance_margin!r}") from None
    if not math.isfinite(clearance_margin):
        raise ValueError(f"clearance_margin must be finite, got {clearance_margin}")
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or not 0 <= int(seed) < 2**32 - 1:
        raise ValueError(f"seed must be an integer in [0, 2**32 - 2], got {seed!r}")
    if profile not in PROFILES:
        raise ValueError(f"unknown profile {profile!r}; profiles are: {', '.join(PROFILES)}")

    ob, og, ou = _import_ompl()
    version = ompl_version()
    cls = getattr(og, PLANNERS[key], None)
    if cls is None:
        raise OMPLUnavailableError(
            f"ompl {version} has no Python binding for ompl.geometric.{PLANNERS[key]} (the 2.0.x wheels lack EST: "
            f"ompl/ompl#1419); install a version that exposes it, e.g. pip install 'ompl==1.7.0'. "
            f"Available here: {', '.join(available_planners()) or 'none'}")

    nq = problem.nq
    q0 = np.asarray(problem.q0, dtype=float)
    min_clearance = _min_clearance_evaluator(problem)
    is_valid = lambda q: min_clearance(q) >= clearance_margin  # noqa: E731
    q_goal, goal_source = _joint_goal(problem, q_goal, is_valid, clearance_margin)
    lower, upper = _bounds(problem, q_goal)

    with _log_level(ou, ou.LOG_INFO if verbose else ou.LOG_WARN):
        with _log_level(ou, ou.LOG_NONE):  # "already started" is harmless: the seed generator is reset
            ou.RNG.setSeed(int(seed) + 1)
        space = ob.RealVectorStateSpace(nq)
        bounds = ob.RealVectorBounds(nq)
        for k in range(nq):
            bounds.setLow(k, float(lower[k]))
            bounds.setHigh(k, float(upper[k]))
        space.setBounds(bounds)
        for k, name in enumerate(problem.robot.joint_names):
            space.setDimensionName(k, name)
        si = ob.SpaceInformation(space)
        ss = og.SimpleSetup(si)
        buffer = np.zeros(nq)

        slices = [None]  # can the states be sliced (2.0) or only indexed (1.7)? found at the first call

        def state_valid(state):
            if slices[0] is None:
                try:
                    buffer[:] = state[0:nq]
                    slices[0] = True
                except Exception:
                    slices[0] = False
            if slices[0]:
                buffer[:] = state[0:nq]
            else:
                for k in range(nq):
                    buffer[k] = state[k]
            return min_clearance(buffer) >= clearance_margin

        _set_validity_checker(ob, ss, state_valid)
        extent = space.getMaximumExtent()
        si.setStateValidityCheckingResolution(min(1.0, resolution / extent))
        start, goal = _new_state(ob, si, space, q0), _new_state(ob, si, space, q_goal)
        ss.setStartAndGoalStates(start, goal, goal_tolerance)
        algorithm = cls(si)
        if extension_range is not None:
            algorithm.setRange(extension_range)
        ss.setPlanner(algorithm)
        ss.setup()

        t0 = time.perf_counter()
        status = ss.solve(time_budget)
        planning_time = time.perf_counter() - t0
        status_text = status.asString()
        exact = bool(ss.haveExactSolutionPath())
        have_path = bool(ss.haveSolutionPath())
        approximate = have_path and not exact
        n_states = None
        with contextlib.suppress(Exception):
            data = ob.PlannerData(si)
            ss.getPlannerData(data)
            n_states = int(data.numVertices())

        simplification_time = 0.0
        if have_path:
            path = ss.getSolutionPath()
            raw = _path_waypoints(path, nq)
            waypoints = raw
            if shortcut and path.getStateCount() > 2:
                t1 = time.perf_counter()
                og.PathSimplifier(si).simplifyMax(path)
                simplification_time = time.perf_counter() - t1
                if path.check():
                    waypoints = _path_waypoints(path, nq)
            if exact and np.any(waypoints[-1] != q_goal):
                last = _new_state(ob, si, space, waypoints[-1])
                if si.checkMotion(_raw(last), _raw(goal)):
                    waypoints = np.vstack([waypoints, q_goal])
        else:
            raw = waypoints = q0[None].copy()

    waypoints[0] = q0  # OMPL copies q0 exactly; make the start bitwise q0 regardless
    xs, us, durations = time_parametrize(waypoints, problem.velocity_limit, problem.dt, profile, acceleration_limit)
    rho_min = float(np.min(problem.clearances(xs))) if problem.nc else math.inf
    return SamplingPlan(
        planner=key, xs=xs, us=us, dt=problem.dt, waypoints=waypoints, raw_waypoints=raw, solved=exact,
        exact=exact, approximate=approximate, status=status_text, planning_time=planning_time,
        simplification_time=simplification_time, duration=us.shape[0] * problem.dt, n_states=n_states,
        path_length=float(np.sum(np.linalg.norm(np.diff(waypoints, axis=0), axis=1))), q_goal=q_goal,
        goal_source=goal_source, goal_distance=float(np.linalg.norm(xs[-1] - q_goal)), min_clearance=rho_min,
        segment_durations=durations, time_budget=time_budget, seed=int(seed), profile=profile,
        resolution=resolution, ompl_version=version,
        info={"bounds": (lower, upper), "maximum_extent": extent,
              "validity_resolution_fraction": si.getStateValidityCheckingResolution(),
              "raw_path_length": float(np.sum(np.linalg.norm(np.diff(raw, axis=0), axis=1))),
              "ompl_planner": PLANNERS[key], "ompl_seed": int(seed) + 1})


def _positive_number(value, name: str) -> float:
    try:
        x = float(value)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be a positive number, got {value!r}") from None
    if not (math.isfinite(x) and x > 0):
        raise ValueError(f"{name} must be a positive finite number, got {value!r}")
    return x
