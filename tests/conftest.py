"""Session-wide set-up of the test suite.

Compiled solvers go to a cache of this run's own (a temporary folder, removed at the end), never to
the user's ``~/.cache/toolkit``: a test then sees what a fresh machine sees, and a stale or foreign
library cannot make it pass. Under pytest-xdist the controller makes the folder before it starts the
workers, which inherit it through the environment, so the workers share one cache (a new entry is
staged and renamed into place, so concurrent builds are safe: tests/test_cache.py).
``TOOLKIT_TEST_CACHE=DIR`` keeps the cache in DIR across runs instead (a developer's repeated runs).

The suite runs on pytest-xdist's workers (pyproject: ``-n auto --dist loadgroup``). A test that uses
a module-scoped fixture (a built package, a solved problem) is grouped with its module, so that the
fixture is made once per run, on one worker; every other test goes to whichever worker is free.
"""

from __future__ import annotations

import os
import shutil
import tempfile

import pytest

_OWN_CACHE = pytest.StashKey[str]()


def pytest_configure(config):
    if hasattr(config, "workerinput"):  # an xdist worker: the controller has set the cache
        return
    kept = os.environ.get("TOOLKIT_TEST_CACHE")
    root = kept or tempfile.mkdtemp(prefix="toolkit-test-cache-")
    config.stash[_OWN_CACHE] = None if kept else root
    os.environ["TOOLKIT_CACHE"] = root


def pytest_unconfigure(config):
    root = config.stash.get(_OWN_CACHE, None)
    if root is not None:
        shutil.rmtree(root, ignore_errors=True)


def pytest_collection_modifyitems(config, items):
    for item in items:
        definitions = getattr(item, "_fixtureinfo", None)
        # a fixture of ours (pytest's own, such as tmp_path_factory, have an empty baseid) made once
        # per module or wider
        shared = definitions is not None and any(
            defs[-1].scope in ("module", "package", "session") and defs[-1].baseid
            for defs in definitions.name2fixturedefs.values())
        if shared:
            item.add_marker(pytest.mark.xdist_group(item.module.__name__))
