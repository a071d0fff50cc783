"""Images as a real camera takes them: blur, noise, bright and glowing space, any bit depth
and data type, edge-sensitive scenes, bad images. Each accuracy test states how much a
0.01 px dilation of the silhouette moves its force (the quality's ``dilation_0.01px_N``),
so that a test that could not fail is seen to be one."""

import numpy as np
import pytest
from scenes import CAM, scene_image, scenes, study_image

from ibs_force.cli.validate import naive_force
from ibs_force.estimator.estimate import estimate
from ibs_force.estimator.thruster import Thruster
from ibs_force.render.images import render_target
from ibs_force.render.sensor import Sensor
from ibs_force.render.targets import method1, study_target
from ibs_force.study import get_case, rel_error, validation_camera
from ibs_force.tolerances import DILATION_MIN, ERR_HONEST_FACTOR, FORCE_REL_IMAGE_1024, FORCE_REL_PSF15, FORCE_REL_SCENE

TH = Thruster()
#: the study's cases whose force moves most with the edges, the only two above 5e-5 of |F|
#: for a 0.01 px dilation (sphere 11: 1.4e-4, sphere 10: 1.1e-4; next cylinder 3 at 4.0e-5,
#: cylinder 6 at 3.5e-5, the rest 2e-5 and below: their edges lie mostly outside the cut)
SENSITIVE = [("sphere", 11), ("sphere", 10)]


@pytest.fixture(scope="module")
def truth():
    return {k: method1(TH, study_target(k[0]), get_case(*k).pose).force_N for k in SENSITIVE}


def _sensitivity(est, ref):
    return float(np.max(np.abs(est.quality.dilation_N)) / np.linalg.norm(ref))


SENSORS = {
    "psf0.6": (Sensor.real_camera(seed=1), FORCE_REL_IMAGE_1024),
    "psf1.0": (Sensor(psf_sigma_px=1.0, noise=0.005, seed=2), FORCE_REL_IMAGE_1024),
    "psf1.5": (Sensor(psf_sigma_px=1.5, noise=0.005, seed=3), FORCE_REL_PSF15),
    "bright_glow": (
        Sensor(psf_sigma_px=0.6, noise=0.005, background=0.3, gradient=0.2, gradient_deg=35, seed=4),
        FORCE_REL_IMAGE_1024,
    ),
    "motion3px": (Sensor(psf_sigma_px=0.6, noise=0.005, motion_px=3.0, motion_deg=30.0, seed=5), FORCE_REL_PSF15),
    "defocus2px": (Sensor(defocus_px=2.0, noise=0.005, seed=6), FORCE_REL_PSF15),
}


@pytest.mark.parametrize("name", SENSORS)
@pytest.mark.parametrize("key", SENSITIVE, ids=lambda k: f"{k[0]}{k[1]}")
def test_sensitive_cases_through_the_sensor(truth, name, key):
    """Goals: PSF <= 1 px and a bright glowing space <= 2e-4 of |F|; PSF 1.5 px, a 3 px
    smear and a 2 px defocus <= 5e-4 (all 27 cases: the slow test below and the README).
    Each case moves by >= 5e-5 of |F| for a 0.01 px dilation; the error stays within
    3x its own stated 1-sigma error."""
    sensor, tol = SENSORS[name]
    img = study_image(key, sensor)
    est = estimate(img, CAM, thruster=TH)
    ref = truth[key]
    assert _sensitivity(est, ref) >= DILATION_MIN
    err = rel_error(est.force_N, ref, TH)
    assert err < tol
    assert np.max(np.abs(est.force_N - ref)) < ERR_HONEST_FACTOR * est.force_err_N
    assert est.warnings == []
    if not (sensor.motion_px or sensor.defocus_px):  # a Gaussian PSF: measured on the edges to 0.15 px
        assert est.quality.psf_sigma_px == pytest.approx(sensor.psf_sigma_px, abs=0.15)


def test_bit_depths_and_float_images_give_the_same_force(truth):
    """One exposure stored seven ways: 8 bits, 12 bits in a 16-bit file, 16 bits, float in
    [0, 1] and float in [0, 255], float64 and int32: levels come from the data, not the
    container. The kernels read three types (``contour.as_gray``): int32 data in 0-65535
    is read as its 16 bits, bit for bit, and float64 as float32."""
    key = ("sphere", 11)
    hi = study_image(key, Sensor(psf_sigma_px=0.8, noise=0.005, bits=16, seed=7))
    forms = {
        "16": hi,
        "12-in-16": (hi >> 4).astype(np.uint16),
        "8": (hi >> 8).astype(np.uint8),
        "float01": hi.astype(np.float32) / 65535,
        "float255": hi.astype(np.float32) * (255 / 65535),
        "int32": hi.astype(np.int32),
        "float64": hi.astype(np.float64) / 65535,
    }
    F = {k: estimate(v, CAM, thruster=TH) for k, v in forms.items()}
    for k, est in F.items():
        assert rel_error(est.force_N, truth[key], TH) < FORCE_REL_IMAGE_1024, k
        assert est.warnings == [], k
    # the 12-bit data in its 16-bit file: full scale 4095, not 65535
    assert F["12-in-16"].quality.full_scale == 4095
    assert F["float01"].quality.full_scale == 1.0
    assert np.array_equal(F["int32"].force_N, F["16"].force_N)
    assert rel_error(F["float64"].force_N, F["float01"].force_N, TH) < 1e-6  # float32's rounding of the data


def test_the_kernels_read_three_image_types_and_c_order():
    """Every image reaches the kernels as uint8, uint16 or float32, C-ordered: a new
    type or a strided view would cost a compilation of its own (10-20 s)."""
    from ibs_force.estimator.contour import KERNEL_IMAGE_TYPES, as_gray

    rng = np.random.default_rng(3)
    base = rng.integers(0, 4096, (6, 8))
    cases = {
        "uint8": base.astype(np.uint8),
        "int32 in 0-65535": base.astype(np.int32),
        "int64 negative": base - 2048,
        "uint32 beyond 16 bits": base.astype(np.uint32) << 8,
        "float64": base / 4095.0,
        "bool": base > 2000,
        "float16": base.astype(np.float16),
    }
    want = {
        "uint8": np.uint8,
        "int32 in 0-65535": np.uint16,
        "int64 negative": np.float32,
        "uint32 beyond 16 bits": np.float32,
        "float64": np.float32,
        "bool": np.float32,
        "float16": np.float32,
    }
    for name, img in cases.items():
        g = as_gray(img)
        assert g.dtype == want[name] and g.dtype in KERNEL_IMAGE_TYPES, name
        assert np.array_equal(g, img.astype(np.float64).astype(g.dtype)), name  # the values kept
    view = as_gray(base.astype(np.uint16)[::2, 1:])
    assert view.flags.c_contiguous and view.dtype == np.uint16


@pytest.mark.parametrize("psf", [0.6, 0.9, 1.2])
@pytest.mark.parametrize("scene", scenes(), ids=lambda s: s.name)
def test_edge_sensitive_scenes(scene, psf):
    """Box-like targets whose edges cross the cut cone (a bus with a panel, a square frame
    with the beam through its hole, two fragments, a back-lit face at 30 noise deviations,
    three faces of different brightness meeting the silhouette), through a real camera
    (PSF 0.6-1.2 px, 0.5 % noise, 3 % black level, 8 bits): <= 3e-4 of |F| against
    the mesh's own projection, where a 0.01 px dilation moves the force by >= 5e-5;
    Otsu + findContours errs 5x more at least."""
    img = scene_image(scene, Sensor(psf_sigma_px=psf, noise=0.005, black_level=0.03, seed=11))
    est = estimate(img, CAM, thruster=TH)
    ref = scene.truth(TH)
    assert _sensitivity(est, ref) >= DILATION_MIN
    err = rel_error(est.force_N, ref, TH)
    assert err < FORCE_REL_SCENE
    assert rel_error(naive_force(img, CAM, TH), ref, TH) > 5 * err
    assert np.max(np.abs(est.force_N - ref)) < ERR_HONEST_FACTOR * est.force_err_N
    assert est.n_contours == (2 if scene.name in ("frame_hole", "two_fragments") else 1)


@pytest.mark.slow
def test_the_stated_error_is_honest_on_noise_realisations():
    """The true error is within 3x force_err_N in at least 95 % of 40 noisy images of the
    scenes and the sensitive cases (PSF 0.6-1.2 px, noise 0.5-1 %)."""
    rng = np.random.default_rng(5)
    items = [(s.target, s.pose, s.lighting, s.face_levels, s.truth(TH)) for s in scenes()]
    items += [(study_target(k[0]), get_case(*k).pose, None, None, None) for k in SENSITIVE]
    ratios = []
    for i in range(40):
        tgt, pose, light, fl, ref = items[i % len(items)]
        if ref is None:
            ref = method1(TH, tgt, pose).force_N
        kw = {"lighting": light} if light is not None else {}
        sensor = Sensor(psf_sigma_px=float(rng.uniform(0.6, 1.2)), noise=float(rng.uniform(0.005, 0.01)), seed=100 + i)
        est = estimate(render_target(tgt, pose, CAM, sensor=sensor, face_levels=fl, **kw), CAM, thruster=TH)
        ratios.append(np.max(np.abs(est.force_N - ref)) / est.force_err_N)
    assert np.mean(np.array(ratios) <= ERR_HONEST_FACTOR) >= 0.95
    # and not uselessly large: the median error is at least a tenth of the stated one
    assert np.median(ratios) > 0.1


@pytest.mark.slow
@pytest.mark.parametrize("name", SENSORS)
def test_27_cases_through_the_sensor(name):
    from ibs_force.study import CASES

    sensor, tol = SENSORS[name]
    for c in CASES:
        ref = method1(TH, study_target(c.target), c.pose).force_N
        est = estimate(study_image((c.target, c.case), sensor), CAM, thruster=TH)
        assert rel_error(est.force_N, ref, TH) < tol, (c.target, c.case)


# --- bad images: a warning or an error, never a confident wrong force --------------------
def _flags(img):
    return estimate(img, CAM, thruster=TH).quality.flags


def test_uniform_white_and_grey_images_say_no_space_is_visible():
    noisy = np.random.default_rng(2).normal(200, 1.3, (1024, 1024)).clip(0, 255).astype(np.uint8)
    for img in (np.full((1024, 1024), 255, np.uint8), np.full((1024, 1024), 128, np.uint8), noisy):
        est = estimate(img, CAM, thruster=TH)
        assert est.quality.flags == ["no_space_visible"] and len(est.warnings) == 1


def test_pure_noise_is_not_a_target():
    img = np.random.default_rng(1).normal(60, 25, (1024, 1024)).clip(0, 255).astype(np.uint8)
    est = estimate(img, CAM, thruster=TH)
    assert "noise_only" in est.quality.flags and not np.any(est.force_N)


def test_inverted_image_is_flagged():
    img = study_image(("sphere", 10), Sensor.real_camera())
    assert "inverted" in _flags(255 - img)


def test_saturated_target_is_flagged():
    img = study_image(("cylinder", 9), Sensor(psf_sigma_px=0.6, noise=0.005))
    sat = np.clip(img.astype(np.int32) * 3, 0, 255).astype(np.uint8)
    assert "saturated" in _flags(sat)


def test_thin_parts_inside_the_cut_are_flagged():
    """A boom 1.5 px wide across the cut cone beside a box: its edges cannot be placed by the
    area sums (the window is wider than the part), so the estimate says so."""
    import trimesh

    from ibs_force.render.targets import Target, combine

    box = trimesh.creation.box((0.6, 0.6, 0.6))
    boom = trimesh.creation.box((2.0, 0.004, 0.004))
    tgt = combine(
        Target("box", box.vertices + [0.7, 0.4, 0], box.faces, True),
        Target("boom", boom.vertices, boom.faces, True),
        name="boom",
    )
    from ibs_force.study import Pose

    est = estimate(render_target(tgt, Pose((0.0, 0.0, 6.0)), CAM, sensor=Sensor.real_camera()), CAM, thruster=TH)
    assert "thin_parts" in est.quality.flags and est.quality.thin_share > 1e-3


def test_a_box_s_corners_are_not_thin_parts():
    """The boom's box alone: the area sums fall back at its corners (the window reaches the
    other edge there), a run of a few segments each, which is no thin part: no flag, and the
    stated error, which counts those segments, holds the mesh truth; the boom beside it
    makes a run as long as its edges (``quality.thin_segments``)."""
    import trimesh

    from ibs_force.estimator.quality import thin_segments
    from ibs_force.render.targets import Target, combine
    from ibs_force.study import Pose

    box = Target(
        "box",
        trimesh.creation.box((0.6, 0.6, 0.6)).vertices + [0.7, 0.4, 0],
        trimesh.creation.box((0.6, 0.6, 0.6)).faces,
        True,
    )
    pose = Pose((0.0, 0.0, 6.0), (10.0, 20.0, 5.0))
    est = estimate(render_target(box, pose, CAM, sensor=Sensor.real_camera()), CAM, thruster=TH)
    assert np.any(est.sil.fallback) and not np.any(thin_segments(est.sil))
    assert "thin_parts" not in est.quality.flags
    err = float(np.max(np.abs(est.force_N - method1(TH, box, pose).force_N)))
    assert err <= ERR_HONEST_FACTOR * est.force_err_N
    boom = trimesh.creation.box((2.0, 0.004, 0.004))
    both = combine(box, Target("boom", boom.vertices, boom.faces, True), name="boom")
    with_boom = estimate(render_target(both, pose, CAM, sensor=Sensor.real_camera()), CAM, thruster=TH)
    thin = thin_segments(with_boom.sil)
    d = with_boom.sil.Q_px[thin] - with_boom.sil.P_px[thin]
    assert np.hypot(d[:, 0], d[:, 1]).sum() > 100  # the boom's edges, px
    # a camera away from the apex lifts the outline with depth profiles that cross both edges
    # of a corner: there every fallback segment counts as a thin part's
    from ibs_force.render.sensor import DepthSensor
    from ibs_force.study import offset_camera

    small = trimesh.creation.box((0.3, 0.3, 0.3))  # inside the cut cone: its corners carry force
    centred = Target("box", small.vertices, small.faces, True)
    cam_off = offset_camera(1024, TH.alpha0_deg, (0.5, 0.0, 0.0), pose.com_T)
    img, depth_m = render_target(centred, pose, cam_off, sensor=Sensor.real_camera(), depth=DepthSensor(noise_m=0.01))
    off = estimate(img, cam_off, thruster=TH, depth=depth_m)
    assert np.any(off.sil.fallback) and np.array_equal(thin_segments(off.sil, lifted=True), off.sil.fallback > 0)
    assert off.quality.thin_run_share == off.quality.thin_share > 0
    at_apex = estimate(render_target(centred, pose, CAM, sensor=Sensor.real_camera()), CAM, thruster=TH).quality
    assert at_apex.thin_run_share == 0 < at_apex.thin_share  # the same corners, seen from the apex


def test_non_conical_beam_is_refused():
    img = np.zeros((1024, 1024), np.uint8)
    with pytest.raises(ValueError, match="conical"):
        estimate(img, CAM, thruster=TH.with_(model="selfsimilar", Te_eV=3.0))


def test_one_render_exposed_through_several_sensors_is_each_sensors_own_image():
    """``render_exposures`` (one render, several sensors) gives each sensor's image as
    ``render_target`` does (through a distorted lens); and the box filter of the
    supersampled render is each block's mean (against numpy's, to float32's rounding)."""
    from dataclasses import replace

    from ibs_force.render.images import box_downsample, box_mean_u8, render_exposures

    c = get_case("sphere", 11)
    sensors = [Sensor.real_camera(seed=3), Sensor(psf_sigma_px=1.0, bits=16)]
    cam = replace(validation_camera(256), dist=np.array([-0.2, 0.05, 4e-4, -3e-4, 0.0]))
    many = render_exposures(study_target("sphere"), c.pose, cam, sensors)
    for s, img in zip(sensors, many):
        one = render_target(study_target("sphere"), c.pose, cam, sensor=s)
        assert img.dtype == one.dtype and np.array_equal(img, one)
    assert not np.array_equal(many[0].astype(np.int64) << 8, many[1].astype(np.int64))  # two sensors, two images
    a = np.random.default_rng(0).random((60, 80, 3), dtype=np.float32)
    np.testing.assert_allclose(box_downsample(a, 4), a.reshape(15, 4, 20, 4, 3).mean(axis=(1, 3)), rtol=0, atol=3e-7)
    np.testing.assert_allclose(
        box_downsample(a[..., 0], 2), a[..., 0].reshape(30, 2, 40, 2).mean(axis=(1, 3)), rtol=0, atol=3e-7
    )
    # the 8-bit colour buffer's blocks, summed in integers: interleaved, strided (R and A
    # of RGBA, flipped as the buffer is read), and at a factor whose sums exceed 16 bits
    u8 = np.random.default_rng(1).integers(0, 256, (68, 85, 4), dtype=np.uint8)
    for img, f in ((u8[:64, :80], 4), (u8[::-1, :80][:64, :, 0::3], 4), (u8[:51, :85], 17), (u8[:5, :7], 1)):
        h, w = img.shape[0] // f, img.shape[1] // f
        mean = img[: h * f, : w * f].reshape(h, f, w, f, -1).mean(axis=(1, 3)) / 255
        np.testing.assert_allclose(box_mean_u8(img, f), mean, rtol=0, atol=2e-7)


def test_a_colour_render_without_its_depth_is_pyrenders_own_colour():
    """The colour renders skip pyrender's depth read (``_read_colour_only``): the colour is
    pyrender's own bit for bit, and the renderer's own reader is back afterwards."""
    import pyrender
    import trimesh

    from ibs_force.render import images

    tm = trimesh.creation.icosphere(subdivisions=2, radius=1.0)
    tm.apply_translation([0.2, -0.1, 6.0])

    def scene():
        sc = pyrender.Scene(bg_color=[0, 0, 0, 0], ambient_light=[0, 0, 0])
        sc.add(pyrender.Mesh.from_trimesh(tm, smooth=False))
        sc.add(
            pyrender.IntrinsicsCamera(300.0, 300.0, 127.5, 95.5, znear=1.0, zfar=20.0),
            pose=images.pose_gl_from_cv(np.eye(3), np.zeros(3)),
        )
        return sc

    flags = pyrender.RenderFlags.FLAT | pyrender.RenderFlags.RGBA
    col_fast, depth_fast = images._render(256, 192, scene(), flags, colour_only=True)
    col, depth = images._render(256, 192, scene(), flags)
    assert depth_fast is None and depth.max() > 0
    assert col.shape == col_fast.shape == (192, 256, 4) and np.array_equal(col, col_fast)
    assert 0 < np.count_nonzero(col[..., 3]) < col[..., 3].size  # the sphere, and space around it
    assert "_read_main_framebuffer" not in vars(images._renderer(256, 192)._renderer)


@pytest.mark.parametrize("n_dead", [1, 4, 12])
def test_dead_pixels_in_space_change_nothing(n_dead):
    """A real sensor's dead pixels (0 in an 8-bit frame) in space, away from the target,
    space at 6 % of full scale (stray light): before, one such pixel made the whole frame
    space (``no_target``, no force) and a dozen made it all target (the cut's whole force);
    the space found below the envelope must now be a region. The force and the flags are
    the clean frame's, bit for bit: the levels ignore the dead pixels, and they lie beyond
    the area sums' reach of the outline."""
    import cv2

    sensor = Sensor(psf_sigma_px=0.6, noise=0.005, black_level=0.06, seed=5)
    img = study_image(SENSITIVE[0], sensor)
    clean = estimate(img, CAM, thruster=TH)
    near = cv2.dilate(clean.sil.mask.astype(np.uint8), np.ones((33, 33), np.uint8))
    space = np.argwhere(near == 0)
    dead = space[np.random.default_rng(n_dead).choice(len(space), n_dead, replace=False)]
    bad = img.copy()
    bad[dead[:, 0], dead[:, 1]] = 0
    est = estimate(bad, CAM, thruster=TH)
    assert np.array_equal(est.force_N, clean.force_N), (est.force_N, clean.force_N, est.quality.flags)
    assert est.quality.flags == clean.quality.flags
