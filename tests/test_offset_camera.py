"""A camera away from the beam's apex: depth images, one range, the rim that slides.

References: the study's analytic silhouettes (the sphere's tangent cone from the apex,
the cylinder's rims) and method 1 on the meshes; an exact ray-plane depth; a tangent
circle computed here from the sphere's own geometry. Tolerances: ``ibs_force.tolerances``.
"""

from __future__ import annotations

import os

os.environ.setdefault("PYOPENGL_PLATFORM", "egl")

import numpy as np
import pytest

from ibs_force.estimator import offset
from ibs_force.estimator.camera import camera_from_fov
from ibs_force.estimator.estimate import estimate
from ibs_force.estimator.frames import look_at
from ibs_force.estimator.method3 import force_from_segments
from ibs_force.estimator.thruster import Thruster
from ibs_force.render.images import render_target
from ibs_force.render.sensor import DepthSensor, Sensor
from ibs_force.render.targets import study_target
from ibs_force.study import SPHERE, Pose, StudyCase, get_case, offset_camera, rel_error, study_silhouette_f
from ibs_force.tolerances import (
    DILATION_MIN,
    ERR_HONEST_FACTOR,
    FORCE_REL_APEX_SAME,
    FORCE_REL_OFFSET_DEPTH,
    FORCE_REL_OFFSET_DEPTH_NOISE,
    FORCE_REL_OFFSET_THIN,
    FORCE_REL_OFFSET_WIDE,
)

TH = Thruster()
BESIDE = (0.5, 0.0, 0.0)  # the camera 0.5 m beside the apex
AHEAD = (0.0, 0.0, 0.6)  # and 0.6 m ahead of it on the axis


def analytic_force(case) -> np.ndarray:
    S = study_silhouette_f(case, TH.f)
    return force_from_segments(TH, S, np.roll(S, -1, axis=0), cut=True)


def render(case, c_T, size=1024, depth=DepthSensor(), sensor=Sensor()):
    cam = offset_camera(size, TH.alpha0_deg, c_T, case.pose.com_T)
    img, depth_m = render_target(study_target(case.target), case.pose, cam, sensor=sensor, depth=depth)
    return cam, img, depth_m


def test_look_at_points_the_optical_axis_at_the_target():
    c, p = np.array([0.5, -0.2, 0.1]), np.array([0.0, 1.0, 7.0])
    R = look_at(c, p)
    np.testing.assert_allclose(R.T @ R, np.eye(3), atol=1e-12)
    assert np.linalg.det(R) == pytest.approx(1.0)
    np.testing.assert_allclose(R[:, 2], (p - c) / np.linalg.norm(p - c), atol=1e-12)
    np.testing.assert_allclose(look_at(np.zeros(3), [0, 0, 5.0]), np.eye(3), atol=1e-12)


def test_rim_slides_to_the_apex_tangent_exactly_on_a_sphere():
    """The camera's rim of a sphere (exact circle), slid by ``_to_apex`` with rho = R, is
    the apex's: its force equals the analytic silhouette's to 1e-5, where the unslid rim is
    off by over 1 % (sphere case 10 seen from 0.5 m beside the apex)."""
    case = get_case("sphere", 10)
    c = case.pose.to_T(np.array([SPHERE.centre_M]))[0]
    R = SPHERE.radius
    C = np.array(BESIDE)
    v = c - C
    D = np.linalg.norm(v)
    e = v / D
    centre, rad = C + (D - R**2 / D) * e, R * np.sqrt(1 - R**2 / D**2)
    a = np.cross(e, [0, 1, 0])
    a /= np.linalg.norm(a)
    b = np.cross(e, a)
    t = 2 * np.pi * np.arange(4096) / 4096
    P = centre + rad * (np.cos(t)[:, None] * a + np.sin(t)[:, None] * b)
    n_s = (P - c) / R
    d = (P - C) / np.linalg.norm(P - C, axis=1, keepdims=True)

    class Cam:  # the camera frame taken as T's axes, centred at C
        R_T_from_cam, t_T_cam = np.eye(3), C

    L = offset._to_apex(Cam, P - C, d, n_s, np.full(len(P), R), np.zeros(len(P)), np.ones(len(P), bool))
    F_ref = analytic_force(case)
    errs = {}
    for name, Q in (("camera's rim", L.p_T), ("slid", L.p_apex_T)):
        xy = offset.project_from_apex(Q, TH.f)
        errs[name] = rel_error(force_from_segments(TH, xy, np.roll(xy, -1, axis=0), cut=True), F_ref, TH)
    assert errs["slid"] < 1e-5, errs
    assert errs["camera's rim"] > 1e-2, errs


def test_depth_is_rendered_at_the_pixel_centres():
    """The depth image of a tilted plane equals the exact ray-plane depth at every pixel
    centre to 1e-5 of it (a 4-sample buffer's depth, from one sample, is not)."""
    from ibs_force.render.images import render_image

    n = 96
    cam = camera_from_fov(n, n, 30.0)
    V = np.array([[-3, -3, 0], [3, -3, 0], [3, 3, 0], [-3, 3, 0]], float)  # ahead of the camera, filling its view
    V[:, 2] = 6 - 0.4 * V[:, 0] + 0.6 * V[:, 1]
    faces = np.array([[0, 2, 1], [0, 3, 2]])
    _, z = render_image(V, faces, cam, supersample=1, depth=DepthSensor())
    v, u = np.mgrid[0:n, 0:n].astype(float)
    x_n, y_n = (u - cam.K[0, 2]) / cam.K[0, 0], (v - cam.K[1, 2]) / cam.K[1, 1]
    z_true = 6.0 / (1.0 + 0.4 * x_n - 0.6 * y_n)
    assert np.all(np.isfinite(z))
    assert np.max(np.abs(z / z_true - 1)) < 1e-5


def test_depth_files_round_trip(tmp_path):
    from ibs_force.estimator.io import read_depth
    from ibs_force.outputs import depth_bytes

    z = np.full((8, 9), np.nan, np.float32)
    z[2:6, 3:7] = 7.0 + 0.001 * np.arange(16).reshape(4, 4)
    for name in ("d.npy", "d.png"):
        p = tmp_path / name
        p.write_bytes(depth_bytes(z, p))
        back = read_depth(p)
        assert np.array_equal(np.isnan(back), np.isnan(z))
        np.testing.assert_allclose(back[2:6, 3:7], z[2:6, 3:7], atol=5e-4 if name.endswith("png") else 1e-6)


def test_a_camera_at_the_apex_gives_the_same_force_with_depth_or_range():
    """With the camera at the apex, lifting changes nothing: depth image or range, the force
    is today's to FORCE_REL_APEX_SAME (sphere case 11: its edge crosses the cut)."""
    case = get_case("sphere", 11)
    cam, img, depth_m = render(case, (0.0, 0.0, 0.0), size=512)
    assert np.array_equal(cam.R_T_from_cam, np.eye(3)) or np.allclose(cam.R_T_from_cam, np.eye(3), atol=1e-15)
    F0 = estimate(img, cam, thruster=TH).force_N
    for kw in ({"depth": depth_m}, {"range_m": 5.0}):
        F = estimate(img, cam, thruster=TH, **kw).force_N
        assert np.max(np.abs(F - F0)) <= FORCE_REL_APEX_SAME * np.linalg.norm(F0), kw


def _check_case(target, case_no, c_T, tol, depth=DepthSensor(), sensor=Sensor()):
    """One case through an offset camera against the analytic silhouette: the error within
    ``tol``, the case sensitive (0.01 px dilation >= DILATION_MIN), the stated error honest,
    and the rim's slide or the reach mattering (the unlifted camera outline would fail)."""
    case = get_case(target, case_no)
    cam, img, depth_m = render(case, c_T, depth=depth, sensor=sensor)
    est = estimate(img, cam, thruster=TH, depth=depth_m)
    F_ref = analytic_force(case)
    err = rel_error(est.force_N, F_ref, TH)
    normF = np.linalg.norm(F_ref)
    assert np.max(np.abs(est.quality.dilation_N)) >= DILATION_MIN * normF, "the case cannot fail"
    assert err <= tol, (target, case_no, c_T, err)
    assert np.max(np.abs(est.force_N - F_ref)) <= ERR_HONEST_FACTOR * est.force_err_N, (err, est.force_err_N / normF)
    return est, err


def test_offset_camera_with_a_depth_image():
    """0.5 m beside the apex, noise-free depth: within FORCE_REL_OFFSET_DEPTH. Sphere case
    11: the beam cuts the sphere's rim, which slides by 8 % of the force between the
    camera's view and the apex's."""
    _check_case("sphere", 11, BESIDE, FORCE_REL_OFFSET_DEPTH)


#: the worked tracking example's moment (s) at which its solar array is seen nearly edge-on
EDGE_ON_S = 30.0


def test_a_plate_seen_nearly_edge_on_takes_its_depth_from_its_edge(monkeypatch):
    """The worked tracking example (the Envisat-like body at 45 m, a real camera 0.5 m
    beside the apex, 1024 px, sun) at EDGE_ON_S, its solar array a sliver a few pixels wide
    whose depth runs over the array's width across it; a noise-free depth image, truth by
    method 1 on the mesh. Read from DEPTH_S0_PX in, the sliver's outline takes the depth of
    its middle; read from its edge (``offset.THIN_SAMPLES``) it is within
    FORCE_REL_OFFSET_THIN, and the stated error holds either."""
    pytest.importorskip("pyrender")
    from ibs_force.render.targets import method1
    from ibs_force.tracking.scenes import envisat_scene
    from ibs_force.tracking.sequence import exposed_image, exposures

    sc = envisat_scene(1024)
    pose = exposures(sc.body.target, sc.motion, sc.camera, np.array([EDGE_ON_S]), 0.0).poses(0)[0]
    F_ref = method1(sc.thruster, sc.body.target, pose).force_N
    img, depth_m = exposed_image(sc.body.target, [pose], sc.camera, sc.sensor, DepthSensor(), lighting=sc.lighting)
    errs = []
    for thin in (offset.THIN_SAMPLES, 0):
        monkeypatch.setattr(offset, "THIN_SAMPLES", thin)
        est = estimate(img, sc.camera, thruster=sc.thruster, depth=depth_m)
        assert np.max(np.abs(est.force_N - F_ref)) <= ERR_HONEST_FACTOR * est.force_err_N
        errs.append(rel_error(est.force_N, F_ref, sc.thruster))
    assert errs[0] <= FORCE_REL_OFFSET_THIN < errs[1], errs


#: the study's cases whose force moves by at least DILATION_MIN for a 0.01 px dilation seen
#: from 0.5 m beside the apex and 0.6 m ahead (cylinder case 3, sensitive from beside only,
#: has its own test)
SENSITIVE = [("sphere", 10), ("sphere", 11)]


@pytest.mark.slow
@pytest.mark.parametrize("c_T", [BESIDE, AHEAD], ids=["beside", "ahead"])
@pytest.mark.parametrize("target, case_no", SENSITIVE)
def test_offset_camera_sensitive_cases(target, case_no, c_T):
    """Noise-free depth, through a real camera's optics and noise: FORCE_REL_OFFSET_DEPTH."""
    _check_case(target, case_no, c_T, FORCE_REL_OFFSET_DEPTH, sensor=Sensor.real_camera())


@pytest.mark.slow
@pytest.mark.parametrize("target, case_no", SENSITIVE + [("cylinder", 3)])
def test_offset_camera_with_noisy_depth(target, case_no):
    """Depth noise 1 cm quantised to 1 mm: within FORCE_REL_OFFSET_DEPTH_NOISE."""
    _check_case(target, case_no, BESIDE, FORCE_REL_OFFSET_DEPTH_NOISE, depth=DepthSensor(noise_m=0.01, step_m=0.001))


@pytest.mark.slow
def test_noisy_depth_over_eight_draws():
    """Sphere case 11 (the beam cuts the rim, which slides by 8 % of the force) with eight
    draws of 1 cm depth noise in 1 mm steps: each within FORCE_REL_OFFSET_DEPTH_NOISE and
    its stated error. The rim's radius needs the long profiles (``offset.DEPTH_SAMPLES``):
    short ones leave too much of the depth's noise in it."""
    case = get_case("sphere", 11)
    cam, img, _ = render(case, BESIDE)
    F_ref = analytic_force(case)
    errs = []
    for seed in range(1, 9):
        depth_m = render_target(
            study_target("sphere"), case.pose, cam, depth=DepthSensor(noise_m=0.01, step_m=0.001, seed=seed)
        )[1]
        est = estimate(img, cam, thruster=TH, depth=depth_m)
        errs.append(rel_error(est.force_N, F_ref, TH))
        assert np.max(np.abs(est.force_N - F_ref)) <= ERR_HONEST_FACTOR * est.force_err_N
    print("sphere 11, 8 depth-noise draws:", " ".join(f"{e:.1e}" for e in errs))
    assert max(errs) <= FORCE_REL_OFFSET_DEPTH_NOISE, errs


@pytest.mark.slow
@pytest.mark.parametrize("case_no", [4, 9])
def test_the_long_rim_fit_states_its_bias(case_no):
    """Cylinder cases 4 and 9 moved to 10 m, 0.5 m beside, 1 cm depth noise: across the rim
    of a cylinder seen obliquely the surface is no circle, and a long fit's radius may
    carry a bias; the rim's stated error takes the long and the 16-sample radii's
    disagreement, and the force stays within ERR_HONEST_FACTOR of it and within
    FORCE_REL_OFFSET_DEPTH_NOISE (``offset.LONG_WINDOW_SIGMAS``)."""
    from dataclasses import replace

    from ibs_force.render.targets import method1

    c = get_case("cylinder", case_no)
    pose = replace(c.pose, com_T=(c.pose.com_T[0], c.pose.com_T[1], 10.0))
    F_ref = method1(TH, study_target("cylinder"), pose).force_N
    cam = offset_camera(1024, TH.alpha0_deg, BESIDE, pose.com_T)
    img, depth_m = render_target(study_target("cylinder"), pose, cam, depth=DepthSensor(noise_m=0.01, step_m=0.001))
    est = estimate(img, cam, thruster=TH, depth=depth_m)
    assert rel_error(est.force_N, F_ref, TH) <= FORCE_REL_OFFSET_DEPTH_NOISE
    assert np.max(np.abs(est.force_N - F_ref)) <= ERR_HONEST_FACTOR * est.force_err_N


def test_missing_returns_and_mixed_pixels():
    """A flash lidar's depth: 10 % of the returns missing at random and mixed pixels kept
    down to a quarter coverage at the edge: still within FORCE_REL_OFFSET_DEPTH_NOISE, and
    the honest error holds."""
    case = get_case("sphere", 11)
    cam, img, depth_m = render(case, BESIDE, depth=DepthSensor(min_share=0.25))
    holes = np.random.default_rng(3).random(depth_m.shape) < 0.1
    depth_m = np.where(holes, np.nan, depth_m)
    est = estimate(img, cam, thruster=TH, depth=depth_m)
    F_ref = analytic_force(case)
    assert rel_error(est.force_N, F_ref, TH) <= FORCE_REL_OFFSET_DEPTH_NOISE
    assert np.max(np.abs(est.force_N - F_ref)) <= ERR_HONEST_FACTOR * est.force_err_N


def test_range_only_states_its_model_and_an_honest_error():
    """One range (the CoM's distance along the optical axis): the force is wrong by more
    than the depth image's, and the stated error says so (flag range_only; the true error
    within it)."""
    case = get_case("sphere", 10)
    cam, img, _ = render(case, BESIDE, size=512)
    z = float(((np.asarray(case.pose.com_T) - cam.t_T_cam) @ cam.R_T_from_cam)[2])
    est = estimate(img, cam, thruster=TH, range_m=z)
    F_ref = analytic_force(case)
    assert "range_only" in est.quality.flags
    assert any("range only" in w for w in est.warnings)
    assert np.max(np.abs(est.force_N - F_ref)) <= est.force_err_N
    assert est.quality.depth_err_N > 0


def test_a_crease_inside_the_cameras_outline_is_reached_and_flagged():
    """Cylinder case 3 seen from 0.5 m beside: the camera's outline there is the back rim
    over a band of the side 2-4 px wide, the apex's the front rim (a crease inside the
    camera's outline). Reached from the depth inside the outline: within
    FORCE_REL_OFFSET_DEPTH, flagged hidden_parts, the stated error honest."""
    est, _ = _check_case("cylinder", 3, BESIDE, FORCE_REL_OFFSET_DEPTH)
    assert "hidden_parts" in est.quality.flags


def test_a_crease_too_close_to_the_edge_for_the_depth_is_in_the_stated_error():
    """Cylinder case 3 moved to 15 m, seen from 0.5 m beside: the band of the side beyond
    the front rim is narrower than the 2 px next to the edge that the depth fits leave out,
    so the vertices stay on the camera's outline, off the apex's. The edge's own pixels
    show the farther surface: the stated error covers it."""
    case = StudyCase("cylinder", 3, Pose((0.0, 1.0, 15.0)))
    cam, img, depth_m = render(case, BESIDE, depth=DepthSensor(noise_m=0.01, step_m=0.001))
    est = estimate(img, cam, thruster=TH, depth=depth_m)
    F_ref = analytic_force(case)
    assert rel_error(est.force_N, F_ref, TH) > 1e-4, "the band no longer costs force: the test cannot fail"
    assert np.max(np.abs(est.force_N - F_ref)) <= ERR_HONEST_FACTOR * est.force_err_N


@pytest.mark.slow
def test_a_crease_beyond_the_fits_window_is_reached():
    """Cylinder case 15 seen from 1.5 m beside: the side's band beyond the front rim is
    wider than the reach's first 17 px; the depth is read on inwards while the surface still stands
    out (to REACH_SPAN_PX): within FORCE_REL_OFFSET_WIDE, the stated error honest."""
    case = get_case("cylinder", 15)
    cam, img, depth_m = render(case, (1.5, 0.0, 0.0), depth=DepthSensor(noise_m=0.01, step_m=0.001))
    est = estimate(img, cam, thruster=TH, depth=depth_m)
    F_ref = analytic_force(case)
    assert rel_error(est.force_N, F_ref, TH) <= FORCE_REL_OFFSET_WIDE
    assert np.max(np.abs(est.force_N - F_ref)) <= ERR_HONEST_FACTOR * est.force_err_N
    assert "hidden_parts" in est.quality.flags


def test_a_spike_of_the_outline_takes_the_outlines_normal():
    """The marching squares leave spikes out and back by half a pixel where an edge meets
    a pixel's corner; the tip's normal is the outline's there (its own two segments point
    opposite ways), and a plain vertex's is its edge's."""
    t = np.linspace(0.0, 40.0, 81)
    line = np.c_[t, 0.3 * t]  # the target on the segments' left (``Silhouette``'s orientation)
    spike = np.array([[20.0, 6.0], [20.4, 6.5], [20.0, 6.05]])  # out and back
    pts = np.concatenate([line[line[:, 0] < 20], spike, line[line[:, 0] > 20.2]])
    P, Q = pts[:-1], pts[1:]
    uv, iP, iQ, n_out = offset.contour_vertices(P, Q)
    d = np.array([1.0, 0.3]) / np.hypot(1.0, 0.3)
    edge_n = np.array([d[1], -d[0]])  # the segments' outward side: their right
    tip = np.argmin(np.linalg.norm(uv - [20.4, 6.5], axis=1))
    assert n_out[tip] @ edge_n > np.cos(np.radians(20)), n_out[tip]
    plain = np.argmin(np.linalg.norm(uv - line[10], axis=1))
    np.testing.assert_allclose(n_out[plain], edge_n, atol=1e-12)


def test_cli_render_then_estimate_with_depth(tmp_path):
    """The user's path: render from an offset camera with its depth image (PNG, mm), then
    estimate from the files; the force agrees with the mesh truth that render prints."""
    import json

    from conftest import run_cli_process

    code, _, err = run_cli_process(
        "render",
        "--target",
        "sphere",
        "--case",
        "11",
        "--size",
        "512x512",
        "--camera-offset",
        "0.5,0,0",
        "--out",
        tmp_path / "s.png",
        "--camera-out",
        tmp_path / "cam.json",
        "--depth-out",
        tmp_path / "d.png",
        "--depth-step",
        "0.001",
        "--quiet",
    )
    assert code == 0, err
    cam = json.loads((tmp_path / "cam.json").read_text())
    assert cam["t_T_cam"] == [0.5, 0.0, 0.0]
    code, _, err = run_cli_process("estimate", tmp_path / "s.png", "--camera", tmp_path / "cam.json", "--json")
    assert code == 2 and "--depth" in err and "--range" in err
    code, out, err = run_cli_process(
        "estimate", tmp_path / "s.png", "--camera", tmp_path / "cam.json", "--depth", tmp_path / "d.png", "--json"
    )
    assert code == 0, err
    F = np.array(json.loads(out)["force_N"])
    F_ref = analytic_force(get_case("sphere", 11))
    assert rel_error(F, F_ref, TH) <= FORCE_REL_OFFSET_DEPTH_NOISE


def test_python_api_takes_a_depth_file(tmp_path):
    """``ibs_force.estimate(image, camera, depth=PATH)`` reads the depth file itself and gives
    the same force as the array (the .npy holds float32 metres, as render writes it)."""
    import ibs_force
    from ibs_force.outputs import depth_bytes

    case = get_case("sphere", 11)
    cam, img, depth_m = render(case, BESIDE, size=256)
    p = tmp_path / "d.npy"
    p.write_bytes(depth_bytes(depth_m, p))
    a = ibs_force.estimate(img, cam, depth=p)
    b = ibs_force.estimate(img, cam, depth=depth_m)
    np.testing.assert_array_equal(a.force_N, b.force_N)
    with pytest.raises(ValueError, match="range"):
        ibs_force.estimate(img, cam)


def test_calibration_uncertainty_from_a_camera_away_from_the_apex():
    """A camera 0.5 m beside the apex whose file states an uncertainty (0.3 px in the
    principal point, 1e-4 in the focal lengths, 1e-3 in k1): ``force_err_calib_N``, the
    lifted points moved at their depth, agrees with lifting the outline again through
    each sigma camera (an independent path: the depth fits, the rim's slide) to 10 %,
    enough for a 1-sigma error, in depth and in range mode."""
    from ibs_force.estimator.camera import Camera, intrinsics_sigma_deltas
    from ibs_force.estimator.estimate import _segments_to_f_plane

    case = get_case("sphere", 11)
    cam0, img, depth_m = render(case, BESIDE, size=512)
    fx, fy = cam0.K[0, 0], cam0.K[1, 1]
    cov = np.diag([(1e-4 * fx) ** 2, (1e-4 * fy) ** 2, 0.3**2, 0.3**2, 1e-3**2, 0, 0, 0, 0])
    cam = Camera(cam0.image_size, cam0.K, cam0.dist, cam0.R_T_from_cam, cam0.t_T_cam, intrinsics_cov=cov)
    for kw in ({"depth": depth_m}, {"range_m": float(np.linalg.norm(np.asarray(case.pose.com_T) - cam.t_T_cam))}):
        est = estimate(img, cam, thruster=TH, **kw)
        var = np.zeros(3)
        for delta in intrinsics_sigma_deltas(cam):
            a, b, _ = _segments_to_f_plane(
                cam.with_intrinsics(cam.intrinsics + delta),
                est.sil.P_px,
                est.sil.Q_px,
                TH,
                kw.get("depth"),
                kw.get("range_m"),
            )
            var += (force_from_segments(TH, a, b, cut=True, fast=True) - est.force_N) ** 2
        ref = float(np.sqrt(var.max()))
        assert ref > 1e-4 * np.linalg.norm(est.force_N)  # the uncertainty matters here
        assert est.quality.force_err_calib_N == pytest.approx(ref, rel=0.1), kw
        assert est.force_err_N >= est.quality.force_err_calib_N


def test_a_degenerate_depth_profile_fit_is_no_fit():
    """Honesty scene 7:78 (a camera 0.5 m beside the apex, depth 3.5-4.3 m): one vertex's
    profile fit put its depth at 1e18 m, and the estimate raised "behind the beam's apex".
    A fit outside its own samples' depth range is replaced by the nearest sample: an
    answer, honest."""
    pytest.importorskip("pyrender")
    from ibs_force.estimator.thruster import Thruster
    from ibs_force.honesty.run import run_scene
    from ibs_force.honesty.scenes import draw_scene

    row = run_scene(draw_scene(7, 78, 512), Thruster())
    assert row["failed"] is None
    assert row["ratio"] <= 3.0
