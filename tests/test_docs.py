"""The docs name only what exists: every Python name, C symbol and command-line flag in backticks.

Cheap (imports and text searches, no solve): README.md, CHANGELOG.md is history and is skipped, docs/*.md.

- ``toolkit.a.b.c`` (a call's arguments stripped) must import and resolve attribute by attribute;
- ``x.y`` whose ``x`` is a toolkit module's last name (``generate``, ``ik``, ``lq``, ...) or a class
  exported by ``toolkit`` or one of its modules (``Problem``, ``ProjectedILQR``, ...) must have
  ``y``;
- ``tk_...`` / ``TK_...`` C names must occur in the C sources or the code that writes them;
- ``--flag`` must occur as a quoted option in ``toolkit/cli.py`` or ``validation/*.py``.

Names not of these forms (prose, file names, other libraries) are not checked.
"""

from __future__ import annotations

import importlib
import inspect
import pkgutil
import re
from pathlib import Path

import toolkit

ROOT = Path(__file__).resolve().parents[1]
DOCS = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]
TICKS = re.compile(r"`([^`\n]+)`")
DOTTED = re.compile(r"^([A-Za-z_]\w*(?:\.[A-Za-z_]\w*)+)(?:\(.*\))?$")
C_NAME = re.compile(r"^((?:tk|TK)_\w+)(?:\(.*\))?$")
FILES = (".py", ".h", ".c", ".json", ".jsonl", ".png", ".md", ".npz", ".html", ".txt", ".urdf")
INSTANCES = {"robot": "Robot", "result": "Result", "problem": "Problem", "pb": "Problem",
             "report": "ValidationReport"}
"""Lower-case names the docs use for instances: their attributes are checked on the class."""
EXTERNAL_FLAGS = ("--leak-check",)
"""Flags of other tools that the docs quote alone (valgrind's)."""


def _modules() -> dict:
    """Every toolkit module, by its full and its last dotted name (last names that clash are dropped)."""
    full, last, clash = {}, {}, set()
    for info in pkgutil.walk_packages(toolkit.__path__, "toolkit."):
        try:
            mod = importlib.import_module(info.name)
        except ImportError:  # optional extras (animate, bench): not checked
            continue
        full[info.name] = mod
        short = info.name.rsplit(".", 1)[1]
        if short in last and last[short] is not mod:
            clash.add(short)
        last[short] = mod
    for short in clash:
        last.pop(short)
    return {"full": full, "last": last}


def _classes(modules: dict) -> dict:
    classes = {}
    for mod in [toolkit, *modules["full"].values()]:
        for name, obj in vars(mod).items():
            if isinstance(obj, type) and getattr(obj, "__module__", "").startswith("toolkit"):
                classes.setdefault(name, obj)
    return classes


def _resolve(obj, parts) -> bool:
    for k, part in enumerate(parts):
        if not hasattr(obj, part):
            if k != len(parts) - 1 or not isinstance(obj, type):
                return False
            # an instance attribute: a dataclass field, or assigned as self.<part> in the class
            if part in getattr(obj, "__dataclass_fields__", {}):
                return True
            try:
                source = inspect.getsource(obj)
            except (OSError, TypeError):
                return False
            assigned = rf"\bself\.{part}\s*(:[^=\n]*)?=|\bself\.{part}\s*,[^=\n]*=(?!=)"
            return re.search(assigned, source) is not None
        obj = getattr(obj, part)
    return True


def _names():
    for path in DOCS:
        for number, line in enumerate(path.read_text().splitlines(), 1):
            for token in TICKS.findall(line):
                yield f"{path.relative_to(ROOT)}:{number}", token.strip()


def _sources(pattern: str) -> str:
    return "\n".join(p.read_text(errors="replace") for p in ROOT.glob(pattern) if p.is_file())


def test_named_python_objects_exist():
    modules = _modules()
    classes = _classes(modules)
    missing = []
    for where, token in _names():
        m = DOTTED.match(token)
        if not m or token.endswith(FILES):
            continue
        parts = m.group(1).split(".")
        if parts[0] in INSTANCES:
            parts[0] = INSTANCES[parts[0]]
        if parts[0] == "toolkit":
            for k in range(len(parts), 0, -1):  # the longest importable prefix, then attributes
                name = ".".join(parts[:k])
                if name == "toolkit" or name in modules["full"]:
                    base = toolkit if name == "toolkit" else modules["full"][name]
                    if not _resolve(base, parts[k:]):
                        missing.append(f"{where}: {token}")
                    break
        elif parts[0] in classes:
            if not _resolve(classes[parts[0]], parts[1:]):
                missing.append(f"{where}: {token}")
        elif parts[0] in modules["last"]:
            if not _resolve(modules["last"][parts[0]], parts[1:]):
                missing.append(f"{where}: {token}")
    assert not missing, "names in the docs that do not exist:\n" + "\n".join(missing)


def test_named_c_symbols_exist():
    text = _sources("toolkit/codegen/**/*")
    missing = [f"{where}: {token}" for where, token in _names()
               if (m := C_NAME.match(token)) and not re.search(rf"\b{m.group(1)}\b", text)]
    assert not missing, "C names in the docs that the C sources do not have:\n" + "\n".join(missing)


def test_named_flags_exist():
    text = _sources("toolkit/cli.py") + _sources("validation/*.py") + _sources("toolkit/bench*.py")
    missing = []
    for where, token in _names():
        if not (token.startswith(("toolkit ", "python validation/", "--")) or "validation/" in token):
            continue  # another tool's command line
        if token.startswith(EXTERNAL_FLAGS):
            continue
        for flag in re.findall(r"(?<![\w-])(--[a-z][a-z0-9-]*)", token):
            if not re.search(rf"[\"']{re.escape(flag)}[\"'=]", text):
                missing.append(f"{where}: {flag}")
    assert not missing, "command-line flags in the docs that no parser defines:\n" + "\n".join(missing)
