"""Hostile input to ``calibrate``: copies of one view, a board too small for OpenCV.

Through the command line in-process (``ibs_force.cli.main``), on four rendered views of the
9 x 6 chessboard through a small decentred lens (``render_board_views``, as a real camera
takes them).
"""

from __future__ import annotations

import os
import sys

os.environ.setdefault("PYOPENGL_PLATFORM", "egl")

import numpy as np
import pytest

from ibs_force.calib.board import BOARD_MIN_CORNERS, Board, render_board_views
from ibs_force.calib.selection import DUPLICATE_PX
from ibs_force.cli import main
from ibs_force.estimator.camera import camera_from_fov

LENS = camera_from_fov(640, 480, 40.0, principal_offset_px=(5.0, -3.0), dist=np.array([-0.1, 0.02, 0, 0, 0]))


@pytest.fixture(scope="module")
def views(tmp_path_factory):
    """Four distinct views (v0 ... v3), PNG files, and the images."""
    from ibs_force.outputs import write_png
    from ibs_force.render.sensor import Sensor

    d = tmp_path_factory.mktemp("views")
    imgs, _ = render_board_views(Board(), LENS, 4, seed=0, sensor=Sensor.real_camera())
    paths = []
    for k, v in enumerate(imgs):
        paths.append(d / f"v{k}.png")
        write_png(paths[-1], v)
    return d, paths, imgs


def _calibrate(argv, capsys) -> tuple[int, list, str]:
    status = main(["calibrate", *map(str, argv)])
    out = capsys.readouterr()
    return status, out.err.strip().splitlines(), out.out


@pytest.mark.parametrize("copies", [3, 5])
def test_copies_of_one_view_are_refused(views, tmp_path, capsys, copies):
    d, paths, _ = views
    files = []
    for k in range(copies):
        files.append(tmp_path / f"same{k}.png")
        files[-1].write_bytes(paths[0].read_bytes())
    status, err, _ = _calibrate([*files, "-o", tmp_path / "cam.json"], capsys)
    assert status == 2 and len(err) == 1, err
    assert f"only 1 distinct view(s) of the board among {copies} ({copies - 1} are copies" in err[0], err
    assert not (tmp_path / "cam.json").exists()


def test_copies_are_left_out_with_a_warning_each(views, tmp_path, capsys, monkeypatch):
    """The four views with v0 twice more (once as it is, once with 1 % noise added): each
    copy is left out with one warning line, and the camera file is the one the four views
    alone give, bit for bit. Without rich (the core install) too."""
    from ibs_force.outputs import write_png

    d, paths, imgs = views
    alone = tmp_path / "alone.json"
    status, err, _ = _calibrate([*paths, "-o", alone], capsys)
    assert status == 0 and not err, err  # distinct views: no copy found
    exact, near = tmp_path / "exact.png", tmp_path / "near.png"
    exact.write_bytes(paths[0].read_bytes())
    noisy = imgs[0].astype(float) + np.random.default_rng(1).normal(0.0, 2.55, imgs[0].shape)
    write_png(near, np.clip(np.rint(noisy), 0, 255).astype(np.uint8))
    for name in ("rich", "rich.console", "rich.progress"):
        monkeypatch.setitem(sys.modules, name, None)  # import rich fails, as without it
    out = tmp_path / "cam.json"
    status, err, _ = _calibrate([paths[0], exact, *paths[1:], near, "-o", out], capsys)
    assert status == 0, err
    assert len(err) == 2, err
    for line, copy in zip(err, (exact, near)):
        assert line.startswith(f"warning: not used: {copy}: a copy of {paths[0]}: every point lies within"), line
        assert f"(under {DUPLICATE_PX:g} px)" in line
    assert out.read_bytes() == alone.read_bytes()


@pytest.mark.parametrize("size", ["2x2", "2x6", "9x2"])
@pytest.mark.parametrize("command", ["calibrate", "render-board"])
def test_a_board_too_small_for_opencv_is_one_line_naming_the_option(views, tmp_path, capsys, size, command):
    d, paths, _ = views
    if command == "calibrate":
        argv = ["calibrate", str(paths[0]), "-o", str(tmp_path / "cam.json"), "--board", size]
    else:
        from ibs_force.estimator.camera import save_camera

        save_camera(LENS, tmp_path / "lens.json")
        argv = ["render-board", "--camera", str(tmp_path / "lens.json"), "-n", "1", "--out", str(tmp_path / "b")]
        argv += ["--board", size]
    status = main(argv)
    err = capsys.readouterr().err.strip().splitlines()
    assert status == 2 and len(err) == 1, err
    assert f"--board {size}: a board has {BOARD_MIN_CORNERS} to" in err[0], err
    assert "internal error" not in err[0]
