"""tk_planner_set_options of the exported C package checks every option (planner.h's ranges).

Exports fetch_joint_limited at dt = 20 ms (N = 250, no coarse grid, NumPy reference path) once,
builds it with CMake, and links a C program generated from the tables below against the package's
libraries. For every field of tk_planner_options and every bad value (NaN, +-inf, negative, zero
where not allowed, out of range, and the relations of mu0, mu_min, mu_max) the program checks that
tk_planner_set_options returns TK_PLANNER_EINVAL, that tk_planner_get_options still shows the
previous options, that tk_planner_options_error names the field and that tk_planner_create rejects
the set; for the defaults and the valid edge values, that they are accepted and read back bit for
bit. At the end a solve of the planner that went through all of it equals a fresh planner's solve
with the same options (no partial update of the solver's settings). The program prints one
``FAIL <group> <case>: <what>`` line per failure, which the tests below parse.
"""

from __future__ import annotations

import dataclasses
import math
import os
import re
import shutil
import subprocess
import sys

import pytest

from toolkit.codegen.export import build_package, c_double, export_package
from toolkit.planner import options
from toolkit.planner.ilqr import ILQROptions
from toolkit.problem.registry import load_problem

needs_cmake = pytest.mark.skipif(shutil.which("cmake") is None or shutil.which(os.environ.get("CC", "cc")) is None,
                                 reason="cmake and a C compiler are needed to build the exported package")

NON_FINITE = ["NAN", "INFINITY", "-INFINITY"]
BELOW_ZERO = ["-DBL_MIN", "-1.0", "-DBL_MAX"]
NEXT_BELOW_1, NEXT_ABOVE_1 = "nextafter(1.0, 0.0)", "nextafter(1.0, 2.0)"

# field: (C type, bad values, valid edge values); values are C expressions. CAPACITY is the planner's
# (the defaults' max_iter, 50).
NONNEG = (NON_FINITE + BELOW_ZERO, ["0.0", "-0.0", "DBL_MIN", "DBL_MAX"])
POSITIVE = (NON_FINITE + BELOW_ZERO + ["0.0", "-0.0"], ["DBL_MIN", "DBL_MAX"])
BOOL = (["-1", "2", "INT_MIN", "INT_MAX"], ["0", "1"])
FIELDS = {
    "constraint_mode": ("int", ["-1", "2", "INT_MIN", "INT_MAX"], ["TK_MODE_PIN", "TK_MODE_FIELD"]),
    "max_iter": ("int", ["-1", "INT_MIN"], ["0", "1", "CAPACITY"]),
    "tol": ("double", *NONNEG),
    "tol_joint": ("double", *NONNEG),
    "tol_obstacle": ("double", *NONNEG),
    "rho_b": ("double", *NONNEG),
    "rho_0_joint": ("double", *POSITIVE),
    "rho_0_obstacle": ("double", *POSITIVE),
    "w_h": ("double", *NONNEG),
    "w_U": ("double", *NONNEG),
    # the base set has mu0 = 1e-5 in [mu_min, mu_max] = [1e-8, 1e6]; more relations in RELATIONS
    "mu0": ("double", NON_FINITE + BELOW_ZERO + ["0.0", "-0.0", "1e-9", "2e6"], ["1e-8", "1e6"]),
    "mu_min": ("double", NON_FINITE + BELOW_ZERO + ["0.0", "-0.0"], ["DBL_MIN", "1e-5"]),
    "mu_max": ("double", NON_FINITE + BELOW_ZERO + ["0.0", "-0.0"], ["1e-5", "DBL_MAX"]),
    "max_inner": ("int", ["0", "-1", "INT_MIN"], ["1", "INT_MAX"]),
    "tau_mu": ("double", *NONNEG),
    "tau_rank": ("double", NON_FINITE + BELOW_ZERO + ["0.0", "-0.0", "1.0", NEXT_ABOVE_1, "2.0"],
                 ["DBL_MIN", "0.5", NEXT_BELOW_1]),
    "alpha_min": ("double", NON_FINITE + BELOW_ZERO + ["0.0", "-0.0", NEXT_ABOVE_1, "2.0"], ["DBL_MIN", "1.0"]),
    "c1": ("double", NON_FINITE + BELOW_ZERO + ["0.0", "-0.0", "1.0", "1e6"], ["DBL_MIN", NEXT_BELOW_1]),
    "max_mu_increases": ("int", ["-1", "INT_MIN", "INT_MAX"], ["0", "INT_MAX - 1"]),
    "clip_velocity": ("int", *BOOL),
    "curvature": ("int", ["-1", "3", "INT_MIN", "INT_MAX"], ["TK_CURVATURE_AUTO", "TK_CURVATURE_ON", "TK_CURVATURE_OFF"]),
    "sigma_floor": ("double", *NONNEG),
    "tau_rd": ("double", NON_FINITE + BELOW_ZERO + ["1.0", NEXT_ABOVE_1], ["0.0", "-0.0", "DBL_MIN", NEXT_BELOW_1]),
    "coarse_start": ("int", *BOOL),
}
# several fields at once: (assignments, field that tk_planner_options_error must name, valid?)
RELATIONS = [
    ({"mu_min": "2e-5"}, "mu0", False),                                  # mu_min above the base's mu0
    ({"mu_max": "5e-6"}, "mu0", False),                                  # mu_max below it
    ({"mu_min": "1.0", "mu_max": "0.5", "mu0": "0.7"}, "mu_max", False),  # mu_min > mu_max
    ({"mu_min": "1e-3", "mu0": "1e-4"}, "mu0", False),                   # mu0 < mu_min
    ({"mu_max": "1e-3", "mu0": "1e-2"}, "mu0", False),                   # mu0 > mu_max
    ({"mu_min": "1.0", "mu_max": "1.0", "mu0": "1.0"}, None, True),      # a fixed mu
    ({"mu_min": "DBL_MIN", "mu_max": "DBL_MAX", "mu0": "DBL_MIN"}, None, True),
    ({"constraint_mode": "TK_MODE_PIN", "rho_0_joint": "NAN"}, "rho_0_joint", False),  # unused field: checked too
    ({"constraint_mode": "TK_MODE_FIELD", "rho_b": "-1.0"}, "rho_b", False),
]
# the base set: valid, and different from the defaults in every field that has room for it
BASE = {"constraint_mode": "TK_MODE_FIELD", "max_iter": "3", "tol": "2e-6", "tol_joint": "2e-6",
        "tol_obstacle": "2e-4", "rho_b": "1e-3", "rho_0_joint": "0.03", "rho_0_obstacle": "0.06", "w_h": "500.0",
        "w_U": "2e-6", "mu0": "1e-5", "mu_min": "1e-8", "mu_max": "1e6", "max_inner": "30",
        "tau_mu": "2e-9", "tau_rank": "0.04", "alpha_min": "0.001", "c1": "2e-4", "max_mu_increases": "4",
        "clip_velocity": "0", "curvature": "TK_CURVATURE_ON", "sigma_floor": "2e-12", "tau_rd": "2e-9", "coarse_start": "0"}

PROGRAM_HEAD = r"""
#include <float.h>
#include <limits.h>
#include <math.h>
#include <stdio.h>
#include <string.h>
#include "planner.h"
#include "problem_data.h"

#define N TK_BUNDLED_N
static tk_planner *p;
static tk_planner_options base;
static int CAPACITY, n_bad, n_good, n_api, n_fail;

#define FAIL(group, label, ...) \
    do { ++n_fail; printf("FAIL %s %s: ", group, label); printf(__VA_ARGS__); printf("\n"); } while (0)
#define API(cond) do { ++n_api; if (!(cond)) FAIL("api", "check", "line %d: %s", __LINE__, #cond); } while (0)

/* the first field where a and b differ (doubles bitwise), NULL if none */
static const char *differs(const tk_planner_options *a, const tk_planner_options *b)
{
@DIFFERS@
    return NULL;
}

static void restore(const char *group, const char *label)
{
    if (tk_planner_set_options(p, &base) != TK_PLANNER_OK) FAIL(group, label, "the base options were not accepted back");
}

/* o must be rejected everywhere, and the planner keep the base options */
static void bad(const tk_planner_options *o, const char *field, const char *label)
{
    ++n_bad;
    const int rc = tk_planner_set_options(p, o);
    if (rc != TK_PLANNER_EINVAL) FAIL("bad", label, "tk_planner_set_options returned %d, not TK_PLANNER_EINVAL", rc);
    tk_planner_options now;
    if (tk_planner_get_options(p, &now) != TK_PLANNER_OK) FAIL("bad", label, "tk_planner_get_options failed");
    const char *d = differs(&now, &base);
    if (d) FAIL("bad", label, "the planner's options changed (%s)", d);
    const char *msg = tk_planner_options_error(o);
    if (!msg || strncmp(msg, field, strlen(field)) != 0 || msg[strlen(field)] != ':')
        FAIL("bad", label, "tk_planner_options_error gave \"%s\", not \"%s: ...\"", msg ? msg : "NULL", field);
    tk_planner *q = tk_planner_create(N, o);
    if (q) {
        FAIL("bad", label, "tk_planner_create accepted it");
        tk_planner_destroy(q);
    }
    if (rc == TK_PLANNER_OK) restore("bad", label);
}

/* o must be accepted and read back as given */
static void good(const tk_planner_options *o, const char *label)
{
    ++n_good;
    const char *msg = tk_planner_options_error(o);
    if (msg) FAIL("good", label, "tk_planner_options_error: %s", msg);
    const int rc = tk_planner_set_options(p, o);
    if (rc != TK_PLANNER_OK) FAIL("good", label, "tk_planner_set_options returned %d", rc);
    tk_planner_options now;
    tk_planner_get_options(p, &now);
    const char *d = differs(&now, rc == TK_PLANNER_OK ? o : &base);
    if (d) FAIL("good", label, "tk_planner_get_options differs in %s", d);
    tk_planner *q = tk_planner_create(N, o);
    if (!q) FAIL("good", label, "tk_planner_create rejected it");
    tk_planner_destroy(q);
    restore("good", label);
}

int main(void)
{
    tk_planner_options def, o;
    tk_planner_default_options(&def);
    CAPACITY = def.max_iter;
    p = tk_planner_create(N, &def);
    if (!p || tk_bundled_load(p) != TK_PLANNER_OK) {
        printf("FAIL api setup: no planner\n");
        return 1;
    }
@BASE@
    API(tk_planner_options_error(&base) == NULL);
    API(tk_planner_set_options(p, &base) == TK_PLANNER_OK);

@CASES@

    /* the defaults and the bundled options */
    API(tk_planner_options_error(&def) == NULL && tk_planner_options_error(&tk_bundled_options) == NULL);
    good(&def, "defaults");
    good(&tk_bundled_options, "tk_bundled_options");
    tk_planner *q = tk_planner_create(N, NULL);
    API(q != NULL);
    API(tk_planner_get_options(q, &o) == TK_PLANNER_OK && differs(&o, &def) == NULL);
    tk_planner_destroy(q);
    /* NULLs, capacity */
    API(tk_planner_set_options(NULL, &base) == TK_PLANNER_EINVAL);
    API(tk_planner_set_options(p, NULL) == TK_PLANNER_EINVAL);
    API(tk_planner_get_options(NULL, &o) == TK_PLANNER_EINVAL && tk_planner_get_options(p, NULL) == TK_PLANNER_EINVAL);
    API(tk_planner_options_error(NULL) != NULL);
    o = base;
    o.max_iter = CAPACITY + 1;
    API(tk_planner_set_options(p, &o) == TK_PLANNER_ECAPACITY);
    API(tk_planner_get_options(p, &o) == TK_PLANNER_OK && differs(&o, &base) == NULL);
    o = base;
    o.max_iter = CAPACITY + 1;
    o.tol = NAN; /* invalid and over capacity: invalid first */
    API(tk_planner_set_options(p, &o) == TK_PLANNER_EINVAL);

    /* last before the solve: sets that differ from the base in every field, invalid in one (a
     * partial update of the solver's settings would show in the solve below) */
    o = def;
    o.c1 = NAN;
    bad(&o, "c1", "defaults,c1=NAN");
    o = def;
    o.mu_min = 2 * o.mu_max;
    bad(&o, "mu_max", "defaults,mu_min=2*mu_max");

    /* the solver uses the base options: p (after everything above) solves as a fresh planner */
    const int st = tk_planner_solve(p);
    q = tk_planner_create(N, &def);
    API(q && tk_bundled_load(q) == TK_PLANNER_OK && tk_planner_set_options(q, &base) == TK_PLANNER_OK);
    const int st_fresh = q ? tk_planner_solve(q) : -100;
    API(st >= 0 && st == st_fresh);
    API(tk_planner_iterations(p) == base.max_iter && tk_planner_iterations(q) == base.max_iter);
    API(memcmp(tk_planner_xs(p), tk_planner_xs(q), sizeof(double) * (N + 1) * TK_NQ) == 0);
    API(memcmp(tk_planner_us(p), tk_planner_us(q), sizeof(double) * N * TK_NQ) == 0);
    printf("SOLVE %s %d\n", tk_planner_status_name(st), tk_planner_iterations(p));
    tk_planner_destroy(q);
    tk_planner_destroy(p);
    printf("SUMMARY bad=%d good=%d api=%d fail=%d\n", n_bad, n_good, n_api, n_fail);
    return 0;
}
"""


def _c_string(text: str) -> str:
    return '"' + text.replace("\\", "\\\\").replace('"', '\\"') + '"'


def program() -> tuple[str, int, int]:
    """The C test program, and its numbers of bad and good cases."""
    differs = []
    for name, (kind, _, _) in FIELDS.items():
        test = f"memcmp(&a->{name}, &b->{name}, sizeof(double))" if kind == "double" else f"a->{name} != b->{name}"
        differs.append(f"    if ({test}) return {_c_string(name)};")
    base = "\n".join(f"    base.{k} = {v};" for k, v in BASE.items())
    cases, n_bad, n_good = [], 0, 0
    for name, (_, bads, goods) in FIELDS.items():
        for value in bads:
            label = f"{name}={value}"
            cases.append(f"    o = base; o.{name} = {value}; bad(&o, {_c_string(name)}, {_c_string(label)});")
            n_bad += 1
        for value in goods:
            label = f"{name}={value}"
            cases.append(f"    o = base; o.{name} = {value}; good(&o, {_c_string(label)});")
            n_good += 1
    for assignments, field, valid in RELATIONS:
        label = ",".join(f"{k}={v}" for k, v in assignments.items())
        sets = " ".join(f"o.{k} = {v};" for k, v in assignments.items())
        if valid:
            cases.append(f"    o = base; {sets} good(&o, {_c_string(label)});")
            n_good += 1
        else:
            cases.append(f"    o = base; {sets} bad(&o, {_c_string(field)}, {_c_string(label)});")
            n_bad += 1
    n_bad += 2  # the defaults with c1 = NaN, with mu_min > mu_max (before the solve)
    n_good += 2  # the defaults, tk_bundled_options
    text = (PROGRAM_HEAD.replace("@DIFFERS@", "\n".join(differs)).replace("@BASE@", base)
            .replace("@CASES@", "\n".join(cases)))
    return text, n_bad, n_good


@pytest.fixture(scope="module")
def package(tmp_path_factory):
    problem = load_problem("fetch_joint_limited", dt=0.02)
    return export_package(problem, tmp_path_factory.mktemp("export") / "pkg", reference_backend="python",
                          coarse_dt=None)


@pytest.fixture(scope="module")
def built(package, tmp_path_factory):
    if shutil.which("cmake") is None or shutil.which(os.environ.get("CC", "cc")) is None:
        pytest.skip("cmake and a C compiler are needed to build the exported package")
    return build_package(package.directory, tmp_path_factory.mktemp("options") / "build", count_allocs=False, jobs=1)


def _compile_and_run(text: str, package, built, tmp) -> subprocess.CompletedProcess:
    src = tmp / "options_test.c"
    src.write_text(text)
    exe = tmp / "options_test"
    cc = os.environ.get("CC", "cc")
    cmd = [cc, "-std=c99", "-O1", "-ffp-contract=off", "-Wall", "-Wextra", "-Werror",
           "-I", str(package.directory / "src"), "-I", str(package.directory / "src" / "problem"), str(src),
           str(built.build_dir / "libtk_problem_data.a"), str(built.build_dir / "libtk_planner.a"), "-lm",
           "-o", str(exe)]
    comp = subprocess.run(cmd, capture_output=True, text=True)
    assert comp.returncode == 0, comp.stderr
    return subprocess.run([str(exe)], capture_output=True, text=True, timeout=120)


@pytest.fixture(scope="module")
def run(package, built, tmp_path_factory):
    """Compile and run the option checks; their output and expected counts."""
    text, n_bad, n_good = program()
    proc = _compile_and_run(text, package, built, tmp_path_factory.mktemp("options"))
    assert proc.returncode == 0, proc.stdout + proc.stderr
    summary = re.search(r"^SUMMARY bad=(\d+) good=(\d+) api=(\d+) fail=(\d+)$", proc.stdout, re.M)
    assert summary, proc.stdout + proc.stderr
    return {"stdout": proc.stdout, "counts": tuple(int(g) for g in summary.groups()), "n_bad": n_bad,
            "n_good": n_good}


def _failures(out: str, group: str) -> list[str]:
    return [line for line in out.splitlines() if line.startswith(f"FAIL {group} ")]


@needs_cmake
def test_invalid_options_rejected_and_previous_kept(run):
    failures = _failures(run["stdout"], "bad")
    assert not failures, f"{len(failures)} invalid option value(s) mishandled:\n" + "\n".join(failures)
    assert run["counts"][0] == run["n_bad"] >= 150


@needs_cmake
def test_defaults_and_valid_edge_values_accepted(run):
    failures = _failures(run["stdout"], "good")
    assert not failures, f"{len(failures)} valid option value(s) mishandled:\n" + "\n".join(failures)
    assert run["counts"][1] == run["n_good"]


@needs_cmake
def test_null_capacity_and_solver_unaffected(run):
    failures = _failures(run["stdout"], "api")
    assert not failures, "\n".join(failures)
    assert run["counts"][2] >= 15 and run["counts"][3] == 0
    assert re.search(r"^SOLVE (max_iterations|infeasible_start) 3$", run["stdout"], re.M), run["stdout"]


def test_every_field_has_a_documented_range_and_a_case(package):
    """planner.h: each field of tk_planner_options says "valid:" next to it, and each is tested here."""
    header = (package.directory / "src" / "planner.h").read_text()
    body = re.search(r"typedef struct \{(.*?)\} tk_planner_options;", header, re.S).group(1)
    decls = list(re.finditer(r"^\s*(int|double)\s+([\w\s,]+);", body, re.M))
    names = []
    for k, m in enumerate(decls):
        comment = body[m.end():decls[k + 1].start() if k + 1 < len(decls) else len(body)]
        fields = [n.strip() for n in m.group(2).split(",")]
        assert "valid:" in comment, f"no documented range for {', '.join(fields)}"
        names += fields
        for n in fields:
            assert FIELDS[n][0] == m.group(1), n
    assert names == list(FIELDS), "the struct's fields and this test's tables differ"
    assert set(BASE) == set(FIELDS)


# -- Python and C agree: the one table of options (toolkit.planner.options) ---------------------------

def _bound_values(option) -> list[tuple[str, object]]:
    """(C expression, the same value in Python) at and around each end of the option's range."""
    if option.kind == "flag":
        return [("-1", -1), ("0", False), ("1", True), ("2", 2), ("0", 0), ("1", 1)]
    if option.kind == "choice":  # the C enum's values are the choices' positions
        return ([(c, v) for c, v in zip(option.c_names, option.choices)]
                + [("-1", "no such choice"), (str(len(option.choices)), "no such choice")])
    if option.kind == "int":
        values = [option.low - 1, option.low, option.low + 1, options.INT_MAX - 1, options.INT_MAX]
        return [(str(v) if v < options.INT_MAX else "INT_MAX", v) for v in values]
    values = [math.nan, math.inf, -math.inf, -0.0, sys.float_info.max, -sys.float_info.max]
    for end in (option.low, option.high):
        if end is not None:
            values += [math.nextafter(end, -math.inf), end, math.nextafter(end, math.inf)]
    return [(c_double(v), v) for v in values]


def _python_accepts(values: dict) -> bool:
    """ILQROptions(**values) is valid; a C-only field (a constant of the NumPy reference, the coarse
    start) by the table's own check, which ILQROptions runs for its fields."""
    only_c = {k: v for k, v in values.items() if not options.BY_NAME[k].python}
    if any(options.BY_NAME[k].error(v) for k, v in only_c.items()):
        return False
    try:
        ILQROptions(**{k: v for k, v in values.items() if k not in only_c})
    except ValueError:
        return False
    return True


def _agreement_cases() -> list[tuple[str, dict, dict]]:
    """(label, C assignments, Python values) on top of the defaults: each field at its bounds, then
    mu0, mu_min, mu_max at the ends of their relations."""
    cases = [(f"{o.name}={py!r}", {o.name: c}, {o.name: py}) for o in options.OPTIONS for c, py in _bound_values(o)]
    d = ILQROptions()
    below, above = (lambda x: math.nextafter(x, 0.0)), (lambda x: math.nextafter(x, math.inf))
    for values in ({"mu0": d.mu_min}, {"mu0": below(d.mu_min)}, {"mu0": d.mu_max}, {"mu0": above(d.mu_max)},
                   {"mu_min": d.mu0}, {"mu_min": above(d.mu0)}, {"mu_max": d.mu0}, {"mu_max": below(d.mu0)},
                   {"mu_min": 1.0, "mu0": 1.0, "mu_max": 1.0}, {"mu_min": 1.0, "mu0": 1.0, "mu_max": below(1.0)}):
        cases.append((",".join(f"{k}={v!r}" for k, v in values.items()),
                      {k: c_double(v) for k, v in values.items()}, values))
    return cases


AGREEMENT_PROGRAM = r"""
#include <limits.h>
#include <math.h>
#include <stdio.h>
#include "planner.h"

int main(void)
{
    tk_planner_options def, o;
    tk_planner_default_options(&def);
@CASES@
    return 0;
}
"""


def test_python_and_c_accept_the_same_options_at_every_bound(package, built, tmp_path):
    """Each option of the table at and beside each end of its range (and the relations of mu0,
    mu_min, mu_max): ILQROptions accepts it exactly where the package's tk_planner_options_error
    does. Before the table, only C rejected max_mu_increases = INT_MAX."""
    cases = _agreement_cases()
    lines = [f"    o = def; {' '.join(f'o.{k} = {v};' for k, v in c.items())} "
             f"printf(\"%d\\n\", tk_planner_options_error(&o) == NULL);" for _, c, _ in cases]
    proc = _compile_and_run(AGREEMENT_PROGRAM.replace("@CASES@", "\n".join(lines)), package, built, tmp_path)
    assert proc.returncode == 0, proc.stderr
    c_accepts = [line == "1" for line in proc.stdout.split()]
    assert len(c_accepts) == len(cases)
    differ = []
    for (label, _, values), in_c in zip(cases, c_accepts):
        in_python = _python_accepts(values)
        if in_python != in_c:
            differ.append(f"{label}: Python {'accepts' if in_python else 'rejects'}, C {'accepts' if in_c else 'rejects'}")
    assert not differ, "\n".join(differ)
    assert sum(c_accepts) >= 60 and len(c_accepts) - sum(c_accepts) >= 80  # both sides of every bound ran


def test_the_package_states_the_table():
    """planner.h's struct and planner_config.h's checks come from the table: every field, in order."""
    fields = options.c_struct_fields()
    assert [re.search(r"(int|double) (\w+);", line).group(2) for line in fields.splitlines()
            if re.search(r"^    (int|double) ", line)] == [o.name for o in options.OPTIONS] == list(FIELDS)
    assert [f.name for f in dataclasses.fields(ILQROptions)] == [o.name for o in options.OPTIONS if o.python]
    assert ILQROptions() == ILQROptions(**{o.name: o.default for o in options.OPTIONS if o.python})
