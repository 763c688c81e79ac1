"""Export a problem as a standalone C package (no Python, no CasADi needed to build or run it).

:func:`export_package` writes, into one folder::

    CMakeLists.txt        C99, -O3, links m; options TK_SANITIZE, TK_COUNT_ALLOCS
    README.md             build, run, API
    manifest.json         what was exported (problem, method, options, files with SHA-256)
    main.c                example: solve the bundled problem, print JSON (trajectory with %.17g)
    alloc_count.c         heap-call counter of the example (-Wl,--wrap=malloc, ...)
    src/problem/          the problem's CasADi kernels tk_kernels.c/.h, tk_dynamics.c/.h and problem_config.h
                          (dimensions and structure; toolkit.codegen.generate)
    src/coarse/           the same for the coarse start's grid, C names tkc_ (if it has one)
    src/ilqr.h, src/core.h, src/lq.c, ...  the solver core, copied from toolkit/codegen/csrc/
                          (build.CORE_SOURCES, CORE_HEADERS; the phase files, build.CORE_PHASES,
                          are compiled once per kernel set)
    src/planner.h/.c      the public API: create once, set data, solve (no allocation), read, destroy
    src/planner_config.h  row structure, model limits, default options, names (used by planner.c)
    src/problem_data.h/.c the exported problem's data as C arrays (exact: C99 hexadecimal floats)

Kinematic problems (x = q, u = q') and second-order ones (``dynamics="acceleration"`` or ``"torque"``:
x = (q, v), u = q'' or tau; the kernels then carry the dynamics and the core runs its general path,
and the package's initial path is the Adapt path rolled out in closed loop through the dynamics by
the core's tk_closed_loop, as plan() computes it; no coarse start at the second order) export alike,
with or without a control-change term (terms.control_change: the state then remembers the previous
control, x = (x_dyn, u_prev), and the kernels carry that dynamics; the package's x0 is the
dynamics' state x_dyn, the memory filled as Problem.previous_control_at_start does).

The bundled data are those the Python C backend solves in ``plan(problem, method, backend="c")``,
coarse start included (the package holds the coarse grid's kernels as a second set, ``src/coarse``):
q0, goal, q_goal, joint windows, velocity limits, obstacles, the stage weights, the reference path
(the method's initial path: Adapt for ``optimal-adapt``), the initial controls (the same path), and
the options. Every double is written as a C99 hexadecimal literal (``float.hex``), so the compiled
data equal the NumPy arrays bit for bit, and the example reproduces the Python C backend's
trajectory exactly when compiled with the same flags (``-O3``, no FMA contraction).

:func:`build_package` and :func:`run_example` configure, build and run a package with CMake (the
tests and ``toolkit export --build`` use them).
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
import os
import re
import shutil
import subprocess
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from . import generate as gen
from .. import checks
from ..problem import shapes
from ..planner import coarse
from ..planner import options as option_table
from ..planner.coarse import COARSE_DT
from ..planner.lq import TAU_RD
from ..planner.projection import SIGMA_FLOOR

TEMPLATES = Path(__file__).resolve().parent / "export_templates"
"""CMakeLists.txt, README.md, main.c, alloc_count.c, planner.h, planner.c with @NAME@ placeholders."""

METHODS = ("optimal-adapt", "optimal-lqr")
"""Methods that can be exported (those that end with the projected iLQR)."""

SECOND_ORDER = ("acceleration", "torque")
"""Problem.dynamics_kind of the second-order problems a package holds: x = (q, v), u = q'' or tau, the
initial path rolled out in C through the problem's dynamics (tk_closed_loop)."""


def _named_params_end(problem) -> int:
    """The end of the named parameters in Problem.param_data (the statement's numbers follow)."""
    return problem.n_params - problem.statement_numbers().size


def core_files() -> tuple[tuple[str, ...], tuple[str, ...]]:
    """(sources, headers) of the solver core, as the toolkit's own build compiles them."""
    from . import build

    return tuple(build.CORE_SOURCES), tuple(build.CORE_HEADERS)


def core_phases() -> tuple[str, ...]:
    """The core's sources that depend on the problem (problem_config.h): compiled once per kernel set."""
    from . import build

    return tuple(build.CORE_PHASES)


EXECUTABLE = "planner_example"


@dataclass
class ExportedPackage:
    """What :func:`export_package` wrote."""

    directory: Path
    files: list[Path]        # every file written, relative paths in manifest.json
    name: str                # problem label (C string tk_bundled_problem)
    method: str
    problem: object          # the problem tracking the method's initial path (as plan() solves it)
    options: object          # the ILQROptions bundled as tk_bundled_options
    reference: tuple         # (xs_ref, us_ref): reference path = initial nominal
    export_time: float       # s (initial path, code generation, writing)


@dataclass
class BuiltPackage:
    """What :func:`build_package` built."""

    executable: Path
    build_dir: Path
    configure_time: float    # s, cmake -S -B
    build_time: float        # s, cmake --build
    options: dict = field(default_factory=dict)


RUNTIME_MAGNITUDE_MAX = 1e6
"""The largest |v| of a runtime number the exported package's setters accept (x0, parameters, joint
goal, reference, initial controls, obstacles, sqrt_w): far above any position (m, rad), velocity,
torque or square root of a weight of an arm's problem (the bundled weights' roots are at most 1e2),
and low enough that the cost, sums of up to fourth powers of such numbers over the stages (1e24 per
entry), cannot overflow: near 1e300 the solve ended with cost = inf (planner.h, "Conventions")."""

UNIT_NORMAL_TOL = 1e-9
"""A plane's normal in the package's data is a unit vector to this: Plane normalises the normal it
is given, and the kernels read the data's as it is (a longer normal would scale the distance)."""


# -- C literals ----------------------------------------------------------------------------------

def c_double(v) -> str:
    """An exact C99 literal of the double ``v`` (hexadecimal float; INFINITY / NAN from math.h)."""
    v = float(v)
    if math.isnan(v):
        return "NAN"
    if math.isinf(v):
        return "INFINITY" if v > 0 else "-INFINITY"
    return float.hex(v)


def c_string(s: str) -> str:
    return json.dumps(str(s), ensure_ascii=True)  # a valid C string literal for ASCII text


def _c_array(decl: str, values, per_line: int = 4, comment: bool = False) -> str:
    """``decl = {...};`` with exact literals; small arrays get their decimal values as a comment."""
    flat = np.asarray(values, dtype=float).ravel()
    if flat.size == 0:
        return f"{decl} = {{0}};  /* empty */\n"
    lines = []
    for k in range(0, flat.size, per_line):
        lines.append("    " + ", ".join(c_double(v) for v in flat[k:k + per_line]) + ",")
    note = f"  /* {', '.join(repr(float(v)) for v in flat)} */" if comment else ""
    return f"{decl} = {{{note}\n" + "\n".join(lines) + "\n};\n"


def _fill(template: str, values: dict) -> str:
    text = (TEMPLATES / template).read_text()
    for key, value in values.items():
        text = text.replace(f"@{key}@", str(value))
    left = re.findall(r"@[A-Z_]+@", text)
    if left:
        raise RuntimeError(f"template {template}: no value for {', '.join(sorted(set(left)))}")
    return text


# -- the pieces ----------------------------------------------------------------------------------

def row_structure(problem) -> list[tuple[str, str, int, int]]:
    """(name, kind, joint, side) of each clearance row, in the problem's order: joint-window rows
    (joint index, side -1 lower / +1 upper) first, then obstacle rows (joint -1, side 0)."""
    rows = []
    for k in range(problem.nq):
        if np.isfinite(problem.lower[k]):
            rows.append((k, -1))
        if np.isfinite(problem.upper[k]):
            rows.append((k, +1))
    rows += [(-1, 0)] * (problem.nc - len(rows))
    out = [(n, kind, j, s) for n, kind, (j, s) in zip(problem.constraint_names, problem.constraint_kinds, rows)]
    if len(out) != problem.nc or any((kind == "joint") != (j >= 0) for _, kind, j, _ in out):
        raise RuntimeError("the problem's clearance rows are not joint windows followed by obstacle rows")
    return out


def _options_initializer(options, coarse_start: bool) -> str:
    """tk_planner_options for the ILQROptions ``options`` (the C-only fields: the NumPy reference's
    constants, and the coarse start if the package has one), from the table of options."""
    values = {**dataclasses.asdict(options), "sigma_floor": SIGMA_FLOOR, "tau_rd": TAU_RD,
              "coarse_start": coarse_start}
    return option_table.c_initializer(values, c_double)


def _planner_config(problem, rows, label, factor: int, coarse_dt: float, method: str = "optimal-adapt",
                    rnea=None) -> str:
    from ..planner.ilqr import ELASTIC, ILQROptions, terminal_curvature

    robot = problem.robot
    nca = max(problem.nc, 1)
    kinds = list(rows) or [("(none)", "none", -1, 0)]
    window_lower, window_upper = window_limits(problem)
    lines = [
        "/* planner_config.h -- generated by toolkit.codegen.export: what planner.c needs to know about the",
        f" * problem \"{_comment(label)}\" beyond problem_config.h. Included by planner.c only. */",
        "#ifndef TK_PLANNER_CONFIG_H",
        "#define TK_PLANNER_CONFIG_H",
        "",
        "#include <limits.h>",
        "#include <math.h>",
        "",
        "#include \"planner.h\"",
        "",
        f"/* the robot model \"{_comment(robot.name)}\": joint limits (rad) and velocity limits (rad/s) */",
        _c_array("static const double tk_model_lower[TK_NQ]", robot.lower, comment=True).rstrip(),
        _c_array("static const double tk_model_upper[TK_NQ]", robot.upper, comment=True).rstrip(),
        _c_array("static const double tk_model_velocity_limit[TK_NQ]", robot.velocity_limit, comment=True).rstrip(),
        "",
        "/* tk_planner_set_joint_windows intersects a window with these: the model's limits, or -inf / +inf for",
        " * a joint whose model limits the statement leaves out (Problem(model_limits=False)) */",
        _c_array("static const double tk_window_lower[TK_NQ]", window_lower, comment=True).rstrip(),
        _c_array("static const double tk_window_upper[TK_NQ]", window_upper, comment=True).rstrip(),
        "",
        *_dynamics_config(problem, rnea),
        "static const char *const tk_joint_names[TK_NQ] = {",
        *(f"    {c_string(n)}," for n in robot.joint_names),
        "};",
        "",
        "/* clearance rows: name, joint (-1: obstacle row), side (-1: lower window, +1: upper, 0: obstacle) */",
        f"static const char *const tk_row_names[{nca}] = {{",
        *(f"    {c_string(n)}," for n, _, _, _ in kinds),
        "};",
        f"static const int tk_row_joint[{nca}] = {{{', '.join(str(j) for _, _, j, _ in kinds)}}};",
        f"static const int tk_row_side[{nca}] = {{{', '.join(str(s) for _, _, _, s in kinds)}}};",
        "",
        "/* the runtime parameters (Problem.params): names, offsets into the TK_NP numbers, the statement's",
        " * values (a planner starts with them); after the named ones, the statement's numbers",
        " * (Problem.statement_numbers: the weights of the terms without a profile, the constraints' bounds) */",
        f"#define TK_PLANNER_NPARAMS {len(problem.params)}",
        f"static const char *const tk_param_names[{max(len(problem.params), 1)}] = {{"
        f"{', '.join(c_string(n) for n in problem.params) or c_string('')}}};",
        f"static const int tk_param_offsets[{len(problem.params) + 1}] = "
        f"{{{', '.join(str(k) for k in [start for start, _ in problem.param_slices.values()] + [_named_params_end(problem)])}}};",
        _c_array("static const double tk_param_defaults[TK_NP > 0 ? TK_NP : 1]",
                 problem.param_data if problem.n_params else np.zeros(1), comment=True).rstrip(),
        "",
        "/* the coarse start: factor of the coarse grid (1: none in this package), its dt = factor * TK_DT */",
        f"#define TK_PLANNER_COARSE_FACTOR {factor}",
        f"#define TK_PLANNER_COARSE_DT {c_double(coarse_dt)}  /* {coarse_dt!r} s: the coarse set's TK_DT */",
        "",
        "/* ilqr.ELASTIC: weight of a violated row's penalty model in the LQ, relative to the merit's (not an",
        " * option: the solver's tk_options.elastic) */",
        *_data_check_config(problem),
        f"#define TK_PLANNER_ELASTIC {c_double(ELASTIC)}  /* {ELASTIC!r} */",
        "",
        "/* curvature \"auto\" resolved for this problem (ilqr.terminal_curvature: on if its joint goal was",
        " * out of reach within the windows) */",
        f"#define TK_PLANNER_CURVATURE_AUTO {int(terminal_curvature(problem, ILQROptions(curvature='auto')))}",
        "",
        *_plan_config(problem, method),
        "/* tk_planner_options_error: the ranges of the table of options (toolkit.planner.options), which",
        " * ILQROptions checks too */",
        "static const char *tk_options_range_error(const tk_planner_options *o)",
        "{",
        option_table.c_range_checks(),
        "    return NULL;",
        "}",
        "",
        *_goal_config(problem),
        "/* ILQROptions() */",
        f"static const tk_planner_options tk_default_options = {_options_initializer(ILQROptions(), factor > 1)};",
        "",
        "#endif",
        "",
    ]
    return "\n".join(lines)


def _data_check_config(problem) -> list[str]:
    """planner_config.h's part for the setters' checks (planner.c, "data"): the tolerances of the
    statement's checks, each obstacle's kind and first number, which parameters are rotation goals."""
    kinds = list(shapes.SHAPES)
    offsets = np.cumsum([0] + [o.size for o in problem.obstacles]).tolist()
    rotations = {c.spec.frame_goal[2] for c in problem.costs if c.spec.frame_goal and c.spec.frame_goal[2]}
    nobs = max(len(problem.obstacles), 1)
    return [
        "/* the setters' checks (toolkit.checks, toolkit.problem.shapes; the magnitude bound in planner.h) */",
        f"#define TK_PLANNER_ROTATION_TOL {checks.ROTATION_TOL!r}",
        f"#define TK_PLANNER_UNIT_NORMAL_TOL {UNIT_NORMAL_TOL!r}",
        f"#define TK_PLANNER_CAPSULE_LENGTH_MIN {shapes.CAPSULE_LENGTH_MIN!r}",
        f"enum {{ {', '.join(f'TK_SHAPE_{k.upper()} = {i}' for i, k in enumerate(kinds))} }};",
        f"static const int tk_obstacle_kind[{nobs}] = "
        f"{{{', '.join(f'TK_SHAPE_{o.kind.upper()}' for o in problem.obstacles) or '0'}}};",
        f"static const int tk_obstacle_offset[{len(offsets)}] = {{{', '.join(str(k) for k in offsets)}}};",
        "/* 1: the parameter is the rotation goal of an orientation term (a rotation matrix, row-major) */",
        f"static const int tk_param_rotation[{max(len(problem.params), 1)}] = "
        f"{{{', '.join(str(int(n in rotations)) for n in problem.params) or '0'}}};",
        "",
    ]


def window_limits(problem) -> tuple[np.ndarray, np.ndarray]:
    """The limits Problem intersected its joint windows with: the model's, except, with
    model_limits=False, -inf / +inf for the joints without a window in joint_limits."""
    robot = problem.robot
    given = np.array([n in problem.joint_limits for n in robot.joint_names], bool)
    lower = np.where(given | (problem.lower == robot.lower), robot.lower, -np.inf)
    upper = np.where(given | (problem.upper == robot.upper), robot.upper, np.inf)
    return lower, upper


def _dynamics_config(problem, rnea=None) -> list[str]:
    """planner_config.h's part on the dynamics: the kind, and at the second order the problem's velocity
    limits (compiled into the kernels' state rows) and control limit (the default of the runtime one);
    with a remembered control at the torque level the work sizes of the generated kernel tk_rnea
    (``rnea``: its Function), which fills x0's memory."""
    kind = problem.dynamics_kind if problem.dynamics_kind in SECOND_ORDER else "kinematic"
    lines = [
        "/* the dynamics: kinematic (x = q, u = q'), acceleration (x = (q, v), u = q'') or torque (u = tau) */",
        f"#define TK_PLANNER_DYNAMICS_NAME {c_string(kind)}",
        f"#define TK_PLANNER_SECOND_ORDER {int(kind in SECOND_ORDER)}",
        f"#define TK_PLANNER_TORQUE {int(kind == 'torque')}",
    ]
    if kind in SECOND_ORDER:
        lines += [
            "/* the problem's velocity limits (rad/s): state rows |v| <= vmax in the kernels (joint_velocity), the",
            " * IK's travel and the initial path's clip; its control limit |u| <= umax (runtime data, this the default) */",
            _c_array("static const double tk_problem_velocity_limit[TK_NQ]", problem.velocity_limit, comment=True).rstrip(),
            _c_array("static const double tk_problem_control_limit[TK_NU]", problem.control_limit, comment=True).rstrip(),
        ]
    if problem.n_memory and kind == "torque":
        lines += [
            "/* x0's remembered control: RNEA(q0, v0, 0) (Problem.previous_control_at_start), by the kernel tk_rnea",
            " * of tk_dynamics.c; its work sizes */",
            *(f"#define TK_PLANNER_RNEA_SZ_{k.upper()} {int(getattr(rnea, 'sz_' + k)())}"
              for k in ("arg", "res", "iw", "w")),
        ]
    return lines + [""]


def _ik_goal_params(problem) -> tuple[str | None, str | None]:
    """The parameters of the IK's goal position and rotation (Problem._ik_task's), None where there is
    none (or no IK task)."""
    goals = problem._frame_goals()
    if problem._ik_task(goals) is None:
        return None, None
    position = next(c.spec.frame_goal[1] for c in goals if c.spec.frame_goal[1])
    return position, next((c.spec.frame_goal[2] for c in goals if c.spec.frame_goal[2]), None)


def _goal_offset(problem, which: int = 1) -> int:
    """The offset in Problem.param_data of the IK's goal position (which = 1) or rotation (2), -1
    without one."""
    name = _ik_goal_params(problem)[which - 1]
    return -1 if name is None else problem.param_slices[name][0]


def plans_on_its_own(problem, method: str) -> bool:
    """Whether the package can plan toward a new goal by itself (tk_planner_plan): the joint goal of
    an optimal-adapt problem (or, at the second order, an optimal-lqr one) comes from the IK of one
    frame's position (and rotation), which the package holds; other frame goals' joint goal (Ipopt),
    the via-points' legs of the initial path and the kinematic velocity-LQR path are not in C."""
    via_points = any(c.spec.waypoint is not None for c in problem.costs)
    in_c = method == "optimal-adapt" or problem.dynamics_kind in SECOND_ORDER
    return in_c and not via_points and _ik_goal_params(problem)[0] is not None


def _robot_kernels(problem, directory: Path) -> list[Path]:
    """tk_robot.c/.h: the kernels tk_planner_plan needs, q -> (p, J) of the goal's frame, or
    (q, R_goal) -> (p, J, r, Jr) for a pose (ik.ik_function), q -> diag M(q) (the Adapt gains,
    AdaptGains.for_robot), the clearance rows (the IK's clearance test), the obstacle and constraint
    rows with their Jacobian (the IK that keeps them, Problem._ik_clear), and the goal check of
    every solve's end (Problem.goal_check, toolkit.outcome), in CasADi's calling convention."""
    import casadi as ca

    from ..planner.ik import ik_function

    robot, nq = problem.robot, problem.nq
    frame, _, R_goal, _ = problem._ik_task(problem._frame_goals())
    q = ca.SX.sym("q", nq)
    if R_goal is None:
        p, J = ik_function(robot, frame)(q)
        ik = ca.Function("tk_robot_ik", [q], [ca.densify(p), ca.densify(J)], ["q"], ["p", "J"], {"cse": True})
    else:
        R = ca.SX.sym("R_goal", 9)
        p, J, r, Jr = ik_function(robot, frame, orientation=True)(q, R)
        ik = ca.Function("tk_robot_ik", [q, R], [ca.densify(v) for v in (p, J, r, Jr)], ["q", "R_goal"],
                         ["p", "J", "r", "Jr"], {"cse": True})
    funcs = [ik,
             ca.Function("tk_robot_mass", [q], [ca.densify(ca.diag(robot.mass_matrix()(q)))], ["q"], ["m"],
                         {"cse": True})]
    lower, upper = ca.SX.sym("lower", nq), ca.SX.sym("upper", nq)
    obstacles, params = ca.SX.sym("obstacles", problem.obstacle_data.size), ca.SX.sym("p", problem.n_params)
    x = ca.vertcat(q, ca.SX.zeros(problem.nx - nq))  # at rest, as Problem._clear tests a configuration
    funcs.append(ca.Function("tk_robot_clear", [q, lower, upper, obstacles, params],
                             [ca.densify(problem.clearance(x, lower, upper, obstacles, params))],
                             ["q", "lower", "upper", "obstacles", "p"], ["rho"], {"cse": True}))
    rows = np.flatnonzero(np.array(problem.constraint_kinds) != "joint").tolist()  # as Problem._ik_clear
    rho = problem.clearance(x, lower, upper, obstacles, params)[rows]
    funcs.append(ca.Function("tk_robot_rows", [q, lower, upper, obstacles, params],
                             [ca.densify(rho), ca.densify(ca.jacobian(rho, q))],
                             ["q", "lower", "upper", "obstacles", "p"], ["rho", "drho"], {"cse": True}))
    check = problem.goal_check  # toolkit.outcome: the frame goal's miss and its blocking rows at x_N
    if check is not None:
        ins = check.sx_in()
        funcs.append(ca.Function("tk_robot_goal_check", ins, check(*ins), check.name_in(), check.name_out(),
                                 {"cse": True}))
    cg = ca.CodeGenerator("tk_robot.c", {"with_header": True, "casadi_real": "double",
                                          "casadi_int": "long long int", "prefix": "tk_robot_"})
    for f in funcs:
        cg.add(f)
    directory.mkdir(parents=True, exist_ok=True)
    cg.generate(str(directory) + "/")
    sizes = {k: max(int(getattr(f, "sz_" + k)()) for f in funcs) for k in ("arg", "res", "iw", "w")}
    (directory / "tk_robot_sizes.h").write_text(
        "/* Generated by toolkit.codegen.export: work sizes of the tk_robot kernels. */\n"
        "#ifndef TK_ROBOT_SIZES_H\n#define TK_ROBOT_SIZES_H\n"
        + "".join(f"#define TK_ROBOT_SZ_{k.upper()} {v}\n" for k, v in sizes.items()) + "#endif\n")
    return [directory / "tk_robot.c", directory / "tk_robot.h", directory / "tk_robot_sizes.h"]


def _goal_config(problem) -> list[str]:
    """The goal check's sizes (toolkit.outcome.goal_check_function: its position and rotation goals)
    and constants; TK_GOAL_CHECK 0 for a problem without a frame goal."""
    from .. import outcome

    check = problem.goal_check
    sizes = [0, 0] if check is None else [int(check.size1_out(k)) for k in (0, 1)]
    return ["/* toolkit.outcome: is the frame goal reached at x_N, and which rows keep it away */",
            f"#define TK_GOAL_CHECK {int(check is not None)}",
            f"#define TK_GOAL_NPOSITION {sizes[0]}  /* position goals */",
            f"#define TK_GOAL_NROTATION {sizes[1]}  /* rotation goals */",
            f"#define TK_GOAL_ACTIVE_BAND {c_double(outcome.ACTIVE_BAND)}  /* m or rad, outcome.ACTIVE_BAND */",
            f"#define TK_GOAL_OPPOSING_COSINE {c_double(outcome.OPPOSING_COSINE)}  /* outcome.OPPOSING_COSINE */",
            ""]


def _plan_config(problem, method: str) -> list[str]:
    """planner_config.h's part for tk_planner_plan: whether the package plans, the goal parameter's
    offset, the IK's settings and restart draws, and the model's numbers of the Adapt gains."""
    from ..planner import adapt
    from ..planner.methods import LQR_TIME_CONSTANT, TRACKING_FREQUENCY, double_integrator_lqr_gain
    from ..planner.ik import ROW_WEIGHTS
    from ..problem.problem import JOINT_GOAL_RESTARTS

    robot, nq = problem.robot, problem.nq
    if not plans_on_its_own(problem, method):
        return ["/* tk_planner_plan: not in this package (its joint goal is not the IK of one frame's position",
                " * and rotation, it has via-points, or its method is the velocity LQR's) */",
                "#define TK_PLANNER_PLANS 0", ""]
    _, _, R_goal, rotation_weight = problem._ik_task(problem._frame_goals())
    position, rotation = _ik_goal_params(problem)
    scale = float(np.sqrt(rotation_weight))
    uniforms = np.random.default_rng(0).random((JOINT_GOAL_RESTARTS, nq))  # solve_ik's seeded restarts: the same draws
    damping = np.nan_to_num(np.asarray(robot.damping, float), nan=0.0)
    effort, vel = np.asarray(robot.effort_limit, float), np.asarray(robot.velocity_limit, float)
    usable = np.isfinite(effort) & np.isfinite(vel) & (effort > 0) & (vel > 0)
    lqr = method == "optimal-lqr"
    if problem.dynamics_kind in SECOND_ORDER:  # methods._second_order_leg's PD of the closed-loop rollout
        kp, kd = (double_integrator_lqr_gain(problem.dt, LQR_TIME_CONSTANT) if lqr
                  else (TRACKING_FREQUENCY ** 2, 2 * TRACKING_FREQUENCY))
        tracking = [
            "/* the second-order initial path: a_cmd = a_ref + kp (q_ref - q) + kd (v_ref - v) rolled out in closed",
            " * loop (tk_closed_loop); " + ("the double integrator's LQR toward (q_goal, 0) (methods.double_integrator_lqr_gain)"
                                           if lqr else "the Adapt path tracked, omega^2 and 2 omega (methods.TRACKING_FREQUENCY)") + " */",
            f"#define TK_PLAN_LQR {int(lqr)}",
            f"#define TK_PLAN_KP {c_double(kp)}  /* {float(kp)!r} */",
            f"#define TK_PLAN_KD {c_double(kd)}  /* {float(kd)!r} */",
        ]
    else:
        tracking = ["#define TK_PLAN_LQR 0"]
    return [
        "/* tk_planner_plan: the joint goal by the IK of Problem.joint_goal (toolkit.planner.ik.solve_ik with",
        f" * its defaults, respect_limits, nearest, {JOINT_GOAL_RESTARTS} seeded restarts: the draws of numpy.random.default_rng(0);",
        " * where no run reaches the goal clear of the rows, the run from x0 that keeps them, Problem._ik_clear), the",
        " * Adapt path with AdaptGains.for_robot(robot, x0) */",
        "#define TK_PLANNER_PLANS 1",
        f"#define TK_PLAN_GOAL_OFFSET {problem.param_slices[position][0]}  /* the parameter {c_string(position)} in params */",
        f"#define TK_PLAN_ROTATION_OFFSET {_goal_offset(problem, 2)}"
        + (f"  /* the parameter {c_string(rotation)} */" if rotation else "  /* no rotation goal */"),
        f"#define TK_IK_ROWS {3 if R_goal is None else 6}",
        f"#define TK_IK_ROTATION_SCALE {c_double(scale)}  /* sqrt of the rotation's weight against the position's */",
        "#define TK_IK_PULL 1e-2", "#define TK_IK_DAMPING 1e-3", "#define TK_IK_TOL 1e-6",
        "#define TK_IK_MAX_ITER 200", "#define TK_IK_POLISH 1e-3", f"#define TK_IK_RESTARTS {JOINT_GOAL_RESTARTS}",
        _c_array(f"static const double tk_ik_uniform[{JOINT_GOAL_RESTARTS} * TK_NQ]", uniforms).rstrip(),
        f"#define TK_IK_NROWS {sum(k != 'joint' for k in problem.constraint_kinds)}  /* the obstacle and constraint rows */",
        f"#define TK_IK_NSTAGES {len(ROW_WEIGHTS)}",
        "/* ik.ROW_WEIGHTS: the rows' violations' weights, one IK stage each */",
        _c_array("static const double tk_ik_row_weights[TK_IK_NSTAGES]", ROW_WEIGHTS, comment=True).rstrip(),
        f"static const unsigned char tk_robot_continuous[TK_NQ] = "
        f"{{{', '.join(str(int(v)) for v in np.asarray(robot.continuous, bool))}}};",
        _c_array("static const double tk_model_damping[TK_NQ]", damping, comment=True).rstrip(),
        _c_array("static const double tk_model_effort[TK_NQ]", effort, comment=True).rstrip(),
        f"static const unsigned char tk_adapt_usable[TK_NQ] = {{{', '.join(str(int(v)) for v in usable)}}};",
        f"#define TK_ADAPT_RATE {c_double(adapt.DEFAULT_RATE)}  /* {adapt.DEFAULT_RATE!r} */",
        f"#define TK_ADAPT_TAU_MIN {c_double(adapt.DEFAULT_TAU_MIN)}  /* {adapt.DEFAULT_TAU_MIN!r} */",
        f"#define TK_ADAPT_FALLBACK_TAU_V {c_double(adapt._FALLBACK_TAU_V)}  /* {adapt._FALLBACK_TAU_V!r} */",
        *tracking,
        "",
    ]


def _comment(text: str) -> str:
    return str(text).replace("*/", "* /")


def _problem_data_h(problem, name, method) -> str:
    N, nq = problem.N, problem.nq
    return f"""/* problem_data.h -- the exported problem "{_comment(name)}" ({_comment(method)}): its data as C arrays.
 *
 * Generated by toolkit.codegen.export. Every value is the double the Python toolkit used
 * (problem_data.c writes them as C99 hexadecimal literals: exact). tk_bundled_create() makes a
 * planner for this problem, ready to solve; applications with their own data need only planner.h.
 */
#ifndef TK_PROBLEM_DATA_H
#define TK_PROBLEM_DATA_H

#include "planner.h"

#ifdef __cplusplus
extern "C" {{
#endif

#define TK_BUNDLED_N {N}       /* horizon: N = T / dt stages */
#define TK_BUNDLED_NQ {nq}
#define TK_BUNDLED_NC {problem.nc}
#define TK_BUNDLED_NOBS {len(problem.obstacles)}
#define TK_BUNDLED_GOAL_OFFSET {_goal_offset(problem)}  /* the IK's goal position in tk_bundled_params (-1: none) */
#define TK_BUNDLED_ROTATION_OFFSET {_goal_offset(problem, 2)}  /* its rotation goal, row-major (-1: none) */

extern const char tk_bundled_problem[];    /* problem name */
extern const char tk_bundled_method[];     /* "optimal-adapt": reference = initial nominal = the Adapt path */
extern const char tk_bundled_robot[];
extern const double tk_bundled_T;          /* s, horizon (dt = TK_DT is compiled in) */

extern const double tk_bundled_q0[TK_NQ];          /* start configuration, rad */
extern const double tk_bundled_x0[TK_NX_DYNAMICS]; /* start state: q0 (kinematic), (q0, v0) at the second order
                                                      (the dynamics' state: tk_planner_set_x0 fills the memory
                                                      of a control-change term) */
extern const double tk_bundled_params[TK_NP > 0 ? TK_NP : 1]; /* the runtime parameters (planner_config.h names them) */
extern const double tk_bundled_q_goal[TK_NQ];      /* joint goal of the terminal cost (IK of the goal) */
extern const double tk_bundled_lower[TK_NQ];       /* joint windows (model limits tightened), rad */
extern const double tk_bundled_upper[TK_NQ];
extern const double tk_bundled_velocity_limit[TK_NQ]; /* rad/s (INFINITY: none) */
extern const double tk_bundled_control_limit[TK_NU]; /* |u| <= it: the velocity limits (kinematic), the efforts
                                                        (torque level), INFINITY: none */
extern const double tk_bundled_obstacles[TK_NOBS_DATA > 0 ? TK_NOBS_DATA : 1]; /* each obstacle's numbers, m */
extern const double tk_bundled_sqrt_w[TK_NW > 0 ? TK_BUNDLED_N * TK_NW : 1]; /* sqrt(w profile(t_i)) per stage */
extern const double tk_bundled_x_ref[(TK_BUNDLED_N + 1) * TK_NX]; /* reference path, stage-major */
extern const double tk_bundled_u_ref[TK_BUNDLED_N * TK_NU];
extern const double tk_bundled_xs_init[(TK_BUNDLED_N + 1) * TK_NX]; /* initial nominal (the solver uses */
extern const double tk_bundled_us_init[TK_BUNDLED_N * TK_NU];       /* the rollout of us_init from x0) */

/* Cost weights (docs/method.md, 'The problem'). w_x0, w_xmin, w_p0 enter through tk_bundled_sqrt_w; w_du, w_u, w_T, w_q
 * as their square roots at the end of the runtime parameters (tk_bundled_params, after the named
 * ones: Problem.statement_numbers) and are listed here for information. */
typedef struct {{
    double w_x0, w_xmin, w_p0, w_du, w_u, w_T, w_q;
}} tk_bundled_weights_t;
extern const tk_bundled_weights_t tk_bundled_weights;

extern const tk_planner_options tk_bundled_options; /* the options of the export */

/* Set every datum of the bundled problem on p (created with N = TK_BUNDLED_N): options, x0, goal,
 * joint goal, windows, velocity limits (kinematic) or control limit (second order), obstacles, stage
 * weights, reference, initial controls.
 * Returns TK_PLANNER_OK or the first setter's error. */
int tk_bundled_load(tk_planner *p);

/* tk_planner_create(TK_BUNDLED_N, &tk_bundled_options) + tk_bundled_load; NULL on failure. */
tk_planner *tk_bundled_create(void);

#ifdef __cplusplus
}}
#endif

#endif
"""


def _problem_data_c(problem, name, method, options, xs_ref, us_ref, factor: int) -> str:
    w = problem.weights
    # at the second order the velocity limits are compiled into the kernels' rows; the control limit is data
    limit_line = ("if ((e = tk_planner_set_control_limit(p, tk_bundled_control_limit))) return e;"
                  if problem.dynamics_kind in SECOND_ORDER else
                  "if ((e = tk_planner_set_velocity_limit(p, tk_bundled_velocity_limit))) return e;")
    obstacles = problem.obstacle_data
    parts = [
        f"/* problem_data.c -- generated by toolkit.codegen.export: the data of \"{_comment(name)}\" "
        f"({_comment(method)}).",
        f" * N = {problem.N}, dt = {problem.dt!r} s, T = {problem.T!r} s, robot {_comment(problem.robot.name)}.",
        " * Doubles are C99 hexadecimal literals (float.hex: exact); small arrays show repr() values. */",
        "#include \"problem_data.h\"",
        "",
        "#include <math.h>",
        "",
        f"const char tk_bundled_problem[] = {c_string(name)};",
        f"const char tk_bundled_method[] = {c_string(method)};",
        f"const char tk_bundled_robot[] = {c_string(problem.robot.name)};",
        f"const double tk_bundled_T = {c_double(problem.T)};  /* {problem.T!r} */",
        "",
        _c_array("const double tk_bundled_q0[TK_NQ]", problem.q0, comment=True),
        _c_array("const double tk_bundled_x0[TK_NX_DYNAMICS]", problem.x0[:problem.nx_dynamics], comment=True),
        _c_array("const double tk_bundled_params[TK_NP > 0 ? TK_NP : 1]",
                 problem.param_data if problem.n_params else np.zeros(1), comment=True),
        _c_array("const double tk_bundled_q_goal[TK_NQ]", problem.q_goal, comment=True),
        _c_array("const double tk_bundled_lower[TK_NQ]", problem.lower, comment=True),
        _c_array("const double tk_bundled_upper[TK_NQ]", problem.upper, comment=True),
        _c_array("const double tk_bundled_velocity_limit[TK_NQ]", problem.velocity_limit, comment=True),
        _c_array("const double tk_bundled_control_limit[TK_NU]", problem.control_limit, comment=True),
        _c_array("const double tk_bundled_obstacles[TK_NOBS_DATA > 0 ? TK_NOBS_DATA : 1]", obstacles,
                 comment=obstacles.size > 0),
        "const tk_bundled_weights_t tk_bundled_weights = {",
        *(f"    .{f.name:<6} = {c_double(getattr(w, f.name))},  /* {getattr(w, f.name)!r} */"
          for f in dataclasses.fields(w)),
        "};",
        "",
        f"const tk_planner_options tk_bundled_options = {_options_initializer(options, factor > 1)};",
        "",
        _c_array("const double tk_bundled_sqrt_w[TK_NW > 0 ? TK_BUNDLED_N * TK_NW : 1]",
                 problem.stage_weights() if problem.n_profiled else np.zeros(1)),
        _c_array("const double tk_bundled_x_ref[(TK_BUNDLED_N + 1) * TK_NX]", problem.x_ref, per_line=problem.nx),
        _c_array("const double tk_bundled_u_ref[TK_BUNDLED_N * TK_NU]", problem.u_ref, per_line=problem.nu),
        _c_array("const double tk_bundled_xs_init[(TK_BUNDLED_N + 1) * TK_NX]", xs_ref, per_line=problem.nx),
        _c_array("const double tk_bundled_us_init[TK_BUNDLED_N * TK_NU]", us_ref, per_line=problem.nu),
        """int tk_bundled_load(tk_planner *p)
{
    int e;
    if (!p || tk_planner_horizon(p) != TK_BUNDLED_N) return TK_PLANNER_EINVAL;
    if ((e = tk_planner_set_options(p, &tk_bundled_options))) return e;
    if ((e = tk_planner_set_x0(p, tk_bundled_x0))) return e;
    if ((e = tk_planner_set_params(p, tk_bundled_params))) return e;
    if ((e = tk_planner_set_joint_goal(p, tk_bundled_q_goal))) return e;
    if ((e = tk_planner_set_joint_windows(p, tk_bundled_lower, tk_bundled_upper))) return e;
    """ + limit_line + """
    if ((e = tk_planner_set_obstacles(p, tk_bundled_obstacles))) return e;
    if ((e = tk_planner_set_stage_weights(p, tk_bundled_sqrt_w))) return e;
    if ((e = tk_planner_set_reference(p, tk_bundled_x_ref, tk_bundled_u_ref))) return e;
    return tk_planner_set_initial_controls(p, tk_bundled_us_init);
}

tk_planner *tk_bundled_create(void)
{
    tk_planner *p = tk_planner_create(TK_BUNDLED_N, &tk_bundled_options);
    if (p && tk_bundled_load(p) != TK_PLANNER_OK) {
        tk_planner_destroy(p);
        return NULL;
    }
    return p;
}
""",
    ]
    return "\n".join(parts)


# -- export --------------------------------------------------------------------------------------

def export_package(problem, out_dir, method: str = "optimal-adapt", *, name: str | None = None,
                   reference_backend: str | None = None, coarse_dt: float | None = COARSE_DT,
                   **options) -> ExportedPackage:
    """Write the standalone C package of ``problem`` solved by ``method`` into ``out_dir``.

    ``problem``: a :class:`toolkit.Problem`, or a name in problems/ or a .py path (loaded with
    :func:`toolkit.problem.registry.load_problem`, no overrides). ``method``: ``optimal-adapt``
    (default) or ``optimal-lqr``; its initial path becomes the reference and the initial nominal,
    as in :func:`toolkit.methods.plan`. ``options``: fields of
    :class:`~toolkit.planner.ilqr.ILQROptions`, bundled as ``tk_bundled_options``. ``name``: the
    problem's label in the package (default: the problem name, or ``<robot>_problem``).

    ``reference_backend``: which implementation computes the Adapt initial path (and, at the second
    order, its closed-loop rollout through the dynamics): ``"c"`` (the C backend's loops, as
    ``plan(..., backend="c")``, the default of :func:`plan`; needs the C compiler
    once, the library is cached), ``"python"`` (NumPy; no compiler), or None (default): ``"c"`` if the
    C backend builds, else ``"python"``. The choice is recorded in manifest.json. (The two agree to
    about 1e-12, bitwise on the bundled problems.)

    A second-order problem (``dynamics="acceleration"`` or ``"torque"``) exports likewise, and so does
    a problem with a control-change term (terms.control_change: x = (x_dyn, u_prev); the package's
    tk_planner_set_x0 takes x_dyn and fills u_prev as Problem.previous_control_at_start); a problem
    with its own dynamics Function raises NotImplementedError (the package has no initial path for it).

    ``coarse_dt``: the coarse start, as in :func:`~toolkit.methods.plan` (none at the second order nor
    with a control-change term). When the problem's
    grid admits one (factor f >= 2), the package also holds the kernels of the grid f * dt
    (``src/coarse/``, C names ``tkc_``, against which the core is compiled a second time) and
    ``tk_planner_solve`` first solves there, as ``plan()`` does; ``coarse_start = 0`` in the options
    turns it off at run time. None or 0: no coarse grid in the package.

    Apart from that, only CasADi code generation runs. Existing files of the package are overwritten;
    other files in ``out_dir`` are left alone.
    """
    from .. import __version__, outcome
    from ..planner.ilqr import ILQROptions
    from ..planner.methods import initial_path
    from ..problem.registry import load_problem

    import casadi as ca

    t0 = time.perf_counter()
    if method not in METHODS:
        raise ValueError(f"cannot export method {method!r}; exportable methods are: {', '.join(METHODS)}")
    out = Path(out_dir)
    if out.exists() and not out.is_dir():  # before any work
        raise ValueError(f"export folder {out} exists and is not a folder")
    settings = ILQROptions.from_options(options, "the exported planner")
    if isinstance(problem, (str, os.PathLike)):
        label = name or Path(str(problem)).stem
        problem = load_problem(str(problem))
    else:
        label = name or f"{problem.robot.name}_problem"
    # with a remembered control a kinematic problem is not x+ = x + dt u (is_kinematic), but the package has its path
    if problem.dynamics_kind not in ("kinematic", *SECOND_ORDER) and not gen.is_kinematic(problem):
        raise NotImplementedError("export of a problem with its own dynamics Function is not written (the package "
                                  "computes the initial path of kinematic, acceleration- and torque-level problems "
                                  "only); plan it with backend='c'")

    loop, closed_loop, reference_backend = _initial_path_loops(problem, method, settings, reference_backend)
    xs_ref, us_ref = initial_path(problem, method, loop=loop, closed_loop=closed_loop)
    solved = problem.with_reference(xs_ref, us_ref)
    rows = row_structure(solved)

    src = out / "src"
    src.mkdir(parents=True, exist_ok=True)
    written: list[Path] = []

    sources = gen.generate(solved, src / "problem")
    written += sources.files
    written += _robot_kernels(solved, src / "problem")
    # plan()'s coarse start prolongs paths of x+ = x + dt u (Problem.kinematic): none at the second
    # order, nor with a remembered control
    factor = coarse.factor(solved.N, solved.dt, coarse_dt) if solved.kinematic else 1
    coarse_grid = solved.coarsened(factor) if factor > 1 else solved
    if factor > 1:
        written += gen.generate(coarse_grid, src / "coarse", prefix="tkc_").files
    core_sources, core_headers = core_files()
    for f in core_sources + core_headers:
        shutil.copy(gen.CSRC / f, src / f)
        written.append(src / f)

    values = {"PROBLEM": label, "PROJECT": "tk_planner_" + re.sub(r"\W", "_", label), "METHOD": method,
              "TOOLKIT_VERSION": __version__, "CASADI_VERSION": ca.__version__, "NQ": solved.nq, "NC": solved.nc,
              "NOBS": len(solved.obstacles), "DT": repr(solved.dt), "NX": solved.nx, "NU": solved.nu,
              "NX_DYNAMICS": solved.nx_dynamics,
              "DYNAMICS": solved.dynamics_kind if solved.dynamics_kind in SECOND_ORDER else "kinematic", "N": solved.N, "T": repr(solved.T),
              "ROBOT": solved.robot.name, "EXECUTABLE": EXECUTABLE,
              "CORE_SOURCES": "\n".join(f"  src/{f}" for f in core_sources),
              "GOAL_TOLERANCE": repr(outcome.GOAL_TOLERANCE),  # a decimal literal that reads as the same double
              "GOAL_ROTATION_TOLERANCE": repr(outcome.GOAL_ROTATION_TOLERANCE),
              "COARSE_FACTOR": factor, "COARSE_DT": repr(coarse_grid.dt),
              "COARSE_CMAKE": _COARSE_CMAKE.format(phases="\n".join(f"  src/{f}" for f in core_phases()))
              if factor > 1 else "",
              "CORE_LIST": ", ".join(f"`src/{f}`" for f in core_sources + core_headers),
              "OPTIONS_FIELDS": option_table.c_struct_fields(),
              "MAGNITUDE_MAX": f"{RUNTIME_MAGNITUDE_MAX:.0e}".replace("e+0", "e"), "UNIT_NORMAL_TOL": repr(UNIT_NORMAL_TOL),
              "ROTATION_TOL": repr(checks.ROTATION_TOL),
              "CAPSULE_LENGTH_MIN": repr(shapes.CAPSULE_LENGTH_MIN),
              "OPTIONS": ", ".join(f"{k}={v!r}" for k, v in sorted(options.items())) or "the defaults",
              "ROWS": "\n".join(f"| {c} | `{n}` | {kind} |" for c, (n, kind, _, _) in enumerate(rows))
              or "| - | (none) | - |"}

    def write(path: Path, text: str):
        path.write_text(text)
        written.append(path)

    write(src / "planner.h", _fill("planner.h", values))
    write(src / "planner.c", _fill("planner.c", values))
    write(src / "planner_config.h",
          _planner_config(solved, rows, label, factor, coarse_grid.dt, method, sources.functions["tk_rnea"]))
    write(src / "problem_data.h", _problem_data_h(solved, label, method))
    write(src / "problem_data.c", _problem_data_c(solved, label, method, settings, xs_ref, us_ref, factor))
    for template in ("CMakeLists.txt", "main.c", "alloc_count.c", "README.md"):
        write(out / template, _fill(template, values))

    manifest = {
        "problem": label, "method": method, "reference_backend": reference_backend,
        "coarse_start": {"factor": factor, "dt": coarse_grid.dt} if factor > 1 else None,
        "options": dataclasses.asdict(settings),
        "options_given": {k: v for k, v in sorted(options.items())},
        "description": solved.describe(), "constraint_rows": [n for n, *_ in rows],
        "toolkit_version": __version__, "casadi_version": ca.__version__,
        "structure": {k: (v.tolist() if isinstance(v, np.ndarray) else v) for k, v in sources.structure.items()},
        "files": {str(p.relative_to(out)): hashlib.sha256(p.read_bytes()).hexdigest() for p in written},
    }
    write(out / "manifest.json", json.dumps(manifest, indent=2) + "\n")
    return ExportedPackage(out, written, label, method, solved, settings, (xs_ref, us_ref),
                           time.perf_counter() - t0)


_COARSE_CMAKE = """
# the coarse start: the solver core compiled a second time, against the coarse grid's kernels
# (src/coarse: its problem_config.h renames the core's public and internal names to tkc_), linked into
# tk_planner; linalg.c and adapt.c depend on no problem and are linked once
add_library(tk_coarse OBJECT src/coarse/tk_kernels.c src/coarse/tk_dynamics.c
{phases})
target_include_directories(tk_coarse PRIVATE src/coarse src)
target_sources(tk_planner PRIVATE $<TARGET_OBJECTS:tk_coarse>)
"""


def _initial_path_loops(problem, method, settings, backend):
    """(loop, closed_loop for initial_path, backend name): the C backend's Adapt loop and, at the
    second order, its closed-loop rollout (tk_closed_loop), as plan() computes the initial path."""
    if backend not in (None, "c", "python"):
        raise ValueError(f"reference_backend must be 'c', 'python' or None, got {backend!r}")
    second_order = problem.dynamics_kind in SECOND_ORDER
    if (method != "optimal-adapt" and not second_order) or backend == "python":
        return None, None, "python"
    from .build import CSolver

    try:
        solver = CSolver(problem, settings)
    except RuntimeError:  # no usable C compiler
        if backend == "c":
            raise
        return None, None, "python"
    loop = getattr(solver, "adapt_loop", None)
    if loop is None:  # a toolkit whose C backend has no Adapt loop: plan() uses NumPy's
        return None, None, "python"
    return loop, (solver.closed_loop if second_order else None), "c"


# -- build and run ----------------------------------------------------------------------------------

def build_package(directory, build_dir=None, *, sanitize: bool = False, count_allocs: bool | None = None,
                  cmake: str | None = None, jobs: int | None = None, extra_args=()) -> BuiltPackage:
    """Configure and build an exported package with CMake; returns the example's path and the times.

    ``build_dir`` defaults to ``directory/build``; ``sanitize`` sets ``-DTK_SANITIZE=ON``;
    ``count_allocs`` sets ``TK_COUNT_ALLOCS`` (None: the package's default, ON on Linux).
    """
    directory = Path(directory)
    build_dir = Path(build_dir) if build_dir is not None else directory / "build"
    cmake = cmake or shutil.which("cmake")
    if not cmake:
        raise RuntimeError("cmake not found on PATH")
    args = [f"-DTK_SANITIZE={'ON' if sanitize else 'OFF'}"]
    if count_allocs is not None:
        args.append(f"-DTK_COUNT_ALLOCS={'ON' if count_allocs else 'OFF'}")
    args += list(extra_args)
    t0 = time.perf_counter()
    _run([cmake, "-S", str(directory), "-B", str(build_dir), *args], "configuring")
    t1 = time.perf_counter()
    _run([cmake, "--build", str(build_dir), "--parallel", str(jobs or os.cpu_count() or 1)], "building")
    t2 = time.perf_counter()
    exe = build_dir / EXECUTABLE
    if not exe.is_file():
        raise RuntimeError(f"the build produced no {exe}")
    return BuiltPackage(exe, build_dir, t1 - t0, t2 - t1, {"sanitize": sanitize, "count_allocs": count_allocs})


def _run(cmd, what):
    proc = subprocess.run(cmd, capture_output=True, text=True)
    if proc.returncode != 0:
        raise RuntimeError(f"{what} the exported package failed ({' '.join(cmd)}):\n{proc.stdout}\n{proc.stderr}")
    return proc


def run_example(executable, repeats: int = 1, prefix=(), env=None, timeout: float | None = 600) -> dict:
    """Run the package's example (optionally under ``prefix``, e.g. valgrind) and parse its JSON.

    The returned dict has the example's JSON plus ``_returncode`` and ``_stderr``; it raises if the
    output is not JSON.
    """
    cmd = [*prefix, str(executable), str(int(repeats))]
    proc = subprocess.run(cmd, capture_output=True, text=True, env=env, timeout=timeout)
    try:
        out = json.loads(proc.stdout)
    except json.JSONDecodeError as exc:
        raise RuntimeError(f"{' '.join(cmd)} printed no JSON (exit {proc.returncode}):\n"
                           f"{proc.stdout[-2000:]}\n{proc.stderr[-4000:]}") from exc
    out["_returncode"], out["_stderr"] = proc.returncode, proc.stderr
    return out
