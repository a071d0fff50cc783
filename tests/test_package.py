"""The package as a user installs and imports it: one namespace, visible layers, the API."""

import json
import os
import subprocess
from pathlib import Path

import numpy as np
import pytest
from conftest import run_process

import ibs_force

REPO = Path(__file__).resolve().parents[1]


def test_onboard_core_imports_no_outer_layer():
    """Every module of ibs_force.estimator, imported alone, pulls in nothing of render,
    calib, cli, the study, the tolerances or the sweeps (nor pyrender, trimesh, Dask)."""
    mods = sorted(p.stem for p in (REPO / "ibs_force" / "estimator").glob("*.py") if p.stem != "__init__")
    code = (
        "import sys, importlib\n"
        f"for m in {mods!r}: importlib.import_module('ibs_force.estimator.' + m)\n"
        "bad = [m for m in sys.modules if m.startswith(('ibs_force.render', 'ibs_force.calib', "
        "'ibs_force.cli', 'ibs_force.study', 'ibs_force.tolerances', 'ibs_force.sweep', 'pyrender', 'trimesh', "
        "'dask', 'distributed', 'pyarrow'))]\n"
        "print(bad)"
    )
    status, out, err = run_process("-c", code)
    assert status == 0, err
    assert out.strip() == "[]"


def test_unrelated_top_level_packages_named_like_ours_break_nothing(tmp_path):
    """Distributions called estimator, render or calib exist on the package index: with
    such packages first on the path, ibs_force still imports its own."""
    for name in ("estimator", "render", "calib", "cli"):
        (tmp_path / name).mkdir()
        (tmp_path / name / "__init__.py").write_text("raise ImportError('an unrelated package')\n")
    code = (
        "import ibs_force.estimator.estimate, ibs_force.render.images, ibs_force.calib.calibrate, "
        "ibs_force.cli.main; import ibs_force; print(ibs_force.estimate.__module__)"
    )
    status, out, err = run_process("-c", code, env={"PYTHONPATH": str(tmp_path) + os.pathsep + str(REPO)}, cwd=tmp_path)
    assert status == 0, err
    assert out.strip() == "ibs_force.estimator.estimate"


def test_import_is_light():
    """``import ibs_force`` defers numpy, numba and OpenCV until a name is used."""
    status, out, err = run_process(
        "-c", "import sys, ibs_force; print([m for m in ('numpy', 'numba', 'cv2') if m in sys.modules])"
    )
    assert status == 0, err
    assert out.strip() == "[]"


#: what the onboard core must not need: the render, sweep and plot extras and the command line's
HEAVY = ("pyrender", "dask", "distributed", "pyarrow", "matplotlib", "rich", "trimesh", "shapely")


def test_an_estimate_imports_nothing_of_the_extras(tmp_path):
    """``import ibs_force; ibs_force.estimate(...)`` on a synthetic image (a disc) and a
    camera file loads none of the packages of the extras (the core installs without them)."""
    (tmp_path / "cam.json").write_text(
        json.dumps({"image_size": [128, 128], "K": [[450.0, 0, 63.5], [0, 450.0, 63.5], [0, 0, 1]], "dist": [0] * 5})
    )
    code = (
        "import sys, numpy as np, ibs_force\n"
        "yy, xx = np.mgrid[:128, :128]\n"
        "img = np.where((xx - 60.3) ** 2 + (yy - 70.1) ** 2 < 30**2, 200, 10).astype(np.uint8)\n"
        f"e = ibs_force.estimate(img, {str(tmp_path / 'cam.json')!r})\n"
        f"print(e.force_N[2] > 0, e.warnings, sorted({{m.split('.')[0] for m in sys.modules}} & set({HEAVY!r})))"
    )
    status, out, err = run_process("-c", code)
    assert status == 0, err
    assert out.split(maxsplit=1) == ["True", "[] []\n"]


def test_the_kernels_first_call_does_not_import_scipy_linalg_and_numba_linalg_still_works():
    """Start-up: numba's BLAS probe (an import of scipy.linalg) is skipped when
    a compiled kernel's first call registers numba's numpy implementations; numba's own
    linear algebra still works afterwards (its probe restored, importing scipy.linalg), and
    gives numpy's answers. (An estimate may import scipy.linalg all the same where it needs
    Owen's T from scipy.special, which imports it from scipy 1.18 on.)"""
    code = (
        "import sys, numpy as np; from ibs_force.estimator._contour_kernels import threshold_plane; "
        "g = np.zeros((8, 8), np.uint8); g[2:5, 2:5] = 200; m = np.empty((8, 8), np.uint8); "
        "threshold_plane(g, 100.0, 0.0, 0.0, m); print(int(m.sum()), 'scipy.linalg' in sys.modules); "
        "import numba\n"
        "@numba.njit\n"
        "def f(a, M): return np.dot(M, a)\n"
        "a = np.array([1.0, 2.0, 3.0]); M = np.array([[2.0, 1, 0], [0, 3, 1], [1, 0, 4]]); "
        "print(bool(np.array_equal(f(a, M), M @ a)), 'scipy.linalg' in sys.modules)"
    )
    status, out, err = run_process("-c", code)
    assert status == 0, err
    assert out.split() == ["9", "False", "True", "True"]


def test_api_is_documented():
    doc = ibs_force.estimate.__doc__
    for word in ("Parameters", "Returns", "frame T", "newtons", "(h, w)", "com"):
        assert word in doc
    assert "estimate" in dir(ibs_force) and "Thruster" in dir(ibs_force)
    with pytest.raises(AttributeError):
        _ = ibs_force.no_such_name


def test_version_matches_the_metadata():
    from importlib.metadata import PackageNotFoundError, version

    try:
        assert version("ibs-force") == ibs_force.__version__
    except PackageNotFoundError:
        pytest.skip("ibs-force is not installed, only imported from the tree")
    from ibs_force.cli import main

    with pytest.raises(SystemExit) as exc:
        main(["--version"])
    assert exc.value.code == 0


def test_api_estimate_from_path_and_array_agree(tmp_path):
    """The README's example: a rendered image through the API, from a file and from an
    array, gives one force; to_dict is JSON; the torque is -B x F."""
    from ibs_force.estimator.camera import save_camera
    from ibs_force.outputs import write_png
    from ibs_force.render.images import render_target
    from ibs_force.render.targets import study_target
    from ibs_force.study import get_case, validation_camera

    cam = validation_camera(256)
    case = get_case("cylinder", 9)
    img = render_target(study_target("cylinder"), case.pose, cam)
    write_png(tmp_path / "c9.png", img)
    save_camera(cam, tmp_path / "c9.json")
    a = ibs_force.estimate(str(tmp_path / "c9.png"), str(tmp_path / "c9.json"), com=case.pose.com_T)
    b = ibs_force.estimate(img, ibs_force.load_camera(tmp_path / "c9.json"), com=case.pose.com_T)
    assert np.array_equal(a.force_N, b.force_N)
    B = np.asarray(case.pose.com_T)
    assert np.allclose(a.torque_Nm, -np.cross(B, a.force_N), rtol=1e-12, atol=0)
    d = json.loads(json.dumps(a.to_dict()))
    assert d["force_N"] == a.force_N.tolist()
    c = ibs_force.estimate(img, cam, thruster=ibs_force.Thruster(), cut=False)
    assert c.force_N[2] > a.force_N[2]  # without the cut the ions outside alpha0 push too


def test_repository_is_self_contained():
    """No file of the repository points to a specification outside it."""
    outside = ("../" + "shared", "SPEC" + ".md", "SPEC" + " section")  # spelt in pieces: this file is no pointer
    bad = []
    for p in REPO.rglob("*"):
        if (
            p.is_file()
            and p.suffix in (".py", ".md", ".toml")
            and ".git" not in p.parts
            and not any(part.startswith(".venv") for part in p.parts)
        ):
            text = p.read_text(errors="ignore")
            if any(s in text for s in outside):
                bad.append(str(p.relative_to(REPO)))
    assert bad == []


def test_the_docs_links_lead_to_files_of_the_repository():
    """Every relative link of the README and the physics notes names a file the repository
    holds (tracked by git where it is a checkout: a figure left out by .gitignore fails)."""
    import re

    tracked = None
    if (REPO / ".git").exists():
        out = subprocess.run(["git", "ls-files"], cwd=REPO, capture_output=True, text=True)
        if out.returncode == 0:
            tracked = set(out.stdout.split())
    missing = []
    for doc in (REPO / "README.md", REPO / "docs" / "physics.md"):
        for target in re.findall(r"\]\(([^)#\s]+)(?:#[^)]*)?\)", doc.read_text()):
            if "://" in target:
                continue
            path = (doc.parent / target).resolve()
            rel = path.relative_to(REPO.resolve()).as_posix() if path.is_relative_to(REPO.resolve()) else target
            if not path.exists() or (tracked is not None and path.is_file() and rel not in tracked):
                missing.append(f"{doc.name}: {target}")
    assert missing == []


#: one kernel, quick to compile, called once (its cache statistics printed)
_ONE_KERNEL = (
    "import numpy as np; from ibs_force.estimator._contour_kernels import threshold_plane as k; "
    "m = np.empty((8, 8), np.uint8); k(np.zeros((8, 8), np.uint8), 1.0, 0.0, 0.0, m); "
    "from ibs_force.estimator.precompile import kernels_compiled as c; "
    "print(sum(k.stats.cache_hits.values()), sum(k.stats.cache_misses.values()), k.stats.cache_path, c())"
)


def _one_kernel(cache_home: Path, pythonpath=None) -> list:
    """(cache hits, misses, cache folder, kernel versions compiled) of ``_ONE_KERNEL`` run with
    XDG_CACHE_HOME=cache_home."""
    env = {"NUMBA_CACHE_DIR": None, "XDG_CACHE_HOME": cache_home}
    if pythonpath:
        env["PYTHONPATH"] = pythonpath
    # not the repository's folder: python -c looks there first
    status, out, err = run_process("-c", _ONE_KERNEL, env=env, cwd=pythonpath or cache_home)
    assert status == 0, err
    return out.split()


def test_kernels_are_cached_in_the_users_cache_folder(tmp_path):
    hits, misses, folder, compiled = _one_kernel(tmp_path)
    assert (hits, misses, compiled) == ("0", "1", "1")
    assert Path(folder).parent == tmp_path / "ibs-force" / "numba" and list(Path(folder).glob("*.nbi"))
    again = _one_kernel(tmp_path)  # the next process loads it, and compiled nothing
    assert again[:2] == ["1", "0"] and again[3] == "0"


def test_two_copies_of_the_package_share_the_compiled_kernels(tmp_path):
    """The cache is keyed by the kernels' content, not their path: a new clone or virtual
    environment of the same version compiles nothing."""
    import shutil

    for name in ("a", "b"):
        shutil.copytree(REPO / "ibs_force", tmp_path / name / "ibs_force", ignore=shutil.ignore_patterns("__pycache__"))
    first = _one_kernel(tmp_path / "cache", tmp_path / "a")
    second = _one_kernel(tmp_path / "cache", tmp_path / "b")
    assert first[:2] == ["0", "1"] and second[:2] == ["1", "0"] and first[2] == second[2]
    assert Path(first[2]).name.startswith("ibs_force_kernels_")


def test_compile_covers_every_kernel_real_frames_run():
    """After ``compile_kernels`` (``ibs-force compile``), a fresh process estimating real
    frames compiles nothing more: 8 bits through a real camera, 12 bits in 16 on glowing
    space, float, colour, a distorted lens, and a camera beside the apex with noisy depth."""
    code = """
import json
from dataclasses import replace
import numpy as np
from ibs_force.study import offset_camera, validation_camera
from ibs_force.estimator.estimate import estimate
from ibs_force.estimator.precompile import compile_kernels, kernel_dispatchers
from ibs_force.estimator.thruster import Thruster
from ibs_force.render.images import render_target
from ibs_force.render.sensor import DepthSensor, Sensor
from ibs_force.render.targets import study_target
from ibs_force.study import get_case

compile_kernels()
disp = kernel_dispatchers()
before = {n: len(f.signatures) for n, f in disp.items()}
th, case = Thruster(), get_case("sphere", 11)
cam = validation_camera(256, th.alpha0_deg)
sph = study_target("sphere")
real8 = render_target(sph, case.pose, cam, sensor=Sensor.real_camera())
glow16 = render_target(sph, case.pose, cam, sensor=Sensor(psf_sigma_px=0.8, noise=0.005, gradient=0.1, bits=12))
frames = [(real8, cam), (glow16, cam), (glow16.astype(np.float32) / 4095, cam),
          (np.dstack([real8] * 3), cam), (real8, replace(cam, dist=np.array([-0.05, 0.01, 0.0, 0.0, 0.0])))]
for img, c in frames:
    estimate(img, c, thruster=th)
cam_off = offset_camera(256, th.alpha0_deg, (0.5, 0.0, 0.0), case.pose.com_T)
img, depth_m = render_target(sph, case.pose, cam_off, sensor=Sensor.real_camera(),
                             depth=DepthSensor(noise_m=0.01, step_m=0.001))
estimate(img, cam_off, thruster=th, depth=depth_m)
print(json.dumps({n: len(f.signatures) - before[n] for n, f in disp.items() if len(f.signatures) > before[n]}))
"""
    status, out, err = run_process("-c", code)
    assert status == 0, err[-2000:]
    assert json.loads(out.strip().splitlines()[-1]) == {}


def test_concurrent_saves_into_the_kernels_cache_keep_every_entry(tmp_path):
    """Two processes saving one kernel's versions at once (the test controller's two
    compile steps, a Dask cluster's workers on a new machine) each keep their entry under
    its own data file: numba reads the index, takes the first free number and writes both
    back, and without the lock (``_jit._serialise_cache_saves``) both took number 1.
    The window between reading and writing is widened here to make the race certain."""
    import threading
    import time

    from numba.core import caching

    from ibs_force.estimator import _jit

    folder = tmp_path / (_jit.CACHE_FOLDER_PREFIX + "test")
    folder.mkdir()

    class Slow(caching.IndexDataCacheFile):
        def _load_index(self):
            index = super()._load_index()
            time.sleep(0.2)
            return index

    def save(key):
        Slow(str(folder), "kernel-1.py3", "stamp").save(key, ("code for", key))

    threads = [threading.Thread(target=save, args=(k,)) for k in ("uint8", "uint16")]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    cache = caching.IndexDataCacheFile(str(folder), "kernel-1.py3", "stamp")
    index = cache._load_index()
    assert set(index) == {"uint8", "uint16"} and len(set(index.values())) == 2
    assert all(cache.load(k) == ("code for", k) for k in index)


def test_the_readme_states_the_tolerances_as_they_are():
    """The README's accuracy table names each limit and its value: the value must be the
    constant's in ibs_force/tolerances.py (a limit typed by hand would go stale)."""
    import re
    from pathlib import Path

    import ibs_force.tolerances as tol

    text = (Path(__file__).resolve().parents[1] / "README.md").read_text()
    pairs = re.findall(r"`([A-Z][A-Z0-9_]+)` ([0-9.]+(?:e-?[0-9]+)?)", text)
    assert len(pairs) >= 8
    for name, value in pairs:
        assert getattr(tol, name) == float(value), (name, value)
