"""The onboard core as a user installs it: ``pip install`` of the repository without extras into
a new virtual environment (numpy, scipy, OpenCV, numba and nothing else), then ``import
ibs_force``, an estimate through the Python API and one through ``ibs-force estimate``, on a
synthetic image: a disc whose force is computed here independently, by the exact method 3 on
the disc's analytic circle taken through the camera onto the f-plane."""

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from conftest import rel_err

from ibs_force.tolerances import ERR_HONEST_FACTOR, FORCE_REL_IMAGE_1024

pytestmark = pytest.mark.slow

REPO = Path(__file__).resolve().parents[1]

#: the packages of the extras ([render], [sweep], [plot]), none of which the core may need
HEAVY = ("pyrender", "dask", "distributed", "pyarrow", "matplotlib", "rich", "trimesh", "shapely")

#: the synthetic image: size (px), the disc's centre (u, v) and radius (px, OpenCV's pixel
#: centres), its grey levels and the read noise (grey levels, one sigma)
SIZE = 512
DISC_UV_PX, DISC_R_PX = (283.3, 241.7), 101.4
SPACE, TARGET, NOISE = 10.0, 210.0, 1.5
#: sub-pixels per pixel side for the disc's area coverage
SUPERSAMPLE = 16


class Venv:
    """A virtual environment: its folder, and runs of its programs (in ``cwd``, not the
    repository's folder, so that ``python -c`` imports the installed package)."""

    def __init__(self, folder: Path, cwd: Path):
        self.folder, self.cwd = folder, cwd
        self.env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "VIRTUAL_ENV", "PYTHONHOME")}

    def run(self, program: str, *args, timeout=1800) -> tuple[int, str, str]:
        r = subprocess.run(
            [str(self.folder / "bin" / program), *map(str, args)],
            capture_output=True,
            text=True,
            env=self.env,
            cwd=self.cwd,
            timeout=timeout,
        )
        return r.returncode, r.stdout, r.stderr

    def python(self, code: str) -> tuple[int, str, str]:
        return self.run("python", "-c", code)


@pytest.fixture(scope="module")
def core(tmp_path_factory) -> Venv:
    """The repository installed without extras into a new virtual environment. pip builds in
    the source folder (build/, *.egg-info): it builds from a copy, the checkout untouched."""
    root = tmp_path_factory.mktemp("core")
    src = root / "src"
    shutil.copytree(
        REPO,
        src,
        ignore=shutil.ignore_patterns(
            ".git", ".venv*", "build", "*.egg-info", "__pycache__", ".pytest_cache", ".ruff_cache"
        ),
    )
    subprocess.run([sys.executable, "-m", "venv", str(root / "venv")], check=True, timeout=600)
    venv = Venv(root / "venv", root)
    code, out, err = venv.run("python", "-m", "pip", "install", "-q", src)
    assert code == 0, err[-3000:]
    return venv


def test_the_core_installs_none_of_the_extras(core):
    code, out, err = core.python(
        "import importlib.util, json, ibs_force; "
        f"print(json.dumps([ibs_force.__file__, [m for m in {HEAVY!r} if importlib.util.find_spec(m)]]))"
    )
    assert code == 0, err
    where, installed = json.loads(out)
    assert Path(where).is_relative_to(core.folder)  # the installed package, not the checkout
    assert installed == []


def test_importing_the_package_loads_none_of_the_extras(core):
    code, out, err = core.python(
        f"import sys, ibs_force; print(sorted({{m.split('.')[0] for m in sys.modules}} & set({HEAVY!r})))"
    )
    assert code == 0 and out.strip() == "[]", err


def _disc_image() -> np.ndarray:
    """The disc, its pixels' grey level from their area covered (SUPERSAMPLE^2 sub-pixels),
    with read noise: (SIZE, SIZE) uint8."""
    s = (np.arange(SIZE * SUPERSAMPLE) + 0.5) / SUPERSAMPLE - 0.5  # sub-pixel centres, px
    u, v = np.meshgrid(s, s)
    inside = (u - DISC_UV_PX[0]) ** 2 + (v - DISC_UV_PX[1]) ** 2 < DISC_R_PX**2
    cover = inside.reshape(SIZE, SUPERSAMPLE, SIZE, SUPERSAMPLE).mean(axis=(1, 3))
    grey = SPACE + (TARGET - SPACE) * cover + np.random.default_rng(7).normal(0.0, NOISE, cover.shape)
    return np.clip(grey, 0, 255).round().astype(np.uint8)


def _disc_force_N(cam) -> np.ndarray:
    """The disc's force (3,), N, frame T: exact method 3 on its analytic circle, taken
    through the camera onto the f-plane (counter-clockwise there)."""
    from ibs_force.estimator.camera import pixels_to_f_plane
    from ibs_force.estimator.method3 import force_exact
    from ibs_force.estimator.thruster import Thruster

    th = Thruster()
    t = np.linspace(0.0, 2 * np.pi, 20000, endpoint=False)
    uv_px = np.asarray(DISC_UV_PX) + DISC_R_PX * np.c_[np.cos(t), np.sin(t)]
    return force_exact(th, [pixels_to_f_plane(cam, uv_px, th.f)])


def test_an_estimate_through_the_api_and_the_command(core, tmp_path):
    """The camera file from ``ibs-force camera``, the image from here: the API's and the
    command's forces are one, within FORCE_REL_IMAGE_1024 of the disc's and within the
    honest factor of the error they state, without warnings, and neither loads an extra."""
    import cv2

    from ibs_force.estimator.camera import load_camera

    cam_file, img_file = tmp_path / "cam.json", tmp_path / "disc.png"
    code, _, err = core.run("ibs-force", "camera", "-o", cam_file, "--size", f"{SIZE}x{SIZE}", "--fov", "20")
    assert code == 0, err
    assert cv2.imwrite(str(img_file), _disc_image())
    ref = _disc_force_N(load_camera(cam_file))
    assert ref[2] > 0 and rel_err(ref, [0.0, 0.0, ref[2]]) > 1e-3  # off the axis: every component counts

    code, out, err = core.python(
        "import json, sys, ibs_force; "
        f"e = ibs_force.estimate({str(img_file)!r}, {str(cam_file)!r}); "
        "print(json.dumps({'force_N': e.force_N.tolist(), 'force_err_N': e.force_err_N, 'warnings': e.warnings, "
        f"'loaded': sorted({{m.split('.')[0] for m in sys.modules}} & set({HEAVY!r}))}}))"
    )
    assert code == 0, err
    api = json.loads(out)
    assert api["warnings"] == [] and api["loaded"] == []
    code, out, err = core.run("ibs-force", "estimate", img_file, "--camera", cam_file, "--json")
    assert code == 0, err
    cmd = json.loads(out)
    assert cmd["warnings"] == [] and cmd["force_N"] == api["force_N"]
    for d in (api, cmd):
        assert rel_err(d["force_N"], ref) < FORCE_REL_IMAGE_1024
        assert np.max(np.abs(np.subtract(d["force_N"], ref))) < ERR_HONEST_FACTOR * d["force_err_N"]
