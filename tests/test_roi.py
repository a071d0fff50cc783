"""A stream's tracked region of interest (``estimate_stream(roi=True)``, ``estimator.roi``):
the frames after a full one estimated on a crop around the target, through the camera of
the crop, and their answers held to the full frames'.

The scenes: a study target rendered once through a window of a big frame's camera (the
camera of that window: the frame's with its principal point moved, distortion and pose
kept), placed at a shift per frame into the frame (a target moving across the view), then
exposed over the whole frame. The target covers about 5 % of the view.

What a crop changes: nothing but space's statistics (the last full frame's levels, given
to ``estimate`` as ``levels``, not the frame's own). Each cropped frame is held to the full
frame estimated with those levels within FORCE_SAME_REL (the crop read exactly as the
frame), and to the full frame as it is within LEVELS_FORCE_ERR_SHARE of its stated error.
"""

from __future__ import annotations

import os

os.environ.setdefault("PYOPENGL_PLATFORM", "egl")

import numpy as np
import pytest

from ibs_force.estimator.camera import Camera
from ibs_force.estimator.estimate import estimate
from ibs_force.estimator.stream import ROI_FULL_EVERY, FrameError, estimate_stream
from ibs_force.estimator.thruster import Thruster
from ibs_force.render.images import expose_layers, render_target, target_layers
from ibs_force.render.sensor import DepthSensor, Sensor
from ibs_force.render.targets import study_target
from ibs_force.study import get_case, offset_camera

TH = Thruster()
SIZE = 1024
#: px: the frames' focal length, for cylinder case 9 to cover about 5 % of a 1024 px view
FX = 608.0
#: the crop's answers against the full frame's estimated with the crop's levels: the same
#: sums, their vertices in other pixel coordinates (rounding)
FORCE_SAME_REL = 1e-9
#: against the full frame as it is: the last full frame's levels are another sample of the
#: same space than the frame's (on noisy frames; on clean ones the same, or a few pixels of
#: the target's edge among the samples of a frame where it moved),
#: which moves every edge alike by a small share of a pixel: the force by a small share of
#: its stated 1-sigma error, the error by the share its noise estimate moves (a few % from
#: the MAD of about a thousand samples of space)
LEVELS_FORCE_ERR_SHARE = 0.25
LEVELS_ERR_REL = 0.1
#: with a depth image: the rim's radius is the median over each vertex's nearest vertices
#: (``offset._smooth_along``), whose ties at the last place (vertices equidistant on the
#: pixel grid) the coordinates' rounding decides; a crop's smaller pixel coordinates round
#: otherwise (so does a frame shifted by some hundred pixels with its principal point, no
#: crop involved): a few vertices' radii change, the force by up to a few 1e-7 of |F|, the
#: error by a few 1e-4 of itself
DEPTH_TIES_REL = 1e-5
DEPTH_TIES_ERR_REL = 1e-3
#: the bench's distorted lens, milder: invertible across this wider view
LENS = np.array([-0.05, 0.01, 2e-4, -1e-4, 0.0])
PAD_PX = 24  # the window's pixels beyond the target's vertices: the blur's reach


def frame_camera(dist=None, R=None, t=None) -> Camera:
    c = (SIZE - 1) / 2
    K = np.array([[FX, 0.0, c], [0.0, FX, c], [0.0, 0.0, 1.0]])
    return Camera((SIZE, SIZE), K, np.zeros(5) if dist is None else dist, np.eye(3) if R is None else R,
                  np.zeros(3) if t is None else t)  # fmt: skip


def window_of(target, pose, cam: Camera):
    """The window (x0, y0) of the frame that holds the target, and its camera (the bench's)."""
    from ibs_force.cli.bench import view_window

    win, win_cam = view_window(target, pose, cam, PAD_PX)
    return (win.x0, win.y0), win_cam


@pytest.fixture(scope="module")
def apex_scene():
    """Cylinder case 9 through the frame's camera at the apex, and through a distorted one:
    {name: (cam, (x0, y0), layers (h, w, 2) of the window)}."""
    case = get_case("cylinder", 9)
    out = {}
    for name, dist in (("pinhole", None), ("lens", LENS)):
        cam = frame_camera(dist)
        origin, win = window_of(study_target("cylinder"), case.pose, cam)
        out[name] = (cam, origin, target_layers(study_target("cylinder"), case.pose, win))
    return out


def place(layers: np.ndarray, x0: int, y0: int, size: int = SIZE) -> np.ndarray:
    """A frame's layers (size, size, 2): the window's at (x0, y0), cut by the frame's border."""
    full = np.zeros((size, size, 2), np.float32)
    h, w = layers.shape[:2]
    u0, v0, u1, v1 = max(x0, 0), max(y0, 0), min(x0 + w, size), min(y0 + h, size)
    full[v0:v1, u0:u1] = layers[v0 - y0 : v1 - y0, u0 - x0 : u1 - x0]
    return full


def frames_of(scene, shifts, sensor=lambda k: Sensor(), bright=None) -> list:
    """The frames with the window's layers placed at ``shifts`` (k, 2) px from where they
    belong, each exposed whole through ``sensor(k)``; ``bright``: {frame: radiance factor}."""
    cam, (x0, y0), layers = scene
    out = []
    for k, (dx, dy) in enumerate(shifts):
        full = place(layers, x0 + dx, y0 + dy)
        if bright and k in bright:
            full[..., 0] *= bright[k]
        out.append(expose_layers(full, sensor(k)))
    return out


def cropped(est) -> bool:
    """True for a frame estimated on a crop (its mask is the crop's)."""
    return est.sil.mask.shape != (SIZE, SIZE)


def assert_same(roi, full, rel=FORCE_SAME_REL, err_rel=None):
    """The crop's answers are the full frame's: force (within rel of |F|, or of the error
    model's floor for a target the beam hardly reaches), error (within err_rel, default
    rel), flags and warnings."""
    from ibs_force.estimator.quality import force_scale

    assert np.max(np.abs(roi.force_N - full.force_N)) <= rel * force_scale(full.force_N, TH, True)
    assert roi.force_err_N == pytest.approx(full.force_err_N, rel=rel if err_rel is None else err_rel, abs=0)
    assert roi.quality.flags == full.quality.flags
    assert roi.warnings == full.warnings
    assert roi.n_contours == full.n_contours


def checked(feed, cam, rel=FORCE_SAME_REL, err_rel=None, range_m=None):
    """The stream with and without the region of interest, each frame held as the module
    docstring says (a full frame of the ROI stream: the full stream's, bit for bit; a
    cropped one: the full frame with its levels within rel, err_rel). Returns (full, roi,
    the largest |dF| over the stated error)."""
    full, roi = (
        list(estimate_stream(feed, cam, thruster=TH, range_m=range_m)),
        list(estimate_stream(feed, cam, thruster=TH, range_m=range_m, roi=True)),
    )
    worst = 0.0
    for frame, r, f in zip(feed, roi, full):
        if not cropped(r):
            assert_same(r, f, rel=0.0)
            continue
        image, depth = frame if isinstance(frame, tuple) else (frame, None)
        ref = estimate(
            image, cam, thruster=TH, depth=depth, range_m=None if depth is not None else range_m, levels=r.sil.levels
        )
        assert_same(r, ref, rel, err_rel)
        d = float(np.max(np.abs(r.force_N - f.force_N)))
        assert d <= LEVELS_FORCE_ERR_SHARE * f.force_err_N
        assert r.force_err_N == pytest.approx(f.force_err_N, rel=LEVELS_ERR_REL)
        assert r.quality.flags == f.quality.flags
        worst = max(worst, d / f.force_err_N)
    return full, roi, worst


# --- the same answers --------------------------------------------------------------------------
def test_a_moving_target_is_followed_and_its_forces_are_the_full_frames(apex_scene):
    shifts = [(-6 * k, -5 * k) for k in range(40)]  # 310 px across: more than a crop's size
    frames = frames_of(apex_scene["pinhole"], shifts)
    full, roi, _ = checked(frames, apex_scene["pinhole"][0])
    crops = [cropped(e) for e in roi]
    assert crops[0] is False and crops[ROI_FULL_EVERY] is False  # the first, and the periodic check
    assert sum(crops) == len(frames) - 2  # followed: the target's box moves by more than a crop holds
    assert max(max(e.sil.mask.shape) for e in roi if cropped(e)) < SIZE / 2  # around the target
    for r, f in zip(roi, full):  # the outline in the frame's pixels
        np.testing.assert_allclose(r.sil.vertices_px.mean(axis=0), f.sil.vertices_px.mean(axis=0), atol=1e-6)
    assert np.all(np.ptp([e.sil.vertices_px.mean(axis=0) for e in roi], axis=0) > 190)
    assert np.ptp([e.force_N[2] for e in full]) > 0.5 * np.max([e.force_N[2] for e in full])  # it leaves the beam


def test_noisy_frames_differ_by_space_statistics_only(apex_scene):
    """On noisy frames the last full frame's levels are another sample of space than each
    frame's own: the full frame estimated with them gives the crop's answer; the plain full
    frame's differs from it by a small share of the stated error. Space, its noise
    included, is the last full frame's."""
    shifts = [(-3 * k, 2 * k) for k in range(8)]
    frames = frames_of(apex_scene["pinhole"], shifts, sensor=lambda k: Sensor.real_camera(seed=k))
    full, roi, worst = checked(frames, apex_scene["pinhole"][0])
    assert [cropped(e) for e in roi] == [False] + [True] * 7
    assert worst > 0  # the difference is there (and bounded: ``checked``)
    for r, f in zip(roi[1:], full[1:]):
        assert (r.quality.background, r.quality.gradient) == (full[0].quality.background, full[0].quality.gradient)
        assert r.quality.noise == full[0].quality.noise != f.quality.noise  # the last full frame's, not its own


def test_a_distorted_lens_is_cropped_exactly(apex_scene):
    cam = apex_scene["lens"][0]
    assert cam.distorted
    frames = frames_of(apex_scene["lens"], [(4 * k, -3 * k) for k in range(10)])
    full, roi, _ = checked(frames, cam)
    assert sum(cropped(e) for e in roi) == len(frames) - 1
    assert not any("distortion" in f.quality.flags for f in full)


def test_an_image_and_depth_stream_is_cropped_alike():
    """A camera 0.5 m beside the apex with its depth image (noisy): each pair cropped alike,
    held to the full frames within the rim radii's ties (DEPTH_TIES_REL); and its images
    alone with one range."""
    case = get_case("cylinder", 9)
    placed = offset_camera(SIZE, TH.alpha0_deg, (0.5, 0, 0), case.pose.com_T)
    cam = frame_camera(R=placed.R_T_from_cam, t=placed.t_T_cam)
    (x0, y0), win = window_of(study_target("cylinder"), case.pose, cam)
    img_w, depth_w = render_target(
        study_target("cylinder"), case.pose, win, sensor=Sensor(), depth=DepthSensor(noise_m=0.005, step_m=0.001)
    )
    h, w = img_w.shape
    feed = []
    for k in range(6):
        dx, dy = 5 * k, 3 * k
        img = np.full((SIZE, SIZE), img_w[0, 0], np.uint8)  # no noise: space is one level, as beyond the window
        depth = np.full((SIZE, SIZE), np.nan, np.float32)
        img[y0 + dy : y0 + dy + h, x0 + dx : x0 + dx + w] = img_w
        depth[y0 + dy : y0 + dy + h, x0 + dx : x0 + dx + w] = depth_w
        feed.append((img, depth))
    full, roi, _ = checked(feed, cam, DEPTH_TIES_REL, DEPTH_TIES_ERR_REL)
    assert sum(cropped(e) for e in roi) == len(feed) - 1
    depth_sides = [max(e.sil.mask.shape) for e in roi[1:]]
    for r, f in zip(roi, full):
        assert r.cut_depth_m == pytest.approx(f.cut_depth_m, rel=FORCE_SAME_REL)
        assert f.quality.depth_err_N > 0 and "range_only" not in f.quality.flags
    # the images alone, with one range: no depth read, the crop's reach is the image's
    full, roi, _ = checked([img for img, _ in feed], cam, range_m=6.0)
    assert sum(cropped(e) for e in roi) == len(feed) - 1
    assert all("range_only" in f.quality.flags for f in full)
    assert max(max(e.sil.mask.shape) for e in roi[1:]) < min(depth_sides)  # a smaller margin


# --- when a frame is estimated whole -----------------------------------------------------------
def test_a_target_leaving_the_crop_gets_a_full_frame(apex_scene):
    shifts = [(0, 0), (2, 0), (4, 0), (150, 40), (152, 40), (154, 40)]  # a jump beyond the crop at frame 3
    frames = frames_of(apex_scene["pinhole"], shifts)
    full, roi, _ = checked(frames, apex_scene["pinhole"][0])
    assert [cropped(e) for e in roi] == [False, True, True, False, True, True]


def test_a_full_frame_every_n_frames(apex_scene):
    cam = apex_scene["pinhole"][0]
    frames = frames_of(apex_scene["pinhole"], [(k, 0) for k in range(13)])
    roi = list(estimate_stream(frames, cam, thruster=TH, roi=True, roi_full_every=4))
    assert [not cropped(e) for e in roi] == [k % 4 == 0 for k in range(13)]
    every = list(estimate_stream(frames, cam, thruster=TH, roi=True, roi_full_every=1))
    assert not any(cropped(e) for e in every)


def test_a_new_flag_gets_a_full_frame(apex_scene):
    """Frames 2 and 3's target saturates: frame 2's crop flags what the last full frame did
    not, frame 4's no longer does: each estimated whole (frame 3 cropped, as frame 2)."""
    frames = frames_of(apex_scene["pinhole"], [(k, 0) for k in range(5)], bright={2: 1.6, 3: 1.6})
    full, roi, _ = checked(frames, apex_scene["pinhole"][0])
    assert "saturated" in full[2].quality.flags and "saturated" not in full[1].quality.flags
    assert [cropped(e) for e in roi] == [False, True, False, True, False]


def test_a_target_large_in_the_view_or_on_its_border_stays_whole(apex_scene):
    cam, (x0, y0), layers = apex_scene["pinhole"]
    # the same window in a 512 px frame (its principal point where the window's sits): 20 % of the view
    X0, Y0 = 88, 100
    K = cam.K.copy()
    K[0, 2], K[1, 2] = K[0, 2] - x0 + X0, K[1, 2] - y0 + Y0
    small = Camera((SIZE // 2, SIZE // 2), K)
    large = [expose_layers(place(layers, X0, Y0, SIZE // 2), Sensor(psf_sigma_px=0.6))] * 3
    on_border = frames_of(apex_scene["pinhole"], [(-x0 - 60, 0)] * 3)  # cut by the frame's left border
    for frames, c in ((large, small), (on_border, cam)):
        full = list(estimate_stream(frames, c, thruster=TH))
        roi = list(estimate_stream(frames, c, thruster=TH, roi=True))
        assert "no_target" not in full[0].quality.flags
        for r, f in zip(roi, full):
            assert r.sil.mask.shape == (c.height, c.width)  # whole
            np.testing.assert_array_equal(r.force_N, f.force_N)


def test_a_bad_frame_is_an_error_record_and_the_next_is_whole(apex_scene):
    cam = apex_scene["pinhole"][0]
    frames = frames_of(apex_scene["pinhole"], [(k, 0) for k in range(5)])
    frames[2] = frames[2][:-1]  # one row short
    roi = list(estimate_stream(frames, cam, thruster=TH, roi=True))
    assert isinstance(roi[2], FrameError) and roi[2].index == 2 and "pixels" in roi[2].error
    assert [cropped(e) for k, e in enumerate(roi) if k != 2] == [False, True, False, True]


def test_the_roi_arguments_are_checked():
    cam = frame_camera()
    with pytest.raises(TypeError, match="roi must be True or False"):
        next(estimate_stream([], cam, roi="yes"), None)
    with pytest.raises(TypeError, match="roi_full_every"):
        next(estimate_stream([], cam, roi=True, roi_full_every=2.5), None)
    with pytest.raises(ValueError, match="at least 1"):
        next(estimate_stream([], cam, roi=True, roi_full_every=0), None)


# --- the crop's pieces -------------------------------------------------------------------------
def test_crops_are_aligned_within_the_frame_and_their_cameras_kept():
    from ibs_force.estimator import roi

    cam = frame_camera(LENS)
    V = np.array([[300.3, 420.7], [560.2, 700.9], [420.0, 500.0]])
    c = roi.crop_around(roi.outline_box(V), roi.EDGE_REACH_PX, cam)
    assert c.x0 % roi.ALIGN_PX == 0 and c.y0 % roi.ALIGN_PX == 0
    assert c.x0 <= 300 - roi.EDGE_REACH_PX and c.x1 >= 561 + roi.EDGE_REACH_PX and c.x1 <= SIZE
    assert roi.within(c, roi.outline_box(V), roi.EDGE_REACH_PX)
    cc = roi.crop_camera(cam, c)
    assert cc is roi.crop_camera(cam, c) and cc.image_size == (c.width, c.height)
    np.testing.assert_array_equal(cc.dist, cam.dist)
    # the same rays: pixel (u, v) of the crop is (u + x0, v + y0) of the frame
    from ibs_force.estimator.camera import pixels_to_normalised

    uv = np.array([[10.25, 20.5], [c.width - 3.0, c.height - 7.75]])
    np.testing.assert_allclose(pixels_to_normalised(cc, uv), pixels_to_normalised(cam, uv + c.offset_px), atol=1e-13)
    assert roi.next_crop(c, V - 3.0, roi.EDGE_REACH_PX, cam) is c  # kept while the outline stays within
    moved = roi.next_crop(c, V + 40.0, roi.EDGE_REACH_PX, cam)
    assert moved != c and roi.within(moved, roi.outline_box(V + 40.0), roi.EDGE_REACH_PX)
    assert roi.crop_around((0, 400, 300, 700), roi.EDGE_REACH_PX, cam) is None  # on the frame's border
    assert roi.crop_around((50, 50, 900, 900), roi.EDGE_REACH_PX, cam) is None  # most of the frame
    far = roi.crop_around((900, 900, 960, 960), roi.EDGE_REACH_PX, cam)  # grown towards the principal point
    assert far is not None and roi.crop_camera(cam, far) is not None
    mask = np.zeros((200, 300), np.uint8)
    mask[30:170, 30:270] = 1
    assert roi.clear_of_border(mask, 30) and not roi.clear_of_border(mask, 31)


# --- space's levels given ----------------------------------------------------------------------
def test_levels_given_are_used_and_checked(apex_scene):
    """``estimate(levels=...)``: the levels the estimate measures itself, given back, give
    the same answer bit for bit; another frame's levels give that frame's segmentation; what
    cannot be space's levels is refused, naming the argument."""
    from dataclasses import replace

    frames = frames_of(apex_scene["pinhole"], [(0, 0), (5, 3)], sensor=lambda k: Sensor.real_camera(seed=k))
    cam = apex_scene["pinhole"][0]
    own = estimate(frames[0], cam, thruster=TH)
    again = estimate(frames[0], cam, thruster=TH, levels=own.sil.levels)
    assert np.array_equal(again.force_N, own.force_N) and again.force_err_N == own.force_err_N
    other = estimate(frames[1], cam, thruster=TH, levels=own.sil.levels)
    assert other.sil.levels == own.sil.levels
    assert not np.array_equal(other.force_N, estimate(frames[1], cam, thruster=TH).force_N)
    with pytest.raises(TypeError, match="levels must be a contour.Levels"):
        estimate(frames[0], cam, levels={"background": 3.0})
    with pytest.raises(ValueError, match="levels or threshold, not both"):
        estimate(frames[0], cam, levels=own.sil.levels, threshold=20.0)
    with pytest.raises(ValueError, match="finite figures"):
        estimate(frames[0], cam, levels=replace(own.sil.levels, noise=float("nan")))
    with pytest.raises(ValueError, match="must lie above space"):
        estimate(frames[0], cam, levels=replace(own.sil.levels, threshold=own.sil.levels.background - 1))
    with pytest.raises(ValueError, match="under the image's full scale"):
        estimate(frames[0], cam, levels=replace(own.sil.levels, threshold=255.0))
    lv = own.sil.levels  # whole numbers serve as well (taken as floats, as the kernels read them)
    whole = replace(lv, background=round(lv.background), threshold=round(lv.threshold), centre=(511, 511))
    as_float = replace(
        whole, background=float(whole.background), threshold=float(whole.threshold), centre=(511.0, 511.0)
    )
    a, b = (estimate(frames[0], cam, thruster=TH, levels=x) for x in (whole, as_float))
    assert np.array_equal(a.force_N, b.force_N) and isinstance(a.sil.levels.threshold, float)


def test_estimate_roi_on_the_command_line(apex_scene, tmp_path, cli):
    """``ibs-force estimate FOLDER --roi``: one record per frame, those after the first
    estimated on a crop with the first frame's levels, each force the Python stream's with
    ``roi=True`` (the same pixels: PNG files keep uint8 frames as they are); without --roi
    the plain frames'; --roi on one image is refused with exit status 2."""
    import json

    import cv2

    from ibs_force.estimator.camera import camera_bytes

    cam = apex_scene["pinhole"][0]
    frames = frames_of(
        apex_scene["pinhole"], [(2 * k, -k) for k in range(4)], sensor=lambda k: Sensor.real_camera(seed=k)
    )
    (tmp_path / "frames").mkdir()
    for k, img in enumerate(frames):
        cv2.imwrite(str(tmp_path / "frames" / f"f{k}.png"), img)
    (tmp_path / "cam.json").write_bytes(camera_bytes(cam))
    code, out, err = cli("estimate", tmp_path / "frames", "--camera", tmp_path / "cam.json", "--roi")
    assert code == 0, err
    recs = [json.loads(line) for line in out.splitlines()]
    want = list(estimate_stream(frames, cam, thruster=TH, roi=True))
    assert [cropped(e) for e in want] == [False, True, True, True]
    for rec, e in zip(recs, want, strict=True):
        np.testing.assert_allclose(rec["force_N"], e.force_N, rtol=0, atol=1e-12 * np.linalg.norm(e.force_N))
    code, out, _ = cli("estimate", tmp_path / "frames", "--camera", tmp_path / "cam.json")
    plain = [estimate(img, cam, thruster=TH) for img in frames]
    for rec, e in zip((json.loads(line) for line in out.splitlines()), plain, strict=True):
        np.testing.assert_allclose(rec["force_N"], e.force_N, rtol=0, atol=1e-12 * np.linalg.norm(e.force_N))
    assert any(not np.array_equal(a.force_N, b.force_N) for a, b in zip(want[1:], plain[1:]))  # the levels differ
    code, out, err = cli("estimate", tmp_path / "frames" / "f0.png", "--camera", tmp_path / "cam.json", "--roi")
    assert code == 2 and out == "" and "--roi" in err and len(err.strip().splitlines()) == 1
    (tmp_path / "frames" / "f1.png").write_bytes(b"not a png")  # a broken frame: the next one whole
    code, out, err = cli("estimate", tmp_path / "frames", "--camera", tmp_path / "cam.json", "--roi")
    recs = [json.loads(line) for line in out.splitlines()]
    assert code == 3 and recs[1]["error"] and recs[2]["error"] is None
    np.testing.assert_allclose(
        recs[2]["force_N"], plain[2].force_N, rtol=0, atol=1e-12 * np.linalg.norm(plain[2].force_N)
    )
