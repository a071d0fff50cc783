"""Calibration from synthetic chessboard views, and distortion end to end."""

import json

import numpy as np
import pytest

from ibs_force.calib.board import Board, render_board_views
from ibs_force.calib.calibrate import calibrate_images
from ibs_force.cli import main
from ibs_force.estimator.camera import Camera, camera_from_fov, load_camera
from ibs_force.estimator.estimate import estimate
from ibs_force.render.images import render_target
from ibs_force.render.targets import method1, study_target
from ibs_force.study import get_case, rel_error
from ibs_force.tolerances import FORCE_REL_CALIBRATED

#: a decentred lens with radial and tangential distortion
TRUE = camera_from_fov(1280, 960, 40.0, principal_offset_px=(12.3, -8.7), dist=np.array([-0.2, 0.05, 4e-4, -3e-4, 0]))
#: a lens without tangential distortion
RADIAL = camera_from_fov(800, 600, 50.0, principal_offset_px=(-6.1, 4.4), dist=np.array([-0.25, 0.08, 0, 0, 0]))

#: the tests on the 20 board views below run on one worker, so that the views (about 20 s
#: of rendering) are made once
ON_THE_BOARDS_WORKER = pytest.mark.xdist_group("boards")


@pytest.fixture(scope="module")
def boards(tmp_path_factory):
    """20 views through TRUE as a real camera takes them (PSF 0.6 px, 0.5 % noise, 8 bits)."""
    from ibs_force.outputs import write_png
    from ibs_force.render.sensor import Sensor

    d = tmp_path_factory.mktemp("boards")
    views, _ = render_board_views(Board(), TRUE, 20, seed=0, sensor=Sensor.real_camera())
    for k, v in enumerate(views):
        write_png(d / f"board_{k:02d}.png", v)
    return d, views


@pytest.fixture(scope="module")
def calibrated(boards, tmp_path_factory):
    d, _ = boards
    out = tmp_path_factory.mktemp("cal") / "cam.json"
    assert (
        main(
            [
                "calibrate",
                *map(str, sorted(d.glob("*.png"))),
                "--board",
                "9x6",
                "--square",
                "0.03",
                "-o",
                str(out),
                "--plot",
                str(out.with_suffix(".png")),
            ]
        )
        == 0
    )
    return out


@ON_THE_BOARDS_WORKER
def test_calibration_meets_its_goals(calibrated):
    """20 blurred, noisy views of a decentred lens with tangential distortion: ``auto``
    picks the full model and the fitted corners; fx, fy within 0.02 %, k1 within 0.005, cx,
    cy within 0.2 px (the goals) and within 3 of their own stated sigmas. The camera file
    holds the uncertainty."""
    cam = load_camera(calibrated)
    d = json.loads(calibrated.read_text())
    assert set(d) >= {"image_size", "K", "dist", "K_std", "dist_std", "intrinsics_cov"}
    assert d["image_size"] == [1280, 960]
    K, K_std = cam.K, cam.K_std
    assert abs(K[0, 0] / TRUE.K[0, 0] - 1) < 2e-4 and abs(K[1, 1] / TRUE.K[1, 1] - 1) < 2e-4
    assert abs(cam.dist[0] - TRUE.dist[0]) < 0.005
    for i in range(2):
        assert abs(K[i, 2] - TRUE.K[i, 2]) < 0.2
        assert abs(K[i, 2] - TRUE.K[i, 2]) < 3 * K_std[i, 2]
        assert 0 < K_std[i, 2] < 0.5
    assert cam.dist_std[2] > 0 and abs(cam.dist[2] - TRUE.dist[2]) < 3 * cam.dist_std[2]  # p1 fitted
    assert calibrated.with_suffix(".png").stat().st_size > 1000


@ON_THE_BOARDS_WORKER
def test_auto_picks_the_model_by_held_out_error(boards, capsys):
    """Tangential distortion present (the fixture): the full model, and its held-out error
    lower than the radial one's. Absent (RADIAL, 20 views): the radial model. The choice
    and its evidence are printed."""
    from ibs_force.render.sensor import Sensor

    _, views = boards
    cal = calibrate_images({f"v{k}": v for k, v in enumerate(views)}, Board())
    assert cal.model == "full" and cal.refinement == "fitted"
    assert cal.evidence[("full", "fitted")] < cal.evidence[("radial", "fitted")]
    assert cal.evidence[("full", "fitted")] < cal.evidence[("full", "smoothed")] < cal.evidence[("full", "plain")]
    assert cal.rms_px <= 0.05 and len(cal.per_image_px) == 20 and cal.rejected == {}
    rviews, _ = render_board_views(Board(), RADIAL, 20, seed=3, sensor=Sensor.real_camera())
    rcal = calibrate_images({f"v{k}": v for k, v in enumerate(rviews)}, Board())
    assert rcal.model == "radial"
    assert np.all(rcal.camera.dist_std[2:4] == 0) and np.all(rcal.camera.dist[2:4] == 0)
    assert abs(rcal.camera.K[0, 0] / RADIAL.K[0, 0] - 1) < 2e-4 and abs(rcal.camera.dist[0] - RADIAL.dist[0]) < 0.005


@ON_THE_BOARDS_WORKER
def test_the_printed_choice_and_sigmas(boards, tmp_path, capsys):
    d, _ = boards
    out = tmp_path / "c.json"
    assert main(["calibrate", *map(str, sorted(d.glob("*.png"))), "-o", str(out)]) == 0
    text = capsys.readouterr().out
    assert "model full" in text and "<- used" in text and "held-out" in text
    assert "cx" in text and "+-" in text
    assert (
        main(
            [
                "calibrate",
                *map(str, sorted(d.glob("*.png"))),
                "-o",
                str(out),
                "--model",
                "radial",
                "--refinement",
                "plain",
                "--json",
            ]
        )
        == 0
    )
    rep = json.loads(capsys.readouterr().out)
    assert rep["model"] == "radial" and rep["refinement"] == "plain" and rep["held_out_rms_px"] == []
    assert "p1" not in rep["std"] and rep["std"]["cx"] > 0


def _corner_rms_against_truth(views, poses, lens, refinement, board=Board()):
    """RMS (px) of the detected, refined corners against their true images."""
    import cv2

    from ibs_force.calib.corners import detect_corners

    d = []
    for v, (R, t) in zip(views, poses):
        obj, uv = detect_corners(v, board, refinement)
        true_uv = cv2.projectPoints(obj.astype(float) @ R.T + t, np.zeros(3), np.zeros(3), lens.K, lens.dist)[0]
        d.append(uv - true_uv.reshape(-1, 2))
    d = np.concatenate(d)
    return float(np.sqrt(np.mean(np.sum(d * d, axis=1))))


@ON_THE_BOARDS_WORKER
def test_fitted_corners_against_the_truth(boards):
    """The fixture's 20 views (PSF 0.6 px, 0.5 % noise, 8 bits), against the corners' true
    images: the fitted X-junction within 0.008 px RMS and under 0.6 of the smoothed
    cornerSubPix's error (the principal point's sigma scales with it)."""
    from ibs_force.calib.board import random_board_poses

    _, views = boards
    poses = random_board_poses(Board(), TRUE, 20, seed=0)  # the fixture's
    fitted = _corner_rms_against_truth(views, poses, TRUE, "fitted")
    smoothed = _corner_rms_against_truth(views, poses, TRUE, "smoothed")
    print(f"corner RMS against the truth: fitted {fitted:.4f} px, smoothed {smoothed:.4f} px")
    assert fitted < 0.008 and fitted < 0.6 * smoothed


@pytest.mark.parametrize("blur", [dict(defocus_px=2.0), dict(motion_px=2.0, motion_deg=20.0)])
def test_fitted_corners_under_a_blur_it_does_not_model(blur):
    """A defocus disc of 2 px, or a 2 px smear, instead of the Gaussian the fit assumes:
    the fitted corners stay closer to the truth than cornerSubPix's on 4 views, for the
    model is point-symmetric as these blurs are."""
    from ibs_force.render.sensor import Sensor

    views, poses = render_board_views(Board(), TRUE, 4, seed=7, sensor=Sensor.real_camera(**blur))
    fitted = _corner_rms_against_truth(views, poses, TRUE, "fitted")
    smoothed = _corner_rms_against_truth(views, poses, TRUE, "smoothed")
    assert fitted < 0.8 * smoothed and fitted < 0.012


def test_12_bit_views_in_16_bit_files(tmp_path, capsys):
    """A machine-vision camera's 12-bit views stored as 16-bit PNGs (values 0-4095): read at
    their own depth (an 8-bit reading kept 15 grey levels), found through a
    stretched 8-bit copy, refined on the data itself: the corners within 0.008 px RMS of
    the truth (as the 8-bit fixture views' bound) and ``calibrate`` fits them to under
    0.01 px RMS."""
    from ibs_force.outputs import write_png
    from ibs_force.render.sensor import Sensor

    views, poses = render_board_views(Board(), TRUE, 4, seed=8, sensor=Sensor.real_camera(bits=16))
    views = [(v >> 4).astype(np.uint16) for v in views]
    assert views[0].dtype == np.uint16 and views[0].max() < 4096
    rms = _corner_rms_against_truth(views, poses, TRUE, "fitted")
    print(f"12-bit views: corners {rms:.4f} px RMS off the truth")
    assert rms < 0.008
    capsys.readouterr()
    for k, v in enumerate(views):
        write_png(tmp_path / f"b{k}.png", v)
    out = tmp_path / "c.json"
    assert (
        main(
            [
                "calibrate",
                *map(str, sorted(tmp_path.glob("b*.png"))),
                "-o",
                str(out),
                "--model",
                "full",
                "--refinement",
                "fitted",
                "--json",
            ]
        )
        == 0
    )
    assert json.loads(capsys.readouterr().out)["rms_px"] < 0.01


@ON_THE_BOARDS_WORKER
def test_covariance_is_opencvs(boards):
    """The intrinsics' sigmas from our normal matrix (Schur complement over the poses) are
    calibrateCameraExtended's, an independent computation, to 1e-4."""
    import cv2

    from ibs_force.calib.corners import detect_corners
    from ibs_force.calib.fit import _flags

    _, views = boards
    cal = calibrate_images({f"v{k}": v for k, v in enumerate(views)}, Board(), model="full", refinement="smoothed")
    obj, pts = zip(*(detect_corners(v, Board(), "smoothed") for v in views))
    std = cv2.calibrateCameraExtended(obj, pts, TRUE.image_size, None, None, flags=_flags("full"))[5].ravel()[:9]
    ours = np.sqrt(np.diag(cal.camera.intrinsics_cov))
    assert ours == pytest.approx(std, rel=1e-4)


@ON_THE_BOARDS_WORKER
def test_a_view_that_does_not_fit_is_left_out(boards, tmp_path, capsys):
    """One view warped by 2 px (a moved board, a wrong detection): left out, with its
    reprojection error on one line; the others calibrate as before."""
    import cv2

    from ibs_force.outputs import write_png

    d, views = boards
    h, w = views[0].shape
    u, v = np.meshgrid(np.arange(w, dtype=np.float32), np.arange(h, dtype=np.float32))
    warped = cv2.remap(
        views[0], u + 2 * np.sin(v / 37).astype(np.float32), v + 2 * np.cos(u / 41).astype(np.float32), cv2.INTER_LINEAR
    )
    write_png(tmp_path / "warped.png", warped)
    files = [*map(str, sorted(d.glob("*.png"))[1:8]), str(tmp_path / "warped.png")]
    assert main(["calibrate", *files, "-o", str(tmp_path / "c.json")]) == 0
    lines = [ln for ln in capsys.readouterr().out.splitlines() if "not used" in ln]
    assert len(lines) == 1 and "warped.png" in lines[0] and "reprojection error" in lines[0]


@ON_THE_BOARDS_WORKER
def test_force_err_calib_from_the_camera_file(calibrated, tmp_path):
    """A camera file with an uncertainty adds ``force_err_calib_N`` to the error; one
    without states None; K_std and dist_std alone (no covariance) are read as independent."""
    c = get_case("cylinder", 9)  # its outline crosses the cut circle (a target covering it feels no camera)
    img = render_target(study_target("cylinder"), c.pose, TRUE)
    cam = load_camera(calibrated)
    est = estimate(img, cam)
    assert est.quality.force_err_calib_N > 0
    assert est.force_err_N >= est.quality.force_err_calib_N
    # the boundary's first-order shift against re-projecting the outline through each
    # sigma camera (an independent path: undistortion per camera, exact integration), for
    # the camera as calibrated and turned by 3 degrees at the apex; to 1e-2, enough for a
    # 1-sigma error (finite 1-sigma steps against the first order)
    from ibs_force.estimator.camera import intrinsics_sigma_deltas
    from ibs_force.estimator.estimate import _segments_to_f_plane
    from ibs_force.estimator.frames import R_T_from_M_krylov
    from ibs_force.estimator.method3 import force_from_segments
    from ibs_force.estimator.thruster import Thruster

    th = Thruster()
    turned = Camera(
        cam.image_size, cam.K, cam.dist, R_T_from_M_krylov(3.0, -2.0, 10.0), intrinsics_cov=cam.intrinsics_cov
    )
    for c_ in (cam, turned):
        e_ = estimate(img, c_, thruster=th)
        var = np.zeros(3)
        for delta in intrinsics_sigma_deltas(c_):
            xy_P, xy_Q, _ = _segments_to_f_plane(
                c_.with_intrinsics(c_.intrinsics + delta), e_.sil.P_px, e_.sil.Q_px, th, None, None
            )
            var += (force_from_segments(th, xy_P, xy_Q, cut=True, fast=True) - e_.force_N) ** 2
        assert e_.quality.force_err_calib_N == pytest.approx(float(np.sqrt(var.max())), rel=1e-2)
    assert estimate(img, Camera(cam.image_size, cam.K, cam.dist)).quality.force_err_calib_N is None
    d = json.loads(calibrated.read_text())
    del d["intrinsics_cov"]
    (tmp_path / "diag.json").write_text(json.dumps(d))
    diag = load_camera(tmp_path / "diag.json")
    assert np.allclose(np.diag(diag.intrinsics_cov), np.diag(cam.intrinsics_cov))
    assert np.count_nonzero(diag.intrinsics_cov - np.diag(np.diag(diag.intrinsics_cov))) == 0


@ON_THE_BOARDS_WORKER
@pytest.mark.slow
def test_distorted_image_end_to_end(calibrated):
    """Cylinder case 9 through the distorted camera: the calibrated file gives the force
    within 3e-4 of |F| (the goal); ignoring the distortion errs more, with the calibrated K
    and with the true K (the distortion's own effect)."""
    from ibs_force.estimator.camera import Camera
    from ibs_force.estimator.thruster import Thruster

    th = Thruster()
    c = get_case("cylinder", 9)
    img = render_target(study_target("cylinder"), c.pose, TRUE)
    ref = method1(th, study_target("cylinder"), c.pose).force_N
    cam = load_camera(calibrated)
    est = estimate(img, cam, thruster=th)
    e_cal = rel_error(est.force_N, ref, th)
    print(f"calibrated: {e_cal:.2e} of |F|, stated {est.quality.force_err_calib_N / np.linalg.norm(ref):.2e}")
    assert np.max(np.abs(est.force_N - ref)) < 3 * est.force_err_N  # honest
    e_raw = rel_error(estimate(img, Camera(cam.image_size, cam.K), thruster=th).force_N, ref, th)
    e_true_raw = rel_error(estimate(img, Camera(TRUE.image_size, TRUE.K), thruster=th).force_N, ref, th)
    e_true = rel_error(estimate(img, TRUE, thruster=th).force_N, ref, th)
    assert e_cal < FORCE_REL_CALIBRATED
    assert e_raw > e_cal
    assert e_true_raw > 3e-4 > 10 * e_true  # the distortion alone matters; undone, it is gone


@ON_THE_BOARDS_WORKER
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
    for argv, msg in (
        ([*few], "at least 3"),
        (blanks, "no 9 x 6 chessboard"),
        ([*few, small], "mixed sizes"),
        ([junk], "cannot read"),
    ):
        out = tmp_path / "cam.json"
        code = main(["calibrate", *map(str, argv), "-o", str(out)])
        err = capsys.readouterr().err
        assert code == 2 and msg in err and len(err.strip().splitlines()) == 1
        assert not out.exists()


@ON_THE_BOARDS_WORKER
def test_unusable_views_are_reported(boards, tmp_path, capsys):
    import cv2

    d, _ = boards
    blank = tmp_path / "blank.png"
    cv2.imwrite(str(blank), np.full((960, 1280), 20, np.uint8))
    code = main(["calibrate", *map(str, sorted(d.glob("*.png"))[:6]), str(blank), "-o", str(tmp_path / "c.json")])
    out = capsys.readouterr().out
    assert code == 0 and "not used" in out and "blank.png" in out


@ON_THE_BOARDS_WORKER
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


@pytest.mark.slow
def test_force_err_calib_is_honest_over_20_board_sets():
    """20 calibrations of one decentred, distorted 640 x 480 lens, 20 real-camera views
    each: the force's change from the calibration's errors (the image through the
    calibrated camera against through the true one) is within 3 force_err_calib_N in at
    least 19 of 20, and within 3e-4 of |F| in most (the goal; printed)."""
    from ibs_force.render.sensor import Sensor

    lens = camera_from_fov(640, 480, 40.0, principal_offset_px=(7.1, -5.2), dist=np.array([-0.2, 0.05, 4e-4, -3e-4, 0]))
    c = get_case("cylinder", 9)
    img = render_target(study_target("cylinder"), c.pose, lens)
    F_true_cam = estimate(img, lens).force_N
    within, goal = 0, 0
    for s in range(20):
        views, _ = render_board_views(Board(), lens, 20, seed=100 + s, sensor=Sensor.real_camera())
        cam = calibrate_images({f"v{k}": v for k, v in enumerate(views)}, Board()).camera
        est = estimate(img, cam)
        dF = est.force_N - F_true_cam
        within += float(np.max(np.abs(dF))) <= 3 * est.quality.force_err_calib_N
        goal += float(np.linalg.norm(dF)) <= 3e-4 * float(np.linalg.norm(F_true_cam))
        print(
            f"set {s}: |dF|/|F| {np.linalg.norm(dF) / np.linalg.norm(F_true_cam):.2e}, stated "
            f"{est.quality.force_err_calib_N / np.linalg.norm(F_true_cam):.2e}"
        )
    print(f"within 3 sigma: {within}/20, within 3e-4: {goal}/20")
    assert within >= 19


def test_a_rational_lens_end_to_end(tmp_path):
    """A camera file with the rational model's 8 coefficients: rendered and estimated
    through it, the force is method 1's within FORCE_REL_CALIBRATED; dropping k4-k6 errs
    20 times more."""
    from ibs_force.estimator.camera import save_camera
    from ibs_force.estimator.thruster import Thruster

    lens = camera_from_fov(800, 600, 40.0, dist=np.array([-0.3, 0.1, 0, 0, 0, 0.2, 0.05, 0.0]))
    save_camera(lens, tmp_path / "r.json")
    cam = load_camera(tmp_path / "r.json")
    assert len(cam.dist) == 8 and np.allclose(cam.dist, lens.dist)
    c = get_case("cylinder", 9)
    img = render_target(study_target("cylinder"), c.pose, cam)
    th = Thruster()
    ref = method1(th, study_target("cylinder"), c.pose).force_N
    e = rel_error(estimate(img, cam, thruster=th).force_N, ref, th)
    e_trunc = rel_error(estimate(img, Camera(cam.image_size, cam.K, cam.dist[:5]), thruster=th).force_N, ref, th)
    print(f"rational: {e:.2e}, without k4-k6: {e_trunc:.2e}")
    assert e < FORCE_REL_CALIBRATED and e_trunc > 20 * e


#: the decentred, tangentially distorted lens at 960 x 720 (the pattern tests)
LENS_960 = camera_from_fov(960, 720, 40.0, principal_offset_px=(9.2, -6.5), dist=np.array([-0.2, 0.05, 4e-4, -3e-4, 0]))


def test_circle_grid_meets_the_principal_point_goal():
    """An asymmetric 4 x 11 circle grid, 20 real-camera views (PSF 0.6 px, 0.5 % noise):
    its centres, corrected for the perspective offset of a tilted circle's centroid,
    give fx, fy within 0.02 % and cx, cy within 0.2 px (the goals; within 0.031 px over 6
    sets at 1280 x 960); the full model is picked. The predicted centroid offsets, through
    the true camera and poses, explain most of the measured centres' offsets from the
    true centres' images (an independent check of the correction)."""
    import cv2

    from ibs_force.calib.board import CIRCLE_RADIUS
    from ibs_force.calib.corners import find_board
    from ibs_force.calib.fit import _Fit, circle_centroid_bias_px
    from ibs_force.render.sensor import Sensor

    board = Board(4, 11, 0.02, pattern="acircles")
    views, poses = render_board_views(board, LENS_960, 20, seed=5, sensor=Sensor.real_camera())
    cal = calibrate_images({f"v{k}": v for k, v in enumerate(views)}, board)
    cam = cal.camera
    assert cal.model == "full" and len(cal.per_image_px) >= 12
    assert abs(cam.K[0, 0] / LENS_960.K[0, 0] - 1) < 2e-4 and abs(cam.K[1, 1] / LENS_960.K[1, 1] - 1) < 2e-4
    assert abs(cam.K[0, 2] - LENS_960.K[0, 2]) < 0.2 and abs(cam.K[1, 2] - LENS_960.K[1, 2]) < 0.2
    raw, pred = [], []
    for v, (R, t) in zip(views, poses):
        found = find_board(v, board)
        if found is None:
            continue
        obj, uv = found
        fit = _Fit(LENS_960.K, LENS_960.dist, [cv2.Rodrigues(R)[0]], [t.reshape(3, 1)], 0.0)
        true_uv = cv2.projectPoints(obj.astype(float) @ R.T + t, np.zeros(3), np.zeros(3), LENS_960.K, LENS_960.dist)[
            0
        ].reshape(-1, 2)
        raw.append(uv - true_uv)
        pred.append(circle_centroid_bias_px([obj], fit, CIRCLE_RADIUS * board.square)[0])
    raw, pred = np.concatenate(raw), np.concatenate(pred)
    rms = lambda d: float(np.sqrt(np.mean(np.sum(d * d, axis=1))))  # noqa: E731
    assert rms(raw - pred) < 0.5 * rms(raw)


def test_charuco_views_that_show_part_of_the_board():
    """A ChArUco board: views with a third of the board hidden still count (their corners
    by id); a view is left out only where its corners are off the truth (here one tilted
    60 degrees: OpenCV's corners 0.25 px RMS off, 0.9 px at worst, against 0.03-0.09 px in
    the others); the calibration lies within 3 sigma of the lens."""
    import cv2

    from ibs_force.calib.corners import detect_corners
    from ibs_force.render.sensor import Sensor

    board = Board(9, 6, 0.03, pattern="charuco")
    views, poses = render_board_views(board, LENS_960, 14, seed=2, sensor=Sensor.real_camera())
    hidden, off_px = {}, {}
    for k, (v, (R, t)) in enumerate(zip(views, poses)):
        if k % 2:
            v = v.copy()
            v[:, : v.shape[1] // 3] = 0  # the left third covered
        hidden[f"v{k}"] = v
        obj, uv = detect_corners(v, board)
        true_uv = cv2.projectPoints(obj.astype(float) @ R.T + t, np.zeros(3), np.zeros(3), LENS_960.K, LENS_960.dist)[
            0
        ].reshape(-1, 2)
        off_px[f"v{k}"] = float(np.sqrt(np.mean(np.sum((uv.reshape(-1, 2) - true_uv) ** 2, axis=1))))
    cal = calibrate_images(hidden, board)
    assert cal.refinement == "OpenCV's"
    assert not any(int(name[1:]) % 2 for name in cal.rejected)  # no partial view left out
    kept_off = np.median([off_px[n] for n in cal.residuals_px])
    assert all(off_px[n] > 2 * kept_off for n in cal.rejected)
    n_full = len(board.corners_B())
    counts = [len(d) for d in cal.residuals_px.values()]
    assert min(counts) < n_full  # partial views were used
    cam, s = cal.camera, cal.std()
    for name, i in (("fx", 0), ("fy", 1), ("cx", 2), ("cy", 3), ("k1", 4)):
        assert abs(cam.intrinsics[i] - LENS_960.intrinsics[i]) < 3 * s[name], name
