"""The standalone C package of second-order problems (torque and acceleration level) against plan().

Exports panda_torque (Crocoddyl's arm manipulation, torque level, N = 100, no limits) and
fetch_torque_limited (the paper's constrained case at the torque level: shoulder pan +-0.1 rad, the
URDF's efforts as control rows, the velocity limits as state rows, N = 250), builds each with CMake
and runs its example, which solves the bundled problem and then plans in C alone (the IK of the
joint goal, the Adapt path, its closed-loop rollout through the dynamics by tk_closed_loop, the
solve) toward the bundled goal and two goals 5 cm away. Checks:

(a) every trajectory (x = (q, v), u = tau), status, iteration count and cost equals
    plan(problem with that goal, "optimal-adapt", backend="c") to 1e-9 (the bundled solve: also the
    per-iteration history); no heap call during the solves and the plans; the pan window and the
    efforts hold along fetch_torque_limited's plans;
(b) the planner.h API at the second order (a small C program): nx, nu, the dynamics' name, the
    velocity limits fixed at export (TK_PLANNER_ENOTSUP), the control limit as runtime data, and a
    plan from x0 = (q0, v0) with v0 != 0 against plan() of the problem with that v0;
(c) valgrind on panda_torque's example: no error, no leak (skipped without valgrind);
(d) the acceleration level with Optimal-LQR (panda_torque, dynamics="acceleration": the double
    integrator's LQR rolled out in C);
(e) exact data (hex literals of x0, the control limit, the reference), no coarse grid at the second
    order, and a problem with its own dynamics Function refused.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess

import numpy as np
import pytest

from toolkit.codegen.export import build_package, export_package, run_example
from toolkit.methods import plan
from toolkit.problem.registry import load_problem
from support import TOL, assert_same_plan, c_array_values, needs_cmake, run_api_program

class Exported:
    """A problem's package, built, and its example's output."""

    def __init__(self, name, tmp, method="optimal-adapt", **overrides):
        self.name, self.method, self.overrides = name, method, overrides
        self.problem = load_problem(name, **overrides)
        self.package = export_package(self.problem, tmp / "pkg", method=method, name=name)
        self.built = build_package(self.package.directory, tmp / "build", count_allocs=True)
        self.out = run_example(self.built.executable)
        assert self.out["_returncode"] == 0, self.out["_stderr"]

    def reference(self, **changes):
        return plan(load_problem(self.name, **self.overrides, **changes), self.method, backend="c")


@pytest.fixture(scope="module", params=["panda_torque", "fetch_torque_limited"])
def torque(request, tmp_path_factory):
    if shutil.which("cmake") is None:
        pytest.skip("cmake is needed to build the exported package")
    return Exported(request.param, tmp_path_factory.mktemp(request.param))


# -- (a) ----------------------------------------------------------------------------------------------

@needs_cmake
def test_bundled_solve_equals_plan(torque):
    out, pb = torque.out, torque.problem
    assert (out["dynamics"], out["nq"], out["nx"], out["nu"], out["N"]) == ("torque", 7, 14, 7, pb.N)
    assert out["coarse_factor"] == 1 and out["coarse"] is None  # plan() has no coarse start at the second order
    ref = torque.reference()
    diff = assert_same_plan(out, ref)
    assert len(out["history"]) == len(ref.history)
    for hc, hp in zip(out["history"], ref.history):
        assert hc["active_rows"] == hp["active_rows"] and hc["step"] == hp["step"]
        assert abs(hc["merit"] - hp["merit"]) <= TOL * abs(hp["merit"])
    assert out["heap_allocations_during_solve"] == 0
    print(f"\n{torque.name}: bundled solve vs plan(): max |dx| {diff['xs']:.3g}, max |du| {diff['us']:.3g}, cost "
          f"{diff['cost']:.3g}; {out['iterations']} iterations, {1e3 * out['solve_time_s']:.1f} ms; export "
          f"{torque.package.export_time:.1f} s, configure {torque.built.configure_time:.1f} s, build "
          f"{torque.built.build_time:.1f} s")


@needs_cmake
def test_plans_on_its_own_toward_the_bundled_goal_and_two_new_ones(torque):
    out, pb = torque.out, torque.problem
    replans = out["replans"]
    assert replans is not None and len(replans) == 3
    goals = np.array([r["goal"] for r in replans])
    assert np.array_equal(goals[0], pb.params["goal"])  # the bundled goal, planned from scratch in C
    assert np.all(np.linalg.norm(goals[1:] - pb.params["goal"], axis=1) >= 0.05 - 1e-12)
    assert out["heap_allocations_during_replans"] == 0
    effort = pb.robot.effort_limit
    for replan in replans:
        ref = torque.reference(goal=replan["goal"])
        diff = assert_same_plan(replan, ref)
        assert replan["joint_goal_reached"] and replan["joint_goal_clear"]
        print(f"\n{torque.name} toward {np.round(replan['goal'], 4).tolist()}: max |dx| {diff['xs']:.3g}, "
              f"max |du| {diff['us']:.3g}, cost {diff['cost']:.3g}; {replan['iterations']} iterations, plan "
              f"(IK, initial path, solve) {1e3 * replan['plan_time_s']:.1f} ms")
        if torque.name == "fetch_torque_limited":  # the pan window and the efforts along the plan
            xs, us = np.array(replan["xs"]), np.array(replan["us"])
            assert np.all(np.abs(xs[1:, 0]) <= 0.1 + 1e-6)
            assert np.all(np.abs(us) <= effort + 1e-6)
            assert np.all(np.abs(xs[1:, 7:]) <= pb.velocity_limit + 1e-4)


# -- (b) the API at the second order ------------------------------------------------------------------

API_TEST = r"""
#include <math.h>
#include <stdio.h>
#include <string.h>
#include "planner.h"
#include "problem_data.h"

#define CHECK(c) do { if (!(c)) { fprintf(stderr, "line %d: %s\n", __LINE__, #c); return 1; } } while (0)

static const double V0[7] = {0.05, -0.1, 0.1, 0.0, 0.1, -0.05, 0.2};

int main(void)
{
    const int N = TK_BUNDLED_N, nx = tk_planner_nx(), nu = tk_planner_nu();
    CHECK(tk_planner_nq() == 7 && nx == 14 && nu == 7 && strcmp(tk_planner_dynamics(), "torque") == 0);
    tk_planner *p = tk_bundled_create();
    CHECK(p);
    double v[7] = {1, 1, 1, 1, 1, 1, 1}, x0[14];
    CHECK(tk_planner_set_velocity_limit(p, v) == TK_PLANNER_ENOTSUP); /* compiled into the state rows */
    v[3] = 0.0;
    CHECK(tk_planner_set_control_limit(p, v) == TK_PLANNER_EINVAL);
    v[3] = NAN;
    CHECK(tk_planner_set_control_limit(p, v) == TK_PLANNER_EINVAL);
    CHECK(tk_planner_set_control_limit(p, tk_bundled_control_limit) == TK_PLANNER_OK);
    memcpy(x0, tk_bundled_x0, sizeof x0);
    x0[9] = NAN; /* a velocity */
    CHECK(tk_planner_set_x0(p, x0) == TK_PLANNER_EINVAL);
    x0[9] = 0.0;
    x0[0] = 10.0; /* a position outside the model's limits */
    CHECK(tk_planner_set_x0(p, x0) == TK_PLANNER_EINVAL);
    CHECK(tk_planner_solve(p) == TK_CONVERGED);
    const int it = tk_planner_iterations(p);
    /* from a moving start x0 = (q0, v0) toward the bundled goal */
    memcpy(x0, tk_bundled_x0, sizeof x0);
    memcpy(x0 + 7, V0, sizeof V0);
    const double *goal = tk_bundled_params + TK_BUNDLED_GOAL_OFFSET;
    const int st = tk_planner_plan(p, x0, goal);
    CHECK(st >= 0);
    CHECK(memcmp(tk_planner_xs(p), x0, sizeof x0) == 0);
    printf("{\"status\": \"%s\", \"iterations\": %d, \"cost\": %.17g, \"bundled_iterations\": %d, \"xs\": [",
           tk_planner_status_name(st), tk_planner_iterations(p), tk_planner_cost(p), it);
    for (int k = 0; k < (N + 1) * nx; ++k) printf(k ? ", %.17g" : "%.17g", tk_planner_xs(p)[k]);
    printf("], \"us\": [");
    for (int k = 0; k < N * nu; ++k) printf(k ? ", %.17g" : "%.17g", tk_planner_us(p)[k]);
    printf("]}\n");
    tk_planner_destroy(p);
    return 0;
}
"""


@needs_cmake
def test_planner_api_at_the_torque_level(torque, tmp_path):
    if torque.name != "fetch_torque_limited":
        pytest.skip("the API program is written for fetch_torque_limited's package")
    got = run_api_program(API_TEST, torque.package.directory, torque.built, tmp_path)
    assert got["bundled_iterations"] == torque.out["iterations"]
    v0 = [0.05, -0.1, 0.1, 0.0, 0.1, -0.05, 0.2]
    ref = torque.reference(v0=v0)
    got["xs"] = np.reshape(got["xs"], ref.xs.shape).tolist()
    got["us"] = np.reshape(got["us"], ref.us.shape).tolist()
    diff = assert_same_plan(got, ref)
    assert np.array_equal(ref.xs[0, 7:], v0)
    print(f"\nfrom x0 = (q0, v0), v0 != 0: max |dx| {diff['xs']:.3g}, max |du| {diff['us']:.3g}; "
          f"{got['iterations']} iterations")


# -- (c) valgrind -------------------------------------------------------------------------------------

@needs_cmake
def test_valgrind_no_error_no_leak(torque):
    if torque.name != "panda_torque":
        pytest.skip("valgrind runs panda_torque's example (fetch_torque_limited's plans take seconds natively)")
    if shutil.which("valgrind") is None:
        if os.environ.get("TOOLKIT_REQUIRE_VALGRIND"):
            pytest.fail("valgrind is not installed but $TOOLKIT_REQUIRE_VALGRIND is set")
        pytest.skip("valgrind is not installed (set $TOOLKIT_REQUIRE_VALGRIND to make this a failure)")
    cmd = ["valgrind", "--error-exitcode=1", "--leak-check=full", "--show-leak-kinds=all",
           "--errors-for-leak-kinds=all", str(torque.built.executable)]
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr
    assert "ERROR SUMMARY: 0 errors" in proc.stderr, proc.stderr
    assert "All heap blocks were freed -- no leaks are possible" in proc.stderr, proc.stderr
    out = json.loads(proc.stdout)
    for got, ref in zip([out] + out["replans"], [torque.out] + torque.out["replans"]):
        assert got["xs"] == ref["xs"] and got["us"] == ref["us"]  # the same numbers under valgrind


# -- (d) the acceleration level, Optimal-LQR ------------------------------------------------------------

@needs_cmake
def test_acceleration_level_lqr_package_plans_on_its_own(tmp_path):
    """panda_torque at the acceleration level (u = q''), exported with optimal-lqr: the double
    integrator's LQR toward (q_goal, 0) rolled out in C; the bundled solve and the three plans equal
    plan(..., "optimal-lqr") to 1e-9."""
    exported = Exported("panda_torque", tmp_path, method="optimal-lqr", dynamics="acceleration")
    out = exported.out
    assert (out["dynamics"], out["method"], out["nx"], out["nu"]) == ("acceleration", "optimal-lqr", 14, 7)
    diffs = [assert_same_plan(out, exported.reference())]
    assert out["replans"] is not None and len(out["replans"]) == 3
    assert out["heap_allocations_during_solve"] == 0 and out["heap_allocations_during_replans"] == 0
    for replan in out["replans"]:
        diffs.append(assert_same_plan(replan, exported.reference(goal=replan["goal"])))
    print(f"\npanda_torque, acceleration level, optimal-lqr: max |dx| {max(d['xs'] for d in diffs):.3g}, max |du| "
          f"{max(d['us'] for d in diffs):.3g} (bundled solve and three plans); build {exported.built.build_time:.1f} s")


# -- (e) data, structure, refusals -----------------------------------------------------------------------

@needs_cmake
def test_bundled_data_are_exact(torque):
    pb, text = torque.package.problem, (torque.package.directory / "src" / "problem_data.c").read_text()
    for name, value in [("tk_bundled_x0", pb.x0), ("tk_bundled_control_limit", pb.control_limit),
                        ("tk_bundled_x_ref", pb.x_ref), ("tk_bundled_u_ref", pb.u_ref),
                        ("tk_bundled_us_init", torque.package.reference[1]), ("tk_bundled_params", pb.param_data)]:
        assert np.array_equal(c_array_values(text, name), np.ravel(value)), name
    assert "tk_planner_set_control_limit(p, tk_bundled_control_limit)" in text
    config = (torque.package.directory / "src" / "planner_config.h").read_text()
    assert '#define TK_PLANNER_DYNAMICS_NAME "torque"' in config and "#define TK_PLANNER_SECOND_ORDER 1" in config
    assert "#define TK_KINEMATIC 0" in (torque.package.directory / "src" / "problem" / "problem_config.h").read_text()
    manifest = json.loads((torque.package.directory / "manifest.json").read_text())
    assert manifest["reference_backend"] == "c" and manifest["coarse_start"] is None


def test_no_coarse_grid_at_the_second_order(tmp_path):
    """At dt = 2 ms a kinematic package would hold a coarse grid (factor 5); plan() has none at the
    second order, nor has the package."""
    pb = load_problem("panda_torque", dt=0.002, T=0.2)
    pkg = export_package(pb, tmp_path / "pkg", reference_backend="python")
    assert json.loads((pkg.directory / "manifest.json").read_text())["coarse_start"] is None
    assert not (pkg.directory / "src" / "coarse").exists()
    assert "#define TK_PLANNER_COARSE_FACTOR 1" in (pkg.directory / "src" / "planner_config.h").read_text()


def test_own_dynamics_function_is_refused(tmp_path):
    import casadi as ca

    from toolkit import Problem, Robot, terms

    robot = Robot.load("panda")
    x, u = ca.SX.sym("x", 7), ca.SX.sym("u", 7)
    f = ca.Function("f", [x, u], [x + 0.02 * u + 1e-3 * ca.sin(x)])  # not x + dt u
    pb = Problem(robot, T=0.2, dt=0.02, dynamics=f, q_goal=robot.home)
    pb.add_cost(terms.control(), weight=1.0)
    with pytest.raises(NotImplementedError, match="own dynamics Function"):
        export_package(pb, tmp_path / "pkg")
