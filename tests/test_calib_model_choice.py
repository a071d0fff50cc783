"""The calibration's stated uncertainty covers its choice of distortion model
(``selection.model_choice_covariance``): 12 real-camera views at 640 x 480 of a lens whose
small tangential distortion the chi-square test does not keep, and of one without it."""

import json

import numpy as np
import pytest

from ibs_force.calib.board import Board, render_board_views
from ibs_force.calib.calibrate import MODEL_CHOICE_NOTE_SHARE, calibrate_images
from ibs_force.calib.fit import MODEL_PARAMS
from ibs_force.calib.selection import TANGENTIAL_CHI2, full_model_weight, model_choice_covariance
from ibs_force.cli import main
from ibs_force.estimator.camera import INTRINSIC_NAMES, camera_from_fov, load_camera

#: a decentred lens with a tangential p2 under the chi-square test's reach in 12 views, which
#: moves the radial model's cx by several of its own sigmas
TANGENTIAL = camera_from_fov(640, 480, 50.0, principal_offset_px=(7.1, -5.3), dist=np.array([-0.2, 0.05, 0, 5.5e-5, 0]))
#: the same lens without tangential distortion
RADIAL = camera_from_fov(640, 480, 50.0, principal_offset_px=(7.1, -5.3), dist=np.array([-0.2, 0.05, 0, 0, 0]))
SHARED = MODEL_PARAMS["radial"]
N_VIEWS = 12

ON_THE_VIEWS_WORKER = pytest.mark.xdist_group("model_choice_views")


def _views(lens):
    from ibs_force.render.sensor import Sensor

    views, _ = render_board_views(Board(), lens, N_VIEWS, seed=0, sensor=Sensor.real_camera())
    return {f"v{k:02d}": v for k, v in enumerate(views)}


@pytest.fixture(scope="module")
def tangential_views():
    return _views(TANGENTIAL)


@pytest.fixture(scope="module")
def radial_views():
    return _views(RADIAL)


def _plain_opencv_full(views: dict, refinement: str):
    """A plain full-model cv2.calibrateCameraExtended on the views' corners (``refinement``):
    name -> (estimate, OpenCV's own sigma) for fx, fy, cx, cy, k1, k2, p1, p2, k3."""
    import cv2

    from ibs_force.calib.corners import board_points_px, find_board

    board = Board()
    obj, pts = [], []
    for img in views.values():
        o, c = find_board(img, board)
        obj.append(o)
        pts.append(board_points_px(img, board, c, refinement))
    h, w = next(iter(views.values())).shape[:2]
    out = cv2.calibrateCameraExtended(obj, pts, (w, h), None, None)
    K, dist, std = out[1], np.ravel(out[2])[:5], np.ravel(out[5])
    est = np.r_[K[0, 0], K[1, 1], K[0, 2], K[1, 2], dist]
    return {n: (float(est[i]), float(std[i])) for i, n in enumerate(INTRINSIC_NAMES[:9])}


@ON_THE_VIEWS_WORKER
def test_the_model_choice_covers_the_principal_point(tangential_views):
    """Tangential p2 below the chi-square test: "auto" keeps the radial model, whose own
    sigma (the model taken as right: a forced radial fit of the same corners) misses the
    true cx by over 2 sigma; the stated sigma covers the true cx and cy within 2, and every
    shared parameter lies within 2 combined sigmas of a plain full-model OpenCV calibration
    of the same corners. K and dist are the radial model's, unchanged."""
    cal = calibrate_images(tangential_views, Board())
    assert cal.model == "radial" and cal.rejected == {} and cal.duplicates == {}
    assert cal.tangential_chi2 is not None and cal.tangential_chi2 < TANGENTIAL_CHI2
    own = calibrate_images(tangential_views, Board(), model="radial", refinement=cal.refinement)
    assert np.array_equal(own.camera.K, cal.camera.K) and np.array_equal(own.camera.dist, cal.camera.dist)
    assert own.std() == pytest.approx(cal.own_std, rel=1e-12)
    new, old = cal.std(), own.std()
    true = dict(zip(INTRINSIC_NAMES, TANGENTIAL.intrinsics))
    est = dict(zip(INTRINSIC_NAMES, cal.camera.intrinsics))
    assert abs(est["cx"] - true["cx"]) > 2 * old["cx"]  # the old sigma is confidently wrong
    for n in ("cx", "cy"):
        assert abs(est[n] - true[n]) <= 2 * new[n]
    cv = _plain_opencv_full(tangential_views, cal.refinement)
    for n in SHARED:
        assert abs(est[n] - cv[n][0]) <= 2 * np.hypot(new[n], cv[n][1]), n
        assert new[n] >= old[n] * (1 - 1e-3), n  # only the uncertainty grows
    assert abs(est["cx"] - cv["cx"][0]) > 2 * old["cx"]  # the old sigma alone excludes the full model's cx
    # the camera file's parameters p1, p2 stay the radial model's: fixed at zero
    assert np.all(cal.camera.dist[2:4] == 0) and np.all(cal.camera.dist_std[2:4] == 0)
    assert 0.5 < cal.full_model_weight < 1
    assert cal.model_choice_std["cx"] == pytest.approx(np.sqrt(new["cx"] ** 2 - old["cx"] ** 2))
    note = cal.model_choice_note()
    assert note is not None and "cx" in note and "model choice" in note


@ON_THE_VIEWS_WORKER
def test_without_tangential_distortion_the_sigmas_grow_little(radial_views):
    """No tangential terms: the radial model; the model choice's weight is small and no
    sigma exceeds the full model's own (a plain OpenCV full fit of the same corners); the
    parameters that do not trade with p1, p2 (all but cx, cy) grow by under 5 %."""
    cal = calibrate_images(radial_views, Board())
    assert cal.model == "radial"
    assert cal.full_model_weight < 0.3
    cv = _plain_opencv_full(radial_views, cal.refinement)
    new = cal.std()
    for n in SHARED:
        assert cal.own_std[n] * (1 - 1e-3) <= new[n] <= max(cv[n][1], cal.own_std[n]), n
        if n not in ("cx", "cy"):
            assert new[n] <= 1.05 * cal.own_std[n], n


@ON_THE_VIEWS_WORKER
def test_a_forced_model_states_its_own_covariance(tangential_views):
    """--model radial (or full) takes the model as right: its own covariance, no model
    choice share, no note; "auto" choosing radial states the same K and dist with more."""
    for model in ("radial", "full"):
        cal = calibrate_images(tangential_views, Board(), model=model)
        assert cal.model == model and cal.model_choice_std == {} and cal.own_std == {}
        assert cal.full_model_weight is None and cal.model_choice_note() is None
        assert cal.to_json()["model_choice_std"] == {}


def test_model_choice_covariance_by_hand():
    """The formula on small numbers: (1 - w) C_r + w (C_f + d d^T) on the shared block, the
    rows of p1, p2 as the radial covariance's (zero); w is Akaike's weight (a chi-square of
    4 is an even chance, a large one the full model's)."""
    assert full_model_weight(4.0) == pytest.approx(0.5)
    assert full_model_weight(0.0) == pytest.approx(1 / (1 + np.e**2))
    assert full_model_weight(40.0) > 0.99999
    r = np.zeros(9)
    f = np.zeros(9)
    f[2], f[7] = 0.3, 1e-4  # cx, p2
    cov_r = np.diag([1.0, 1.0, 0.01, 0.01, 1e-6, 1e-4, 0.0, 0.0, 1e-3])
    cov_f = np.diag([1.1, 1.0, 0.04, 0.01, 1e-6, 1e-4, 1e-10, 1e-10, 1e-3])
    C = model_choice_covariance(r, cov_r, f, cov_f, 4.0)
    assert C[2, 2] == pytest.approx(0.5 * 0.01 + 0.5 * (0.04 + 0.09))
    assert C[0, 0] == pytest.approx(1.05) and C[3, 3] == pytest.approx(0.01)
    assert np.all(C[6:8] == 0) and np.all(C[:, 6:8] == 0)
    assert np.all(np.linalg.eigvalsh(C) >= -1e-15)


@ON_THE_VIEWS_WORKER
def test_the_camera_file_and_the_output_say_so(tangential_views, tmp_path, capsys):
    """``ibs-force calibrate``: the camera file holds the grown covariance (K_std, dist_std,
    intrinsics_cov) and ``model_choice_std``, reads back, and K and dist are those of the
    radial model; the text says so in one line, --json in ``model_choice_note``; the
    estimate's force_err_calib_N grows with it."""
    from ibs_force.estimator.estimate import estimate
    from ibs_force.outputs import write_png
    from ibs_force.render.images import render_target
    from ibs_force.render.targets import study_target
    from ibs_force.study import get_case

    paths = []
    for name, img in tangential_views.items():
        paths.append(tmp_path / f"{name}.png")
        write_png(paths[-1], img)
    out = tmp_path / "cam.json"
    assert main(["calibrate", *map(str, paths), "-o", str(out)]) == 0
    text = capsys.readouterr().out
    lines = [ln for ln in text.splitlines() if "model choice" in ln]
    assert len(lines) == 1 and "cx" in lines[0] and f"{MODEL_CHOICE_NOTE_SHARE:.0%}" in lines[0]
    d = json.loads(out.read_text())
    cam = load_camera(out)
    assert set(d["model_choice_std"]) == set(SHARED) and d["model_choice_std"]["cx"] > 0
    assert np.allclose(d["dist_std"], np.sqrt(np.diag(d["intrinsics_cov"]))[4:])
    assert main(["calibrate", *map(str, paths), "-o", str(tmp_path / "own.json"), "--model", "radial"]) == 0
    own = load_camera(tmp_path / "own.json")
    assert "model_choice_std" not in json.loads((tmp_path / "own.json").read_text())
    assert d["K"] == json.loads((tmp_path / "own.json").read_text())["K"]
    assert d["dist"] == json.loads((tmp_path / "own.json").read_text())["dist"]
    assert cam.K_std[0, 2] > own.K_std[0, 2] * (1 + MODEL_CHOICE_NOTE_SHARE)
    capsys.readouterr()
    assert main(["calibrate", *map(str, paths), "-o", str(out), "--json"]) == 0
    j = json.loads(capsys.readouterr().out)
    assert j["model_choice_note"] == lines[0].strip() and j["model_choice_std"] == d["model_choice_std"]
    img = render_target(study_target("cylinder"), get_case("cylinder", 9).pose, TANGENTIAL)
    e_new, e_own = estimate(img, cam), estimate(img, own)
    assert e_new.quality.force_err_calib_N > e_own.quality.force_err_calib_N
    assert np.array_equal(e_new.force_N, e_own.force_N)
