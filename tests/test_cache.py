"""The cache of compiled C libraries (toolkit/codegen/build.py) under faults.

A cached library is checked against its manifest (byte size and SHA-256, read without mapping the
file) before it is loaded, and rebuilt when it is truncated, corrupt, empty, another problem's or
unvouched for; a read-only cache is used without writing into it; concurrent builds and repairs of
one entry all succeed.

Every test works on a copy of one cache built once per module (small problem: fetch_reach, T = 0.2 s),
so each fault costs one compilation (about 2 s). Loading a truncated library crashes the process
(SIGBUS), so those cases run in a child process.
"""

from __future__ import annotations

import functools
import hashlib
import json
import os
import re
import shutil
import subprocess
import sys
import time
from pathlib import Path

import pytest

from toolkit.codegen import CSolver, build_library
from toolkit.codegen.build import LIBNAME, MANIFEST
from toolkit.problem.registry import load_problem

DT, OTHER_DT = 0.02, 0.04  # dt is compiled in: two problems, two libraries


def small_problem(dt=DT):
    return load_problem("fetch_reach", dt=dt, T=1.0)


@pytest.fixture(scope="module")
def pristine(tmp_path_factory):
    """A cache holding the libraries of both problems: (root, entry of DT, entry of OTHER_DT)."""
    root = tmp_path_factory.mktemp("pristine")
    entry, other = (build_library(small_problem(dt), cache_dir=root).path.parent for dt in (DT, OTHER_DT))
    return root, entry, other


@pytest.fixture
def cache(pristine, tmp_path):
    """A fresh copy of the pristine cache: (root, entry of DT, entry of OTHER_DT)."""
    root, entry, other = pristine
    copy = tmp_path / "cache"
    shutil.copytree(root, copy)
    return copy, copy / entry.relative_to(root), copy / other.relative_to(root)


def assert_sound(entry: Path):
    """The entry's manifest names it and describes the bytes of its library."""
    manifest = json.loads((entry / MANIFEST).read_text())
    data = (entry / LIBNAME).read_bytes()
    assert manifest["key"] == entry.name
    assert manifest["size"] == len(data) and manifest["sha256"] == hashlib.sha256(data).hexdigest()


def truncate_half(lib: Path):
    data = lib.read_bytes()
    lib.write_bytes(data[: len(data) // 2])


# -- children: load the library in another process ------------------------------------------------

CHILD = r"""
import json, os, sys, time, warnings
from pathlib import Path
from toolkit.codegen import CSolver
from toolkit.problem.registry import load_problem

warnings.simplefilter("always")
problem = load_problem("fetch_reach", dt=float(sys.argv[2]), T=1.0)
if len(sys.argv) > 3:  # barrier: start building when the parent says so
    barrier = Path(sys.argv[3])
    (barrier / f"ready-{os.getpid()}").touch()
    while not (barrier / "go").exists():
        time.sleep(0.005)
start = time.time()
solver = CSolver(problem, cache_dir=sys.argv[1])  # builds (or finds) and loads the library
end = time.time()
print(json.dumps({"path": str(solver.library.path), "cached": solver.library.cached, "start": start, "end": end,
                  "workspace_bytes": solver.build_info["workspace_bytes"]}))
"""

# a read-only bind mount of "$0" in the child's own mount namespace, then run "$@"
RO_MOUNT = 'mount --bind "$0" "$0" && mount -o remount,ro,bind "$0" "$0" && exec "$@"'


def start_child(root: Path, tmp: Path, *, dt=DT, prefix=(), barrier=None) -> subprocess.Popen:
    """A child process that builds and loads the library of the small problem from the cache ``root``;
    its temporary folder is ``tmp`` (a fresh one, so that the test can see what is left in it)."""
    tmp.mkdir()
    env = dict(os.environ, OMP_NUM_THREADS="1", TMPDIR=str(tmp))
    args = [*prefix, sys.executable, "-c", CHILD, str(root), repr(dt)] + ([str(barrier)] if barrier else [])
    # cwd outside the repository: the child imports the toolkit the test imports (installed or PYTHONPATH)
    return subprocess.Popen(args, env=env, cwd=tmp, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def finish(proc: subprocess.Popen) -> dict:
    out, err = proc.communicate(timeout=300)
    assert proc.returncode == 0, f"child exited with {proc.returncode} (-7 is SIGBUS):\n{err}"
    return {**json.loads(out.splitlines()[-1]), "stderr": err}


def run_child(root: Path, tmp: Path, **kw) -> dict:
    return finish(start_child(root, tmp, **kw))


@functools.cache
def can_mount_read_only() -> bool:
    """Whether this process may bind-mount a folder read-only in a private mount namespace."""
    probe = Path(os.environ.get("TMPDIR", "/tmp")) / f"tk_ro_probe_{os.getpid()}"
    probe.mkdir(exist_ok=True)
    try:
        cmd = ["unshare", "--mount", "sh", "-c", RO_MOUNT, str(probe), "touch", str(probe / "x")]
        proc = subprocess.run(cmd, capture_output=True, text=True)
        return proc.returncode != 0 and "Read-only" in proc.stderr and not (probe / "x").exists()
    except OSError:
        return False
    finally:
        shutil.rmtree(probe, ignore_errors=True)


def run_read_only(root: Path, tmp: Path) -> dict:
    """run_child with the cache ``root`` read-only. For root, whom chmod does not stop, the child runs
    with a read-only bind mount of the cache (writes fail with EROFS); for other users chmod a-w does."""
    if os.geteuid() != 0:
        subprocess.run(["chmod", "-R", "a-w", str(root)], check=True)
        try:
            return run_child(root, tmp)
        finally:
            subprocess.run(["chmod", "-R", "u+w", str(root)], check=True)
    if not can_mount_read_only():
        pytest.skip("running as root without the right to mount a read-only folder (unshare --mount)")
    return run_child(root, tmp, prefix=["unshare", "--mount", "sh", "-c", RO_MOUNT, str(root)])


# -- the manifest ---------------------------------------------------------------------------------

def test_build_writes_a_manifest_of_the_library(pristine):
    _, entry, other = pristine
    assert_sound(entry)
    assert_sound(other)


# -- faulty entries are rebuilt -------------------------------------------------------------------

def _edit_hash(entry, other):
    manifest = json.loads((entry / MANIFEST).read_text())
    manifest["sha256"] = "0" * 64
    (entry / MANIFEST).write_text(json.dumps(manifest))


FAULTS = {
    "garbage": lambda entry, other: (entry / LIBNAME).write_bytes(os.urandom((entry / LIBNAME).stat().st_size)),
    "empty": lambda entry, other: (entry / LIBNAME).write_bytes(b""),
    "other_problem_library": lambda entry, other: shutil.copy(other / LIBNAME, entry / LIBNAME),
    "other_problem_library_and_manifest": lambda entry, other: [shutil.copy(other / name, entry / name)
                                                                for name in (LIBNAME, MANIFEST)],
    "manifest_hash_mismatch": _edit_hash,
    "no_manifest": lambda entry, other: (entry / MANIFEST).unlink(),  # e.g. an entry from before manifests
    "unreadable_manifest": lambda entry, other: (entry / MANIFEST).write_text("{"),
}


@pytest.mark.parametrize("fault", FAULTS)
def test_faulty_entry_is_rebuilt(cache, fault):
    """Before manifests: garbage and empty libraries raised OSError on every run, another problem's
    library was loaded (and rejected by CSolver as a stale cache) on every run."""
    root, entry, other = cache
    FAULTS[fault](entry, other)
    with pytest.warns(RuntimeWarning, match=re.escape(str(entry / LIBNAME))):
        solver = CSolver(small_problem(), cache_dir=root)
    assert solver.library.path == entry / LIBNAME and not solver.library.cached
    assert solver.build_info["workspace_bytes"] > 0
    assert_sound(entry)


def test_truncated_library_is_rebuilt_without_being_loaded(cache, tmp_path):
    """Loading a library truncated to half its size killed the process with SIGBUS."""
    root, entry, _ = cache
    truncate_half(entry / LIBNAME)
    child = run_child(root, tmp_path / "tmp")
    assert str(entry / LIBNAME) in child["stderr"] and "unusable" in child["stderr"]
    assert child["path"] == str(entry / LIBNAME) and not child["cached"]
    assert_sound(entry)


def test_library_damaged_after_it_was_built_in_this_process(cache):
    """The in-process memo checks the file again instead of trusting that it exists."""
    root, entry, _ = cache
    assert build_library(small_problem(), cache_dir=root).cached  # found, and remembered
    truncate_half(entry / LIBNAME)
    with pytest.warns(RuntimeWarning, match=re.escape(str(entry / LIBNAME))):
        again = build_library(small_problem(), cache_dir=root)
    assert again.path == entry / LIBNAME and not again.cached
    assert_sound(entry)


# -- read-only cache ------------------------------------------------------------------------------

def test_read_only_cache_is_read_without_writing(cache, tmp_path):
    """Before: a temporary folder was made in the cache before it was read, so this failed."""
    root, entry, _ = cache
    child = run_read_only(root, tmp_path / "tmp")
    assert child["path"] == str(entry / LIBNAME) and child["cached"]
    assert "Warning" not in child["stderr"], child["stderr"]
    assert list((tmp_path / "tmp").iterdir()) == []  # the code generation's folder was removed


def test_read_only_cache_with_a_faulty_library_builds_privately(cache, tmp_path):
    root, entry, _ = cache
    truncate_half(entry / LIBNAME)
    damaged = (entry / LIBNAME).read_bytes()
    child = run_read_only(root, tmp_path / "tmp")
    assert str(entry / LIBNAME) in child["stderr"] and "cannot write" in child["stderr"]
    private = Path(child["path"])
    assert private.parent.parent == tmp_path / "tmp" and str(private) in child["stderr"] and not child["cached"]
    assert (entry / LIBNAME).read_bytes() == damaged  # the cache was not touched
    assert list((tmp_path / "tmp").iterdir()) == []  # the private build was removed at exit


# -- concurrent processes -------------------------------------------------------------------------

def race(root: Path, tmp_path: Path, n=2) -> list[dict]:
    """n children that start building at the same moment (they wait at a barrier after importing)."""
    barrier = tmp_path / "barrier"
    barrier.mkdir()
    procs = [start_child(root, tmp_path / f"tmp{i}", barrier=barrier) for i in range(n)]
    deadline = time.monotonic() + 120
    while len(list(barrier.glob("ready-*"))) < n and time.monotonic() < deadline and \
            all(p.poll() is None for p in procs):
        time.sleep(0.01)
    (barrier / "go").touch()
    children = [finish(p) for p in procs]
    assert max(c["start"] for c in children) < min(c["end"] for c in children)  # the builds overlapped
    return children


def test_concurrent_builds_of_a_new_entry(tmp_path):
    root = tmp_path / "cache"
    children = race(root, tmp_path)
    entries = list((root / "codegen").iterdir())
    assert len(entries) == 1  # one entry, no staging folder left behind
    assert all(c["path"] == str(entries[0] / LIBNAME) for c in children)
    assert not any(c["cached"] for c in children)  # both compiled: neither saw the other's entry
    assert_sound(entries[0])


def test_concurrent_repairs_of_a_faulty_entry(cache, tmp_path):
    root, entry, other = cache
    truncate_half(entry / LIBNAME)
    children = race(root, tmp_path)
    assert all(c["path"] == str(entry / LIBNAME) for c in children)
    assert sorted(p.name for p in (root / "codegen").iterdir()) == sorted([entry.name, other.name])
    assert_sound(entry)
