"""Camera images to force: rendering conventions, sub-pixel edges, the 27 cases at 1024 px,
lighting, noise, holes, other cameras, warnings."""

import numpy as np
import pytest
import trimesh
from scenes import CAM, study_image

from ibs_force.cli.validate import naive_force
from ibs_force.estimator.camera import Camera, camera_from_fov, f_plane_to_pixels, pixels_to_f_plane
from ibs_force.estimator.contour import Levels, silhouette
from ibs_force.estimator.estimate import estimate
from ibs_force.estimator.frames import GL_FROM_CV, R_T_from_M_krylov, pose_gl_from_cv
from ibs_force.estimator.thruster import Thruster
from ibs_force.render.images import Lighting, gl_intrinsics, render_coverage, render_target
from ibs_force.render.sensor import Sensor
from ibs_force.render.targets import Target, method1, study_target
from ibs_force.study import CASES, Pose, get_case, rel_error, validation_camera
from ibs_force.tolerances import FORCE_REL_IMAGE_1024


def test_gl_pose_is_cv_pose_times_flip():
    """The one OpenCV/OpenGL conversion: a point ahead of the camera (z_cv > 0) is at
    z_gl < 0 with y flipped, and both poses map it to the same point of T."""
    R = R_T_from_M_krylov(10.0, -20.0, 5.0)
    t = np.array([0.1, -0.2, 0.3])
    pose = pose_gl_from_cv(R, t)
    p_cv = np.array([0.3, 0.4, 2.0])
    p_gl = GL_FROM_CV @ p_cv
    assert p_gl[2] < 0 and p_gl[1] == -p_cv[1]
    np.testing.assert_allclose(pose[:3, :3] @ p_gl + pose[:3, 3], R @ p_cv + t, atol=1e-15)
    assert np.allclose(pose[:3, :3].T @ pose[:3, :3], np.eye(3))


def test_half_pixel_convention_of_pyrender():
    """A flat square seen face-on: the centroid of the rendered coverage lands where the
    OpenCV projection of its centre says, to 0.01 px (physics notes §6). Without the half
    pixel of gl_intrinsics it would be 0.5 px off in u and in v. The square is turned 0.3
    rad about the axis: axis-aligned edges would see the renderer's 1/16-px coverage steps
    (4x supersampling x 4 MSAA offsets) instead."""
    from ibs_force.estimator.frames import Rz

    cam = camera_from_fov(320, 240, 10.0, principal_offset_px=(7.3, -4.6), aspect=1.07)
    fx, fy, cx, cy = gl_intrinsics(cam.K)
    assert (cx, cy) == (cam.K[0, 2] + 0.5, cam.K[1, 2] + 0.5)
    sq = trimesh.creation.box([0.3, 0.2, 1e-4])
    centre = np.array([0.0123, -0.0217, 6.0])
    img = render_coverage(sq.vertices @ Rz(0.3).T + centre, sq.faces, cam, supersample=4)
    v, u = np.mgrid[: img.shape[0], : img.shape[1]]
    m = img.sum()
    uc, vc = (img * u).sum() / m, (img * v).sum() / m
    z = centre[2] - 5e-5  # the face that looks at the camera
    u_ref = cam.K[0, 0] * centre[0] / z + cam.K[0, 2]
    v_ref = cam.K[1, 1] * centre[1] / z + cam.K[1, 2]
    assert abs(uc - u_ref) < 0.01 and abs(vc - v_ref) < 0.01
    # and the coverage, at the target's grey level, is the square's projected area
    area = cam.K[0, 0] * cam.K[1, 1] * 0.3 * 0.2 / z**2
    assert m == pytest.approx(Lighting().level * area, rel=2e-3)


def _ellipse_coverage(n, a, b, ang, off, ss=32):
    y, x = (np.mgrid[: n * ss, : n * ss] + 0.5) / ss - 0.5
    X, Y = x - n / 2 - off[0], y - n / 2 - off[1]
    u = X * np.cos(ang) + Y * np.sin(ang)
    v = -X * np.sin(ang) + Y * np.cos(ang)
    return ((u / a) ** 2 + (v / b) ** 2 < 1).reshape(n, ss, n, ss).mean(axis=(1, 3))


@pytest.mark.parametrize("a,b,ang", [(40, 40, 0.0), (50, 20, 0.3), (60, 30, 0.8)])
def test_subpixel_edges_on_exact_coverage(a, b, ang):
    """Ellipses with exact pixel coverage (32 x 32 supersampling): the segments' area
    matches the coverage sum to 0.01 px of mean edge offset;
    the naive pixel-centre contour of cv2.findContours lies inside by 0.28 px on average
    over the orientations (0.5 on axis-aligned edges)."""
    import cv2

    img = (_ellipse_coverage(160, a, b, ang, (0.3, 0.17)) * 200).astype(np.float32)
    sil = silhouette(img, Levels(0.0, 8.0, 0.0))
    P, Q = sil.P_px, sil.Q_px
    area = 0.5 * np.sum(P[:, 0] * Q[:, 1] - P[:, 1] * Q[:, 0])
    perim = np.sum(np.hypot(*(Q - P).T))
    assert abs(area - img.sum() / 200) / perim < 0.01
    cs, _ = cv2.findContours((img > 100).astype(np.uint8), cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
    naive = abs(cv2.contourArea(cs[0]))
    assert (img.sum() / 200 - naive) / perim > 0.2


@pytest.fixture(scope="module")
def truth():
    from ibs_force.estimator.thruster import Thruster

    th = Thruster()
    return th, {(c.target, c.case): method1(th, study_target(c.target), c.pose).force_N for c in CASES}


@pytest.mark.parametrize("case", CASES, ids=lambda c: f"{c.target}{c.case}")
def test_27_cases_at_1024(truth, case):
    th, ref = truth
    img = study_image((case.target, case.case))
    est = estimate(img, CAM, thruster=th)
    assert rel_error(est.force_N, ref[(case.target, case.case)], th) < FORCE_REL_IMAGE_1024
    if img.min() == img.max():  # the target fills the view: no space to tell it from
        assert est.quality.flags == ["no_space_visible"] and len(est.warnings) == 1
    else:
        assert est.warnings == []


@pytest.mark.parametrize("key", [("cylinder", 3), ("sphere", 11)])
def test_naive_contour_misses_by_far(truth, key):
    """Otsu + cv2.findContours' pixel-centre polygons (cli.validate.naive_force) err by
    1.7e-3 (cylinder 3) and 6.1e-3 (sphere 11)."""
    th, ref = truth
    img = study_image(key)
    assert rel_error(naive_force(img, CAM, th), ref[key], th) > 5 * FORCE_REL_IMAGE_1024
    assert rel_error(estimate(img, CAM, thruster=th).force_N, ref[key], th) < FORCE_REL_IMAGE_1024 / 5


@pytest.mark.parametrize(
    "light,sensor",
    [
        (Lighting(mode="sun"), Sensor()),
        (Lighting(mode="sun"), Sensor(noise=0.01, seed=3)),
        (Lighting(), Sensor(noise=0.02, seed=4)),
    ],
    ids=["sun", "sun+noise1%", "noise2%"],
)
@pytest.mark.parametrize("key", [("cylinder", 9), ("cylinder", 15), ("sphere", 10), ("sphere", 11)])
def test_lit_and_noisy_images(truth, light, sensor, key):
    th, ref = truth
    img = study_image(key, sensor, light)
    assert rel_error(estimate(img, CAM, thruster=th).force_N, ref[key], th) < FORCE_REL_IMAGE_1024


def test_sun_leaves_a_dark_side():
    c = get_case("sphere", 10)
    img = render_target(study_target("sphere"), c.pose, CAM, lighting=Lighting(mode="sun", sun_dir_T=(1, 0, 0)))
    lit = img[img > 10]
    assert lit.min() < 0.25 * lit.max()  # a dark side, far below the lit side


@pytest.mark.slow
def test_target_with_a_hole(truth):
    th, _ = truth
    ring = trimesh.creation.annulus(r_min=0.3, r_max=1.0, height=0.5, sections=256)
    tgt = Target("ring", ring.vertices, ring.faces, convex=False)
    pose = Pose((0.05, -0.02, 6.0), (8.0, 0.0, 0.0))
    est = estimate(render_target(tgt, pose, CAM), CAM, thruster=th)
    assert est.n_contours == 2
    assert rel_error(est.force_N, method1(th, tgt, pose).force_N, th) < FORCE_REL_IMAGE_1024


@pytest.mark.parametrize(
    "cam",
    [
        camera_from_fov(1280, 960, 22.0, aspect=1.1, principal_offset_px=(23.4, -17.8)),
        camera_from_fov(900, 1100, 18.0, aspect=0.93, principal_offset_px=(-12.3, 9.1)),
        Camera((1024, 1024), validation_camera(1024).K, R_T_from_cam=R_T_from_M_krylov(0.5, -0.4, 30.0)),
    ],
    ids=["wide-nonsquare", "tall-nonsquare", "rotated-at-apex"],
)
def test_other_cameras(truth, cam):
    th, ref = truth
    for key in (("cylinder", 9), ("sphere", 10)):
        c = get_case(*key)
        est = estimate(render_target(study_target(c.target), c.pose, cam), cam, thruster=th)
        assert est.warnings == []
        assert rel_error(est.force_N, ref[key], th) < FORCE_REL_IMAGE_1024


def test_16_bit_and_colour_images(truth, tmp_path):
    import cv2

    th, ref = truth
    img16 = study_image(("sphere", 11), Sensor(bits=16))
    assert img16.dtype == np.uint16
    assert rel_error(estimate(img16, CAM, thruster=th).force_N, ref[("sphere", 11)], th) < FORCE_REL_IMAGE_1024
    img8 = study_image(("sphere", 11))
    bgr = cv2.cvtColor(img8, cv2.COLOR_GRAY2BGR)
    np.testing.assert_allclose(estimate(bgr, CAM, thruster=th).force_N, estimate(img8, CAM, thruster=th).force_N)


def test_warnings_and_empty_image(truth):
    th, _ = truth
    narrow = camera_from_fov(512, 512, 8.0)  # holds less than the cut cone
    c = get_case("cylinder", 9)
    est = estimate(render_target(study_target("cylinder"), c.pose, narrow), narrow, thruster=th)
    assert any("border inside the beam's cut cone" in w for w in est.warnings)
    assert any("leaves the camera's field of view" in w for w in est.warnings)
    empty = np.full((1024, 1024), 5, np.uint8)
    est = estimate(empty, CAM, thruster=th)
    assert np.all(est.force_N == 0) and any("no target" in w for w in est.warnings)


def test_camera_away_from_apex_and_size_mismatch(truth):
    th, _ = truth
    off = Camera((1024, 1024), CAM.K, t_T_cam=np.array([0.1, 0.0, 0.0]))
    with pytest.raises(ValueError, match="away from the beam's apex"):
        estimate(np.zeros((1024, 1024), np.uint8), off, thruster=th)
    with pytest.raises(ValueError, match="1024 x 1024"):
        estimate(np.zeros((512, 1024), np.uint8), CAM, thruster=th)


def test_pixel_f_plane_round_trip():
    cam = Camera(
        (800, 600),
        np.array([[900.0, 0, 401.3], [0, 950.0, 298.7], [0, 0, 1]]),
        dist=np.array([-0.2, 0.05, 1e-3, -5e-4, 0.0]),
        R_T_from_cam=R_T_from_M_krylov(3.0, 2.0, 10.0),
    )
    uv = np.array([[10.5, 20.25], [400.0, 300.0], [790.0, 590.0]])
    xy = pixels_to_f_plane(cam, uv, 0.2)
    np.testing.assert_allclose(f_plane_to_pixels(cam, xy, 0.2), uv, atol=1e-6)


def test_a_uniform_bright_image_with_quantisation_specks_is_the_target_filling_the_view():
    """The study's sphere at 3 m fills the view: a uniform image at 80 % of full scale whose
    faint noise (0.04 %) leaves a few pixels one quantum up. Those specks are no target:
    the estimate is the whole cut beam, flagged ``no_space_visible`` with its error as
    large as the force (it was a confident 1e-8 N)."""
    from ibs_force.render.sensor import Sensor
    from ibs_force.study import get_case

    case = get_case("sphere", 3)
    cam = validation_camera(1024)
    img = render_target(
        study_target("sphere"), case.pose, cam, sensor=Sensor(psf_sigma_px=0.58, noise=0.0004, background=0.01, seed=3)
    )
    assert 0 < int(img.max()) - int(img.min()) <= 2
    est = estimate(img, cam)
    th = Thruster()
    assert "no_space_visible" in est.quality.flags
    assert est.force_N[2] == pytest.approx(th.total_thrust(True), rel=1e-6)
    assert est.force_err_N >= 0.5 * np.linalg.norm(est.force_N)
