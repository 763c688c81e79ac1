"""The record of a sweep on disk: one JSON line per finished task, appended as it ends, so that an
interrupted sweep (Ctrl-C, SIGKILL, a crash of the machine) loses only the tasks in flight and the
same command goes on from there.

Two files: the lines (``trials.jsonl`` for ``toolkit reproduce``) and the run file (``run.json``):
the settings the results depend on (a folder of other settings is refused) and one entry per
invocation (how many tasks it found done, ran, and saw fail). A line is one of

- ``{"invocation": n, FIELD: record}``: a task that returned (FIELD "trial" or "case");
- ``{"invocation": n, "failed": {**the task's key fields, "error": ..., "traceback": ...}}``: one that
  raised (:class:`toolkit.reproduce.engine.TaskError`).

A task with a result is done. A failed one runs again in the next invocation, once: after
MAX_ATTEMPTS failures it stays failed, reported with its last error, and later invocations leave it
(an error that repeats would otherwise cost every resume its time again; a fresh --out folder
starts over). Each line is flushed and fsynced before the next task's; a line cut short by a kill
is dropped when the file is opened again, and that task runs again.
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Callable

MAX_ATTEMPTS = 2


class Journal:
    """The tasks of ``lines`` (a JSONL file) under ``settings`` (kept in ``run``, a JSON file).

    ``key(record)`` names a task by the fields of its record (or of its failure line), ``parse(record)``
    turns a stored record into the caller's object (a line it refuses counts as absent)."""

    def __init__(self, lines: Path, run: Path, settings: dict, key: Callable[[dict], tuple], field: str,
                 parse: Callable[[dict], object] = lambda record: record, noun: str = "tasks"):
        settings = json.loads(json.dumps(settings))  # as it reads back from the run file (tuples as lists)
        self.lines, self.run_path, self.settings = Path(lines), Path(run), settings
        self.key, self.field = key, field
        self.run = json.loads(self.run_path.read_text()) if self.run_path.exists() else {"settings": settings,
                                                                                           "invocations": []}
        theirs = {k: self.run["settings"].get(k) for k in settings}
        if theirs != settings:
            differ = ", ".join(f"{k} {theirs[k]!r} (now {settings[k]!r})" for k in settings if theirs[k] != settings[k])
            raise ValueError(f"{self.lines.parent} holds {noun} of another setting: {differ}; choose another --out")
        self.results: dict[tuple, object] = {}       # key -> parsed record
        self.failures: dict[tuple, list[dict]] = {}  # key -> its failure lines, oldest first
        counts: dict[int, list[int]] = {}            # invocation -> [ran, failed]
        for line in self._read_whole_lines():
            try:
                entry = json.loads(line)
                if "failed" in entry:
                    self.failures.setdefault(self.key(entry["failed"]), []).append(entry["failed"])
                else:
                    self.results[self.key(entry[self.field])] = parse(entry[self.field])
            except (ValueError, KeyError, TypeError):
                continue  # not a line of this journal: that task runs again
            count = counts.setdefault(entry.get("invocation", -1), [0, 0])
            count[0] += 1
            count[1] += "failed" in entry
        for n, invocation in enumerate(self.run["invocations"]):  # an interrupted invocation: count its lines
            invocation["ran"], invocation["failed"] = counts.get(n, [0, 0])
        self.invocation = len(self.run["invocations"])

    def _read_whole_lines(self) -> list[str]:
        if not self.lines.exists():
            return []
        data = self.lines.read_bytes()
        whole = data[:data.rfind(b"\n") + 1]
        if len(whole) < len(data):  # the last line was cut by a kill: drop it, so the next one starts a line
            with open(self.lines, "r+b") as f:
                f.truncate(len(whole))
        return whole.decode().splitlines()

    def done(self, key: tuple) -> bool:
        """A result, or failed MAX_ATTEMPTS times: not run again."""
        return key in self.results or len(self.failures.get(key, ())) >= MAX_ATTEMPTS

    def failure(self, key: tuple) -> dict | None:
        """The last failure of a task without a result, with "attempts" (how many times it failed)."""
        if key in self.results or key not in self.failures:
            return None
        return {**self.failures[key][-1], "attempts": len(self.failures[key])}

    def begin(self, wanted: int, found: int) -> None:
        self.run["invocations"].append({"wanted": wanted, "found_on_disk": found, "ran": 0, "failed": 0,
                                        "finished": False})
        self._write_run()

    def add(self, record: dict, parsed: object = None) -> None:
        self._append({self.field: record})
        self.results[self.key(record)] = record if parsed is None else parsed

    def add_failure(self, identity: dict, error) -> None:
        """``identity``: the task's key fields; ``error``: its TaskError."""
        failed = {**identity, "error": error.error, "traceback": error.traceback}
        self._append({"failed": failed})
        self.failures.setdefault(self.key(failed), []).append(failed)
        self.run["invocations"][-1]["failed"] += 1

    def end(self) -> None:
        self.run["invocations"][-1]["finished"] = True
        self._write_run()

    def _append(self, entry: dict) -> None:
        with open(self.lines, "a") as f:
            f.write(json.dumps({"invocation": self.invocation, **entry}) + "\n")
            f.flush()
            os.fsync(f.fileno())
        self.run["invocations"][-1]["ran"] += 1

    def _write_run(self) -> None:
        tmp = self.run_path.with_name(self.run_path.name + ".tmp")
        tmp.write_text(json.dumps(self.run, indent=2))
        os.replace(tmp, self.run_path)
