"""Compile the generated C backend of a problem and call it from Python.

:func:`build_library` generates the kernels (:mod:`.generate`), compiles them with the solver
core of ``csrc/`` into one shared library and caches it; :class:`CSolver` loads it with ctypes
and solves, returning the same :class:`toolkit.result.Result` as the NumPy backend
(:class:`toolkit.planner.ilqr.ProjectedILQR`).

Compiler and flags: the system C compiler (``$CC``, default ``cc``) with ``-O3 -fPIC`` per object
(``tk_dynamics.c`` with ``-O1``, DYNAMICS_FLAGS),
linked with ``-shared`` and ``-lm``. No ``-march=native``: the library stays portable, and without FMA
instructions the compiler cannot contract ``a*b + c``, so the arithmetic rounds like NumPy's (the
tests compare the two backends iteration by iteration). ``-ffast-math`` is never used (it would
break NaN checks and the reproducibility).

Cache: ``$TOOLKIT_CACHE`` or ``~/.cache/toolkit``, sub-folder ``codegen/<key>/`` with the sources,
``libtk_ilqr.so`` and ``manifest.json`` (the key, the library's byte size and SHA-256, the generated
code's structure). The key is the problem's structure key (:mod:`.structure`: its Functions, which
take every number of the statement as data, the generator's code, CasADi's version, the core
sources, the flags and the compiler's version line), so a problem that differs from a built one in
numbers alone finds its library without generating code, and any change of structure rebuilds.
Before a cached library is used, its bytes are read (not mapped) and checked against the manifest; a
truncated, corrupt or foreign library, or a missing or foreign manifest, is rebuilt with a warning.
A build generates the code in a private temporary folder, so a cache hit writes nothing into the cache
(it may be read-only), and compiles only the translation units whose objects are not in
``objects/`` (:mod:`.objects`: the dynamics' kernels of a known robot are reused), in parallel, with
one line on stderr saying what it compiles and why. A new entry is staged in the cache and renamed
into place (safe for concurrent processes); a faulty one is repaired by atomic file replacements, the
manifest last. When the cache cannot be written, the library is built in the private folder and
used from there for this process (with a warning; the folder is removed at exit).
"""

from __future__ import annotations

import atexit
import ctypes
import dataclasses
import functools
import hashlib
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
import warnings
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from . import generate as gen
from . import objects
from .structure import structure_key

CFLAGS = ("-O3", "-fPIC")
"""Compiler flags of every object (see the module docstring); the library is linked with -shared."""

LIBNAME = "libtk_ilqr.so"
MANIFEST = "manifest.json"
"""Beside the library in a cache entry: the entry's key, the library's byte size and SHA-256, and the
facts of the generated code the wrapper needs (its structure, dimensions), so that a cache hit
generates nothing."""
DYNAMICS_FLAGS = ("-O1",)
"""tk_dynamics.c's own flags. At the torque level its straight-line CasADi code (ABA and its
derivatives, 530 kB for the Panda) compiles in 3.4 s at -O1 against 5.4 s at -O3, and the solve is
not slower: panda_torque's linearisation took 5.7 / 58 ms (dt = 10 / 1 ms) against 5.6 / 59 ms at
-O3, medians of 7, bitwise the same run (no FMA contraction or fast-math at any level)."""
CORE_PHASES = ("workspace.c", "linearize.c", "active_set.c", "projection.c", "lq.c", "merit.c", "l1qp.c", "ilqr.c")
"""The solver core's files per phase (csrc/core.h says what each holds), each specialised by
problem_config.h."""
CORE_SOURCES = CORE_PHASES + ("linalg.c", "adapt.c")
CORE_HEADERS = ("ilqr.h", "core.h", "constants.h", "linalg.h", "adapt.h")
_PHASE_HEADERS = ("core.h", "constants.h", "ilqr.h", "linalg.h", "problem_config.h", "tk_dynamics.h", "tk_kernels.h")
UNITS = (objects.Unit("tk_dynamics.c", ("tk_dynamics.h",), DYNAMICS_FLAGS), objects.Unit("tk_kernels.c", ("tk_kernels.h",)),
         *(objects.Unit(name, _PHASE_HEADERS) for name in CORE_PHASES),
         objects.Unit("linalg.c", ("linalg.h",)), objects.Unit("adapt.c", ("adapt.h",)))
"""The library's translation units, the largest first (they compile in parallel): the kernels, the core's phases."""

STATUSES = {0: "converged", 1: "max_iterations", 2: "line_search_failed", 3: "infeasible_start", 4: "failed"}


def cache_root() -> Path:
    """Where built libraries are kept: ``$TOOLKIT_CACHE`` or ``~/.cache/toolkit``."""
    root = os.environ.get("TOOLKIT_CACHE")
    return Path(root).expanduser() if root else Path.home() / ".cache" / "toolkit"


def compiler() -> str:
    return os.environ.get("CC", "cc")


@functools.lru_cache(maxsize=None)
def _compiler_version(cc: str) -> str:
    try:
        out = subprocess.run([cc, "--version"], capture_output=True, text=True, check=True).stdout
    except (OSError, subprocess.CalledProcessError) as exc:
        raise RuntimeError(f"the C compiler {cc!r} is not usable ({exc}); set $CC") from exc
    return out.splitlines()[0] if out else cc


@dataclass
class BuiltLibrary:
    """A compiled backend: where it is and what it cost."""

    path: Path
    key: str
    cached: bool               # True if the library was found in the cache
    generate_time: float       # s: the structure key when cached, else the key and the code generation
    compile_time: float        # s, 0 when cached
    sources: gen.GeneratedSources
    compiled: tuple[str, ...] = ()  # the units compiled (the others' objects were cached), () when cached


_BUILT: dict[tuple[str, str], BuiltLibrary] = {}
"""Libraries built in this process, by (structure key, cache folder): a private build (read-only cache)
is found again here."""


def build_library(problem, *, cache_dir=None, defines: dict | None = None, flags=CFLAGS) -> BuiltLibrary:
    """The shared library of ``problem``: found by its structure key (:mod:`.structure`) in the cache,
    without generating code, or generated, compiled and cached.

    ``defines``: extra ``-D`` macros (e.g. ``{"TK_P_ZERO": 0}`` forces the generic-P code path).
    """
    t0 = time.perf_counter()
    cc = compiler()
    root = Path(cache_dir) if cache_dir is not None else cache_root()
    dflags = tuple(f"-D{k}={v}" for k, v in sorted((defines or {}).items()))
    all_flags = tuple(flags) + dflags
    key = structure_key(problem, _compiler_version(cc) + "\0" + " ".join(all_flags) + "\0" + repr(UNITS),
                        CORE_SOURCES + CORE_HEADERS)[:24]
    final = root / "codegen" / key
    known = _BUILT.get((key, str(root)))
    # checked again: the file may have been damaged since (hashing the library takes about 1 ms)
    if known is not None and _fault(known.path.parent, key) is None:
        return dataclasses.replace(known, cached=True, generate_time=time.perf_counter() - t0, compile_time=0.0,
                                   compiled=())
    fault = _fault(final, key)
    if fault is None:
        manifest = json.loads((final / MANIFEST).read_text())
        sources = gen.GeneratedSources(final, [final / name for name in gen.GENERATED_FILES], manifest["structure"],
                                       *(manifest["generated"][k] for k in ("nq", "nc", "n_obs", "dt")),
                                       problem=problem)
        return BuiltLibrary(final / LIBNAME, key, True, time.perf_counter() - t0, 0.0, sources)
    if final.exists():
        warnings.warn(f"the cached C library {final / LIBNAME} is unusable ({fault}); rebuilding it",
                      RuntimeWarning, stacklevel=2)
    built = _build(problem, root, key, cc, all_flags, t0, "the cached library is unusable" if final.exists()
                   else "new structure")
    _BUILT[(key, str(root))] = built
    return built


def _build(problem, root: Path, key: str, cc: str, all_flags, t0: float, reason: str) -> BuiltLibrary:
    final = root / "codegen" / key
    # generated outside the cache, so that a cache hit writes nothing there (it may be read-only)
    work = Path(tempfile.mkdtemp(prefix="tk_gen_"))
    keep_work = False
    try:
        sources = gen.generate(problem, work)
        for name in CORE_SOURCES + CORE_HEADERS:
            shutil.copy(gen.CSRC / name, work / name)
        generate_time = time.perf_counter() - t0
        t1 = time.perf_counter()
        version = _compiler_version(cc)
        compiled = objects.compile_units(work, UNITS, cc, all_flags, version, root / "objects",
                                         announce=lambda units: _announce(problem, units, work, reason))
        cmd = [cc, "-shared", "-o", str(work / LIBNAME), *map(str, compiled.objects), "-lm"]
        proc = subprocess.run(cmd, capture_output=True, text=True)
        if proc.returncode != 0:
            raise RuntimeError(f"linking the C backend failed:\n{' '.join(cmd)}\n{proc.stderr}")
        (work / "build_command.txt").write_text(
            "".join(f"{cc} {' '.join(all_flags + u.flags)} -c -I . {u.source}\n" for u in UNITS) + " ".join(cmd) + "\n")
        _write_manifest(work, key, sources)
        compile_time = time.perf_counter() - t1
        done = dict(generate_time=generate_time, compile_time=compile_time, compiled=tuple(compiled.compiled))
        try:
            _install(work, final, key)
        except OSError as exc:  # read-only (or full) cache: this process uses its own build
            warnings.warn(f"cannot write the cache entry {final} ({exc}); this process uses the library built "
                          f"in {work / LIBNAME} (removed at exit)", RuntimeWarning, stacklevel=3)
            keep_work = True
            atexit.register(shutil.rmtree, work, True)
            return BuiltLibrary(work / LIBNAME, key, False, sources=sources, **done)
        return BuiltLibrary(final / LIBNAME, key, False, sources=_relocated(sources, final), **done)
    finally:
        if not keep_work:
            shutil.rmtree(work, ignore_errors=True)


def _announce(problem, units, work: Path, reason: str) -> None:
    """The one line that says what is compiled and why, before the compiler runs (seconds of it)."""
    running = [c.spec.name for c in problem.costs if c.stage == "running"]
    terminal = [c.spec.name for c in problem.costs if c.stage == "terminal"]
    rows = f"{problem.nc} rows" + (f" + {problem.ni} mixed" if problem.ni else "")
    what = (f"{problem.robot.name}, {problem.dynamics_kind} level, dt = {problem.dt:g}, running "
            f"{', '.join(running) or 'none'}; terminal {', '.join(terminal) or 'none'}; {rows} per stage")
    reused = [u.source for u in UNITS if u not in units]
    seconds = objects.estimate_seconds(work, units)
    sys.stderr.write(f"toolkit: building the C solver for {what} ({reason}): compiling "
                     f"{', '.join(u.source for u in units)}" + (f" ({', '.join(reused)} cached)" if reused else "")
                     + f", about {max(seconds, 1):.0f} s\n")
    sys.stderr.flush()


def _digest(path: Path) -> tuple[int, str]:
    """Byte size and SHA-256 of a file, by plain reads. A library is never mapped to be checked:
    ctypes maps it, and touching a page past the end of a truncated file kills the process (SIGBUS)."""
    h, size = hashlib.sha256(), 0
    with open(path, "rb") as f:
        while chunk := f.read(1 << 20):
            h.update(chunk)
            size += len(chunk)
    return size, h.hexdigest()


def _write_manifest(directory: Path, key: str, sources: gen.GeneratedSources) -> None:
    size, digest = _digest(directory / LIBNAME)
    manifest = {"key": key, "library": LIBNAME, "size": size, "sha256": digest, "structure": sources.structure,
                "generated": {"nq": sources.nq, "nc": sources.nc, "n_obs": sources.n_obs, "dt": sources.dt}}
    (directory / MANIFEST).write_text(json.dumps(manifest, indent=1) + "\n")


def _fault(entry: Path, key: str) -> str | None:
    """Why the library of the cache entry ``entry`` must not be loaded, or None when its bytes are
    those its manifest records for ``key``."""
    try:
        manifest = json.loads((entry / MANIFEST).read_text())
        size, digest = _digest(entry / LIBNAME)
    except FileNotFoundError as exc:
        return f"{Path(exc.filename or '?').name} is missing"
    except (OSError, ValueError) as exc:
        return f"unreadable: {exc}"
    if not isinstance(manifest, dict) or manifest.get("key") != key:
        return f"{MANIFEST} belongs to another build"
    if not {"structure", "generated"} <= set(manifest):
        return f"{MANIFEST} lacks the generated code's structure"
    if size != manifest.get("size"):
        return f"{size} bytes, {manifest.get('size')} when built"
    if digest != manifest.get("sha256"):
        return "its SHA-256 is not the one recorded when it was built"
    return None


def _install(work: Path, final: Path, key: str) -> None:
    """Copy the build in ``work`` into the cache entry ``final`` (raises OSError if the cache cannot
    be written). Files are only ever replaced by rename, never rewritten in place: a process that
    has the old library loaded keeps its pages."""
    final.parent.mkdir(parents=True, exist_ok=True)
    stage = Path(tempfile.mkdtemp(prefix="tk_stage_", dir=final.parent))  # same file system as final
    try:
        shutil.copytree(work, stage, dirs_exist_ok=True)
        try:
            os.replace(stage, final)  # atomic: a new entry appears complete, manifest included
            return
        except OSError:
            pass  # the entry exists: another process just installed it, or it is faulty
        if _fault(final, key) is None:
            return
        # repair: each replace is atomic, and the manifest goes last so that it never vouches for a
        # library that is not in place yet (a reader meanwhile sees a mismatch and builds its own)
        for name in sorted(os.listdir(stage), key=lambda n: n == MANIFEST):
            os.replace(stage / name, final / name)
    finally:
        shutil.rmtree(stage, ignore_errors=True)


def _relocated(sources: gen.GeneratedSources, directory: Path) -> gen.GeneratedSources:
    sources.directory = directory
    sources.files = [directory / f.name for f in sources.files]
    return sources


# -- ctypes mirror of ilqr.h -------------------------------------------------------------------

_dp = ctypes.POINTER(ctypes.c_double)
_ip = ctypes.POINTER(ctypes.c_int)


class _Options(ctypes.Structure):
    _fields_ = [(n, ctypes.c_double) for n in ("tol", "tol_joint", "w_h", "w_U", "mu0", "mu_min", "mu_max", "tau_mu",
                                               "tau_rank", "sigma_floor", "tau_rd", "elastic", "alpha_min", "c1")] + \
               [(n, ctypes.c_int) for n in ("mode", "max_iter", "max_inner", "max_mu_increases", "clip_velocity",
                                            "curvature")]


class _Data(ctypes.Structure):
    _fields_ = [(n, _dp) for n in ("x0", "params", "q_goal", "lower", "upper", "obstacles", "x_ref", "u_ref",
                                   "sqrt_w", "control_limit", "row_tol", "rho_0", "rho_b", "eps_rho")]


class _Output(ctypes.Structure):
    _fields_ = [(n, _dp) for n in ("xs", "us", "K", "h_cost", "h_merit", "h_violation", "h_step",
                                   "h_regularization", "h_predicted", "h_slope", "h_penalty")] + \
               [("h_active_rows", _ip), ("h_inner_solves", _ip)] + \
               [(n, ctypes.c_double) for n in ("cost", "max_violation", "time_linearize", "time_project", "time_backward",
                                               "time_forward", "time_total")] + \
               [(n, ctypes.c_int) for n in ("iterations", "status", "active_rows", "n_backward", "n_rollouts",
                                            "n_backward_stages", "n_projected")]


def _ptr(a: np.ndarray):
    return a.ctypes.data_as(_dp if a.dtype == np.float64 else _ip)


def load(path) -> ctypes.CDLL:
    """Load a built library and declare the C API of ``ilqr.h``."""
    lib = ctypes.CDLL(str(path))
    lib.tk_create.restype = ctypes.c_void_p
    lib.tk_create.argtypes = [ctypes.c_int]
    lib.tk_destroy.restype = None
    lib.tk_destroy.argtypes = [ctypes.c_void_p]
    lib.tk_workspace_bytes.restype = ctypes.c_size_t
    lib.tk_workspace_bytes.argtypes = [ctypes.c_int]
    lib.tk_solve.restype = ctypes.c_int
    lib.tk_solve.argtypes = [ctypes.c_void_p, ctypes.POINTER(_Options), ctypes.POINTER(_Data), _dp,
                             ctypes.POINTER(_Output)]
    lib.tk_evaluate.restype = None
    lib.tk_evaluate.argtypes = [ctypes.c_void_p, ctypes.POINTER(_Data), _dp, _dp, _dp, _dp]
    for name in ("tk_config_nq", "tk_config_nx", "tk_config_nu", "tk_config_kinematic", "tk_config_nc", "tk_config_ni",
                 "tk_config_nobs", "tk_config_p_zero"):
        getattr(lib, name).restype = ctypes.c_int
    lib.tk_config_dt.restype = ctypes.c_double
    lib.tk_closed_loop.restype = None
    lib.tk_closed_loop.argtypes = [ctypes.c_void_p, ctypes.c_int, ctypes.c_double, ctypes.c_int] + [_dp] * 4 + \
        [ctypes.c_double] * 2 + [_dp] * 4
    lib.tk_adapt_path.restype = None
    lib.tk_adapt_path.argtypes = [ctypes.c_int, ctypes.c_int, ctypes.c_double] + [_dp] * 11
    return lib


_WORKSPACES: dict = {}
"""Free C workspaces per (library path, N), kept for the process's lifetime (CSolver.__del__)."""


class CSolver:
    """The generated C backend of the projected constrained iLQR for one problem.

    ``CSolver(problem, options).solve(xs_init, us_init)`` returns the same :class:`Result` as
    ``ProjectedILQR(problem, options).solve(xs_init, us_init)`` (``backend="c"``). Building is
    done once, in the constructor (cached across processes); its cost is in ``build_info`` and
    in ``result.info["build_time_s"]``, not in ``solve_time``.

    The workspace for the problem's horizon is taken here from the pool of workspaces that earlier
    solvers of the same library and horizon gave back (else allocated); a solve allocates nothing
    in C. The runtime data (q0, parameters and the statement's numbers, q_goal, joint windows,
    obstacles, reference, weights over time) are read from the problem at every solve, so every
    problem of the same structure uses the same library (``build_info["cached"]``).
    """

    def __init__(self, problem, options=None, *, cache_dir=None, defines: dict | None = None):
        from ..planner.ilqr import ILQROptions

        self.problem = problem
        self.options = options or ILQROptions()
        t0 = time.perf_counter()
        self.library = build_library(problem, cache_dir=cache_dir, defines=defines)
        self._lib = load(self.library.path)
        lib = self._lib
        if ((lib.tk_config_nq(), lib.tk_config_nx(), lib.tk_config_nu(), lib.tk_config_nc(), lib.tk_config_ni())
                != (problem.nq, problem.nx, problem.nu, problem.nc, problem.ni) or lib.tk_config_dt() != problem.dt):
            raise RuntimeError("the loaded library does not match the problem (stale cache?)")
        self._pool_key = (str(self.library.path), problem.N)
        pool = _WORKSPACES.get(self._pool_key)
        reused = bool(pool)
        self._ws = pool.pop() if pool else lib.tk_create(problem.N)
        if not self._ws:
            raise MemoryError(f"tk_create({problem.N}) failed")
        self.build_time = time.perf_counter() - t0
        self.build_info = {"build_time_s": self.build_time, "generate_time_s": self.library.generate_time,
                           "compile_time_s": self.library.compile_time, "cached": self.library.cached,
                           "library": str(self.library.path), "compiled_units": list(self.library.compiled),
                           "workspace_bytes": int(lib.tk_workspace_bytes(problem.N)), "workspace_reused": reused}

    def adapt_loop(self, N, dt, x0, x_goal, gamma, decay, gain_in, tau_max, v_max):
        """The Adapt path's loop in C (same arguments as :func:`toolkit.planner.adapt.adapt_loop`)."""
        nq = len(x0)
        c = lambda a: np.ascontiguousarray(a, dtype=float)  # noqa: E731
        args = [c(x0), c(x_goal), c(gamma), c(decay), c(gain_in), c(tau_max)]
        v = None if v_max is None else c(v_max)
        xs, us, taus, scratch = np.empty((N + 1, nq)), np.empty((N, nq)), np.empty((N, nq)), np.empty(3 * nq)
        self._lib.tk_adapt_path(N, nq, dt, *[_ptr(a) for a in args], None if v is None else _ptr(v),
                                _ptr(xs), _ptr(us), _ptr(taus), _ptr(scratch))
        return xs, us, taus

    def closed_loop(self, x_start, q_ref, v_ref, a_ref, kp: float, kd: float):
        """The closed-loop rollout of a second-order initial path in C (the arguments of
        :func:`toolkit.planner.methods.closed_loop_rollout` after the problem): (xs, us)."""
        pb = self.problem
        c = lambda a: np.ascontiguousarray(a, dtype=float)  # noqa: E731
        q_ref, v_ref, a_ref = c(q_ref), c(v_ref), c(a_ref)
        n = q_ref.shape[0]
        if q_ref.shape != (n, pb.nq) or v_ref.shape != (n, pb.nq) or a_ref.shape != (n, pb.nq):
            raise ValueError(f"q_ref, v_ref, a_ref must have shape (n, {pb.nq})")
        args = [c(x_start), q_ref, v_ref, a_ref]
        vmax, umax = c(pb.velocity_limit), c(pb.control_limit)
        xs, us = np.empty((n + 1, pb.nx)), np.empty((n, pb.nu))
        self._lib.tk_closed_loop(self._ws, n, pb.dt, int(pb.dynamics_kind == "torque"), *[_ptr(a) for a in args],
                                 float(kp), float(kd), _ptr(vmax), _ptr(umax), _ptr(xs), _ptr(us))
        return xs, us

    def __del__(self):
        # the workspace goes back to the pool of its library and horizon (one per live solver, never
        # shared): the next solver of the same problem size takes it instead of allocating and
        # touching tens of MB again (57 MB at N = 5000, above the allocator's mmap threshold: a fresh
        # block each time made every phase of the timed solve 1.5x slower)
        ws = getattr(self, "_ws", None)
        if ws:
            _WORKSPACES.setdefault(self._pool_key, []).append(ws)
            self._ws = None

    def _c_options(self) -> _Options:
        from ..planner.ilqr import ELASTIC, terminal_curvature
        from ..planner.lq import TAU_RD
        from ..planner.projection import SIGMA_FLOOR

        o = self.options
        return _Options(tol=o.tol, tol_joint=o.tol_joint, w_h=o.w_h, w_U=o.w_U, mu0=o.mu0, mu_min=o.mu_min, mu_max=o.mu_max,
                        tau_mu=o.tau_mu, tau_rank=o.tau_rank, sigma_floor=SIGMA_FLOOR, tau_rd=TAU_RD, elastic=ELASTIC,
                        alpha_min=o.alpha_min, c1=o.c1, mode=0 if o.constraint_mode == "pin" else 1,
                        max_iter=o.max_iter, max_inner=o.max_inner, max_mu_increases=o.max_mu_increases,
                        clip_velocity=int(bool(o.clip_velocity)),
                        curvature=int(terminal_curvature(self.problem, o)))

    def _row_data(self):
        """Per-row tolerances (the clearances, then the mixed constraints' input rows) and the clearance
        rows' bands, as in ProjectedILQR.__init__ (the velocity rows take options.tol_joint, passed in
        tk_options)."""
        from ..planner.ilqr import clearance_tolerances, input_row_tolerances

        o, pb = self.options, self.problem
        joint = np.array(pb.constraint_kinds) == "joint"
        row_tol = np.r_[clearance_tolerances(pb, o), input_row_tolerances(pb, o)]
        rho_0 = np.where(joint, o.rho_0_joint, o.rho_0_obstacle).astype(float)
        rho_b = np.full(pb.nc, float(o.rho_b))
        return row_tol, rho_0, rho_b, rho_0 / 10

    def _data(self):
        """The tk_data of the problem, and the arrays it points into (keep them alive during the call)."""
        pb, c = self.problem, np.ascontiguousarray
        row_tol, rho_0, rho_b, eps_rho = self._row_data()
        keep = {
            "x0": c(pb.x0, float), "params": c(pb.param_data if pb.n_params else np.zeros(1), float),
            "q_goal": c(pb.q_goal_data(), float),
            "lower": c(pb.lower, float), "upper": c(pb.upper, float),
            "obstacles": c(pb.obstacle_data if pb.obstacle_data.size else np.zeros(1), float),
            "x_ref": c(pb.x_ref, float), "u_ref": c(pb.u_ref, float), "sqrt_w": c(pb.stage_weights() if pb.n_profiled else np.zeros(1), float),
            "control_limit": c(pb.control_limit, float), "row_tol": c(row_tol if row_tol.size else np.zeros(1)),
            "rho_0": c(rho_0 if pb.nc else np.zeros(1)), "rho_b": c(rho_b if pb.nc else np.zeros(1)),
            "eps_rho": c(eps_rho if pb.nc else np.zeros(1)),
        }
        return _Data(**{k: _ptr(v) for k, v in keep.items()}), keep

    def evaluate(self, xs, us) -> tuple[float, float]:
        """(Problem.cost, Problem.max_violation) of (xs, us), by the C core's kernels."""
        pb = self.problem
        xs, us = np.ascontiguousarray(xs, dtype=float), np.ascontiguousarray(us, dtype=float)
        if xs.shape != (pb.N + 1, pb.nx) or us.shape != (pb.N, pb.nu):
            raise ValueError(f"xs, us must have shapes {(pb.N + 1, pb.nx)}, {(pb.N, pb.nu)}; got {xs.shape}, {us.shape}")
        data, _arrays = self._data()
        cost, violation = ctypes.c_double(), ctypes.c_double()
        self._lib.tk_evaluate(self._ws, ctypes.byref(data), _ptr(xs), _ptr(us), ctypes.byref(cost),
                              ctypes.byref(violation))
        return cost.value, violation.value

    def solve(self, xs_init, us_init):
        """Iterate from the rollout of ``us_init`` (``xs_init`` is checked for shape only, as in NumPy)."""
        from ..result import Result

        pb, o = self.problem, self.options
        N, nx, nu = pb.N, pb.nx, pb.nu
        xs_init = np.asarray(xs_init, float)
        if xs_init.shape != (N + 1, nx):
            raise ValueError(f"xs_init must have shape {(N + 1, nx)}, got {xs_init.shape}")
        us_init = np.ascontiguousarray(us_init, dtype=float)
        if us_init.shape != (N, nu):
            raise ValueError(f"us_init must have shape {(N, nu)}, got {us_init.shape}")
        data, _arrays = self._data()  # _arrays keeps the memory alive during the call
        nh = max(o.max_iter, 1)
        xs, us, K = np.zeros((N + 1, nx)), np.zeros((N, nu)), np.zeros((N, nu, nx))
        hist = {k: np.zeros(nh) for k in ("h_cost", "h_merit", "h_violation", "h_step", "h_regularization",
                                          "h_predicted", "h_slope", "h_penalty")}
        hist_i = {k: np.zeros(nh, dtype=np.intc) for k in ("h_active_rows", "h_inner_solves")}
        out = _Output(xs=_ptr(xs), us=_ptr(us), K=_ptr(K), **{k: _ptr(v) for k, v in hist.items()},
                      **{k: _ptr(v) for k, v in hist_i.items()})
        opts = self._c_options()
        t0 = time.perf_counter()
        self._lib.tk_solve(self._ws, ctypes.byref(opts), ctypes.byref(data), _ptr(us_init), ctypes.byref(out))
        solve_time = time.perf_counter() - t0

        history = [{"iteration": it, "cost": float(hist["h_cost"][it]), "merit": float(hist["h_merit"][it]),
                    "violation": float(hist["h_violation"][it]), "active_rows": int(hist_i["h_active_rows"][it]),
                    "step": float(hist["h_step"][it]), "regularization": float(hist["h_regularization"][it]),
                    "inner_solves": int(hist_i["h_inner_solves"][it]), "predicted": float(hist["h_predicted"][it]),
                    "slope": float(hist["h_slope"][it]), "penalty": float(hist["h_penalty"][it])}
                   for it in range(out.iterations)]
        info = {"constraint_mode": o.constraint_mode, "active_rows": int(out.active_rows),
                "time_linearize_s": out.time_linearize, "time_project_s": out.time_project,
                "time_backward_s": out.time_backward, "time_forward_s": out.time_forward,
                "time_c_total_s": out.time_total, "backward_passes": int(out.n_backward),
                "rollouts": int(out.n_rollouts), "backward_stages": int(out.n_backward_stages),
                "projected_stages": int(out.n_projected), **self.build_info}
        # cost and violation as the C core evaluated them (the generated kernels of the problem's own
        # expressions; tests/test_codegen.py checks them against Problem.cost and max_violation)
        result = Result(xs=xs, us=us, cost=out.cost, status=STATUSES[out.status], iterations=int(out.iterations),
                        solve_time=solve_time, max_violation=out.max_violation, ee_error=pb.ee_error(xs),
                        method="ilqr", backend="c", history=history, info=info, gains=K)
        return result
