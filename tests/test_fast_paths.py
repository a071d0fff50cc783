"""The shortcuts that make image to force fast change no answer: crossings placed to the
pixel outside the cut cone, the compiled inverse lens model, OpenCV on one thread."""

import cv2
import numpy as np
import pytest
from scenes import scenes

from ibs_force.estimator import _runtime
from ibs_force.estimator import estimate as E
from ibs_force.estimator._contour_kernels import FINE_SHIFT
from ibs_force.estimator.camera import Camera, camera_from_fov, pixels_to_normalised
from ibs_force.estimator.thruster import Thruster
from ibs_force.render.images import render_target
from ibs_force.render.sensor import Sensor
from ibs_force.study import R_T_from_M_krylov, validation_camera
from ibs_force.tolerances import DILATION_MIN

TH = Thruster()
#: a decentred, non-square, distorted camera, turned at the apex
LENS = Camera(
    (1100, 900),
    np.array([[2650.0, 0, 561.3], [0, 2610.0, 437.8], [0, 0, 1]]),
    dist=np.array([-0.21, 0.09, 4e-4, -3e-4, 0.0]),
    R_T_from_cam=R_T_from_M_krylov(0.4, -0.3, 20.0),
)
CAMERAS = {
    "validation": validation_camera(1024),
    "distorted": LENS,
    "wide": camera_from_fov(1280, 960, 22.0, aspect=1.1, principal_offset_px=(23.4, -17.8)),
}


@pytest.mark.parametrize("name", CAMERAS)
def test_the_fine_blocks_hold_every_pixel_near_the_cut_cone(name):
    """Every pixel inside the cut cone's outline in the image, or within FINE_MARGIN_PX of
    it, lies in a block whose crossings are placed to sub-pixel accuracy (the margin's
    reasoning is in estimate.FINE_MARGIN_PX); and the shortcut leaves blocks out."""
    cam = CAMERAS[name]
    fine = E._fine_blocks(cam, TH)
    assert fine is not None
    w, h = cam.image_size
    outline = E.cut_circle_px(cam, TH, n=4000).astype(np.float32).reshape(-1, 1, 2)
    vv, uu = np.mgrid[0:h:3, 0:w:3]
    dist = np.array([cv2.pointPolygonTest(outline, (float(u), float(v)), True) for u, v in zip(uu.ravel(), vv.ravel())])
    near = dist >= -E.FINE_MARGIN_PX
    in_fine = fine[vv.ravel() >> FINE_SHIFT, uu.ravel() >> FINE_SHIFT] > 0
    assert near.any() and np.all(in_fine[near])
    assert fine.mean() < 0.95  # some blocks are left out, else nothing is saved


@pytest.mark.parametrize("name", ["validation", "distorted"])
def test_crossings_placed_to_the_pixel_outside_the_cut_move_no_force(name, monkeypatch):
    """The bus with its panel reaches beyond the cut cone. Its force and stated error with
    the shortcut equal those with every crossing placed to sub-pixel accuracy, to 1e-12 of
    |F| (rounding: exact method 3's pieces outside the cone telescope to their ends on it);
    the outlines differ outside the cone, so the shortcut was taken."""
    cam = CAMERAS[name]
    scene = scenes()[0]
    img = render_target(scene.target, scene.pose, cam, sensor=Sensor.real_camera(seed=4))
    fast = E.estimate(img, cam, thruster=TH)
    monkeypatch.setattr(E, "_fine_blocks", lambda c, t: None)
    full = E.estimate(img, cam, thruster=TH)
    normF = np.linalg.norm(full.force_N)
    assert np.max(np.abs(full.quality.dilation_N)) / normF >= DILATION_MIN  # edges inside the cut matter
    assert np.max(np.abs(fast.force_N - full.force_N)) <= 1e-12 * normF
    assert abs(fast.quality.force_err_N - full.quality.force_err_N) <= 1e-12 * normF
    moved = np.hypot(*(fast.sil.P_px - full.sil.P_px).T) > 1e-9
    assert 0.1 < moved.mean() < 0.9


@pytest.mark.parametrize(
    "dist",
    [
        [-0.2, 0.05, 4e-4, -3e-4, 0.0],
        [0.1, -0.3, 0.0, 0.0, 0.2],
        [-0.35, 0.15, 1e-3, 1e-3, -0.03],
        [2.0, 1.0, 0.0, 0.0, 0.1, 2.2, 1.2, 0.2],
        [-0.1, 0.02, 1e-4, 0.0, 0.0, 0.05, 0.01, 0.001],
    ],
    ids=["radial-tangential", "pincushion", "strong", "rational", "rational-mild"],
)
def test_the_inverse_lens_model_agrees_with_opencv(dist):
    """Newton on OpenCV's lens model against cv2.undistortPoints (40 steps to 1e-12) over
    the whole frame: within 1e-9 px, and the points project back onto their pixels within
    1e-9 px."""
    cam = Camera((1024, 1024), np.array([[1400.0, 0, 530.0], [0, 1390.0, 500.0], [0, 0, 1]]), dist=np.array(dist))
    uv = np.random.default_rng(7).random((3000, 2)) * 1024
    ours = pixels_to_normalised(cam, uv)
    ref = cv2.undistortPoints(
        uv.reshape(-1, 1, 2), cam.K, cam.dist, criteria=(cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 40, 1e-12)
    ).reshape(-1, 2)
    assert np.max(np.abs(ours - ref)) * cam.K[0, 0] < 1e-9
    back = cv2.projectPoints(np.c_[ours, np.ones(len(ours))], np.zeros(3), np.zeros(3), cam.K, cam.dist)[0]
    assert np.max(np.abs(back.reshape(-1, 2) - uv)) < 1e-9


def test_estimate_leaves_opencv_threads_as_it_found_them():
    """OpenCV runs on one thread during an estimate, and as the caller set it after, also
    when the estimate fails."""
    before = cv2.getNumThreads()
    try:
        cv2.setNumThreads(2)
        cam = CAMERAS["validation"]
        E.estimate(np.full((1024, 1024), 5, np.uint8), cam, thruster=TH)
        assert cv2.getNumThreads() == 2
        with pytest.raises(ValueError):
            E.estimate(np.zeros((10, 10), np.uint8), cam, thruster=TH)
        assert cv2.getNumThreads() == 2
    finally:
        cv2.setNumThreads(before)


def test_the_allocator_is_tuned_on_glibc():
    """On glibc the first estimate keeps freed buffers (``keep_freed_memory``): mallopt
    accepted both settings (the page faults it saves are counted by ``ibs-force bench``)."""
    import platform

    if platform.system() != "Linux" or platform.libc_ver()[0] != "glibc":
        pytest.skip("glibc only")
    assert _runtime.keep_freed_memory() is True


def test_the_kernels_median_and_percentiles_are_numpys():
    """The kernels' own median (quickselect, three-way partition) and percentiles (by
    counting 8-bit values, else by a sort) give numpy's values exactly, on noise, on
    quantised data with many repeats, on constant and on reversed data, odd and even."""
    from ibs_force.estimator._shared_kernels import _median, _percentiles

    rng = np.random.default_rng(3)
    qs = np.array([0.1, 1.0, 10.0, 50.0, 99.9])
    for n in [1, 2, 3, 4, 7, 10, 64, 1001, 4096]:
        for x in (
            rng.normal(size=n),
            rng.integers(0, 3, n).astype(float),
            np.full(n, 2.5),
            np.sort(rng.normal(size=n))[::-1].copy(),
        ):
            assert _median(x) == np.median(x), (n, x[:5])
        x8 = rng.integers(0, 256, n).astype(np.float32)
        for counts in (np.empty(256, np.int64), np.empty(0, np.int64)):
            np.testing.assert_array_equal(_percentiles(x8, qs, counts), np.percentile(x8.astype(np.float64), qs))
    assert np.isnan(_median(np.zeros(0)))
