"""Generated part of the C backend: the per-stage kernels of one problem (docs/method.md, 'Implementation').

Only what varies from problem to problem is generated; the solver core is the hand-written C of
``toolkit/codegen/csrc/`` (its phase files, build.CORE_PHASES, and ``linalg.c``), specialised at
compile time by the generated ``problem_config.h``.

Two CasADi :class:`~casadi.CodeGenerator` runs emit the kernels below, built from the problem's own Functions (the same expressions the NumPy backend
linearises, see :mod:`toolkit.planner.linearize`). Every output is dense and every matrix is
written **row-major** (CasADi is column-major, so the generator emits the transpose).
``tk_dynamics.c/.h`` holds the three kernels of the robot and its dynamics alone (DYNAMICS_KERNELS:
the same for every statement on that robot, dynamics level and dt, and at the torque level, with
ABA's derivatives, the largest part to compile: build.py caches their object apart), ``tk_kernels.c/.h``
the others:

================== ====================================== ==========================================
kernel             inputs                                 outputs
================== ====================================== ==========================================
tk_stage_gn        x, u, x_ref, u_ref, sqrt_w, p          l, q (nx), Q (nx, nx), r (nu), R (nu, nu),
                                                          P (nu, nx): the Gauss-Newton blocks of
                                                          l = 1/2 ||r_i||^2 (linearize.stage_model)
tk_terminal_gn     x, p, q_goal                           phi, q_N, Q_N (Gauss-Newton), C_N (nx, nx):
                                                          the residual's curvature
                                                          (linearize.terminal_model)
tk_clearance_jac   x, lower, upper, obstacles, p          rho (nc), drho/dx (nc, nx)
tk_clearance       x, lower, upper, obstacles, p          rho (nc)
tk_input_rows_jac  x, u, p                               rho (ni), F = drho/dx (ni, nx), E = drho/du
                                                          (ni, nu): the mixed constraints' input rows
tk_input_rows      x, u, p                                rho (ni)
tk_input_rows_curv x, u, p, lam                           H (nx + nu square): the curvature -sum lam_k
                                                          d2rho_k/d(x, u)2 of the input rows with
                                                          multipliers lam (ni)
                                                          (linearize.input_rows_curvature)
tk_stage_cost      x, u, x_ref, u_ref, sqrt_w, p          l (line search)
tk_terminal_cost   x, p, q_goal                           phi (line search)
tk_dynamics        x, u                                   x+ = f(x, u) (used unless TK_KINEMATIC)
tk_dynamics_jac    x, u                                   A = df/dx (nx, nx), B = df/du (nx, nu)
                                                          (used unless TK_KINEMATIC)
tk_rnea            q, v, a                                tau = RNEA(q, v, a) (nq): the computed
                                                          torque of a second-order initial path
                                                          (tk_closed_loop)
================== ====================================== ==========================================

Where the dynamics are x+ = x + dt u (:func:`is_kinematic` checks the problem's ``dynamics``
Function for that structure: A = I, B = dt I, no defect), the core takes its specialised path
(TK_KINEMATIC 1) and does not call the two dynamics kernels; ``-DTK_KINEMATIC=0`` runs the general
path on such a problem (the tests compare the two).
p is the problem's runtime parameters (Problem.param_data: goals, rotations, the user's
parameters), sqrt_w the profiled running terms' weights at the stage (Problem.stage_weights()).
``problem_config.h`` carries the dimensions (TK_NQ, TK_NX, TK_NU, TK_NC, TK_NOBS obstacles, TK_NOBS_DATA
numbers of them, TK_NP parameters, TK_NW profiled terms, TK_NI input rows of the mixed constraints),
dt, the kernels' work sizes, and the
structure read off the CasADi sparsity patterns:

- TK_P_ZERO: the cross Hessian P is structurally zero (the core skips it);
- TK_R_CONST: R is the same at every stage (a function of the parameters p alone, e.g. the
  weights of the control terms, Problem.statement_numbers): the core computes it at stage 0 of each
  linearisation instead of storing it per stage; TK_R_DIAG: R is structurally diagonal; with mixed constraints (TK_NI > 0) none
  of the three: the model adds the input rows' curvature to Q, R and P (tk_input_rows_curv);
- tk_drho_const: the clearance rows whose Jacobian is constant (joint windows, +-e_j);
- tk_row_window_joint: the joint of each window row (-1 for the others), whose velocity rows are
  parallel to it (ProjectedILQR._one_per_input; kinematic problems only);
- tk_drho_ptr / tk_drho_col / tk_drho_times: the structurally non-zero columns of each clearance
  row (a joint-window row has one), used for the predicted clearances and the projection.

Every flag can be overridden with ``-D`` (``build_library(..., defines=...)``) to force the
generic code path; the tests do so.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass, field
from pathlib import Path

import casadi as ca
import numpy as np

from ..planner.linearize import input_rows_curvature, stage_model, terminal_model

KERNELS = ("tk_stage_gn", "tk_terminal_gn", "tk_clearance_jac", "tk_clearance", "tk_input_rows_jac",
           "tk_input_rows", "tk_input_rows_curv", "tk_stage_cost", "tk_terminal_cost", "tk_dynamics",
           "tk_dynamics_jac", "tk_rnea")
"""Names of the generated C functions (CasADi's calling convention, see the CasADi C API)."""

DYNAMICS_KERNELS = ("tk_dynamics", "tk_dynamics_jac", "tk_rnea")
"""The kernels of tk_dynamics.c (module docstring); the others are in tk_kernels.c."""

CSRC = Path(__file__).resolve().parent / "csrc"
"""The hand-written solver core."""


@dataclass
class GeneratedSources:
    """What :func:`generate` wrote (or a cache entry holds): file paths and the facts the build and the
    wrapper need."""

    directory: Path
    files: list[Path]        # generated files (GENERATED_FILES)
    structure: dict          # see kernel_functions
    nq: int
    nc: int
    n_obs: int
    dt: float
    problem: object = field(repr=False, default=None)
    prefix: str = "tk_"

    @functools.cached_property
    def functions(self) -> dict:
        """Kernel name -> the CasADi Function that was generated (built again from the problem for a
        library found in the cache, which generated nothing)."""
        return kernel_functions(self.problem, self.prefix)[0]


def is_kinematic(problem) -> bool:
    """Whether the problem's dynamics are x+ = x + dt u (A = I, B = dt I, constant, no defect): the
    structure of the core's specialised path. Constant Jacobians make f affine, so its defect
    f - x - dt u is the same everywhere: checked at x = u = 0 (to 1e-12)."""
    nx, nu = problem.nx, problem.nu
    if nx != nu:
        return False
    x, u = ca.SX.sym("x", nx), ca.SX.sym("u", nu)
    f = problem.dynamics(x, u)
    A, B = ca.jacobian(f, x), ca.jacobian(f, u)
    if not (A.is_constant() and B.is_constant()):
        return False
    defect = np.array(ca.Function("defect", [x, u], [f])(np.zeros(nx), np.zeros(nu)))
    return bool(np.allclose(defect, 0, atol=1e-12) and np.allclose(np.array(ca.evalf(A)), np.eye(nx), atol=1e-14)
                and np.allclose(np.array(ca.evalf(B)), problem.dt * np.eye(nx), atol=1e-14))


def kernel_functions(problem, prefix: str = "tk_") -> tuple[dict, dict]:
    """The CasADi Functions of the kernels (see the module table), keyed by their names in KERNELS and
    named with ``prefix`` in place of ``tk_``, and the structure the core uses:
    ``p_zero`` (P structurally zero), ``r_const`` (R the same at every stage), ``r_diag`` (R
    structurally diagonal), ``drho_cols`` (structurally non-zero columns of each clearance row) and
    ``kinematic`` (:func:`is_kinematic`)."""
    nq, nx, nu = problem.nq, problem.nx, problem.nu
    x, u = ca.SX.sym("x", nx), ca.SX.sym("u", nu)
    x_ref, u_ref = ca.SX.sym("x_ref", nx), ca.SX.sym("u_ref", nu)
    sqrt_w, p, q_goal = ca.SX.sym("sqrt_w", problem.n_profiled), ca.SX.sym("p", problem.n_params), ca.SX.sym("q_goal", nq)
    lower, upper = ca.SX.sym("lower", nq), ca.SX.sym("upper", nq)
    obstacles = ca.SX.sym("obstacles", problem.obstacle_data.size)
    opts = {"cse": True}

    def dense_rowmajor(M):
        # CasADi stores column-major: the transpose's storage is M row-major
        return ca.densify(M.T)

    stage_in, stage_names = [x, u, x_ref, u_ref, sqrt_w, p], ["x", "u", "x_ref", "u_ref", "sqrt_w", "p"]
    l, q, Q, r, R, P = stage_model(problem, x, u, x_ref, u_ref, sqrt_w, p)
    p_zero = P.nnz() == 0 or all(ca.is_equal(P.nz[k], 0) for k in range(P.nnz()))
    r_const = not ca.depends_on(R, ca.vertcat(x, u, x_ref, u_ref, sqrt_w))  # of p alone
    rows, cols = R.sparsity().get_triplet()
    r_diag = all(a == b for a, b in zip(rows, cols))
    if problem.ni:  # the input rows' curvature enters Q, R and P (ProjectedILQR._model)
        p_zero, r_const, r_diag = False, False, False
    funcs = {}
    funcs["tk_stage_gn"] = ca.Function(
        prefix + "stage_gn", stage_in,
        [ca.densify(l), ca.densify(q), dense_rowmajor(Q), ca.densify(r), dense_rowmajor(R), dense_rowmajor(P)],
        stage_names, ["l", "q", "Q", "r", "R", "P"], opts)
    phi, qN, QN, CN = terminal_model(problem, x, p, q_goal)
    funcs["tk_terminal_gn"] = ca.Function(
        prefix + "terminal_gn", [x, p, q_goal],
        [ca.densify(phi), ca.densify(qN), dense_rowmajor(QN), dense_rowmajor(CN)],
        ["x", "p", "q_goal"], ["phi", "q_N", "Q_N", "C_N"], opts)
    clear_in, clear_names = [x, lower, upper, obstacles, p], ["x", "lower", "upper", "obstacles", "p"]
    rho = problem.clearance(x, lower, upper, obstacles, p)
    drho = problem.clearance_jacobian(x, lower, upper, obstacles, p)
    funcs["tk_clearance_jac"] = ca.Function(prefix + "clearance_jac", clear_in, [ca.densify(rho), dense_rowmajor(drho)],
                                            clear_names, ["rho", "drho"], opts)
    funcs["tk_clearance"] = ca.Function(prefix + "clearance", clear_in, [ca.densify(rho)], clear_names, ["rho"], opts)
    input_in, input_names = [x, u, p], ["x", "u", "p"]
    rho_u = problem.input_rows(x, u, p)
    F, E = problem.input_rows_jacobian(x, u, p)
    funcs["tk_input_rows_jac"] = ca.Function(prefix + "input_rows_jac", input_in,
                                             [ca.densify(rho_u), dense_rowmajor(F), dense_rowmajor(E)],
                                             input_names, ["rho", "F", "E"], opts)
    funcs["tk_input_rows"] = ca.Function(prefix + "input_rows", input_in, [ca.densify(rho_u)], input_names, ["rho"],
                                         opts)
    lam = ca.SX.sym("lam", problem.ni)
    funcs["tk_input_rows_curv"] = ca.Function(prefix + "input_rows_curv", input_in + [lam],
                                              [dense_rowmajor(input_rows_curvature(problem, x, u, p, lam))],
                                              input_names + ["lam"], ["H"], opts)
    funcs["tk_stage_cost"] = ca.Function(prefix + "stage_cost", stage_in,
                                         [ca.densify(problem.stage_cost(*stage_in))], stage_names, ["l"], opts)
    funcs["tk_terminal_cost"] = ca.Function(prefix + "terminal_cost", [x, p, q_goal],
                                            [ca.densify(problem.terminal_cost(x, p, q_goal))],
                                            ["x", "p", "q_goal"], ["phi"], opts)
    kinematic = is_kinematic(problem)
    # generated for every problem (a kinematic one's are a few lines): -DTK_KINEMATIC=0 then runs the
    # general path on it, which the tests compare with the specialised one
    f = problem.dynamics(x, u)
    funcs["tk_dynamics"] = ca.Function(prefix + "dynamics", [x, u], [ca.densify(f)], ["x", "u"], ["x_next"], opts)
    funcs["tk_dynamics_jac"] = ca.Function(prefix + "dynamics_jac", [x, u],
                                           [dense_rowmajor(ca.jacobian(f, x)), dense_rowmajor(ca.jacobian(f, u))],
                                           ["x", "u"], ["A", "B"], opts)
    qs, vs, acc = ca.SX.sym("q", nq), ca.SX.sym("v", nq), ca.SX.sym("a", nq)
    funcs["tk_rnea"] = ca.Function(prefix + "rnea", [qs, vs, acc], [ca.densify(problem.robot.rnea()(qs, vs, acc))],
                                   ["q", "v", "a"], ["tau"], opts)
    rows, cols = drho.sparsity().get_triplet()
    drho_cols = [sorted(int(c) for r_, c in zip(rows, cols) if r_ == k) for k in range(problem.nc)]
    drho_const = [bool(drho[k, :].is_constant()) for k in range(problem.nc)]  # joint rows: +-e_j
    # a window row is parallel to its joint's velocity row only where B = dt I: the rule of
    # ProjectedILQR.parallel (Problem.kinematic), which C must share to repeat NumPy's run
    window_joint = list(problem.constraint_joints) if problem.kinematic else [-1] * problem.nc
    structure = {"p_zero": bool(p_zero), "r_const": bool(r_const), "r_diag": bool(r_diag), "drho_cols": drho_cols,
                 "drho_const": drho_const, "window_joint": window_joint, "kinematic": kinematic}
    return funcs, structure


def generate(problem, directory, prefix: str = "tk_") -> GeneratedSources:
    """Write ``tk_kernels.c``, ``tk_kernels.h`` and ``problem_config.h`` for ``problem`` into ``directory``.

    ``prefix``: the kernels' C names start with it instead of ``tk_``. With another prefix,
    ``problem_config.h`` also renames the core's public names (tk_create ... tk_solve, the workspace
    type) to that prefix, so that the core compiled against this set links beside the core compiled
    against the problem's own set (the exported package's coarse start, :mod:`.export`)."""
    directory = Path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    funcs, structure = kernel_functions(problem, prefix)
    for unit, names in (("kernels", [k for k in KERNELS if k not in DYNAMICS_KERNELS]), ("dynamics", DYNAMICS_KERNELS)):
        cg_opts = {"with_header": True, "casadi_real": "double", "casadi_int": "long long int"}
        if prefix != "tk_":  # CasADi's helpers are named after the file (tk_kernels_...) unless prefixed
            cg_opts["prefix"] = prefix + unit
        cg = ca.CodeGenerator(f"tk_{unit}.c", cg_opts)
        for name in names:
            cg.add(funcs[name])
        cg.generate(str(directory) + "/")
    n_obs = len(problem.obstacles)
    sz = {k: max(int(getattr(f, "sz_" + k)()) for f in funcs.values()) for k in ("arg", "res", "iw", "w")}
    config = _config_header(problem, n_obs, structure, sz, prefix)
    (directory / "problem_config.h").write_text(config)
    files = [directory / name for name in GENERATED_FILES]
    sources = GeneratedSources(directory, files, structure, problem.nq, problem.nc, n_obs, problem.dt, problem, prefix)
    sources.functions = funcs  # what was generated (the cached property's value)
    return sources


GENERATED_FILES = ("tk_kernels.c", "tk_kernels.h", "tk_dynamics.c", "tk_dynamics.h", "problem_config.h")
"""What :func:`generate` writes into its folder."""

CORE_NAMES = ("tk_workspace", "tk_create", "tk_destroy", "tk_workspace_bytes", "tk_horizon", "tk_solve",
              "tk_evaluate", "tk_config_nq", "tk_config_nx", "tk_config_nu", "tk_config_kinematic", "tk_config_nc",
              "tk_config_ni", "tk_config_nobs", "tk_config_dt", "tk_config_p_zero", "tk_closed_loop")
"""The public names of the solver core (ilqr.h), renamed for a kernel set with another prefix."""


def _config_header(problem, n_obs, structure, sz, prefix="tk_") -> str:
    p_zero, r_const = structure["p_zero"], structure["r_const"]
    ptr, col = [0], []
    for cols in structure["drho_cols"]:
        col += cols
        ptr.append(len(col))
    lines = [
        "/* Generated by toolkit.codegen.generate: the dimensions and structure of one problem. */",
        "#ifndef TK_PROBLEM_CONFIG_H",
        "#define TK_PROBLEM_CONFIG_H",
        *([f"/* the core compiled against this set takes the prefix {prefix} (kernels and public names) */",
           *(f"#define {name} {prefix}{name[3:]}" for name in KERNELS + CORE_NAMES),
           "/* ... and so do the functions the core's files share (csrc/core.h) */",
           f"#define TK_INTERNAL(name) {prefix}core_##name"]
          if prefix != "tk_" else []),
        f"#define TK_NQ {problem.nq}          /* joints */",
        f"#define TK_NX {problem.nx}          /* state dimension */",
        f"#define TK_NU {problem.nu}          /* control dimension */",
        "#ifndef TK_KINEMATIC",
        f"#define TK_KINEMATIC {int(structure['kinematic'])}   /* x+ = x + dt u: A = I, B = dt I (else tk_dynamics) */",
        "#endif",
        f"#define TK_NC {problem.nc}          /* clearance rows per stage */",
        f"#define TK_NI {problem.ni}          /* input rows of the mixed constraints per stage */",
        f"#define TK_NOBS {n_obs}        /* obstacles */",
        f"#define TK_NOBS_DATA {problem.obstacle_data.size}   /* their numbers (Problem.obstacle_data) */",
        f"#define TK_NP {problem.n_params}          /* runtime parameters (Problem.param_data) */",
        f"#define TK_NW {problem.n_profiled}          /* profiled running terms (columns of sqrt_w) */",
        f"#define TK_DT {problem.dt!r}    /* the time step */",
        "#ifndef TK_P_ZERO",
        f"#define TK_P_ZERO {int(p_zero)}      /* cross Hessian P structurally zero */",
        "#endif",
        "#ifndef TK_R_CONST",
        f"#define TK_R_CONST {int(r_const)}     /* R = d2l/du2 the same at every stage (of p alone) */",
        "#endif",
        "#ifndef TK_R_DIAG",
        f"#define TK_R_DIAG {int(structure['r_diag'])}      /* R structurally diagonal */",
        "#endif",
        "/* structurally non-zero columns of the clearance rows: row c has tk_drho_col[tk_drho_ptr[c] ..] */",
        f"static const int tk_drho_ptr[{len(ptr)}] = {{{', '.join(map(str, ptr))}}};",
        f"static const int tk_drho_col[{max(len(col), 1)}] = {{{', '.join(map(str, col or [0]))}}};",
        "/* rows whose Jacobian is a constant (joint-window rows): their projection survives a new model */",
        f"static const unsigned char tk_drho_const[{max(problem.nc, 1)}] = "
        f"{{{', '.join(str(int(v)) for v in structure['drho_const'] or [0])}}};",
        "/* the joint of each window row (-1: another row); a window row and a velocity row of its joint at",
        " * one stage act on the same input: never both active (ProjectedILQR._one_per_input) */",
        f"static const int tk_row_window_joint[{max(problem.nc, 1)}] = "
        f"{{{', '.join(str(v) for v in structure['window_joint'] or [-1])}}};",
        "/* out[c] = drho[c, :] x over the structural non-zeros (drho row-major nc x nx) */",
        "static inline void tk_drho_times(const double *drho, const double *x, double *out)",
        "{",
        *(f"    out[{c}] = {' + '.join(f'drho[{c * problem.nx + j}] * x[{j}]' for j in cols) or '0.0'};"
          for c, cols in enumerate(structure["drho_cols"])),
        "    (void)drho; (void)x; (void)out;",
        "}",
        f"#define TK_SZ_ARG {sz['arg']}",
        f"#define TK_SZ_RES {sz['res']}",
        f"#define TK_SZ_IW {sz['iw']}",
        f"#define TK_SZ_W {sz['w']}",
        "#endif",
        "",
    ]
    return "\n".join(lines)
