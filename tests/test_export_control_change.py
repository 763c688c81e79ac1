"""The standalone C package of problems with a control-change term (terms.control_change) against plan().

The term's problem remembers the previous control in its state, x = (x_dyn, u_prev), u_prev+ = u,
u_prev at the start Problem.previous_control_at_start (0 kinematic and at the acceleration level,
RNEA(q0, v0, 0) at the torque level). Exported: the kinematic panda reach of test_control_change
(panda_problem(change_weight=10): x = (q, u_prev), nx = 14, N = 50), and panda_torque with its limits
over 0.5 s at dt = 10 ms at the torque and at the acceleration level (x = (q, v, u_prev), nx = 21),
each built with CMake; its example solves the bundled problem and plans in C alone (IK, Adapt path,
at the second order tk_closed_loop) toward three goals. Checks:

(a) the bundled solve and every plan equal plan(problem with that goal, "optimal-adapt", backend="c")
    to 1e-9 (trajectories, status, iterations, cost; the bundled solve also per iteration), with no
    heap call; the memory columns of xs are us shifted (xs[i + 1, nx_dyn:] = us[i]) and x0's memory is
    previous_control_at_start;
(b) x0 is the dynamics' state (TK_NX_DYNAMICS numbers): at the torque level a small C program plans
    from x0 = (q0, v0), v0 != 0, and finds the holding torque RNEA(q0, v0, 0) in xs[0] (bitwise) and
    the plan's memory columns its controls;
(c) exact data (tk_bundled_x0 is x_dyn, the reference's memory columns), no coarse grid with the term.
"""

from __future__ import annotations

import json
import shutil

import numpy as np
import pytest

from support import CHANGE_WEIGHT, panda_problem
from support import TOL, assert_same_plan, c_array_values, needs_cmake, run_api_program
from toolkit import Problem, Robot, terms
from toolkit.codegen.export import build_package, export_package, run_example
from toolkit.methods import plan
from toolkit.problem.registry import load_problem

LEVELS = ("kinematic", "torque", "acceleration")


def statement(level, **overrides):
    """The exported problem of a level, with the control-change term."""
    if level == "kinematic":
        pb = panda_problem(change_weight=10.0)
        return pb.with_params(**overrides) if overrides else pb
    pb = load_problem("panda_torque", T=0.5, dt=0.01, dynamics=level, limits=True, **overrides)
    pb.add_cost(terms.control_change(), weight=CHANGE_WEIGHT[level])
    return pb


class Exported:
    """A level's package, built, and its example's output."""

    def __init__(self, level, tmp):
        self.level = level
        self.problem = statement(level)
        self.package = export_package(self.problem, tmp / "pkg", name=f"panda_change_{level}")
        self.built = build_package(self.package.directory, tmp / "build", count_allocs=True)
        self.out = run_example(self.built.executable)
        assert self.out["_returncode"] == 0, self.out["_stderr"]

    def reference(self, **changes):
        return plan(statement(self.level, **changes), "optimal-adapt", backend="c")


_BUILT: dict = {}


def _exported(level, tmp_path_factory):
    """One package per level for the module (the fixtures below share it)."""
    if shutil.which("cmake") is None:
        pytest.skip("cmake is needed to build the exported package")
    if level not in _BUILT:
        _BUILT[level] = Exported(level, tmp_path_factory.mktemp(level))
    return _BUILT[level]


@pytest.fixture(scope="module", params=LEVELS)
def exported(request, tmp_path_factory):
    return _exported(request.param, tmp_path_factory)


@pytest.fixture(scope="module")
def torque_exported(tmp_path_factory):
    return _exported("torque", tmp_path_factory)


def assert_remembers(got: dict, pb):
    """x = (x_dyn, u_prev): u_prev+ = u, and at the start the control that held the arm."""
    xs, us, nd = np.array(got["xs"], dtype=float), np.array(got["us"], dtype=float), pb.nx_dynamics
    assert np.array_equal(xs[1:, nd:], us)
    assert np.array_equal(xs[0, nd:], pb.previous_control_at_start())


# -- (a) ----------------------------------------------------------------------------------------------

@needs_cmake
def test_bundled_solve_equals_plan(exported):
    out, pb = exported.out, exported.problem
    dynamics = "kinematic" if exported.level == "kinematic" else exported.level
    assert (out["dynamics"], out["nx"], out["nx_dynamics"], out["nu"]) == (dynamics, pb.nx, pb.nx_dynamics, 7)
    assert pb.nx == pb.nx_dynamics + 7 and out["coarse"] is None
    ref = exported.reference()
    diff = assert_same_plan(out, ref)
    assert len(out["history"]) == len(ref.history)
    for hc, hp in zip(out["history"], ref.history):
        assert hc["active_rows"] == hp["active_rows"] and hc["step"] == hp["step"]
        assert abs(hc["merit"] - hp["merit"]) <= TOL * abs(hp["merit"])
    assert_remembers(out, pb)
    if exported.level == "torque":  # the holding torque, not 0: the panda's elbow holds 22 N m at home
        assert np.abs(pb.previous_control_at_start()).max() > 20
    assert out["heap_allocations_during_solve"] == 0
    print(f"\n{exported.level}: bundled solve vs plan(): max |dx| {diff['xs']:.3g}, max |du| {diff['us']:.3g}, cost "
          f"{diff['cost']:.3g}; {out['iterations']} iterations; export {exported.package.export_time:.1f} s, "
          f"build {exported.built.build_time:.1f} s")


@needs_cmake
def test_plans_on_its_own_toward_new_goals(exported):
    out, pb = exported.out, exported.problem
    replans = out["replans"]
    assert replans is not None and len(replans) == 3
    goals = np.array([r["goal"] for r in replans])
    moved = np.linalg.norm(goals - pb.params["goal"], axis=1)
    assert np.sum(moved >= 0.05 - 1e-12) >= 2  # kinematic: three new goals; second order: the bundled one, two new
    assert out["heap_allocations_during_replans"] == 0
    for replan in replans:
        ref = exported.reference(goal=replan["goal"])
        diff = assert_same_plan(replan, ref)
        assert replan["joint_goal_reached"] and replan["joint_goal_clear"]
        assert_remembers(replan, pb)
        print(f"\n{exported.level} toward {np.round(replan['goal'], 4).tolist()}: max |dx| {diff['xs']:.3g}, "
              f"max |du| {diff['us']:.3g}, cost {diff['cost']:.3g}; {replan['iterations']} iterations, plan "
              f"{1e3 * replan['plan_time_s']:.1f} ms")


# -- (b) x0 at the torque level -------------------------------------------------------------------------

API_TEST = r"""
#include <stdio.h>
#include <string.h>
#include "planner.h"
#include "problem_data.h"

#define CHECK(c) do { if (!(c)) { fprintf(stderr, "line %d: %s\n", __LINE__, #c); return 1; } } while (0)

static const double V0[7] = {0.05, -0.1, 0.1, 0.0, 0.1, -0.05, 0.2};

int main(void)
{
    const int N = TK_BUNDLED_N, nx = tk_planner_nx(), nu = tk_planner_nu();
    CHECK(nx == 21 && TK_NX_DYNAMICS == 14 && tk_planner_nx_dynamics() == 14 && nu == 7);
    tk_planner *p = tk_bundled_create();
    CHECK(p);
    double x0[TK_NX_DYNAMICS];
    memcpy(x0, tk_bundled_x0, sizeof x0);
    memcpy(x0 + 7, V0, sizeof V0);
    const int st = tk_planner_plan(p, x0, tk_bundled_params + TK_BUNDLED_GOAL_OFFSET);
    CHECK(st >= 0);
    CHECK(memcmp(tk_planner_xs(p), x0, sizeof x0) == 0);
    printf("{\"status\": \"%s\", \"iterations\": %d, \"cost\": %.17g, \"xs\": [", tk_planner_status_name(st),
           tk_planner_iterations(p), tk_planner_cost(p));
    for (int k = 0; k < (N + 1) * nx; ++k) printf(k ? ", %.17g" : "%.17g", tk_planner_xs(p)[k]);
    printf("], \"us\": [");
    for (int k = 0; k < N * nu; ++k) printf(k ? ", %.17g" : "%.17g", tk_planner_us(p)[k]);
    printf("]}\n");
    tk_planner_destroy(p);
    return 0;
}
"""


@needs_cmake
def test_x0_is_the_dynamics_state_and_the_package_fills_in_the_holding_torque(torque_exported, tmp_path):
    """At the torque level x0's memory is RNEA(q0, v0, 0), here from v0 != 0 (at the other levels it is
    0, checked by assert_remembers in (a))."""
    exported = torque_exported
    got = run_api_program(API_TEST, exported.package.directory, exported.built, tmp_path)
    pb, v0 = exported.problem, np.array([0.05, -0.1, 0.1, 0.0, 0.1, -0.05, 0.2])
    xs, us = np.reshape(got["xs"], (pb.N + 1, pb.nx)), np.reshape(got["us"], (pb.N, pb.nu))
    # Problem.previous_control_at_start of the start (q0, v0): gravity and Coriolis (panda_torque's
    # make_problem has no v0 to state that problem and plan it)
    hold = np.array(pb.robot.rnea()(pb.q0, v0, np.zeros(7))).ravel()
    assert np.array_equal(xs[0], np.r_[pb.q0, v0, hold]) and np.array_equal(xs[1:, 14:], us)
    assert np.abs(hold - pb.previous_control_at_start()).max() > 1e-3  # not the holding torque at rest
    assert got["status"] == "converged" and np.all(np.abs(us) <= pb.control_limit + 1e-6)
    print(f"\nfrom x0 = (q0, v0), v0 != 0: {got['iterations']} iterations; RNEA(q0, v0, 0) - RNEA(q0, 0, 0) up to "
          f"{np.abs(hold - pb.previous_control_at_start()).max():.3g} N m")


# -- (c) data, structure ----------------------------------------------------------------------------------

@needs_cmake
def test_bundled_data_are_exact(exported):
    pb, text = exported.package.problem, (exported.package.directory / "src" / "problem_data.c").read_text()
    nd = pb.nx_dynamics
    for name, value in [("tk_bundled_x0", pb.x0[:nd]), ("tk_bundled_x_ref", pb.x_ref), ("tk_bundled_u_ref", pb.u_ref)]:
        assert np.array_equal(c_array_values(text, name), np.ravel(value)), name
    assert np.array_equal(pb.x_ref[1:, nd:], pb.u_ref)  # the reference remembers its controls
    assert f"#define TK_NX_DYNAMICS {nd}" in (exported.package.directory / "src" / "planner.h").read_text()
    assert "#define TK_KINEMATIC 0" in (exported.package.directory / "src" / "problem" / "problem_config.h").read_text()
    assert json.loads((exported.package.directory / "manifest.json").read_text())["coarse_start"] is None


def test_no_coarse_grid_with_the_term(tmp_path):
    """At dt = 2 ms the kinematic package would hold a coarse grid (factor 5); plan() has none with a
    remembered control (x+ is not x + dt u), nor has the package."""
    robot = Robot.load("panda")
    pb = Problem(robot, T=0.2, dt=0.002)
    pb.add_cost(terms.ee_position(np.array(robot.fk()(robot.home)[0]).ravel() + 0.05), weight=1e3, stage="terminal")
    pb.add_cost(terms.control_change(), weight=1.0)
    pkg = export_package(pb, tmp_path / "pkg", reference_backend="python")
    assert json.loads((pkg.directory / "manifest.json").read_text())["coarse_start"] is None
    assert not (pkg.directory / "src" / "coarse").exists()
    assert "#define TK_PLANNER_COARSE_FACTOR 1" in (pkg.directory / "src" / "planner_config.h").read_text()
