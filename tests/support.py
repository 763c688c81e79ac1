"""What several test files share: oracles' comparisons, the C-package helpers, shared problems.

Kept out of the test modules so that no test file imports another (pytest would collect it twice
under some import modes, and a test module's fixtures and constants would leak into the other).
"""

from __future__ import annotations

import json
import os
import re
import shutil
import subprocess

import numpy as np
import pytest

from toolkit import Problem, Robot, terms
from toolkit.planner.adapt import adapt_path
from toolkit.planner.ilqr import ILQROptions, ProjectedILQR
from toolkit.planner.methods import initial_path
from toolkit.problem.registry import load_problem


# -- the C backend against the NumPy reference ----------------------------------------------------

# (problem, load_problem overrides) of the iteration-by-iteration comparisons. fetch_joint_limited
# with q_goal="unrestricted" (load_case): its own joint goal is solved inside the +-0.1 rad window
# (pan -0.096), where the optimum never reaches the window (no active row in pin mode); the joint goal
# of the arm without windows (pan -0.76) pulls it against the window, 461 stages on it
CASES = {
    "fetch_reach": dict(dt=0.01),
    "fetch_joint_limited": dict(dt=0.01, q_goal="unrestricted"),
    "panda_obstacle": dict(dt=0.02, T=3.0),  # T = 5 s: see test_panda_obstacle_full_horizon (slow)
}

_problems, _numpy_results = {}, {}


def load_case(name, **overrides):
    """load_problem, where q_goal="unrestricted" is the joint goal of the problem without its windows."""
    if overrides.get("q_goal") == "unrestricted":
        rest = {k: v for k, v in overrides.items() if k != "q_goal"}
        overrides = dict(rest, q_goal=load_problem(name, **dict(rest, joint_limits={})).q_goal)
    return load_problem(name, **overrides)


def solved_problem(name, **overrides):
    """The problem tracking its Optimal-Adapt initial path, and that path (as plan() builds them)."""
    key = (name, tuple(sorted(overrides.items())))
    if key not in _problems:
        problem = load_case(name, **overrides)
        xs_ref, us_ref = initial_path(problem, "optimal-adapt")
        _problems[key] = (problem.with_reference(xs_ref, us_ref), xs_ref, us_ref)
    return _problems[key]


def numpy_result(name, options=(), **overrides):
    key = (name, tuple(sorted(overrides.items())), tuple(sorted(options)))
    if key not in _numpy_results:
        problem, xs, us = solved_problem(name, **overrides)
        _numpy_results[key] = ProjectedILQR(problem, ILQROptions(**dict(options))).solve(xs, us)
    return _numpy_results[key]


def rel(a, b):
    return abs(a - b) / max(abs(b), 1e-300)


def assert_same_run(c, p, rtol=1e-9, atol_violation=1e-12):
    """C result c against NumPy result p, iteration by iteration (rows' violations to atol_violation +
    rtol of their size: they are the difference of nearly equal row values)."""
    assert c.backend == "c" and p.backend == "python"
    assert c.status == p.status
    assert c.iterations == p.iterations == len(c.history) == len(p.history)
    for hc, hp in zip(c.history, p.history):
        it = hp["iteration"]
        assert hc.keys() == hp.keys()
        assert hc["iteration"] == it
        assert hc["active_rows"] == hp["active_rows"], f"iteration {it}"
        assert hc["inner_solves"] == hp["inner_solves"], f"iteration {it}"
        assert hc["step"] == hp["step"], f"iteration {it}"  # alpha is a power of 2: exact
        assert rel(hc["regularization"], hp["regularization"]) <= 1e-15, f"iteration {it}"
        for key in ("cost", "merit"):
            assert rel(hc[key], hp[key]) <= rtol, f"iteration {it}: {key} {hc[key]!r} vs {hp[key]!r}"
        assert rel(hc["penalty"], hp["penalty"]) <= rtol, f"iteration {it}: penalty {hc['penalty']!r} vs {hp['penalty']!r}"
        # the model decrease m(0) - m(d): to rtol of the merit model's size (at a stationary point it is
        # round-off, a few 1e-14), plus the round-off of the exact penalty, w times rows that sit at
        # their boundary up to ~1e-16
        for key in ("predicted", "slope"):
            assert np.isnan(hc[key]) == np.isnan(hp[key]), f"iteration {it}: {key}"
        if not np.isnan(hp["predicted"]):
            bound = rtol * max(abs(hp["predicted"]), 1 + abs(hp["merit"])) + 1e-15 * hp["penalty"]
            assert abs(hc["predicted"] - hp["predicted"]) <= bound, \
                f"iteration {it}: predicted {hc['predicted']!r} vs {hp['predicted']!r}"
        # the slope only by its sign: its penalty part sums -w drho d over the rows with rho < 0, so a
        # row pinned at its boundary that reads -1e-16 in one backend and +1e-16 in the other changes it
        # by w |drho d| (seen: 1.7e6 of 2e6 on panda_obstacle); the decisions it drives are the steps
        if not np.isnan(hp["slope"]):
            assert (hc["slope"] < 0) == (hp["slope"] < 0), f"iteration {it}: slope {hc['slope']!r} vs {hp['slope']!r}"
        assert abs(hc["violation"] - hp["violation"]) <= atol_violation + rtol * abs(hp["violation"]), f"iteration {it}"
    assert np.max(np.abs(c.xs - p.xs)) <= rtol * max(1.0, np.max(np.abs(p.xs)))
    assert np.max(np.abs(c.us - p.us)) <= rtol * max(1.0, np.max(np.abs(p.us)))
    assert c.gains.shape == p.gains.shape
    assert np.max(np.abs(c.gains - p.gains)) <= rtol * max(1.0, np.max(np.abs(p.gains)))
    assert rel(c.cost, p.cost) <= rtol
    assert abs(c.max_violation - p.max_violation) <= atol_violation + rtol * p.max_violation
    assert abs(c.ee_error - p.ee_error) <= 1e-9


# -- exported packages ----------------------------------------------------------------------------

TOL = 1e-9

needs_cmake = pytest.mark.skipif(shutil.which("cmake") is None or shutil.which(os.environ.get("CC", "cc")) is None,
                                 reason="cmake and a C compiler are needed to build the exported package")


def differences(got: dict, ref) -> dict:
    """max |dx|, max |du| and the relative cost difference of a JSON plan against a Result."""
    xs, us = np.array(got["xs"], dtype=float), np.array(got["us"], dtype=float)
    assert xs.shape == ref.xs.shape and us.shape == ref.us.shape
    return {"xs": float(np.max(np.abs(xs - ref.xs))), "us": float(np.max(np.abs(us - ref.us))),
            "cost": abs(got["cost"] - ref.cost) / abs(ref.cost)}


def assert_same_plan(got: dict, ref, tol=TOL) -> dict:
    assert got["status"] == ref.status == "converged" and got["iterations"] == ref.iterations
    diff = differences(got, ref)
    assert max(diff.values()) <= tol, diff
    return diff


def run_api_program(source: str, pkg, built, tmp_path) -> dict:
    """Compile a C program against a built package's libraries, run it, and read its JSON output."""
    src, exe = tmp_path / "api_test.c", tmp_path / "api_test"
    src.write_text(source)
    cc = os.environ.get("CC", "cc")
    cmd = [cc, "-std=c99", "-O3", "-ffp-contract=off", "-Wall", "-Wextra", "-Werror", "-I", str(pkg / "src"),
           "-I", str(pkg / "src" / "problem"), str(src), str(built.build_dir / "libtk_problem_data.a"),
           str(built.build_dir / "libtk_planner.a"), "-lm", "-o", str(exe)]
    comp = subprocess.run(cmd, capture_output=True, text=True)
    assert comp.returncode == 0, comp.stderr
    run = subprocess.run([str(exe)], capture_output=True, text=True, timeout=300)
    assert run.returncode == 0, run.stderr
    return json.loads(run.stdout)


def c_array_values(text: str, name: str) -> np.ndarray:
    body = re.search(rf"\b{name}\[[^\]]*\] = \{{(?:\s*/\*.*?\*/)?(.*?)\}};", text, re.S).group(1)
    tokens = [t.strip() for t in body.replace("\n", " ").split(",") if t.strip()]
    special = {"INFINITY": np.inf, "-INFINITY": -np.inf, "NAN": np.nan}
    return np.array([special[t] if t in special else float.fromhex(t) for t in tokens])


# -- shared problems and paths --------------------------------------------------------------------

def panda_problem(change_weight=None, z_min=None):
    """A reach with the base joint held to +-0.1 rad (its window rows active on an arc)."""
    robot = Robot.load("panda")
    goal = np.array(robot.fk()(robot.home)[0]).ravel() + [0.1, 0.2, -0.1]
    pb = Problem(robot, T=1.0, dt=0.02, q0=robot.home, joint_limits={"panda_joint1": (-0.1, 0.1)})
    pb.add_cost(terms.ee_position(goal), weight=1e3, stage="terminal")
    pb.add_cost(terms.control(), weight=1e-2)
    if change_weight is not None:
        pb.add_cost(terms.control_change(), weight=change_weight)
    if z_min is not None:  # a constraint of x: it still receives the joint positions alone
        pb.add_constraint(lambda x: robot.fk()(x)[0][2], lower=z_min, name="ee_above")
    return pb


CHANGE_WEIGHT = {"torque": 1.0, "acceleration": 1e-3}


def open_loop_path(pb):
    """The initial path of before: the kinematic Adapt path's torques by RNEA (2.1x the pan's effort)."""
    nq, dt, n = pb.nq, pb.dt, pb.N
    path = adapt_path(pb.robot, pb.q0, pb.q_goal, T=n * dt, dt=dt)
    v = np.vstack([np.zeros(nq), path.us])
    tau = np.array(pb.robot.rnea().map(n)(path.xs[:-1].T, v[:-1].T, (np.diff(v, axis=0) / dt).T)).T
    return np.hstack([path.xs, v]), tau
