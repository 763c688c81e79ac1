"""A problem that differs from a built one in numbers alone reuses its compiled C library.

Numbers are data of the Functions, not constants of the graph (Problem.statement_numbers: the
weights of terms without a profile, the constraints' bounds; the named parameters, windows, obstacle
data, reference and profiles were already), so the structure key (toolkit.codegen.structure) of such
a problem is the built one's, and build_library finds the library without generating code or
compiling (both counted here). The library then reads the variant's numbers: its cost and largest
violation of a trajectory, by the C kernels, are the problem's own (Problem.cost, max_violation).
The first solve's time against the second is measured, not asserted: validation/structure_cache.py.
"""

from __future__ import annotations

import numpy as np
import pytest

from toolkit import Problem, Robot, terms
from toolkit.codegen import CSolver, build, build_library, generate, objects
from toolkit.codegen.structure import structure_key
from toolkit.problem.shapes import Sphere


@pytest.fixture
def counted(monkeypatch):
    """{"generate": code generations, "compile": compiler runs} from here on."""
    counts = {"generate": 0, "compile": 0}
    real_generate, real_compile = generate.generate, objects.compile_units

    def counting_generate(*args, **kwargs):
        counts["generate"] += 1
        return real_generate(*args, **kwargs)

    def counting_compile(*args, **kwargs):
        compiled = real_compile(*args, **kwargs)
        counts["compile"] += len(compiled.compiled)
        return compiled

    monkeypatch.setattr(generate, "generate", counting_generate)
    monkeypatch.setattr(objects, "compile_units", counting_compile)
    return counts


def torque_problem(T=0.3, goal=(0.4, 0.1, 0.5), window=(-0.5, 0.5), w=(1.0, 0.1, 0.1, 1e3), vmax_scale=1.0):
    """panda_torque's statement with a joint window, the model's velocity rows and efforts."""
    robot = Robot.load("panda")
    pb = Problem(robot, T=T, dt=0.02, dynamics="torque", joint_limits={"panda_joint1": window},
                 velocity_limits=robot.velocity_limit * vmax_scale)
    pb.add_cost(terms.ee_position(goal), weight=w[0])
    pb.add_cost(terms.state(pb.x0), weight=w[1])
    pb.add_cost(terms.control(), weight=w[2])
    pb.add_cost(terms.ee_position(goal), weight=w[3], stage="terminal")
    return pb


def kinematic_problem(T=0.4, goal=(0.7, 0.1, 0.9), obstacle=((0.75, 0.05, 0.65), 0.1), height=0.3, w=(1e4, 1e-1),
                      ramp=2.0, window=(-0.1, 0.1)):
    """Every kind of number: weights, a goal, a window, an obstacle's data, a constraint's own
    parameter and bound, a profiled term."""
    robot = Robot.load("fetch")
    elbow = robot.fk("elbow_flex_link")
    pb = Problem(robot, T=T, dt=0.02, joint_limits={"shoulder_pan_joint": window})
    pb.add_cost(terms.ee_position(goal), weight=w[0], stage="terminal")
    pb.add_cost(terms.control(), weight=w[1])
    pb.add_cost(terms.posture(), weight=1e-2, stage="terminal")
    pb.add_cost(terms.reference(), weight=1.0, profile=lambda s: ramp * (1 - s))
    pb.add_obstacle(Sphere(*obstacle))
    pb.add_constraint(lambda x, height: elbow(x)[0][2] - height, lower=0.0, upper=2.0 + height, name="elbow",
                      params={"height": height})
    return pb


def assert_reads_its_numbers(problem, library):
    """The library's cost and violation of a perturbed path are the problem's own (the numbers read)."""
    solver = CSolver(problem)
    assert solver.library.key == library.key
    rng = np.random.default_rng(3)
    us = 0.1 * rng.standard_normal((problem.N, problem.nu))
    xs = np.array(problem.dynamics.mapaccum(problem.N)(problem.x0, us.T)).T
    xs = np.vstack([problem.x0, xs])
    cost, violation = solver.evaluate(xs, us)
    assert cost == pytest.approx(problem.cost(xs, us), rel=1e-12)
    assert violation == pytest.approx(problem.max_violation(xs, us), rel=1e-12, abs=1e-15)


@pytest.mark.parametrize("make, variant", [
    (torque_problem, dict(T=0.4, goal=(0.45, 0.0, 0.55), window=(-0.3, 0.6), w=(2.0, 0.05, 0.3, 5e2), vmax_scale=0.5)),
    (kinematic_problem, dict(T=0.5, goal=(0.72, 0.12, 0.88), obstacle=((0.7, 0.0, 0.6), 0.12), height=0.25,
                             w=(3e3, 0.2), ramp=0.5, window=(-0.2, 0.05))),
], ids=["torque", "kinematic"])
def test_numbers_only_variant_reuses_the_library(make, variant, counted):
    base = make()
    built = build_library(base)
    before = dict(counted)
    other = make(**variant)
    salt = build._compiler_version(build.compiler()) + "\0" + " ".join(build.CFLAGS)
    core = build.CORE_SOURCES + build.CORE_HEADERS
    assert structure_key(other, salt, core) == structure_key(base, salt, core)
    found = build_library(other)
    assert found.cached and found.key == built.key and found.path == built.path
    assert counted == before  # no code generated, nothing compiled
    assert_reads_its_numbers(other, found)
    assert counted == before


def test_new_structure_gets_its_own_library(counted):
    base = kinematic_problem()
    build_library(base)
    other = kinematic_problem().add_cost(terms.control_tracking(), weight=1e-2)
    assert build_library(other).key != build_library(base).key


def test_a_second_build_library_call_costs_no_hashing(monkeypatch):
    """The key is remembered per set of Functions: a repeated solve serialises nothing."""
    problem = kinematic_problem()
    build_library(problem)
    calls = []
    real = type(problem.stage_residual).serialize
    monkeypatch.setattr(type(problem.stage_residual), "serialize", lambda self, *a: calls.append(1) or real(self, *a))
    assert build_library(problem).cached and build_library(problem.with_reference(problem.x_ref, problem.u_ref)).cached
    assert calls == []


def test_a_build_says_what_it_builds_and_why(tmp_path, capfd):
    """One stderr line per build, naming the problem's structure, the reason and the units compiled;
    a new statement on the same robot and dt reuses the dynamics' object; a cache hit says nothing."""
    build_library(kinematic_problem(T=0.2), cache_dir=tmp_path)
    first = capfd.readouterr().err.splitlines()
    assert len(first) == 1 and first[0].startswith("toolkit: building the C solver for fetch, kinematic level")
    core = ", ".join(build.CORE_PHASES)  # the core's files that depend on the problem
    assert f"(new structure): compiling tk_dynamics.c, tk_kernels.c, {core}" in first[0] and first[0].endswith(" s")
    assert build_library(kinematic_problem(T=0.3), cache_dir=tmp_path).cached
    assert capfd.readouterr().err == ""
    other = kinematic_problem(T=0.2).add_cost(terms.control_tracking(), weight=1e-2)
    assert not build_library(other, cache_dir=tmp_path).cached
    line, = capfd.readouterr().err.splitlines()
    assert "running control, reference, control_tracking" in line
    assert f"compiling tk_kernels.c, {core} (tk_dynamics.c, linalg.c, adapt.c cached)" in line
