"""The solver's options in one table: names, types, defaults and valid ranges.

Everything that states an option is generated from ``OPTIONS``, so that the NumPy planner, the C
backend and the exported C package cannot disagree on what is valid:

- ``toolkit.planner.ilqr.ILQROptions``: its fields and defaults (``python_fields``) and its checks
  (``check``, raising ValueError);
- the exported package: the fields of ``tk_planner_options`` in planner.h with their documented
  ranges (``c_struct_fields``), the range checks of ``tk_planner_options_error``
  (``c_range_checks``, in planner_config.h) and the defaults' initializer (``c_initializer``).

Ranges. A float is finite and within its interval; an integer is a C ``int`` (the C backend's type:
a larger Python int would wrap when passed to C) within its interval; a flag is True/False (0 or 1
in C); a choice is one of its names (a C enum). The ranges go beyond "finite" where a value makes no
sense for the solver and would otherwise show only as a failed or endless solve: a negative
tolerance or weight, a zero regularisation (mu = 0 never grows: the retry loop would not end), a
step, cut or Armijo constant outside its interval, and ``max_mu_increases = INT_MAX`` (the C loop
counts to max_mu_increases + 1, past INT_MAX). The relations ``RELATIONS`` (mu_min <= mu0 <=
mu_max) are checked after the fields, in their order.

``sigma_floor`` and ``tau_rd`` are constants of the NumPy reference (``projection.SIGMA_FLOOR``,
``lq.TAU_RD``, taken from here), options only of the C API, for experiments; ``coarse_start`` is the
exported package's switch of plan()'s coarse start (``coarse_dt=None`` in Python).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

INT_MAX = 2 ** 31 - 1
"""The largest C int (the C backend's tk_options and the package's tk_planner_options hold ints)."""


@dataclass(frozen=True)
class Option:
    """One option. ``kind``: "float", "int", "flag" or "choice". ``low``/``high``: the interval's ends
    (None: unbounded), open where ``low_open``/``high_open``. ``choices``: the Python names of a
    choice, ``c_names`` their C enum constants. ``doc``: its meaning and units (planner.h).
    ``python``: a field of ILQROptions (else only of the C API)."""

    name: str
    kind: str
    default: object
    doc: str
    low: float | None = None
    high: float | None = None
    low_open: bool = False
    high_open: bool = False
    choices: tuple = ()
    c_names: tuple = ()
    python: bool = True

    @property
    def c_type(self) -> str:
        return "double" if self.kind == "float" else "int"

    def rule(self, c: bool = False) -> str:
        """What a valid value is, e.g. "finite and >= 0", "in (0, 1)", "TK_MODE_PIN or TK_MODE_FIELD"."""
        if self.kind == "flag":
            return "0 or 1" if c else "True or False"
        if self.kind == "choice":
            names = self.c_names if c else [repr(n) for n in self.choices]
            return " or ".join([", ".join(names[:-1]), names[-1]]) if len(names) > 1 else names[0]
        high = "INT_MAX" if c and self.high == INT_MAX else _number(self.high)
        prefix = "finite and " if self.kind == "float" else ""
        if self.low is not None and self.high is not None and not (self.kind == "int" and self.high == INT_MAX
                                                                   and not self.high_open):
            return (f"in {'(' if self.low_open else '['}{_number(self.low)}, {high}"
                    f"{')' if self.high_open else ']'}")
        return f"{prefix}{'>' if self.low_open else '>='} {_number(self.low)}"

    def error(self, value) -> str | None:
        """Why ``value`` is invalid (ILQROptions' message: "<name> must be ..., got <value>"), or None."""
        name = self.name
        if self.kind == "choice":
            return None if value in self.choices else \
                f"{name} must be one of {', '.join(self.choices)}, got {value!r}"
        if self.kind == "flag":
            ok = isinstance(value, (bool, np.bool_)) or (_is_integer(value) and value in (0, 1))
            return None if ok else f"{name} must be True or False, got {value!r}"
        if self.kind == "int" and not _is_integer(value):
            return f"{name} must be an integer, got {value!r}"
        if self.kind == "float" and not _is_number(value):
            return f"{name} must be a finite number, got {value!r}"
        if self.low is not None and (value < self.low or (self.low_open and value == self.low)):
            if self.high is None or (self.kind == "int" and self.high == INT_MAX and not self.high_open):
                return f"{name} must be {'>' if self.low_open else '>='} {_number(self.low)}, got {value!r}"
            return f"{name} must be {self.rule()}, got {value!r}"
        if self.high is not None and (value > self.high or (self.high_open and value == self.high)):
            if self.kind == "int" and self.high == INT_MAX and not self.high_open:
                return f"{name} must be <= {INT_MAX} (a C int), got {value!r}"
            return f"{name} must be {self.rule()}, got {value!r}"
        return None


def _number(x) -> str:
    return "inf" if x is None else (str(int(x)) if float(x).is_integer() else repr(float(x)))


def _is_integer(value) -> bool:
    """An int (Python or NumPy), not a bool: options and counts, where 2.0 or True is a mistake."""
    return not isinstance(value, (bool, np.bool_)) and isinstance(value, (int, np.integer))


def _is_number(value) -> bool:
    """A finite real number (int, float or NumPy), not a bool and not a string."""
    return (not isinstance(value, (bool, np.bool_)) and isinstance(value, (int, float, np.number))
            and math.isfinite(value))


def _nonneg(name, default, doc, **kw):
    return Option(name, "float", default, doc, low=0.0, **kw)


def _positive(name, default, doc, **kw):
    return Option(name, "float", default, doc, low=0.0, low_open=True, **kw)


OPTIONS: tuple[Option, ...] = (
    Option("constraint_mode", "choice", "pin", '"pin" (mode B) or "field" (mode F, the paper\'s literal reading)',
           choices=("pin", "field"), c_names=("TK_MODE_PIN", "TK_MODE_FIELD")),
    Option("max_iter", "int", 100, "iterations (0: no iteration, the initial rollout is returned; the exported "
           "planner also caps it at the capacity fixed at create, TK_PLANNER_ECAPACITY); tails along "
           "constraint arcs took 50-60 in the fuzz harness", low=0, high=INT_MAX),
    _nonneg("tol", 1e-6, "relative merit change |dPhi| <= tol (1 + |Phi|) (0: stop only on an unchanged merit "
            "or a vanishing descent)"),
    _nonneg("tol_joint", 1e-6, "hard violation allowed on joint rows, rad, and on the velocity rows, rad/s"),
    _nonneg("tol_obstacle", 1e-4, "... on obstacle rows, m"),
    _nonneg("rho_b", 0.0, "pin margin (mode B), rad or m (a negative margin would pin rows inside the "
            "violated region)"),
    _positive("rho_0_joint", 0.02, "potential-field band of joint rows, rad (mode F target, look-ahead; the "
              "field divides by it)"),
    _positive("rho_0_obstacle", 0.05, "... of obstacle rows, m"),
    _nonneg("w_h", 1e3, "initial weight of the exact penalty of the merit (the solve raises it to twice the "
            "largest multiplier)"),
    _nonneg("w_U", 1e-6, "merit weight of Khatib's potential (mode F), eta = 1"),
    _positive("mu0", 1e-6, "regularisation schedule: start (mu = 0 never grows: the retry loop would not end)"),
    _positive("mu_min", 1e-8, "... floor"),
    _positive("mu_max", 1e6, "... ceiling"),
    Option("max_inner", "int", 40, "active-set re-solves per iteration", low=1, high=INT_MAX),
    _nonneg("tau_mu", 1e-9, "release threshold on multipliers (a row is released when its multiplier < -tau_mu)"),
    Option("tau_rank", "float", 5e-2, "relative singular-value cut of the row projection: rows within ~3 deg "
           "of dependence are merged (0 keeps numerically dependent rows, >= 1 drops every row)",
           low=0.0, high=1.0, low_open=True, high_open=True),
    Option("alpha_min", "float", 2.0 ** -10, "smallest line-search step (steps 1, 1/2, ... >= alpha_min are "
           "tried; 0: the halving never ends, > 1: no step)", low=0.0, high=1.0, low_open=True),
    Option("c1", "float", 1e-4, "Armijo constant", low=0.0, high=1.0, low_open=True, high_open=True),
    Option("max_mu_increases", "int", 5, "regularisation increases per failed line search (the C loop counts "
           "to max_mu_increases + 1)", low=0, high=INT_MAX, high_open=True),
    Option("clip_velocity", "flag", True, "clip the initial rollout's velocities at the velocity limits (the "
           "steps' rollouts are held by the velocity rows)"),
    Option("curvature", "choice", "auto", 'terminal Hessian: "on" (Gauss-Newton + the positive part of the '
           'terminal residual\'s curvature), "off" (Gauss-Newton), "auto" (on when the joint goal cannot be '
           "reached within the windows, ilqr.terminal_curvature; in a package: as resolved for the exported "
           "problem, tk_planner_curvature_auto())", choices=("auto", "on", "off"),
           c_names=("TK_CURVATURE_AUTO", "TK_CURVATURE_ON", "TK_CURVATURE_OFF")),
    _nonneg("sigma_floor", 1e-12, "norm floor of the row scaling (projection.SIGMA_FLOOR, a constant of the "
            "NumPy reference; change only for experiments)", python=False),
    Option("tau_rd", "float", 1e-9, "relative-degree test of the rows (lq.TAU_RD, a constant of the NumPy "
           "reference; >= 1 drops every row)", low=0.0, high=1.0, high_open=True, python=False),
    Option("coarse_start", "flag", True, "solve on the coarse grid first (plan()'s coarse start), when the "
           "package has one (tk_planner_coarse_factor() > 1) and it divides N", python=False),
)

BY_NAME = {o.name: o for o in OPTIONS}

RELATIONS: tuple[tuple[str, str, str], ...] = (("mu_max", ">=", "mu_min"), ("mu0", ">=", "mu_min"),
                                               ("mu0", "<=", "mu_max"))
"""(field, comparison, other field): checked after every field is in range, in this order."""


def python_fields() -> list[tuple[str, type, object]]:
    """ILQROptions' fields: (name, type, default), in the table's order."""
    types = {"float": float, "int": int, "flag": bool, "choice": str}
    return [(o.name, types[o.kind], o.default) for o in OPTIONS if o.python]


def check(values) -> None:
    """Raise ValueError naming the first invalid field of ``values`` (an object with the fields of
    ILQROptions), in the table's order, then the relations."""
    for o in OPTIONS:
        if o.python:
            why = o.error(getattr(values, o.name))
            if why:
                raise ValueError(why)
    for name, op, other in RELATIONS:
        a, b = getattr(values, name), getattr(values, other)
        if not (a >= b if op == ">=" else a <= b):
            raise ValueError(f"{name} must be {op} {other} = {b!r}, got {a!r}")


def c_literal(option: Option, value, c_double) -> str:
    """``value`` of ``option`` as a C expression (``c_double``: the exact hex literal of a double)."""
    if option.kind == "float":
        return c_double(float(value))
    if option.kind == "choice":
        return option.c_names[option.choices.index(value)]
    return str(int(value))


def c_initializer(values: dict, c_double) -> str:
    """A designated initializer of tk_planner_options from ``values`` (every field's), doubles as
    exact hex literals with their decimal value in a comment."""
    width = max(len(o.name) for o in OPTIONS)
    lines = []
    for o in OPTIONS:
        text = c_literal(o, values[o.name], c_double)
        note = f"  /* {values[o.name]!r} */" if "0x" in text else ""
        lines.append(f"    .{o.name:<{width}} = {text},{note}")
    return "{\n" + "\n".join(lines) + "\n}"


def c_struct_fields() -> str:
    """The fields of planner.h's tk_planner_options, each with its meaning and its valid range."""
    out = []
    for o in OPTIONS:
        comment = f"{o.doc}. valid: {o.rule(c=True)}"
        words, lines, line = comment.split(), [], ""
        for w in words:
            if line and len(line) + 1 + len(w) > 72:
                lines.append(line)
                line = w
            else:
                line = f"{line} {w}" if line else w
        lines.append(line)
        decl = f"    {o.c_type} {o.name};"
        out.append(f"{decl:<29}/* " + f"\n{'':<32}".join(lines) + " */")
    return "\n".join(out)


def c_range_checks() -> str:
    """The body of tk_planner_options_error: one test per field in the table's order, then the
    relations; each returns "<field>: must be <rule>"."""
    lines = []
    for o in OPTIONS:
        v = f"o->{o.name}"
        if o.kind in ("flag", "choice"):
            names = ("0", "1") if o.kind == "flag" else o.c_names
            test = " && ".join(f"{v} != {n}" for n in names)
        else:
            parts = [f"isfinite({v})"] if o.kind == "float" else []
            lit = (lambda x: repr(float(x))) if o.kind == "float" else (lambda x: "INT_MAX" if x == INT_MAX else str(int(x)))
            if o.low is not None:
                parts.append(f"{v} {'>' if o.low_open else '>='} {lit(o.low)}")
            if o.high is not None and not (o.kind == "int" and o.high == INT_MAX and not o.high_open):
                parts.append(f"{v} {'<' if o.high_open else '<='} {lit(o.high)}")
            test = f"!({' && '.join(parts)})"
        lines.append(f"    if ({test}) return \"{o.name}: must be {o.rule(c=True)}\";")
    for name, op, other in RELATIONS:
        lines.append(f"    if (!(o->{name} {op} o->{other})) return \"{name}: must be {op} {other}\";")
    return "\n".join(lines)
