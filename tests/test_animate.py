"""`toolkit animate`: a self-contained HTML animation that opens offline and shows the arm moving
(checked in headless Chromium), and a PNG keyframe strip; from reproduce and from solve folders."""

import os
import re
import shutil
import subprocess
import tempfile

import numpy as np
import pytest

from toolkit.cli import main

CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")
# flags for a closed network: without the background-networking ones Chromium's own connections
# are refused and it stalls; swiftshader is its software WebGL (no GPU here)
FLAGS = ["--headless", "--no-sandbox", "--disable-gpu", "--enable-unsafe-swiftshader", "--disable-quic",
         "--no-first-run", "--disable-background-networking", "--disable-component-update", "--disable-sync",
         "--window-size=800,600", "--virtual-time-budget=4000", "--hide-scrollbars"]
# XML namespace names in three.js's source: identifiers, never fetched
NAMESPACES = {"http://www.w3.org/1999/xhtml", "http://www.w3.org/2000/svg"}


@pytest.fixture(scope="module")
def shelf_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("shelf")
    assert main(["reproduce", "--scene", "shelf", "--goals", "1", "--methods", "optimal-adapt", "--out", str(out),
                 "--json"]) == 0
    return out


def _screenshot(html, moment, path):
    with tempfile.TemporaryDirectory() as profile:  # a new empty profile every time
        run = subprocess.run([CHROMIUM, *FLAGS, f"--user-data-dir={profile}", f"--screenshot={path}",
                              f"file://{html}#t={moment}"], capture_output=True, timeout=120)
    assert path.exists(), run.stderr.decode()[-2000:]
    import matplotlib.image as mpimg

    return mpimg.imread(path)[..., :3]


def _orange(image):
    """Pixels of the link spheres' orange (0xFF7F0E, shaded by the lights)."""
    r, g, b = image[..., 0], image[..., 1], image[..., 2]
    return (r > 0.55) & (g > 0.2) & (g < 0.75 * r) & (b < 0.35 * r)


def test_html_is_offline_and_shows_the_arm_moving_in_chromium(shelf_run, tmp_path, capsys):
    html = tmp_path / "shelf.html"
    strip = tmp_path / "strip.png"
    assert main(["animate", str(shelf_run), "--out", str(html), "--keyframes", str(strip)]) == 0
    assert f"wrote {html}" in capsys.readouterr().out
    text = html.read_text()
    urls = set(re.findall(r"https?://[^\s\"'<>)\\]+", text))
    assert urls <= NAMESPACES, urls - NAMESPACES  # nothing to fetch: the viewer's JavaScript is inlined
    assert "<script src" not in text and "<link" not in text
    assert strip.stat().st_size > 10_000
    if CHROMIUM is None:
        if os.environ.get("CI"):
            pytest.fail("chromium is missing: .ci/run installs it (apt-get install chromium)")
        pytest.skip("chromium is not installed")
    start = _screenshot(html, 0.0, tmp_path / "start.png")
    end = _screenshot(html, 5.9, tmp_path / "end.png")
    arm_start, arm_end = _orange(start), _orange(end)
    assert arm_start.sum() > 800 and arm_end.sum() > 800  # the arm is drawn at both moments
    moved = np.logical_xor(arm_start, arm_end).sum()
    assert moved > 0.2 * min(arm_start.sum(), arm_end.sum())  # and it has moved between them
    assert not np.array_equal(start, end)


def test_animate_a_solve_folder_and_bad_folders(tmp_path, capsys):
    solved = tmp_path / "solved"
    assert main(["solve", "fetch_table", "--out", str(solved), "--json"]) in (0, 1)
    capsys.readouterr()
    html = tmp_path / "table.html"
    assert main(["animate", str(solved), "--out", str(html)]) == 0
    text = html.read_text()
    assert "fetch_table: optimal-adapt" in text and text.count('"') > 100
    assert main(["animate", str(tmp_path / "empty"), "--out", str(tmp_path / "x.html")]) == 2
    assert "holds neither" in capsys.readouterr().err


def test_animate_a_trajectory_that_was_not_kept(shelf_run, tmp_path, capsys):
    assert main(["animate", str(shelf_run), "--method", "rrt", "--out", str(tmp_path / "x.html")]) == 2
    err = capsys.readouterr().err
    assert "unconstrained_rrt_goal0.npz does not exist" in err and "unconstrained_optimal-adapt_goal0" in err
