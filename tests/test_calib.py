"""Calibration from synthetic chessboard views, and distortion end to end."""
import json

import numpy as np
import pytest

from ibs_force.calib.board import Board, render_board_views
from ibs_force.calib.calibrate import calibrate_images
from ibs_force.estimator.camera import camera_from_fov, load_camera
from ibs_force.estimator.estimate import estimate_force
from ibs_force.study import get_case
from ibs_force.tolerances import FORCE_REL_CALIBRATED
from ibs_force.cli import main
from ibs_force.study import rel_error
from ibs_force.render.images import render_target
from ibs_force.render.targets import method1, study_target

TRUE = camera_from_fov(1280, 960, 40.0, principal_offset_px=(12.3, -8.7), dist=np.array([-0.2, 0, 0, 0, 0]))


@pytest.fixture(scope="module")
def boards(tmp_path_factory):
    from ibs_force.estimator.io import write_png

    d = tmp_path_factory.mktemp("boards")
    views, _ = render_board_views(Board(), TRUE, 20, seed=0)
    for k, v in enumerate(views):
        write_png(d / f"board_{k:02d}.png", v)
    return d, views


@pytest.fixture(scope="module")
def calibrated(boards, tmp_path_factory):
    d, _ = boards
    out = tmp_path_factory.mktemp("cal") / "cam.json"
    assert main(["calibrate", *map(str, sorted(d.glob("*.png"))), "--board", "9x6", "--square", "0.03",
                 "-o", str(out), "--plot", str(out.with_suffix(".png"))]) == 0
    return out


def test_calibration_meets_its_goals(calibrated):
    """20 views, 1280 x 960, k1 = -0.2: fx, fy within 0.1 %, cx, cy within 0.5 px."""
    cam = load_camera(calibrated)
    K = cam.K
    assert abs(K[0, 0] / TRUE.K[0, 0] - 1) < 1e-3 and abs(K[1, 1] / TRUE.K[1, 1] - 1) < 1e-3
    assert abs(K[0, 2] - TRUE.K[0, 2]) < 0.5 and abs(K[1, 2] - TRUE.K[1, 2]) < 0.5
    assert cam.dist[0] == pytest.approx(-0.2, abs=0.02)
    assert calibrated.with_suffix(".png").stat().st_size > 1000
    d = json.loads(calibrated.read_text())
    assert set(d) >= {"image_size", "K", "dist"} and d["image_size"] == [1280, 960]


def test_rms_and_per_image_errors(boards, capsys):
    _, views = boards
    cal = calibrate_images({f"v{k}": v for k, v in enumerate(views)}, Board())
    assert cal.rms_px <= 0.1
    assert len(cal.per_image_px) == 20 and max(cal.per_image_px.values()) < 0.2 and cal.rejected == {}


@pytest.mark.slow
def test_distorted_image_end_to_end(calibrated):
    """Cylinder case 9 through the distorted camera: the calibrated file gives the force
    within 5e-4 of |F| (measured 1.9e-4); ignoring the distortion errs more (2.6e-4 with
    the calibrated K; 4.0e-4 with the true K, which is the distortion's own effect)."""
    from ibs_force.estimator.camera import Camera
    from ibs_force.estimator.thruster import Thruster

    th = Thruster()
    c = get_case("cylinder", 9)
    img = render_target(study_target("cylinder"), c.pose, TRUE)
    ref = method1(th, study_target("cylinder"), c.pose).force_N
    cam = load_camera(calibrated)
    e_cal = rel_error(estimate_force(img, cam, th).force_N, ref, th)
    e_raw = rel_error(estimate_force(img, Camera(cam.image_size, cam.K), th).force_N, ref, th)
    e_true_raw = rel_error(estimate_force(img, Camera(TRUE.image_size, TRUE.K), th).force_N, ref, th)
    e_true = rel_error(estimate_force(img, TRUE, th).force_N, ref, th)
    assert e_cal < FORCE_REL_CALIBRATED
    assert e_raw > e_cal
    assert e_true_raw > 3e-4 > 10 * e_true  # the distortion alone matters; undone, it is gone


def test_calibrate_bad_input(boards, tmp_path, capsys):
    import cv2

    d, views = boards
    few = sorted(d.glob("*.png"))[:2]
    blanks = [tmp_path / f"blank{k}.png" for k in range(3)]
    for blank in blanks:
        cv2.imwrite(str(blank), np.zeros((960, 1280), np.uint8))
    small = tmp_path / "small.png"
    cv2.imwrite(str(small), views[0][:480, :640])
    junk = tmp_path / "junk.png"
    junk.write_bytes(b"nope")
    for argv, msg in (([*few], "at least 3"), (blanks, "no 9 x 6 chessboard"),
                      ([*few, small], "mixed sizes"), ([junk], "cannot read")):
        out = tmp_path / "cam.json"
        code = main(["calibrate", *map(str, argv), "-o", str(out)])
        err = capsys.readouterr().err
        assert code == 2 and msg in err and len(err.strip().splitlines()) == 1
        assert not out.exists()


def test_unusable_views_are_reported(boards, tmp_path, capsys):
    import cv2

    d, _ = boards
    blank = tmp_path / "blank.png"
    cv2.imwrite(str(blank), np.full((960, 1280), 20, np.uint8))
    code = main(["calibrate", *map(str, sorted(d.glob("*.png"))[:6]), str(blank), "-o", str(tmp_path / "c.json")])
    out = capsys.readouterr().out
    assert code == 0 and "not used" in out and "blank.png" in out


def test_a_corrupt_file_among_the_views_is_skipped(boards, tmp_path, capsys):
    """One unreadable file among good views: the calibration goes on without it and says
    so on one line; the camera file is written."""
    d, _ = boards
    junk = tmp_path / "junk.png"
    junk.write_bytes(b"not a png")
    out = tmp_path / "c.json"
    code = main(["calibrate", *map(str, sorted(d.glob("*.png"))[:6]), str(junk), "-o", str(out)])
    err = capsys.readouterr().err
    assert code == 0 and out.exists()
    assert [ln for ln in err.splitlines() if "junk.png" in ln] == [ln for ln in err.splitlines() if "not used" in ln]
    assert len([ln for ln in err.splitlines() if "not used" in ln]) == 1
