"""The core install (numpy, scipy, OpenCV, numba) without any extra: a subprocess whose
imports of the extras' modules fail (a finder first in sys.meta_path) runs ``estimate``,
``camera`` and ``paper --convergence`` as with everything installed, and each command that
needs an extra says which in one line, exit status 2."""

import json
import os
import subprocess
import sys

import pytest

from ibs_force.cli import main

#: the modules of the extras render, sweep and plot
BLOCKED = ("trimesh", "pyrender", "embreex", "shapely", "OpenGL", "dask", "distributed", "pyarrow", "tomli")
BLOCKED += ("matplotlib", "rich")

BLOCKER = """
import sys

class NoExtras:
    def find_spec(self, name, path=None, target=None):
        if name.split(".")[0] in BLOCKED:
            raise ModuleNotFoundError(f"No module named {name!r}", name=name)
        return None

sys.meta_path.insert(0, NoExtras())
from ibs_force.cli import main
code = main(sys.argv[1:])
leaked = sorted(m for m in sys.modules if m.split(".")[0] in BLOCKED)
assert not leaked, leaked
sys.exit(code)
"""


def core(*argv, blocked=BLOCKED, cwd=None):
    """``ibs-force argv`` in a process where the ``blocked`` modules cannot be imported."""
    return subprocess.run(
        [sys.executable, "-c", f"BLOCKED = {tuple(blocked)!r}\n" + BLOCKER, *map(str, argv)],
        capture_output=True,
        text=True,
        cwd=cwd,
        env={**os.environ, "PYOPENGL_PLATFORM": "egl"},
        timeout=300,
    )


@pytest.fixture(scope="module")
def frame(tmp_path_factory):
    d = tmp_path_factory.mktemp("frame")
    argv = ["render", "--case", "9", "--size", "128x128", "--out", d / "c9.png", "--camera-out", d / "cam.json"]
    assert main([*map(str, argv), "--quiet"]) == 0
    return d


def test_the_blocker_blocks():
    r = core("--version")
    assert r.returncode == 0 and "ibs-force" in r.stdout
    r = subprocess.run(
        [sys.executable, "-c", "BLOCKED = ('rich',)\n" + BLOCKER.replace("from ibs_force", "import rich")]
    )
    assert r.returncode != 0


def test_estimate_runs_on_the_core(frame, tmp_path, capsys):
    img, cam = frame / "c9.png", frame / "cam.json"
    r = core("estimate", img, "--camera", cam, "--json", "--com", "0,0,7", "--overlay", tmp_path / "ov.png")
    assert r.returncode == 0, r.stderr
    assert main(["estimate", str(img), "--camera", str(cam), "--json", "--com", "0,0,7"]) == 0
    assert json.loads(r.stdout) == json.loads(capsys.readouterr().out)  # the same answer as with every extra
    assert (tmp_path / "ov.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    r = core("estimate", img, "--camera", cam)  # plain text without rich: the same lines
    assert r.returncode == 0 and r.stdout.startswith("force  F = [") and "contours: 1" in r.stdout
    assert "[bold" not in r.stdout
    r = core("estimate", img, img, "--camera", cam, "--format", "csv")
    assert r.returncode == 0 and len(r.stdout.splitlines()) == 3


def test_camera_and_the_papers_convergence_run_on_the_core(tmp_path):
    r = core("camera", "--size", "320x240", "-o", tmp_path / "c.json")
    assert r.returncode == 0 and json.loads((tmp_path / "c.json").read_text())["image_size"] == [320, 240]
    r = core("paper", "--convergence")
    assert r.returncode == 0 and "Tables 7, 9" in r.stdout and "error % of |F|" in r.stdout


@pytest.mark.parametrize(
    "argv,extra,blocked",
    [
        (["render", "--out", "x.png"], "render", BLOCKED),
        (["validate", "--size", "64"], "render", BLOCKED),
        (["truth", "--case", "3"], "render", BLOCKED),
        (["render-board", "--camera", "c.json", "--out", "b"], "render", BLOCKED),
        (["bench", "--quick"], "render", BLOCKED),
        (["sweep", "s.toml", "--out", "s.parquet"], "sweep", BLOCKED),
        (["validate", "--size", "64", "--plot", "p.png"], "plot", ("matplotlib",)),
    ],
)
def test_a_command_that_needs_an_extra_names_it(tmp_path, argv, extra, blocked):
    import re

    r = core(*argv, blocked=blocked, cwd=tmp_path)
    assert r.returncode == 2 and r.stdout == ""
    line = rf"ibs-force {argv[0]} needs the '{extra}' extra \(no module '\w+'\): pip install 'ibs-force\[{extra}\]'"
    assert len(r.stderr.splitlines()) == 1 and re.fullmatch(line, r.stderr.strip()), r.stderr
    assert list(tmp_path.iterdir()) == []  # refused before any work
