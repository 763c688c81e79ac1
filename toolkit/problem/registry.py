"""Problems by name (a module of the bundled ``problems`` package) or by path to a Python file.

Errors of the file itself (it does not import, defines no ``make_problem``, or ``make_problem``
returns something else than a :class:`~toolkit.Problem`) are :class:`ProblemFileError`; errors
of an override (an unknown keyword, a value of the wrong type, a horizon too long) are
:class:`OverrideError` naming the keyword. Both are ``ValueError`` subclasses with a one-line message.
"""

from __future__ import annotations

import dataclasses
import importlib.util
import inspect
import json
import re
import reprlib
import traceback
from pathlib import Path

from .. import checks

BUNDLED_PACKAGE = "problems"
"""The package of the bundled problems: the repository's problems/ folder, installed beside the
toolkit (pyproject.toml), so that a name resolves the same from a checkout and from a wheel."""

MAX_STAGES = 10 ** 6
"""Default limit of :func:`load_checked` on N = T / dt (the headline problem has N = 5000; at 10^6
stages the trajectories alone take 0.1 GB and a solve's workspace several GB)."""

NUMBER_KEYS = ("T", "dt")
"""Keywords of Problem that must be numbers (as must the cost weights, the fields of Weights)."""


class ProblemFileError(ValueError):
    """The problem file does not import or does not define a usable ``make_problem``."""


class OverrideError(ValueError):
    """A keyword given to ``make_problem`` is unknown or has a wrong value.

    ``keys``: the offending keyword(s), ``overrides``: all of them, ``reason``: the message without
    the keywords (the command line prefixes ``--set KEY=VALUE`` as the user typed it)."""

    def __init__(self, keys, reason: str, overrides: dict):
        self.keys, self.reason, self.overrides = tuple(keys), reason, overrides
        shown = ", ".join(f"{k}={overrides[k]!r}" for k in self.keys)
        super().__init__(f"{shown}: {reason}" if shown else reason)


def problems_dir() -> Path:
    """The folder of the bundled problems (found by import, not as a path beside the toolkit: in a
    wheel it is site-packages/problems, in a checkout the repository's)."""
    spec = importlib.util.find_spec(BUNDLED_PACKAGE)
    if spec is None or not spec.submodule_search_locations:
        raise ModuleNotFoundError(f"the bundled problems (package {BUNDLED_PACKAGE!r}) are not installed; "
                                  "reinstall the toolkit (pip install .)")
    return Path(next(iter(spec.submodule_search_locations)))


def problem_names() -> list[str]:
    return sorted(p.stem for p in problems_dir().glob("*.py") if not p.name.startswith("_"))


def problem_file(name_or_path: str) -> Path:
    path = Path(name_or_path).expanduser()
    if path.suffix == ".py" or "/" in str(name_or_path):
        if not path.is_file():
            raise FileNotFoundError(f"problem file not found: {path}")
        return path
    candidate = problems_dir() / f"{name_or_path}.py"
    if not candidate.is_file():
        raise ValueError(f"unknown problem {name_or_path!r}; problems are: {', '.join(problem_names())} "
                         "(or give a path to a Python file defining make_problem)")
    return candidate


def load_problem(name_or_path: str, **overrides):
    """Import the file and call its ``make_problem(**overrides)``."""
    return load_checked(name_or_path, overrides, max_stages=None)


def load_checked(name_or_path: str, overrides: dict, max_stages: int | None = MAX_STAGES):
    """:func:`load_problem` with the checks of the command line done before ``make_problem`` runs:
    every keyword is one ``make_problem`` accepts, T, dt and the cost weights are numbers, and the
    horizon has at most ``max_stages`` stages (None: no limit). When only one of T and dt is given,
    the other is the problem's default (read from ``make_problem()``)."""
    path = problem_file(name_or_path)
    make_problem = _make_problem(path)
    check_overrides(make_problem, overrides)
    if max_stages is not None:
        _check_stages(make_problem, overrides, max_stages)
    from .problem import Problem

    try:
        problem = make_problem(**overrides)
    except MemoryError as err:
        reason = f"the problem does not fit in memory ({_one_line(err) or 'MemoryError'})"
        if not overrides:
            raise ProblemFileError(f"problem file {path}: {reason}") from None
        raise _attribute(overrides, reason, path, keys=[k for k in NUMBER_KEYS if k in overrides] or None) from None
    except (ValueError, TypeError, KeyError, IndexError) as err:
        if isinstance(err, (ProblemFileError, OverrideError)) or not overrides:
            raise
        raise _attribute(overrides, _one_line(err), path) from None
    except Exception as err:
        # a mistake in the file's own make_problem (NameError, AttributeError, ...): where it is, in
        # one line; an error raised inside the toolkit keeps its traceback
        line = _line_in(err, path)
        if line is None:
            raise
        raise ProblemFileError(f"problem file {path}: {type(err).__name__} at line {line} in make_problem: "
                               f"{_one_line(err)}") from None
    if not isinstance(problem, Problem):
        raise ProblemFileError(f"problem file {path}: make_problem returned {_type_name(problem)}, "
                               "not a toolkit.Problem")
    return problem


def _make_problem(path: Path):
    """The file's ``make_problem``; a file that does not import is a one-line ProblemFileError."""
    spec = importlib.util.spec_from_file_location(f"problems_{path.stem}", path)
    module = importlib.util.module_from_spec(spec)
    try:
        spec.loader.exec_module(module)
    except SyntaxError as err:
        where = f" at line {err.lineno}" if err.lineno else ""
        raise ProblemFileError(f"problem file {path}: {type(err).__name__}{where}: {err.msg}") from None
    except Exception as err:  # anything raised while importing the file is the file's error
        line = _line_in(err, path)
        where = f" at line {line}" if line is not None else ""
        raise ProblemFileError(f"problem file {path}: {type(err).__name__}{where} on import: "
                               f"{_one_line(err)}") from None
    make_problem = getattr(module, "make_problem", None)
    if make_problem is None:
        raise ProblemFileError(f"problem file {path} defines no make_problem(**overrides)")
    if not callable(make_problem):
        raise ProblemFileError(f"problem file {path}: make_problem is {_type_name(make_problem)}, not a function")
    return make_problem


def problem_keywords(make_problem) -> list[str] | None:
    """The keywords ``make_problem`` accepts: its named parameters, and when it takes ``**overrides``
    (passed on to :class:`~toolkit.Problem`, as the files in problems/ do) Problem's keyword
    parameters and the cost weights (fields of :class:`~toolkit.problem.problem.Weights`).
    None if its signature cannot be read."""
    from .problem import Problem, Weights

    try:
        params = inspect.signature(make_problem).parameters.values()
    except (TypeError, ValueError):
        return None
    names = [p.name for p in params if p.kind in (p.POSITIONAL_OR_KEYWORD, p.KEYWORD_ONLY)]
    if any(p.kind is p.VAR_KEYWORD for p in params):
        problem_params = inspect.signature(Problem.__init__).parameters.values()
        names += [p.name for p in problem_params if p.name not in ("self", "robot")
                  and p.kind in (p.POSITIONAL_OR_KEYWORD, p.KEYWORD_ONLY)]
        names += [f.name for f in dataclasses.fields(Weights)]
    return list(dict.fromkeys(names))


def check_overrides(make_problem, overrides: dict) -> None:
    """Unknown keywords (listing the accepted ones) and non-numbers for T, dt and the weights."""
    from .problem import Weights

    accepted = problem_keywords(make_problem)
    if accepted is not None:
        for key in overrides:
            if key not in accepted:
                raise OverrideError([key], f"make_problem has no keyword {key!r}; keywords are: "
                                    f"{', '.join(accepted)}", overrides)
    weights = {f.name for f in dataclasses.fields(Weights)}
    for key, value in overrides.items():
        if key in NUMBER_KEYS or key in weights:
            what = "a positive number of seconds" if key in NUMBER_KEYS else "a finite number >= 0"
            if not checks.is_number(value):
                raise OverrideError([key], f"{key} must be {what}, got {value!r}", overrides)
            if value < 0 or (value == 0 and key in NUMBER_KEYS):
                raise OverrideError([key], f"{key} must be {what}, got {value!r}", overrides)


def check_horizon(T: float, dt: float, max_stages: int = MAX_STAGES, default: str | None = None) -> int:
    """N = T / dt, refused (ValueError naming T, dt and N) above ``max_stages``; ``default``: "T" or
    "dt", the one that is the problem's default (said in the message)."""
    N = T / dt
    if N > max_stages + 0.5:
        note = {k: " (the problem's default)" if k == default else "" for k in ("T", "dt")}
        raise ValueError(f"T = {T:g} s{note['T']} at dt = {dt:g} s{note['dt']} is N = {N:.4g} stages; "
                         f"the limit is {max_stages:,} stages (a shorter T or a larger dt)")
    return round(N)


def _check_stages(make_problem, overrides: dict, max_stages: int) -> None:
    given = [k for k in NUMBER_KEYS if k in overrides]
    if not given:
        return  # the file's own horizon
    values, default = {k: overrides[k] for k in given}, None
    if len(given) == 1:  # the other one is the problem's default
        default = "dt" if given[0] == "T" else "T"
        values[default] = _default(make_problem, default)
        if values[default] is None:
            return  # unknown: make_problem runs (a MemoryError is reported naming the keyword)
    try:
        check_horizon(float(values["T"]), float(values["dt"]), max_stages, default)
    except ValueError as err:
        raise OverrideError(given, str(err), overrides) from None


def _default(make_problem, key: str):
    """The default value of Problem keyword ``key`` in ``make_problem``: its parameter's default, or
    else the attribute of ``make_problem()`` (None if that fails)."""
    try:
        param = inspect.signature(make_problem).parameters.get(key)
    except (TypeError, ValueError):
        param = None
    if param is not None and param.default is not inspect.Parameter.empty:
        value = param.default
    else:
        try:
            value = getattr(make_problem(), key)
        except Exception:  # noqa: BLE001 - only a probe; the real call reports the error
            return None
    return float(value) if checks.is_number(value) else None


def _attribute(overrides: dict, reason: str, path: Path, keys=None) -> OverrideError:
    """An OverrideError naming the keyword(s) the message names (or whose value it quotes);
    all of them if it names none."""
    if keys is None:
        keys = [k for k in overrides if re.search(rf"(?<![\w.]){re.escape(k)}(?![\w])", reason)]
    if not keys:
        keys = [k for k, v in overrides.items() if isinstance(v, (str, int, float)) and repr(v) in reason]
    if not keys:
        keys = list(overrides)
        reason = f"make_problem of {path} failed: {reason}"
    return OverrideError(keys, reason, overrides)


def _line_in(err: BaseException, path: Path) -> int | None:
    """The line of the innermost frame of ``err``'s traceback that is in ``path``."""
    target = str(Path(path).resolve())
    line = None
    for frame in traceback.extract_tb(err.__traceback__):
        try:
            if str(Path(frame.filename).resolve()) == target:
                line = frame.lineno
        except (OSError, ValueError):
            continue
    return line


def _one_line(err: BaseException) -> str:
    text = str(err.args[0]) if isinstance(err, KeyError) and err.args else str(err)
    return " ".join(text.split())


def _type_name(obj) -> str:
    kind = type(obj)
    name = kind.__name__ if kind.__module__ == "builtins" else f"{kind.__module__}.{kind.__qualname__}"
    return "None" if obj is None else f"a value of type {name} ({reprlib.repr(obj)})"


def parse_overrides(pairs: list[str], flag: str = "--set") -> dict:
    """``KEY=VALUE`` strings to keywords; VALUE is JSON if it parses (numbers, lists, dicts), else a string."""
    out = {}
    for pair in pairs:
        key, sep, value = pair.partition("=")
        if not sep or not key:
            raise ValueError(f"{flag} expects KEY=VALUE, got {pair!r}")
        try:
            out[key] = json.loads(value)
        except json.JSONDecodeError:
            out[key] = value
    return out
