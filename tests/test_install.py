"""The toolkit installed as a wheel (``pip install .``, not editable) runs a bundled problem.

The wheel is built from a copy of the package's sources (no build/ or egg-info left in the checkout)
with this venv's setuptools (no build isolation: no download), and installed without its
dependencies into a fresh venv. Its dependencies (casadi, pinocchio, ...) are this venv's, seen
through a .pth file that leaves out this venv's editable install of the toolkit, so that the
toolkit, its C sources and the bundled problems can only come from the wheel.
"""

import json
import os
import shutil
import site
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
SOURCES = ("pyproject.toml", "README.md", "toolkit", "problems")


def run(*argv, **kw):
    done = subprocess.run(argv, capture_output=True, text=True, **kw)
    assert done.returncode == 0, f"{' '.join(map(str, argv))}\n{done.stdout}\n{done.stderr}"
    return done.stdout


def bridge_to_this_venv(venv: Path) -> None:
    """A .pth file in the new venv that puts this venv's site-packages after its own and runs their
    .pth lines (pinocchio's cmeel prefix is added by one), except the editable toolkit's finder."""
    lines = []
    for outer in site.getsitepackages():
        lines.append(outer)
        for pth in sorted(Path(outer).glob("*.pth")):
            if not pth.name.startswith("__editable__"):
                lines += [line for line in pth.read_text().splitlines() if line.startswith("import ")]
    inner = run(venv / "bin" / "python", "-c", "import site; print(site.getsitepackages()[0])").strip()
    (Path(inner) / "toolkit_test_dependencies.pth").write_text("\n".join(lines) + "\n")


@pytest.fixture(scope="module")
def installed(tmp_path_factory):
    """A venv with the toolkit installed from its wheel: its bin folder."""
    root = tmp_path_factory.mktemp("install")
    source = root / "source"
    source.mkdir()
    for name in SOURCES:
        if (REPO / name).is_dir():
            shutil.copytree(REPO / name, source / name, ignore=shutil.ignore_patterns("__pycache__", "*.so"))
        else:
            shutil.copy2(REPO / name, source / name)
    run(sys.executable, "-m", "pip", "wheel", "-q", "--no-deps", "--no-build-isolation", "--no-index",
        "-w", root / "dist", source)
    wheel = next((root / "dist").glob("toolkit-*.whl"))
    venv = root / "venv"
    run(sys.executable, "-m", "venv", "--without-pip", venv)
    run(sys.executable, "-m", "pip", "--python", venv / "bin" / "python", "install", "-q", "--no-deps",
        "--no-index", wheel)
    bridge_to_this_venv(venv)
    return venv / "bin"


def clean_env(cwd: Path) -> dict:
    """This process's environment without the paths that would make the checkout importable, and
    with a cache of its own, so that the C solver is compiled from the wheel's sources."""
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "PYTHONHOME", "VIRTUAL_ENV")}
    env.update(PWD=str(cwd), TOOLKIT_CACHE=str(cwd / "cache"))
    return env


def test_the_wheel_holds_the_toolkit_and_the_bundled_problems(installed, tmp_path):
    where = json.loads(run(installed / "python", "-c",
                           "import json, toolkit, problems\n"
                           "from toolkit.problem.registry import problem_names, problems_dir\n"
                           "print(json.dumps({'toolkit': toolkit.__file__, 'problems': str(problems_dir()),"
                           " 'names': problem_names()}))", cwd=tmp_path, env=clean_env(tmp_path)))
    venv = installed.parent
    assert Path(where["toolkit"]).is_relative_to(venv) and Path(where["problems"]).is_relative_to(venv), where
    bundled = sorted(p.stem for p in (REPO / "problems").glob("*.py") if not p.name.startswith("_"))
    assert where["names"] == bundled and "fetch_joint_limited" in bundled


def test_the_installed_cli_validates_a_bundled_problem(installed, tmp_path):
    """The main job's command on a short horizon: the problem by name, the C solver generated and
    compiled from the wheel's sources into an empty cache (2.5 s), Ipopt on the same problem."""
    out = run(installed / "toolkit", "validate", "fetch_joint_limited", "--set", "T=0.5", "--set", "dt=0.01",
              "--json", cwd=tmp_path, env=clean_env(tmp_path))
    report = json.loads(out.splitlines()[-1])
    assert report["problem"] == "fetch_joint_limited"
    assert report["planner"]["backend"] == "c" and report["planner"]["status"] == "converged"
    assert not report["planner"]["cached"] and Path(report["planner"]["library"]).is_relative_to(tmp_path)
    assert report["ipopt"]["status"] == "converged" and abs(report["cost_gap"]) < 1e-4
