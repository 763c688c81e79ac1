"""Compile the C backend's translation units in parallel, each object cached by what it is made of.

A library is linked from three kinds of objects: the kernels of the statement (``tk_kernels.c``),
the kernels of the robot's dynamics (``tk_dynamics.c``: the same for every statement on that robot,
dynamics level and dt, and at the torque level the largest to compile, about 5 s for ABA's
derivatives) and the core (its phase files, ``build.CORE_PHASES``, specialised by
``problem_config.h``, and ``linalg.c``, ``adapt.c``). Each object is kept in ``<cache>/objects/<key>.o``, key = SHA-256 of the unit's source,
the headers it includes, the flags and the compiler's version line, so a problem with a new
statement on a known robot recompiles only its own kernels and the core. The units left to compile
run as parallel compiler processes, one per core.

The object cache is an optimisation only: an object is written to a temporary name and renamed into
place (concurrent builds are safe), and a cache that cannot be written is not an error (the objects
are then compiled every time).
"""

from __future__ import annotations

import hashlib
import os
import subprocess
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

SECONDS_PER_BYTE = 1e-5
"""Compilation time per byte of C at -O3, measured on the 2-core development machine (the torque-level
tk_dynamics.c, 530 kB: 5.4 s; the core's ilqr.c before it was split by phase, 120 kB: 2.1 s): the
estimate of the progress message."""


@dataclass(frozen=True)
class Unit:
    """A translation unit: its source in the build folder, the files of that folder it includes, and
    flags of its own (after the build's: an -O here overrides the build's)."""

    source: str
    headers: tuple[str, ...]
    flags: tuple[str, ...] = ()


@dataclass
class Compiled:
    """What :func:`compile_units` did: the objects in link order, how many units it compiled (not
    found in the cache) and the wall time."""

    objects: list[Path]
    compiled: list[str]
    seconds: float


def object_key(work: Path, unit: Unit, flags, compiler_version: str) -> str:
    h = hashlib.sha256()
    for name in (unit.source, *unit.headers):
        h.update(name.encode() + b"\0" + (work / name).read_bytes() + b"\0")
    h.update(" ".join((*flags, *unit.flags)).encode() + b"\0" + compiler_version.encode())
    return h.hexdigest()[:32]


def estimate_seconds(work: Path, units) -> float:
    """About how long compiling ``units`` takes, on as many cores as this machine has."""
    times = [SECONDS_PER_BYTE * (work / u.source).stat().st_size for u in units]
    return max(max(times, default=0.0), sum(times) / (os.cpu_count() or 1))


def compile_units(work: Path, units, cc: str, flags, compiler_version: str, store: Path, announce=None) -> Compiled:
    """Objects of ``units`` (sources in ``work``), from ``store`` or compiled there in parallel;
    ``announce(units)`` is called with the units to compile, if any, before they start."""
    t0 = time.perf_counter()
    keys = [object_key(work, u, flags, compiler_version) for u in units]
    objects, todo = [], []
    for unit, key in zip(units, keys):
        cached = store / f"{key}.o"
        if cached.is_file():
            objects.append(cached)
        else:
            target = work / (Path(unit.source).stem + ".o")
            objects.append(target)
            todo.append((unit, key, target))
    if todo and announce is not None:
        announce([unit for unit, _, _ in todo])
    running: list[tuple[subprocess.Popen, list[str], Unit, str, Path]] = []
    failures = []

    def reap(entry):
        proc, cmd, unit, key, target = entry
        _, err = proc.communicate()
        if proc.returncode != 0:
            failures.append(f"{' '.join(cmd)}\n{err}")
        else:
            _store(target, store / f"{key}.o")

    for unit, key, target in todo:
        if len(running) >= (os.cpu_count() or 1):
            reap(running.pop(0))
        cmd = [cc, *flags, *unit.flags, "-c", "-I", str(work), "-o", str(target), str(work / unit.source)]
        running.append((subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True),
                        cmd, unit, key, target))
    for entry in running:
        reap(entry)
    if failures:
        raise RuntimeError("compiling the C backend failed:\n" + "\n".join(failures))
    return Compiled(objects, [u.source for u, _, _ in todo], time.perf_counter() - t0)


def _store(obj: Path, final: Path) -> None:
    """Copy ``obj`` into the object cache as ``final`` (atomic rename; a cache that cannot be written
    is skipped: the object is compiled again next time)."""
    try:
        final.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(prefix=".tmp_", suffix=".o", dir=final.parent)
        try:
            with os.fdopen(fd, "wb") as f:
                f.write(obj.read_bytes())
            os.replace(tmp, final)
        except BaseException:
            os.unlink(tmp)
            raise
    except OSError:
        pass
