"""The standalone C package (toolkit.codegen.export) against the Python C backend.

Exports fetch_joint_limited at dt = 5 ms (N = 1000; the package holds the coarse start's 10 ms grid
too), builds it with CMake in a temporary folder, runs the example, and checks:

(a) trajectory, status, iterations and per-iteration history, of the coarse solve and of the solve
    on the package's grid, equal those of plan(problem, "optimal-adapt", backend="c") (to 1e-9; they
    are bitwise equal on x86-64); without the coarse start (coarse_start = 0), those of
    plan(..., coarse_dt=None);
(b) no heap call during the solves (malloc/calloc/realloc/free wrapped with -Wl,--wrap), and
    repeated solves with one planner give bitwise the same trajectory;
(c) an -fsanitize=address,undefined build runs clean (no error, no leak) and agrees;
(d) under valgrind: no error, no leak, and the same number of heap blocks for 1 and 3 solves (so
    the solve allocates nothing, not even inside the C library). Skipped without valgrind, unless
    $TOOLKIT_REQUIRE_VALGRIND is set (then it fails);
(e) the planner.h API: error codes, options, re-solves (a small C program linked to the package);
(f) the data are exact (hex literals), the export is deterministic, and `toolkit export` writes the
    same package;
(g) on fetch_table's package (a plane and a box): re-plans in C alone, and the setters reject bad
    data (shapes, weights, numbers near 1e300) with the field named, changing nothing.
"""

from __future__ import annotations

import json
import os
import re
import shutil
import subprocess
import warnings

import numpy as np
import pytest

from support import run_api_program
from toolkit import Box, Problem, Robot, terms
from toolkit.codegen.export import build_package, c_double, export_package, run_example
from toolkit.methods import plan
from toolkit.problem.registry import load_problem

PROBLEM, OVERRIDES = "fetch_joint_limited", dict(dt=0.005)
TOL = 1e-9

needs_cmake = pytest.mark.skipif(shutil.which("cmake") is None or shutil.which(os.environ.get("CC", "cc")) is None,
                                 reason="cmake and a C compiler are needed to build the exported package")


@pytest.fixture(scope="module")
def problem():
    return load_problem(PROBLEM, **OVERRIDES)


@pytest.fixture(scope="module")
def python_result(problem):
    return plan(problem, "optimal-adapt", backend="c")


@pytest.fixture(scope="module")
def package(problem, tmp_path_factory):
    return export_package(problem, tmp_path_factory.mktemp("export") / "pkg", name=PROBLEM)


@pytest.fixture(scope="module")
def built(package, tmp_path_factory):
    if shutil.which("cmake") is None:
        pytest.skip("cmake is needed to build the exported package")
    return build_package(package.directory, tmp_path_factory.mktemp("build"), count_allocs=True)


def assert_agrees(out: dict, ref, tol=TOL) -> dict:
    """The example's JSON against a Result of the Python C backend; returns the measured differences."""
    assert out["status"] == ref.status
    assert out["iterations"] == ref.iterations == len(out["history"])
    xs, us = np.array(out["xs"], dtype=float), np.array(out["us"], dtype=float)
    assert xs.shape == ref.xs.shape and us.shape == ref.us.shape
    diff = {"xs": float(np.max(np.abs(xs - ref.xs))), "us": float(np.max(np.abs(us - ref.us))),
            "cost": abs(out["cost"] - ref.cost) / abs(ref.cost)}
    assert diff["xs"] <= tol and diff["us"] <= tol and diff["cost"] <= tol, diff
    _same_history(out["history"], ref.history, tol)
    if "coarse_factor" in ref.info:  # the coarse start: its solve too
        coarse = out["coarse"]
        assert coarse is not None and out["coarse_factor"] == ref.info["coarse_factor"]
        assert (coarse["N"], coarse["status"]) == (ref.info["coarse_N"], ref.info["coarse_status"])
        assert coarse["iterations"] == ref.info["coarse_iterations"]
        assert abs(coarse["cost"] - ref.info["coarse_cost"]) <= tol * abs(ref.info["coarse_cost"])
        _same_history(coarse["history"], ref.info["coarse_history"], tol)
    else:
        assert out.get("coarse") is None
    return diff


def _same_history(hs_c, hs_p, tol):
    assert len(hs_c) == len(hs_p)
    for hc, hp in zip(hs_c, hs_p):
        assert hc["active_rows"] == hp["active_rows"] and hc["inner_solves"] == hp["inner_solves"]
        assert hc["step"] == hp["step"]
        for key in ("cost", "merit"):
            assert abs(hc[key] - hp[key]) <= tol * abs(hp[key]), (hc["iteration"], key)


# -- (a), (b) ---------------------------------------------------------------------------------------

@needs_cmake
def test_example_reproduces_python_c_backend(built, python_result):
    out = run_example(built.executable)
    assert out["_returncode"] == 0, out["_stderr"]
    assert out["problem"] == PROBLEM and out["N"] == 1000 and out["dt"] == 0.005
    assert out["coarse_factor"] == 2 and out["coarse"]["N"] == 500 and out["coarse"]["dt"] == 0.01
    diff = assert_agrees(out, python_result)
    print(f"\nexported vs Python C backend: max |dxs| = {diff['xs']:.3g}, max |dus| = {diff['us']:.3g}, "
          f"cost rel. {diff['cost']:.3g}; status {out['status']}, {out['iterations']} iterations; "
          f"configure {built.configure_time:.2f} s, build {built.build_time:.2f} s, "
          f"solve {1000 * out['solve_time_s']:.2f} ms")
    assert python_result.status == "converged"


@needs_cmake
def test_solve_allocates_nothing_and_repeats(built):
    out = run_example(built.executable, repeats=3)
    assert out["_returncode"] == 0, out["_stderr"]
    assert out["heap_allocations_during_solve"] == 0
    assert out["heap_calls_before_solve"] >= 4  # the counter sees the set-up's calloc/malloc calls
    assert out["repeats"] == 3 and out["repeat_identical"] is True


# -- (c), (d) ---------------------------------------------------------------------------------------

SANITIZER_MARKERS = ("AddressSanitizer", "LeakSanitizer", "UndefinedBehaviorSanitizer", "runtime error")


@needs_cmake
def test_sanitizer_build_is_clean(package, python_result, tmp_path):
    asan = build_package(package.directory, tmp_path / "build-asan", sanitize=True, count_allocs=True)
    env = dict(os.environ, ASAN_OPTIONS="detect_leaks=1:halt_on_error=1:abort_on_error=0",
               UBSAN_OPTIONS="print_stacktrace=1:halt_on_error=1")
    out = run_example(asan.executable, repeats=2, env=env)
    assert out["_returncode"] == 0, out["_stderr"]
    assert not any(m in out["_stderr"] for m in SANITIZER_MARKERS), out["_stderr"]
    assert out["heap_allocations_during_solve"] == 0 and out["repeat_identical"] is True
    diff = assert_agrees(out, python_result)
    print(f"\nASan/UBSan build: clean; build {asan.build_time:.2f} s; max |dxs| = {diff['xs']:.3g}")


def _valgrind(executable, repeats):
    cmd = ["valgrind", "--error-exitcode=1", "--leak-check=full", "--show-leak-kinds=all",
           "--errors-for-leak-kinds=all", str(executable), str(repeats)]
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
    allocs = re.search(r"total heap usage: ([\d,]+) allocs, ([\d,]+) frees", proc.stderr)
    assert allocs, proc.stderr
    return proc, int(allocs.group(1).replace(",", "")), int(allocs.group(2).replace(",", ""))


@needs_cmake
def test_valgrind_no_error_no_leak(built, python_result):
    if shutil.which("valgrind") is None:
        if os.environ.get("TOOLKIT_REQUIRE_VALGRIND"):
            pytest.fail("valgrind is not installed but $TOOLKIT_REQUIRE_VALGRIND is set")
        pytest.skip("valgrind is not installed (set $TOOLKIT_REQUIRE_VALGRIND to make this a failure)")
    one, allocs1, frees1 = _valgrind(built.executable, 1)
    assert one.returncode == 0, one.stderr
    assert "ERROR SUMMARY: 0 errors" in one.stderr, one.stderr
    assert "All heap blocks were freed -- no leaks are possible" in one.stderr, one.stderr
    assert allocs1 == frees1
    assert_agrees(json.loads(one.stdout), python_result)
    three, allocs3, _ = _valgrind(built.executable, 3)
    assert three.returncode == 0, three.stderr
    assert allocs3 == allocs1  # the two extra solves allocated nothing, C library included


# -- (e) the API ------------------------------------------------------------------------------------

API_TEST = r"""
#include <math.h>
#include <stdio.h>
#include <string.h>
#include "planner.h"
#include "problem_data.h"

#define CHECK(c) do { if (!(c)) { fprintf(stderr, "line %d: %s\n", __LINE__, #c); return 1; } } while (0)

int main(void)
{
    const int N = TK_BUNDLED_N, nq = tk_planner_nq();
    tk_planner_options opt;
    tk_planner_default_options(&opt);
    CHECK(opt.max_iter == 100 && opt.constraint_mode == TK_MODE_PIN && opt.tol == 1e-6);
    CHECK(tk_planner_create(0, NULL) == NULL);
    opt.max_inner = 0;
    CHECK(tk_planner_create(N, &opt) == NULL);
    CHECK(tk_planner_nc() == 8 && tk_planner_nobs() == 0 && tk_planner_dt() == 0.005 && nq == 7);
    CHECK(tk_planner_coarse_factor() == 2 && opt.coarse_start == 1);
    opt.coarse_start = 2;
    CHECK(tk_planner_create(N, &opt) == NULL);
    opt.coarse_start = 1;
    CHECK(strcmp(tk_planner_row_name(0), "shoulder_pan_joint>=lower") == 0 && tk_planner_row_name(8) == NULL);
    CHECK(strcmp(tk_planner_joint_name(6), "wrist_roll_joint") == 0);

    tk_planner *p = tk_planner_create(N, &tk_bundled_options);
    CHECK(p && tk_planner_horizon(p) == N);
    CHECK(tk_planner_status(p) == TK_PLANNER_NOT_SOLVED);
    CHECK(tk_planner_solve(p) == TK_PLANNER_EUNSET);
    double q[7];
    memcpy(q, tk_bundled_q0, sizeof q);
    q[2] = NAN;
    CHECK(tk_planner_set_x0(p, q) == TK_PLANNER_EINVAL);
    q[2] = 1.2;
    q[0] = 10.0; /* outside the model's limits */
    CHECK(tk_planner_set_x0(p, q) == TK_PLANNER_EINVAL);
    double lo[7], hi[7];
    memcpy(lo, tk_bundled_lower, sizeof lo);
    memcpy(hi, tk_bundled_upper, sizeof hi);
    lo[0] = 2.0, hi[0] = 3.0; /* empty after intersection with the model's limits */
    CHECK(tk_planner_set_joint_windows(p, lo, hi) == TK_PLANNER_EINVAL);
    lo[0] = 0.2, hi[0] = 0.1;
    CHECK(tk_planner_set_joint_windows(p, lo, hi) == TK_PLANNER_EINVAL);
    double v[7] = {1, 1, 1, 0, 1, 1, 1};
    CHECK(tk_planner_set_velocity_limit(p, v) == TK_PLANNER_EINVAL);
    CHECK(tk_planner_set_goal(p, NULL) == TK_PLANNER_EINVAL);
    /* the runtime parameters: one, "goal" (3 numbers), then the square roots of the weights w_du, w_u,
     * w_T, w_q (Problem.statement_numbers); unknown names and NaN refused */
    CHECK(tk_planner_nparams() == 3 + 4 && tk_planner_nw() == 2);
    CHECK(strcmp(tk_planner_param_name(0), "goal") == 0 && tk_planner_param_size(0) == 3);
    CHECK(tk_planner_param_name(1) == NULL && tk_planner_param_size(1) == 0);
    double g[3] = {0.8, 0.0, NAN};
    CHECK(tk_planner_set_param(p, "goal", g) == TK_PLANNER_EINVAL);
    g[2] = 0.8;
    CHECK(tk_planner_set_param(p, "gaol", g) == TK_PLANNER_EINVAL);
    CHECK(tk_planner_set_param(p, "goal", g) == TK_PLANNER_OK);
    CHECK(tk_bundled_load(p) == TK_PLANNER_OK);

    CHECK(tk_planner_coarse_output(p) == NULL); /* no solve yet */
    CHECK(tk_planner_solve(p) == TK_CONVERGED);
    CHECK(tk_planner_coarse_output(p) != NULL && tk_planner_coarse_output(p)->status == TK_CONVERGED);
    static double xs1[(TK_BUNDLED_N + 1) * 7];
    memcpy(xs1, tk_planner_xs(p), sizeof xs1);
    const int it1 = tk_planner_iterations(p);

    opt = tk_bundled_options;
    opt.max_iter = tk_bundled_options.max_iter + 1; /* past the capacity given at create */
    CHECK(tk_planner_set_options(p, &opt) == TK_PLANNER_ECAPACITY);
    opt.max_iter = 1; /* the coarse solve too: the fine solve starts from its first iterate */
    CHECK(tk_planner_set_options(p, &opt) == TK_PLANNER_OK);
    CHECK(tk_planner_solve(p) == TK_MAX_ITERATIONS && tk_planner_iterations(p) == 1);
    CHECK(strcmp(tk_planner_status_name(tk_planner_status(p)), "max_iterations") == 0);
    printf("{\"xs_short\": [");
    for (int k = 0; k < (N + 1) * nq; ++k) printf(k ? ", %.17g" : "%.17g", tk_planner_xs(p)[k]);
    printf("], \"cost_short\": %.17g", tk_planner_cost(p));

    /* without the coarse start: plan(..., coarse_dt=None) */
    opt = tk_bundled_options;
    opt.coarse_start = 0;
    CHECK(tk_planner_set_options(p, &opt) == TK_PLANNER_OK);
    CHECK(tk_planner_solve(p) == TK_CONVERGED && tk_planner_coarse_output(p) == NULL);
    printf(", \"xs_direct\": [");
    for (int k = 0; k < (N + 1) * nq; ++k) printf(k ? ", %.17g" : "%.17g", tk_planner_xs(p)[k]);
    printf("], \"iterations_direct\": %d", tk_planner_iterations(p));

    /* back to the bundled options: the same solution as the first solve, bit for bit */
    CHECK(tk_planner_set_options(p, &tk_bundled_options) == TK_PLANNER_OK);
    CHECK(tk_planner_solve(p) == TK_CONVERGED && tk_planner_iterations(p) == it1);
    CHECK(memcmp(xs1, tk_planner_xs(p), sizeof xs1) == 0);

    /* a new start state: solves (the data persist), and the trajectory starts there */
    memcpy(q, tk_bundled_q0, sizeof q);
    q[1] += 0.05;
    CHECK(tk_planner_set_x0(p, q) == TK_PLANNER_OK);
    const int st = tk_planner_solve(p);
    CHECK(st >= 0 && tk_planner_xs(p)[1] == q[1]);
    printf(", \"status_moved_start\": \"%s\"}\n", tk_planner_status_name(st));
    tk_planner_destroy(p);
    tk_planner_destroy(NULL);
    return 0;
}
"""


@needs_cmake
def test_planner_api(built, package, problem, tmp_path):
    src = tmp_path / "api_test.c"
    src.write_text(API_TEST)
    exe = tmp_path / "api_test"
    cc = os.environ.get("CC", "cc")
    cmd = [cc, "-std=c99", "-O3", "-ffp-contract=off", "-Wall", "-Wextra", "-Werror",
           "-I", str(package.directory / "src"), "-I", str(package.directory / "src" / "problem"), str(src),
           str(built.build_dir / "libtk_problem_data.a"), str(built.build_dir / "libtk_planner.a"), "-lm", "-o", str(exe)]
    comp = subprocess.run(cmd, capture_output=True, text=True)
    assert comp.returncode == 0, comp.stderr
    run = subprocess.run([str(exe)], capture_output=True, text=True, timeout=120)
    assert run.returncode == 0, run.stderr
    out = json.loads(run.stdout)
    ref = plan(problem, "optimal-adapt", backend="c", max_iter=1)
    assert ref.status == "max_iterations" and ref.iterations == 1
    xs_short = np.array(out["xs_short"]).reshape(ref.xs.shape)
    assert np.max(np.abs(xs_short - ref.xs)) <= TOL
    assert abs(out["cost_short"] - ref.cost) <= TOL * abs(ref.cost)
    direct = plan(problem, "optimal-adapt", backend="c", coarse_dt=None)
    assert out["iterations_direct"] == direct.iterations
    assert np.max(np.abs(np.array(out["xs_direct"]).reshape(direct.xs.shape) - direct.xs)) <= TOL


# -- (f) data, determinism, CLI, errors ---------------------------------------------------------------

def _c_array_values(text: str, name: str) -> np.ndarray:
    body = re.search(rf"\b{name}\[[^\]]*\] = \{{(?:\s*/\*.*?\*/)?(.*?)\}};", text, re.S).group(1)
    tokens = [t.strip() for t in body.replace("\n", " ").split(",") if t.strip()]
    special = {"INFINITY": np.inf, "-INFINITY": -np.inf, "NAN": np.nan}
    return np.array([special[t] if t in special else float.fromhex(t) for t in tokens])


def test_data_are_exact(package, python_result):
    pb = package.problem
    text = (package.directory / "src" / "problem_data.c").read_text()
    xs_ref, us_ref = package.reference
    for name, value in [("tk_bundled_x_ref", pb.x_ref), ("tk_bundled_u_ref", pb.u_ref),
                        ("tk_bundled_xs_init", xs_ref), ("tk_bundled_us_init", us_ref),
                        ("tk_bundled_sqrt_w", pb.stage_weights()), ("tk_bundled_q0", pb.q0),
                        ("tk_bundled_params", pb.param_data), ("tk_bundled_q_goal", pb.q_goal),
                        ("tk_bundled_lower", pb.lower), ("tk_bundled_upper", pb.upper),
                        ("tk_bundled_velocity_limit", pb.velocity_limit)]:
        got = _c_array_values(text, name)
        assert np.array_equal(got, np.ravel(value)), name  # bitwise (inf included)
    assert c_double(0.1) == "0x1.999999999999ap-4" and c_double(-np.inf) == "-INFINITY"
    assert np.array_equal(pb.x_ref, xs_ref) and np.array_equal(pb.u_ref, us_ref)  # Optimal-Adapt
    # the bundled reference is the one plan(..., backend="c") tracks
    assert np.array_equal(xs_ref, python_result.reference[0]) and np.array_equal(us_ref, python_result.reference[1])


def test_cli_export_writes_the_same_package(package, tmp_path):
    from toolkit.cli import main

    out = tmp_path / "cli_pkg"
    assert main(["export", PROBLEM, "--out", str(out), "--set", "dt=0.005", "--json"]) == 0
    ours = json.loads((package.directory / "manifest.json").read_text())
    theirs = json.loads((out / "manifest.json").read_text())
    assert theirs["files"] == ours["files"]  # SHA-256 of every file: deterministic
    for rel in ("CMakeLists.txt", "README.md", "main.c", "src/planner.h", "src/problem_data.c", "src/problem/tk_kernels.c",
                "src/coarse/tk_kernels.c", "src/coarse/problem_config.h"):
        assert (out / rel).is_file()
    readme = (out / "README.md").read_text()
    assert "cmake -S DIR -B DIR/build && cmake --build DIR/build" in readme
    assert not re.search(r"@[A-Z_]+@", readme)


@needs_cmake
def test_package_without_coarse_grid(problem, tmp_path):
    """coarse_dt=None: the problem's kernels only; the example reproduces plan(..., coarse_dt=None)."""
    none = export_package(problem, tmp_path / "none", coarse_dt=None)
    assert not (none.directory / "src" / "coarse").exists()
    assert json.loads((none.directory / "manifest.json").read_text())["coarse_start"] is None
    assert "#define TK_PLANNER_COARSE_FACTOR 1" in (none.directory / "src" / "planner_config.h").read_text()
    out = run_example(build_package(none.directory, tmp_path / "build").executable)
    assert out["_returncode"] == 0, out["_stderr"]
    assert out["coarse_factor"] == 1 and out["coarse"] is None
    assert_agrees(out, plan(problem, "optimal-adapt", backend="c", coarse_dt=None))


def test_export_options_and_errors(problem, tmp_path):
    pkg = export_package(problem, tmp_path / "opt", max_iter=7, constraint_mode="field")
    text = (pkg.directory / "src" / "problem_data.c").read_text()
    bundled = text[text.index("tk_bundled_options"):]
    assert re.search(r"\.max_iter\s+= 7,", bundled) and re.search(r"\.constraint_mode\s+= TK_MODE_FIELD,", bundled)
    manifest = json.loads((pkg.directory / "manifest.json").read_text())
    assert manifest["options"]["max_iter"] == 7 and manifest["method"] == "optimal-adapt"
    assert manifest["reference_backend"] in ("c", "python")
    assert manifest["coarse_start"] == {"factor": 2, "dt": 0.01}
    with pytest.raises(TypeError, match="unknown option"):
        export_package(problem, tmp_path / "bad", max_iterations=3)
    with pytest.raises(ValueError, match="cannot export method"):
        export_package(problem, tmp_path / "bad", method="adapt")


@pytest.fixture(scope="module")
def fetch_table(tmp_path_factory):
    """fetch_table at dt = 20 ms (a plane and a box), exported and built once for the tests below."""
    if shutil.which("cmake") is None:
        pytest.skip("cmake is needed to build the exported package")
    tmp = tmp_path_factory.mktemp("fetch_table")
    pkg = export_package(load_problem("fetch_table", dt=0.02), tmp / "pkg", name="fetch_table")
    return pkg, build_package(pkg.directory, tmp / "build", count_allocs=True)


@needs_cmake
def test_fetch_table_package_plans_to_new_goals_without_python(fetch_table):
    """The package of fetch_table (a plane and a box) re-plans from its start to three new goals in C
    alone (tk_planner_plan: the IK and the Adapt path in C): each trajectory equals plan() of the
    problem with that goal (the Python C backend, its IK in NumPy) to 1e-9, no heap call."""
    pb = load_problem("fetch_table", dt=0.02)
    out = run_example(fetch_table[1].executable)
    assert out["_returncode"] == 0, out["_stderr"]
    assert out["heap_allocations_during_replans"] == 0
    assert len(out["replans"]) == 3
    for replan in out["replans"]:
        ref = plan(load_problem("fetch_table", dt=0.02, goal=replan["goal"]), "optimal-adapt", backend="c")
        assert replan["status"] == ref.status == "converged" and replan["iterations"] == ref.iterations
        xs = np.array(replan["xs"], dtype=float)
        assert np.max(np.abs(xs - ref.xs)) <= TOL
        assert abs(replan["cost"] - ref.cost) <= TOL * abs(ref.cost)
        assert replan["joint_goal_reached"] and replan["joint_goal_clear"]
    goals = np.array([r["goal"] for r in out["replans"]])
    assert np.min(np.linalg.norm(goals - pb.goal, axis=1)) >= 0.05 - 1e-12  # new goals, 5 cm or more away


BOXED_GOAL = [0.5, 0.0, 0.4]


def boxed_reach(goal) -> Problem:
    """test_outcome's panda reach into a 20 cm box around the bundled goal (1 s at 20 ms): every goal
    5 cm from the bundled one is inside the box, so no IK run reaches it clear of the box."""
    pb = Problem(Robot.load("panda"), T=1.0, dt=0.02)
    pb.add_cost(terms.ee_position(goal), weight=1e4, stage="terminal")
    pb.add_cost(terms.control(), weight=1e-1)
    pb.add_cost(terms.posture(), weight=1e-2, stage="terminal")
    pb.add_obstacle(Box(center=BOXED_GOAL, size=[0.2, 0.2, 0.2]))
    return pb


@needs_cmake
def test_replans_toward_goals_inside_a_box_equal_python(tmp_path):
    """The package's replans toward goals inside an obstacle take the joint goal Python takes, the
    closest clear configuration (the IK that keeps the rows, Problem._ik_clear), and end where plan()
    ends: goal_not_reached at a face of the box, with the same blocking rows. Before, the package kept
    the best clear IK run, a folded arm stalled at its limits: its replans ended 0.35-0.41 m away with
    no blocking row, 0.11-0.21 m in plan(). Joint goals to 1e-9 (measured 3e-10), the first and third
    plans to 1e-9 (6.6e-11, 5e-13). The second goal's solve creeps through a tail of about 75
    iterations whose end moves with the last bits of its data (plan() alone: 75, 76 and 81 iterations
    for q_goal and q_goal +- 1e-13); its status, rows, distance (1e-6 m) and cost are checked, the cost
    to 1e-5 (measured 1.2e-6 once the weights became runtime data, which moved their last bits: the
    slow tail of docs/method.md, not the package)."""
    with warnings.catch_warnings():  # the joint goal's "cannot be reached": expected here
        warnings.simplefilter("ignore", UserWarning)
        pkg = export_package(boxed_reach(BOXED_GOAL), tmp_path / "pkg", name="boxed_reach")
        out = run_example(build_package(pkg.directory, tmp_path / "build").executable)
        assert out["_returncode"] == 0, out["_stderr"]
        assert len(out["replans"]) == 3
        for k, replan in enumerate(out["replans"]):
            problem = boxed_reach(replan["goal"])
            ref = plan(problem, "optimal-adapt", backend="c")
            assert np.max(np.abs(np.array(replan["joint_goal"]) - problem.q_goal)) <= TOL
            assert not replan["joint_goal_reached"] and replan["joint_goal_clear"]
            assert replan["status"] == ref.status == "goal_not_reached"
            outcome = replan["goal_outcome"]
            assert abs(outcome["distance_m"] - ref.info["goal"]["distance_m"]) <= 1e-6
            assert outcome["distance_m"] < 0.25  # a face of the box: 5-15 cm beyond it, plus the hand's sphere
            assert outcome["blocking_rows"] == ref.info["goal"]["blocking_rows"] != []
            creeping = k == 1
            assert abs(replan["cost"] - ref.cost) <= (1e-5 if creeping else TOL) * abs(ref.cost)
            if not creeping:
                assert replan["iterations"] == ref.iterations
                assert np.max(np.abs(np.array(replan["xs"], dtype=float) - ref.xs)) <= TOL


# Data the setters must reject (TK_PLANNER_EINVAL, the field named by tk_planner_error_message) in
# fetch_table's package: its obstacles are a plane (numbers 0-3: normal, offset) and a box (4-18:
# centre, half sizes, rotation row-major). Each case: (label, field, C statements on the copies of
# the bundled data in `d`, then the call). Before these checks, every one of them was accepted: the
# shapes and the negative weight silently, the numbers near 1e300 ending in cost = inf.
HUGE = "1e300"
BAD_DATA = [
    ("box half size < 0", "obstacles", "d.obstacles[4 + 3] = -0.1;", "tk_planner_set_obstacles(p, d.obstacles)"),
    ("box half size = 0", "obstacles", "d.obstacles[4 + 5] = 0.0;", "tk_planner_set_obstacles(p, d.obstacles)"),
    ("box rotation = 0", "obstacles", "for (int k = 0; k < 9; ++k) d.obstacles[4 + 6 + k] = 0.0;",
     "tk_planner_set_obstacles(p, d.obstacles)"),
    ("box rotation a reflection", "obstacles", "d.obstacles[4 + 6] = -d.obstacles[4 + 6];",
     "tk_planner_set_obstacles(p, d.obstacles)"),
    ("plane normal = 0", "obstacles", "d.obstacles[0] = d.obstacles[1] = d.obstacles[2] = 0.0;",
     "tk_planner_set_obstacles(p, d.obstacles)"),
    ("box centre huge", "obstacles", f"d.obstacles[4] = {HUGE};", "tk_planner_set_obstacles(p, d.obstacles)"),
    ("stage weight < 0", "sqrt_w", "d.sqrt_w[7] = -1.0;", "tk_planner_set_stage_weights(p, d.sqrt_w)"),
    ("stage weight huge", "sqrt_w", f"d.sqrt_w[7] = {HUGE};", "tk_planner_set_stage_weights(p, d.sqrt_w)"),
    ("x_ref huge", "x_ref", f"d.x_ref[3 * TK_NX + 2] = {HUGE};", "tk_planner_set_reference(p, d.x_ref, d.u_ref)"),
    ("u_ref huge", "u_ref", f"d.u_ref[5] = -{HUGE};", "tk_planner_set_reference(p, d.x_ref, d.u_ref)"),
    ("joint goal huge", "q_goal", f"d.q_goal[1] = {HUGE};", "tk_planner_set_joint_goal(p, d.q_goal)"),
    ("goal huge", "goal", f"d.params[0] = {HUGE};", "tk_planner_set_goal(p, d.params)"),
    ("params: goal huge", "goal", f"d.params[2] = {HUGE};", "tk_planner_set_params(p, d.params)"),
    ("initial controls huge", "us_init", f"d.us_init[9] = {HUGE};", "tk_planner_set_initial_controls(p, d.us_init)"),
    ("x0 NaN", "x0", "d.x0[0] = NAN;", "tk_planner_set_x0(p, d.x0)"),
    ("plan toward a huge goal", "goal", f"d.params[1] = {HUGE};", "tk_planner_plan(p, d.x0, d.params)"),
    ("options: max_mu_increases = INT_MAX", "max_mu_increases", "d.options.max_mu_increases = INT_MAX;",
     "tk_planner_set_options(p, &d.options)"),
]

DATA_CHECKS_HEAD = r"""
#include <limits.h>
#include <math.h>
#include <stdio.h>
#include <string.h>
#include "planner.h"
#include "problem_data.h"

#define N TK_BUNDLED_N
typedef struct {
    double x0[TK_NX_DYNAMICS], params[TK_NP], q_goal[TK_NQ], obstacles[TK_NOBS_DATA], sqrt_w[N * TK_NW];
    double x_ref[(N + 1) * TK_NX], u_ref[N * TK_NU], us_init[N * TK_NU];
    tk_planner_options options;
} data_t;
static data_t d;
static double xs0[(N + 1) * TK_NX], us0[N * TK_NU];

static void bundled_data(void)
{
    memcpy(d.x0, tk_bundled_x0, sizeof d.x0);
    memcpy(d.params, tk_bundled_params, sizeof d.params);
    memcpy(d.q_goal, tk_bundled_q_goal, sizeof d.q_goal);
    memcpy(d.obstacles, tk_bundled_obstacles, sizeof d.obstacles);
    memcpy(d.sqrt_w, tk_bundled_sqrt_w, sizeof d.sqrt_w);
    memcpy(d.x_ref, tk_bundled_x_ref, sizeof d.x_ref);
    memcpy(d.u_ref, tk_bundled_u_ref, sizeof d.u_ref);
    memcpy(d.us_init, tk_bundled_us_init, sizeof d.us_init);
    d.options = tk_bundled_options;
}

static tk_planner *p;
static int status0, iterations0;
static double cost0;

/* the solve after a rejected call: bitwise the first solve's */
static int same_solve(void)
{
    const int status = tk_planner_solve(p);
    const double cost = tk_planner_cost(p);
    return status == status0 && tk_planner_iterations(p) == iterations0 && memcmp(&cost, &cost0, sizeof cost) == 0
           && memcmp(xs0, tk_planner_xs(p), sizeof xs0) == 0 && memcmp(us0, tk_planner_us(p), sizeof us0) == 0;
}

/* case k: the call's return code, the message, whether the next solve is bitwise the first */
static void report(int k, int rc)
{
    printf("%s{\"rc\": %d, \"message\": \"", k ? ", " : "", rc);
    for (const char *c = tk_planner_error_message(p); *c; ++c) printf(*c == '"' || *c == '\\' ? "\\%c" : "%c", *c);
    printf("\", \"same_solve\": %d}", same_solve());
    if (rc != TK_PLANNER_EINVAL) tk_bundled_load(p); /* an accepted case must not spoil the next cases */
}

int main(void)
{
    p = tk_planner_create(N, &tk_bundled_options);
    if (!p || tk_bundled_load(p) != TK_PLANNER_OK) return 1;
    status0 = tk_planner_solve(p);
    iterations0 = tk_planner_iterations(p);
    cost0 = tk_planner_cost(p);
    memcpy(xs0, tk_planner_xs(p), sizeof xs0);
    memcpy(us0, tk_planner_us(p), sizeof us0);
    printf("{\"status\": \"%s\", \"iterations\": %d, \"cost\": %.17g", tk_planner_status_name(status0),
           iterations0, cost0);
    /* the bounds themselves are accepted (then the bundled data again) */
    bundled_data();
    d.q_goal[1] = TK_PLANNER_MAGNITUDE_MAX;
    d.sqrt_w[7] = 0.0;
    const int at_bounds = tk_planner_set_joint_goal(p, d.q_goal) == TK_PLANNER_OK
                          && tk_planner_set_stage_weights(p, d.sqrt_w) == TK_PLANNER_OK;
    printf(", \"accepted_at_bounds\": %d, \"reloaded\": %d", at_bounds, tk_bundled_load(p) == TK_PLANNER_OK);
    printf(", \"cases\": [");
@CASES@
    printf("]}\n");
    tk_planner_destroy(p);
    return 0;
}
"""


def data_checks_program() -> str:
    cases = [f"    bundled_data();\n    {change}\n    report({k}, {call});" for k, (_, _, change, call) in enumerate(BAD_DATA)]
    return DATA_CHECKS_HEAD.replace("@CASES@", "\n".join(cases))


@needs_cmake
def test_setters_reject_bad_data_name_the_field_and_change_nothing(fetch_table, tmp_path):
    """Every case of BAD_DATA: TK_PLANNER_EINVAL, tk_planner_error_message names the field, and the
    next solve is bitwise the first solve of the bundled problem (the rejected call changed nothing)."""
    pkg, built = fetch_table
    got = run_api_program(data_checks_program(), pkg.directory, built, tmp_path)
    assert got["status"] == "converged" and got["accepted_at_bounds"] == 1 and got["reloaded"] == 1
    assert len(got["cases"]) == len(BAD_DATA)
    for (label, field, _, _), case in zip(BAD_DATA, got["cases"]):
        assert case["rc"] == -1, f"{label}: returned {case['rc']}, not TK_PLANNER_EINVAL"
        assert case["message"].startswith(f"{field}: "), f"{label}: message {case['message']!r}"
        assert case["same_solve"] == 1, f"{label}: the next solve differs from the first"


@needs_cmake
def test_pose_package_plans_to_new_poses_without_python(tmp_path):
    """The package of panda_pose (a position and an orientation goal) re-plans to three new poses in
    C alone (tk_planner_plan_pose: the 6-row IK and the Adapt path in C), the third with its rotation
    turned by 0.1 rad: each trajectory equals plan() of the problem with that pose to 1e-9, the
    rotation reached to 1e-4 rad, no heap call."""
    pb = load_problem("panda_pose", dt=0.02)
    pkg = export_package(pb, tmp_path / "pkg", name="panda_pose")
    out = run_example(build_package(pkg.directory, tmp_path / "build", count_allocs=True).executable)
    assert out["_returncode"] == 0, out["_stderr"]
    assert out["heap_allocations_during_replans"] == 0 and len(out["replans"]) == 3
    turned = 0
    for replan in out["replans"]:
        R_goal = np.array(replan["R_goal"], dtype=float).reshape(3, 3)
        turned += not np.allclose(R_goal, pb.params["R_goal"].reshape(3, 3))
        problem = load_problem("panda_pose", dt=0.02, goal=replan["goal"], R_goal=R_goal)
        ref = plan(problem, "optimal-adapt", backend="c")
        assert replan["status"] == ref.status == "converged" and replan["iterations"] == ref.iterations
        assert replan["joint_goal_reached"] and replan["joint_goal_clear"]
        xs = np.array(replan["xs"], dtype=float)
        assert np.max(np.abs(xs - ref.xs)) <= TOL
        assert abs(replan["cost"] - ref.cost) <= TOL * abs(ref.cost)
        R_end = np.array(problem.robot.fk()(xs[-1])[1])
        assert np.arccos(np.clip((np.trace(R_goal.T @ R_end) - 1) / 2, -1, 1)) < 1e-4  # the rotation's angle
    assert turned == 1


@needs_cmake
def test_an_lqr_package_says_it_cannot_plan_on_its_own(tmp_path):
    pb = load_problem("panda_pose", dt=0.02)
    pkg = export_package(pb, tmp_path / "pkg", name="panda_pose", method="optimal-lqr")
    out = run_example(build_package(pkg.directory, tmp_path / "build").executable)
    assert out["_returncode"] == 0, out["_stderr"]
    assert out["status"] == "converged" and out["replans"] is None  # TK_PLANNER_ENOTSUP: the LQR path is not in C


@needs_cmake
def test_a_package_with_a_mixed_constraint(tmp_path):
    """A constraint on state and control (the end effector's speed, ||J(q) u||^2 <= v_max^2) is in the
    package's kernels, with v_max a runtime parameter: the example reproduces plan() (no coarse start,
    to keep the build short)."""
    import casadi as ca

    from toolkit import Problem, Robot

    panda = Robot.load("panda")
    J = panda.jacobian()
    goal = np.array(panda.fk()(panda.home + np.array([0.6, 0.3, 0.2, -0.3, 0.2, 0.3, 0.1]))[0]).ravel()
    pb = Problem(panda, goal=goal, T=1.0, dt=0.02)
    pb.add_constraint(lambda x, u, v_max: ca.sumsqr(J(x) @ u) - v_max ** 2, upper=0.0, name="ee_speed",
                      params={"v_max": 0.5})
    pkg = export_package(pb, tmp_path / "pkg", name="panda_speed", coarse_dt=None)
    config = (pkg.directory / "src" / "problem" / "problem_config.h").read_text()
    assert "#define TK_NI 1 " in config
    assert '"v_max"' in (pkg.directory / "src" / "planner_config.h").read_text()
    out = run_example(build_package(pkg.directory, tmp_path / "build").executable)
    assert out["_returncode"] == 0, out["_stderr"]
    ref = plan(pb, "optimal-adapt", backend="c", coarse_dt=None)
    assert ref.status == "converged" and pb.input_row_values(ref.xs, ref.us).min() >= -1e-4
    assert pb.input_row_values(ref.xs, ref.us).min() <= 1e-6  # the speed limit is active
    assert_agrees(out, ref)


# -- (g) the outcome: a goal out of reach is no success in the package either ---------------------------

FAR_GOAL_TEST = r"""
#include <stdio.h>
#include "planner.h"
#include "problem_data.h"

int main(void)
{
    tk_planner *p = tk_bundled_create();
    if (!p) return 1;
    int rows[TK_NC], reached = 1;
    double distance = 0.0, rotation = -1.0;
    if (tk_planner_goal_outcome(p, &reached, &distance, &rotation, rows, TK_NC) != TK_PLANNER_NOT_SOLVED) return 1;
    const double far[3] = {3.8, -0.05, 0.8}; /* 3 m beyond the bundled goal: out of the arm's reach */
    const int status = tk_planner_plan(p, tk_bundled_x0, far);
    const int n = tk_planner_goal_outcome(p, &reached, &distance, &rotation, rows, TK_NC);
    printf("{\"status\": %d, \"status_name\": \"%s\", \"reached\": %d, \"distance_m\": %.17g, \"rotation\": %.17g, "
           "\"goal_not_reached\": %d, \"rows\": [", status, tk_planner_status_name(status), reached, distance,
           rotation, TK_GOAL_NOT_REACHED);
    for (int k = 0; k < n; ++k) printf(k ? ", \"%s\"" : "\"%s\"", tk_planner_row_name(rows[k]));
    printf("], \"xs\": [");
    for (int k = 0; k < (TK_BUNDLED_N + 1) * tk_planner_nx(); ++k) printf(k ? ", %.17g" : "%.17g", tk_planner_xs(p)[k]);
    printf("]}\n");
    tk_planner_destroy(p);
    return 0;
}
"""


@needs_cmake
def test_package_reports_a_goal_3_m_away_not_reached(built, package, problem, python_result, tmp_path):
    """The bundled solve's goal report equals plan()'s; a plan toward a goal 3 m away in C is
    TK_GOAL_NOT_REACHED (not TK_CONVERGED), and its distance and blocking rows are those
    toolkit.outcome reads from the same trajectory (the same CasADi expression, compiled in)."""
    from test_export_torque import run_api_program

    from toolkit.outcome import GOAL_TOLERANCE, goal_outcome

    bundled = run_example(built.executable)["goal_outcome"]
    ref = python_result.info["goal"]
    assert bundled["reached"] and ref["reached"] and bundled["blocking_rows"] == ref["blocking_rows"]
    assert abs(bundled["distance_m"] - ref["distance_m"]) <= TOL
    got = run_api_program(FAR_GOAL_TEST, package.directory, built, tmp_path)
    assert got["status"] == got["goal_not_reached"] == 5 and got["status_name"] == "goal_not_reached"
    assert not got["reached"] and got["distance_m"] > 2.0 > GOAL_TOLERANCE and got["rotation"] == 0.0
    xs = np.array(got["xs"]).reshape(problem.N + 1, problem.nx)
    far = problem.with_params(goal=[3.8, -0.05, 0.8])
    report = goal_outcome(far, xs, package.options)
    assert abs(report["distance_m"] - got["distance_m"]) <= TOL and report["blocking_rows"] == got["rows"]
