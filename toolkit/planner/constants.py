"""The solver's fixed constants in one table, for the NumPy reference and the C core.

Each constant of the algorithm that both backends use (an option is in :mod:`.options`) is stated
once here: the planner modules take their values from ``BY_NAME`` (``ilqr.W_MAX``,
``l1qp.GAP``, ...) and the C core's ``csrc/constants.h`` is this table's :func:`c_header`, written by
``python -m toolkit.planner.constants`` (``tests/test_constants.py`` checks that the file is the
table's, so that the two backends cannot disagree). Capacities that only the C core has (the seen
active sets of a step, ``TK_MAX_SEEN``) stay in its own header.
"""

from __future__ import annotations

import sys
import textwrap
from dataclasses import dataclass
from pathlib import Path


@dataclass(frozen=True)
class Constant:
    """One constant: its Python name (an attribute of the planner module ``module``), value and meaning."""

    name: str
    module: str
    value: float | int
    doc: str

    @property
    def c_name(self) -> str:
        """Its C macro: TK_ and the name (TK_QP_ for the elastic QP's, l1qp.py)."""
        return ("TK_QP_" if self.module == "l1qp" else "TK_") + self.name

    def c_literal(self) -> str:
        # repr is the shortest decimal that reads back as the same double (and a valid C literal)
        return repr(self.value) if isinstance(self.value, int) else repr(float(self.value))


_ELASTIC_FLOOR = 1e-2

CONSTANTS = (
    Constant("ELASTIC_FLOOR", "ilqr", _ELASTIC_FLOOR,
             "|rho| below which the elastic weight stops growing (m or rad): beta = w / 2e-6 for a row just past "
             "its tolerance made the LQ ill-conditioned."),
    Constant("W_MAX", "ilqr", 1e8,
             "The exact-penalty weight is not raised past this by the steering rule (ProjectedILQR.solve)."),
    Constant("W_STEER_MIN", "ilqr", 1.0,
             "The steering rule raises w to max(10 w, W_STEER_MIN): from w_h = 0, tenfold alone would stay at 0."),
    Constant("STEER_GAIN", "ilqr", 0.01,
             "... and keeps the raised w only where the step's elastic rows end, to first order, at least this "
             "fraction less violated than at the weight before."),
    Constant("RATIO", "ilqr", 0.25,
             "A full step that realises less than this fraction of the merit model's decrease raises mu."),
    Constant("TAIL_RATE", "ilqr", 0.9,
             "The stop test's estimate of a linear tail's rate, r = change / previous change, is capped here."),
    Constant("SOC_MAX", "ilqr", 4,
             "Second-order corrections tried on a full step that fails its line search (ProjectedILQR.line_search; "
             "Ipopt's max_soc)."),
    Constant("SOC_SHRINK", "ilqr", 0.99,
             "... while each lowers the largest violation of the trial before it to this fraction (Ipopt's "
             "kappa_soc)."),
    Constant("CURVED_FLOOR", "ilqr", _ELASTIC_FLOOR,
             "The mixed rows' curvature enters the model (ProjectedILQR._model) only where no row of the nominal "
             "is violated by more than this (m, rad or the row's units): farther out, the multipliers are those "
             "of a restoration, and their curvature held the steps off the rows (a talos case stopped 6e-3 "
             "inside a sphere at its terminal stage). The same as ELASTIC_FLOOR."),
    Constant("CROSS_TOL", "ilqr", 1e-9,
             "A free row predicted past its boundary by more than this is added (ProjectedILQR.cross_tol); a row "
             "of the elastic QP's step within it of its boundary is at it."),
    Constant("MAX_JUNCTIONS", "active_set", 64,
             "Secant samples kept between two inner solves (the C core's fixed capacity)."),
    Constant("MAX_ITER", "l1qp", 100,
             "Interior-point iterations of the elastic QP: 50 stopped the shelf experiment's steps from paths "
             "7 cm inside a board at a gap of 2-3e-3 (solved in 68)."),
    Constant("KAPPA", "l1qp", 1e-2, "Initial slack of a row beyond its violation (m or rad)."),
    Constant("FRACTION", "l1qp", 0.995, "Fraction to the boundary of s, t, lambda, nu."),
    Constant("GAP", "l1qp", 1e-11,
             "Mean complementarity (s lambda + t nu) / 2 at which the QP counts as solved: the certificate's "
             "duality gap 2 M GAP stays below the stopping scale tol (1 + |Phi|) >= 1e-6 up to M = 5e4 rows (at "
             "1e-8, 5000 rows left a gap of 1e-5 that no point could be certified under, and steps whose "
             "decrease lay below it were noise)."),
    Constant("GAP_STEP", "l1qp", 1e-6, "... up to which its step is taken (success)."),
    Constant("RESIDUAL", "l1qp", 1e-6,
             "An iterate whose primal residual |h + t - s| exceeds this is refused."),
)
BY_NAME = {c.name: c for c in CONSTANTS}


def values(*names: str) -> tuple:
    """The values of the constants ``names``, in that order (a planner module's own constants)."""
    return tuple(BY_NAME[name].value for name in names)

HEADER = Path(__file__).resolve().parent.parent / "codegen" / "csrc" / "constants.h"
"""The C core's copy of the table (checked in: the exported packages and the structure key take it
with the core's other files)."""


def c_header() -> str:
    """The text of csrc/constants.h: one ``#define`` per constant, its Python name and meaning beside it."""
    lines = ["/* The solver's constants (generated by `python -m toolkit.planner.constants` from",
             " * toolkit/planner/constants.py, the one table the NumPy planner takes them from too: do not edit). */",
             "#ifndef TK_CONSTANTS_H", "#define TK_CONSTANTS_H", ""]
    for c in CONSTANTS:
        lines += textwrap.wrap(f"/* {c.module}.{c.name}: {c.doc} */", 100, subsequent_indent=" * ")
        lines.append(f"#define {c.c_name} {c.c_literal()}")
    return "\n".join(lines + ["", "#endif", ""])


if __name__ == "__main__":
    HEADER.write_text(c_header())
    sys.stdout.write(f"wrote {HEADER}\n")
