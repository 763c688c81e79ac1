"""Problems by name (a file in the repository's problems/ folder) or by path to a Python file."""

from __future__ import annotations

import importlib.util
import json
from pathlib import Path

PROBLEMS_DIR = Path(__file__).resolve().parents[2] / "problems"


def problem_names() -> list[str]:
    return sorted(p.stem for p in PROBLEMS_DIR.glob("*.py") if not p.name.startswith("_"))


def problem_file(name_or_path: str) -> Path:
    path = Path(name_or_path).expanduser()
    if path.suffix == ".py" or "/" in str(name_or_path):
        if not path.is_file():
            raise FileNotFoundError(f"problem file not found: {path}")
        return path
    candidate = PROBLEMS_DIR / f"{name_or_path}.py"
    if not candidate.is_file():
        raise ValueError(f"unknown problem {name_or_path!r}; problems are: {', '.join(problem_names())} "
                         "(or give a path to a Python file defining make_problem)")
    return candidate


def load_problem(name_or_path: str, **overrides):
    """Import the file and call its ``make_problem(**overrides)``."""
    path = problem_file(name_or_path)
    spec = importlib.util.spec_from_file_location(f"problems_{path.stem}", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    if not hasattr(module, "make_problem"):
        raise ValueError(f"{path} defines no make_problem(**overrides)")
    return module.make_problem(**overrides)


def parse_overrides(pairs: list[str]) -> dict:
    """``KEY=VALUE`` strings to keywords; VALUE is JSON if it parses (numbers, lists, dicts), else a string."""
    out = {}
    for pair in pairs:
        key, sep, value = pair.partition("=")
        if not sep or not key:
            raise ValueError(f"--set expects KEY=VALUE, got {pair!r}")
        try:
            out[key] = json.loads(value)
        except json.JSONDecodeError:
            out[key] = value
    return out
