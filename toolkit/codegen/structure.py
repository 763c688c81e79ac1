"""The structure key of a problem: what its generated C depends on, found without generating it.

The generated kernels are a function of the problem's CasADi Functions (:data:`PROBLEM_FUNCTIONS`),
the robot's model (its RNEA is the closed-loop kernel), the joint of each window row and whether the dynamics
take the kinematic path. The Functions take every number of the statement as data: the named
parameters (goals, rotations, the user's), the statement's numbers (the weights of terms without a
profile, the constraints' bounds: Problem.statement_numbers), the windows, the obstacles' numbers,
the reference, the profiled weights, and the horizon N is the workspace's size. What is left in them
is the structure: the robot model, the dynamics level and dt, the kinds and shapes of the terms and
rows, which obstacles of which shape are kept from which link spheres. So their serialisation, with
the generator's code and CasADi's version,
(a few ms, against 0.1-0.2 s of code generation and seconds of compilation) keys the compiled
library: a problem that differs from a built one in numbers alone finds it without generating code.

Within a process the key is remembered per set of Function objects (a solve of the same problem, or
of a copy from ``with_reference``/``with_params``, which share them, costs no serialisation).
"""

from __future__ import annotations

import hashlib
from pathlib import Path

import casadi as ca

from ..planner import linearize
from . import generate
from .generate import CSRC

PROBLEM_FUNCTIONS = ("stage_residual", "terminal_residual", "stage_cost", "terminal_cost", "clearance",
                     "clearance_jacobian", "input_rows", "input_rows_jacobian", "dynamics")
"""The problem's CasADi Functions that the generated code is made of (generate.kernel_functions)."""

_MEMO_SIZE = 64
_memo: dict[tuple, tuple[tuple, str]] = {}
"""(ids of the hashed objects, the build's salt) -> (the objects themselves, kept alive so that their
ids are not reused while remembered, and the key)."""


def structure_key(problem, salt: str, core_files) -> str:
    """SHA-256 (hex) of the problem's structure (module docstring), of ``salt`` (the compiler's
    version line, flags and defines) and of the core's sources ``core_files`` (names in CSRC)."""
    hashed = tuple(getattr(problem, name) for name in PROBLEM_FUNCTIONS) + (problem.robot,)
    memo_key = tuple(id(o) for o in hashed) + (salt, core_files)
    known = _memo.get(memo_key)
    if known is not None and all(a is b for a, b in zip(known[0], hashed)):
        return known[1]
    h = hashlib.sha256()
    for function in hashed[:-1]:
        h.update(function.serialize().encode() + b"\0")
    # the closed-loop kernel's RNEA is the robot's alone: its reduced Pinocchio model, serialised
    # (0.2 ms; building the RNEA Function to serialise it takes 0.1 s)
    h.update(problem.robot.model.saveToString().encode() + b"\0")
    h.update(repr((problem.nq, problem.nx, problem.nu, problem.nc, problem.ni, problem.obstacle_data.size,
                   problem.n_params, problem.n_profiled, problem.dt, problem.kinematic,
                   problem.constraint_joints)).encode() + b"\0")
    # the generator's own code (what it makes of the Functions) and CasADi's (how it writes them)
    for module in (generate, linearize):
        h.update(Path(module.__file__).read_bytes() + b"\0")
    h.update(ca.__version__.encode() + b"\0" + salt.encode() + b"\0")
    for name in core_files:
        h.update(name.encode() + b"\0" + (CSRC / name).read_bytes() + b"\0")
    key = h.hexdigest()
    if len(_memo) >= _MEMO_SIZE:
        _memo.clear()
    _memo[memo_key] = (hashed, key)
    return key
