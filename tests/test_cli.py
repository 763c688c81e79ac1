"""The command line's wrong inputs: one line ``error: ...`` naming the key or file, exit status 2,
checked before any long work (the output path before the solve); planner options reach the solver."""

from __future__ import annotations

import importlib
import json
import re

import pytest

from toolkit.cli import main

SMALL = ["--set", "T=0.5", "--set", "dt=0.025"]  # N = 20: a solve takes a fraction of a second


def run(capsys, *argv):
    code = main(list(argv))
    out, err = capsys.readouterr()
    return code, out, err


def one_line_error(code, err) -> str:
    """The single stderr line of a wrong input (exit status 2)."""
    assert code == 2, err
    assert err.startswith("error: ") and err.endswith("\n") and err.count("\n") == 1, err
    assert "Traceback" not in err
    return err


def _no_solve(monkeypatch):
    """Make any solve fail the test: the inputs must be refused before it."""
    def fail(*a, **k):
        raise AssertionError("the CLI solved before checking its inputs")

    monkeypatch.setattr(importlib.import_module("toolkit.solve"), "solve", fail)
    monkeypatch.setattr(importlib.import_module("toolkit.validate"), "validate", fail)


# -- --set ---------------------------------------------------------------------------------------

def test_set_huge_horizon_refused_before_building(capsys, monkeypatch):
    _no_solve(monkeypatch)
    err = one_line_error(*run(capsys, "solve", "fetch_reach", "--set", "T=1e9")[::2])
    assert "--set T=1e9:" in err and "dt = 0.001 s (the problem's default)" in err and "N = 1e+12" in err
    err = one_line_error(*run(capsys, "validate", "fetch_reach", "--set", "T=1e9", "--set", "dt=0.001")[::2])
    assert "--set T=1e9 --set dt=0.001:" in err and "N = 1e+12" in err and "limit" in err
    err = one_line_error(*run(capsys, "export", "fetch_reach", "--out", "unused", "--set", "dt=1e-9")[::2])
    assert "--set dt=1e-9:" in err and "T = 5 s (the problem's default)" in err and "N = 5e+09" in err


def test_set_wrong_type_names_the_key(capsys):
    err = one_line_error(*run(capsys, "solve", "fetch_reach", "--set", "dt=abc")[::2])
    assert err.startswith("error: --set dt=abc: dt must be")
    err = one_line_error(*run(capsys, "solve", "fetch_reach", "--set", "w_T=-1")[::2])
    assert "--set w_T=-1:" in err


@pytest.mark.parametrize("pair, says", [("goal=abc", "goal must be"), ("q0=[1,2]", "q0 must have shape (7,)"),
                                         ("joint_limits=3", "make_problem of"),
                                         ("obstacles=[1]", "make_problem of")])
def test_set_value_rejected_by_the_problem_names_the_key(capsys, pair, says):
    err = one_line_error(*run(capsys, "solve", "fetch_reach", "--set", pair)[::2])
    assert f"--set {pair}:" in err and says in err


def test_set_unknown_key_lists_the_make_problem_keywords(capsys):
    err = one_line_error(*run(capsys, "solve", "fetch_reach", "--set", "foo=1")[::2])
    assert "--set foo=1:" in err and "no keyword 'foo'" in err
    for name in ("goal", "T", "dt", "q0", "joint_limits", "obstacles", "allow_infeasible_start", "w_T", "w_q",
                 "max_iter", "tol", "constraint_mode"):  # the problem's keywords and the solver's options
        assert re.search(rf" {name}[,;]", err) or err.rstrip().endswith(f" {name}"), name
    err = one_line_error(*run(capsys, "solve", "fetch_reach", "--set", "=3")[::2])
    assert "--set expects KEY=VALUE" in err


# -- problem files ---------------------------------------------------------------------------------

def test_problem_file_with_a_syntax_error(capsys, tmp_path):
    path = tmp_path / "broken.py"
    path.write_text("from toolkit import Problem\ndef make_problem(**overrides:\n    pass\n")
    err = one_line_error(*run(capsys, "solve", str(path))[::2])
    assert f"problem file {path}: SyntaxError at line 2" in err


def test_problem_file_raising_on_import_or_in_make_problem(capsys, tmp_path):
    path = tmp_path / "raises.py"
    path.write_text("import toolkit\n\nx = undefined_name\n")
    err = one_line_error(*run(capsys, "solve", str(path))[::2])
    assert f"problem file {path}: NameError at line 3 on import" in err
    path.write_text("def make_problem(**overrides):\n    return undefined_name\n")
    err = one_line_error(*run(capsys, "validate", str(path))[::2])
    assert f"problem file {path}: NameError at line 2 in make_problem" in err
    path.write_text("make_problem = 3\n")
    assert "make_problem is a value of type int" in one_line_error(*run(capsys, "solve", str(path))[::2])
    path.write_text("\n")
    assert "defines no make_problem" in one_line_error(*run(capsys, "solve", str(path))[::2])


@pytest.mark.parametrize("returned, says", [("3", "a value of type int (3)"), ("None", "None"),
                                            ("{'T': 1}", "a value of type dict ({'T': 1})")])
def test_make_problem_returning_something_else(capsys, tmp_path, returned, says):
    path = tmp_path / "other.py"
    path.write_text(f"def make_problem(**overrides):\n    return {returned}\n")
    err = one_line_error(*run(capsys, "solve", str(path))[::2])
    assert f"problem file {path}: make_problem returned {says}, not a toolkit.Problem" in err


def test_make_problem_out_of_memory(capsys, tmp_path):
    path = tmp_path / "huge.py"
    path.write_text("def make_problem(**overrides):\n    raise MemoryError('Unable to allocate 50.9 TiB')\n")
    err = one_line_error(*run(capsys, "solve", str(path))[::2])
    assert f"problem file {path}: the problem does not fit in memory (Unable to allocate 50.9 TiB)" in err
    err = one_line_error(*run(capsys, "solve", str(path), "--set", "T=2")[::2])
    assert "--set T=2: the problem does not fit in memory" in err


def test_unknown_problem_and_missing_file(capsys, tmp_path):
    assert "unknown problem 'nope'" in one_line_error(*run(capsys, "solve", "nope")[::2])
    assert str(tmp_path / "no.py") in one_line_error(*run(capsys, "solve", str(tmp_path / "no.py"))[::2])


# -- output paths ------------------------------------------------------------------------------------

def test_solve_out_at_an_existing_file_fails_before_solving(capsys, tmp_path, monkeypatch):
    _no_solve(monkeypatch)
    target = tmp_path / "result.txt"
    target.write_text("keep me")
    for verb in ("solve", "validate"):
        err = one_line_error(*run(capsys, verb, "fetch_reach", *SMALL, "--out", str(target))[::2])
        assert f"--out: output folder {target} exists and is not a folder" in err
    (tmp_path / "out" / "trajectory.png").mkdir(parents=True)  # a folder where a file goes
    err = one_line_error(*run(capsys, "solve", "fetch_reach", *SMALL, "--out", str(tmp_path / "out"))[::2])
    assert "trajectory.png is a folder" in err
    assert target.read_text() == "keep me"


def test_solve_out_failing_after_the_solve_still_prints_the_result(capsys, tmp_path, monkeypatch):
    def full_disk(*a, **k):
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(importlib.import_module("toolkit.output"), "write_solution", full_disk)
    code, out, err = run(capsys, "solve", "fetch_reach", *SMALL, "--backend", "python", "--option", "max_iter=2",
                         "--json", "--out", str(tmp_path / "out"))
    one_line_error(code, err)
    assert "writing failed after the solve" in err and "No space left" in err
    assert json.loads(out)["iterations"] == 2


def test_export_out_at_an_existing_file(capsys, tmp_path):
    target = tmp_path / "pkg"
    target.write_text("keep me")
    err = one_line_error(*run(capsys, "export", "fetch_reach", *SMALL, "--out", str(target))[::2])
    assert f"--out {target}: exists and is not a folder" in err
    assert target.read_text() == "keep me"


def test_export_into_a_non_empty_folder(capsys, tmp_path):
    out = tmp_path / "pkg"
    (out / "build").mkdir(parents=True)
    (out / "build" / "CMakeCache.txt").write_text("old")
    (out / "notes.txt").write_text("mine")
    err = one_line_error(*run(capsys, "export", "fetch_reach", *SMALL, "--out", str(out))[::2])
    assert f"--out {out}: the folder is not empty (2 entries: build/, notes.txt)" in err and "--force" in err
    assert sorted(p.name for p in out.iterdir()) == ["build", "notes.txt"]  # nothing written

    code, text, err = run(capsys, "export", "fetch_reach", *SMALL, "--out", str(out), "--force")
    assert code == 0, err
    assert "replaced 0 files of the folder; kept 2 other files: build/ (1 file), notes.txt" in text
    code, text, err = run(capsys, "export", "fetch_reach", *SMALL, "--out", str(out), "--force", "--json",
                          "--option", "max_iter=7", "--coarse-dt", "0")
    assert code == 0, err
    summary = json.loads(text)
    assert summary["replaced"] == sorted(summary["files"]) and "CMakeLists.txt" in summary["replaced"]
    assert summary["kept"] == ["build/CMakeCache.txt", "notes.txt"]
    assert (out / "notes.txt").read_text() == "mine"
    assert json.loads((out / "manifest.json").read_text())["options"]["max_iter"] == 7


# -- planner options --------------------------------------------------------------------------------

def test_solve_option_max_iter_reaches_the_solver(capsys):
    code, out, err = run(capsys, "solve", "fetch_reach", *SMALL, "--backend", "python", "--option", "max_iter=3",
                         "--json")
    summary = json.loads(out)
    assert code == 1 and summary["status"] == "max_iterations" and summary["iterations"] == 3  # default 50
    # the coarse start's grid: dt = 5 ms, coarse 25 ms -> factor 5
    code, out, err = run(capsys, "solve", "fetch_reach", "--set", "T=0.2", "--set", "dt=0.005", "--backend",
                         "python", "--option", "max_iter=2", "--coarse-dt", "0.025", "--json")
    summary = json.loads(out)
    assert summary["iterations"] == 2 and summary["coarse_factor"] == 5 and summary["coarse_iterations"] <= 2


def test_solve_says_when_the_windows_keep_the_goal_out_of_reach(capsys):
    windows = ('joint_limits={"shoulder_pan_joint": [-0.01, 0.01], "shoulder_lift_joint": [-0.61, -0.59], '
               '"elbow_flex_joint": [1.55, 1.65], "upperarm_roll_joint": [1.15, 1.25]}')
    with pytest.warns(UserWarning, match="cannot be reached within the joint windows"):
        code, out, err = run(capsys, "solve", "fetch_joint_limited", "--set", "T=2.0", "--set", "dt=0.025",
                             "--set", windows, "--backend", "python")
    line = [l for l in out.splitlines() if "cannot be reached" in l]
    assert len(line) == 1 and "145.0 mm away" in line[0] and "shoulder_pan_joint>=-0.01 (window)" in line[0]
    code, out, err = run(capsys, "solve", "fetch_joint_limited", "--set", "T=0.5", "--set", "dt=0.025",
                         "--backend", "python")
    assert "cannot be reached" not in out


def test_validate_passes_the_planner_options(capsys, monkeypatch):
    seen = {}

    def fake_validate(problem, method, backend, **options):
        seen.update(options)
        raise ValueError("stopped after the options were passed")

    monkeypatch.setattr(importlib.import_module("toolkit.validate"), "validate", fake_validate)
    code, _, err = run(capsys, "validate", "fetch_reach", *SMALL, "--option", "max_iter=200", "--option",
                       "constraint_mode=field", "--coarse-dt", "0")
    assert "stopped after" in one_line_error(code, err)
    assert seen == {"max_iter": 200, "constraint_mode": "field", "coarse_dt": 0.0}


@pytest.mark.parametrize("argv, says", [
    (["--option", "foo=1"], "--option foo=1: unknown planner option 'foo'; options are: constraint_mode, max_iter"),
    (["--option", "max_iter=abc"], "--option max_iter=abc: max_iter must be an integer, got 'abc'"),
    (["--option", "max_iter=2.5"], "--option max_iter=2.5: max_iter must be an integer"),
    (["--option", "tol=x"], "--option tol=x: tol must be a finite number"),
    (["--option", "coarse_dt=0.1"], "(use --coarse-dt)"),
    (["--option", "max_iter"], "--option expects KEY=VALUE"),
    (["--coarse-dt", "-1"], "argument --coarse-dt: expected a number of seconds >= 0"),
    (["--coarse-dt", "abc"], "argument --coarse-dt"),
    (["--method", "ipopt", "--option", "max_iter=3"], "method 'ipopt' takes none"),
])
def test_planner_option_errors(capsys, monkeypatch, argv, says):
    _no_solve(monkeypatch)
    assert says in one_line_error(*run(capsys, "solve", "fetch_reach", *SMALL, *argv)[::2])


def test_usage_errors_are_one_line(capsys):
    assert "required: problem" in one_line_error(*run(capsys, "solve")[::2])
    assert "unrecognized arguments: --bogus" in one_line_error(*run(capsys, "solve", "fetch_reach", "--bogus")[::2])
    assert "--lock expects JOINT=VALUE" in one_line_error(*run(capsys, "robot", "fetch", "--lock", "x")[::2])
    assert "output file" in one_line_error(*run(capsys, "bench", "--out", "/")[::2])


def test_solve_says_when_it_restarted_from_the_other_initial_path(capsys, tmp_path):
    """Fuzz case 134 ends 9.5 cm inside a sphere from the Adapt path and converges from the LQR path:
    the solve's line and its JSON say so."""
    path = tmp_path / "case134.py"
    path.write_text("from validation import fuzz\n\n\ndef make_problem():\n    return fuzz.make_case(0, 134).problem()\n")
    code, out, _ = run(capsys, "solve", str(path))
    assert code == 0, out
    assert "restarted from the optimal-lqr initial path: the first solve ended line_search_failed" in out
    code, out, _ = run(capsys, "solve", str(path), "--json")
    restart = json.loads(out.splitlines()[-1])["restart"]
    assert restart["first_status"] == "line_search_failed" and restart["first_max_violation"] > 1e-2


def test_set_takes_solver_options_too(capsys):
    code, out, err = run(capsys, "solve", "fetch_reach", "--set", "dt=0.01", "--set", "max_iter=200", "--set", "tol=1e-7")
    assert code == 0, err
    assert "converged" in out
    err = one_line_error(*run(capsys, "solve", "fetch_reach", "--set", "max_iter=-1")[::2])
    assert "--set max_iter=-1:" in err and "max_iter" in err
