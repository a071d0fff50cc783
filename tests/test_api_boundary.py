"""Hostile input at the Python API's boundary: ``estimate`` refuses what it cannot use with a
TypeError (the wrong kind of argument) or a ValueError (a value that cannot be right), each
naming the argument, before any work; and it refuses a force beyond what the beam carries."""

from __future__ import annotations

import math
import re

import numpy as np
import pytest

from ibs_force.estimator import validators
from ibs_force.estimator.camera import camera_from_fov
from ibs_force.estimator.estimate import estimate
from ibs_force.estimator.thruster import Thruster
from ibs_force.study import offset_camera

TH = Thruster()
SIZE = 64
#: a camera at the apex whose view holds the cut cone, and one 0.5 m beside the apex
CAM = camera_from_fov(SIZE, SIZE, 18.0)
OFF = offset_camera(SIZE, TH.alpha0_deg, (0.5, 0.0, 0.0), (0.0, 0.0, 7.0))


def disc(dtype=np.uint8, level=200.0, radius=12.0) -> np.ndarray:
    """(SIZE, SIZE): a bright disc on dark space, in ``dtype``."""
    yy, xx = np.mgrid[:SIZE, :SIZE]
    return ((np.hypot(xx - 30.0, yy - 33.0) < radius) * level + 5).astype(dtype)


def test_a_good_call_passes_every_check():
    """The checks let a plain call through (else the tests below could pass for any call)."""
    est = estimate(disc(), CAM, thruster=TH, com=(0.0, 0.0, 7.0), threshold=100, cut=True)
    assert est.force_N[2] > 0 and est.torque_Nm is not None
    assert estimate(disc(), OFF, range_m=7.0).force_N[2] > 0


@pytest.mark.parametrize("camera, kind", [(None, "NoneType"), ({"image_size": [64, 64]}, "dict"), (3, "int")])
def test_a_camera_that_is_no_camera_is_a_type_error(camera, kind):
    with pytest.raises(TypeError, match=f"camera must be a Camera or a camera file's path, got {kind}$"):
        estimate(disc(), camera)


def test_a_thruster_given_by_name_is_a_type_error():
    with pytest.raises(TypeError, match="thruster must be a Thruster .*got str$"):
        estimate(disc(), CAM, thruster="LEOSWEEP")


@pytest.mark.parametrize(
    "shape",
    [(SIZE, SIZE, 2), (SIZE * SIZE,), (SIZE, SIZE, 3, 1), (SIZE, SIZE, 5), (1, SIZE), (0, 0)],
    ids=["two-channels", "flat", "4-d", "five-channels", "one-row", "empty"],
)
def test_an_image_of_another_shape_is_a_value_error_naming_it(shape):
    with pytest.raises(ValueError, match=r"image must be \(h, w\) grey .*got shape " + re.escape(str(shape))):
        estimate(np.zeros(shape, np.uint8), CAM)


@pytest.mark.parametrize(
    "image, kind",
    [
        (None, "NoneType"),
        ({"pixels": 1}, "dict"),
        ([[1, 2], [3]], "list"),
        (np.zeros((SIZE, SIZE), complex), "ndarray"),
    ],
    ids=["none", "dict", "ragged", "complex"],
)
def test_an_image_that_is_no_array_of_numbers_is_a_type_error(image, kind):
    with pytest.raises(TypeError, match=f"image must be an array of pixel values.*got {kind}$"):
        estimate(image, CAM)


def test_an_image_with_nan_pixels_states_their_share():
    """A float image with a quarter of its pixels NaN (and one infinite): refused, the share
    named (without the check, the NaN pixels made it "no target")."""
    img = disc(np.float32, 0.8) / 1.0
    img[:, : SIZE // 4] = np.nan
    with pytest.raises(ValueError, match=r"image: 25 % NaN of its pixels hold no value"):
        estimate(img, CAM)
    img[0, -1] = np.inf
    with pytest.raises(ValueError, match=r"25 % NaN and 0\.0244 % infinite"):
        estimate(img, CAM)


def test_an_image_of_another_size_than_the_cameras_is_a_value_error():
    with pytest.raises(ValueError, match="image is 32 x 64 pixels but the camera file says 64 x 64"):
        estimate(np.zeros((SIZE, 32), np.uint8), CAM)


@pytest.mark.parametrize("threshold", ["100", True, [100]], ids=["string", "bool", "list"])
def test_a_threshold_that_is_no_number_is_a_type_error(threshold):
    with pytest.raises(TypeError, match="threshold must be a grey level"):
        estimate(disc(), CAM, threshold=threshold)


@pytest.mark.parametrize("threshold", [math.nan, math.inf, 0.0, -3.0, 255.0, 1e9])
def test_a_threshold_outside_the_data_is_a_value_error(threshold):
    with pytest.raises(ValueError, match=r"threshold must lie between 0 and the image's full scale \(255\)"):
        estimate(disc(), CAM, threshold=threshold)


@pytest.mark.parametrize(
    "com, says",
    [
        ((0.0, math.nan, 7.0), "com must be finite"),
        ((0.0, 0.0, math.inf), "com must be finite"),
        ((0.0, 7.0), r"com must be 3 numbers .*got shape \(2,\)"),
        ([[0.0, 0.0, 7.0]], r"got shape \(1, 3\)"),
    ],
    ids=["nan", "inf", "two", "nested"],
)
def test_a_com_that_is_not_three_finite_values_is_a_value_error(com, says):
    with pytest.raises(ValueError, match=says):
        estimate(disc(), CAM, com=com)


def test_a_com_that_is_no_numbers_is_a_type_error():
    with pytest.raises(TypeError, match="com must be 3 numbers.*got str"):
        estimate(disc(), CAM, com="0,0,7")


def test_cut_must_be_a_bool():
    with pytest.raises(TypeError, match="cut must be True or False"):
        estimate(disc(), CAM, cut="no")


@pytest.mark.parametrize("range_m", [0.0, -1.0, math.nan, math.inf])
def test_a_range_that_is_not_a_positive_finite_number_is_a_value_error(range_m):
    with pytest.raises(ValueError, match="range_m must be a positive finite number of metres"):
        estimate(disc(), OFF, range_m=range_m)


def test_a_range_that_is_no_number_is_a_type_error():
    with pytest.raises(TypeError, match="range_m must be a distance in metres"):
        estimate(disc(), OFF, range_m="7")


@pytest.mark.parametrize("range_m", [1e-30, 0.2, 0.9 * TH.zN])
def test_a_range_that_puts_the_target_inside_the_thruster_is_refused(range_m):
    """Short of the thruster's exit, z_T = zN = R0 / tan alpha0 on the camera's axis (the
    camera looks almost along z_T, so the target's z_T is about the range)."""
    with pytest.raises(ValueError, match="the target would be inside the thruster"):
        estimate(disc(), OFF, range_m=range_m)


def test_depth_and_range_together_or_neither_away_from_the_apex_are_refused():
    depth = np.where(disc() > 100, 7.0, np.nan)
    with pytest.raises(ValueError, match="depth and range_m are two sources"):
        estimate(disc(), OFF, depth=depth, range_m=7.0)
    with pytest.raises(ValueError, match="needs the target's depth: give depth .* or range_m"):
        estimate(disc(), OFF)
    with pytest.raises(TypeError, match="depth image must be an array"):
        estimate(disc(), OFF, depth={"z": 7.0})


def test_a_force_beyond_what_the_beam_carries_is_refused():
    """With the range check out of the way, a range of 1e-30 m takes the outline onto a
    plane just ahead of the apex: the force comes out some 1e10 times the beam's thrust.
    The last check of every estimate refuses it, saying why."""
    lenient = pytest.MonkeyPatch()
    lenient.setattr(validators, "check_range", lambda r, cam, th: float(r))
    try:
        with pytest.raises(ValueError, match="the estimate exceeds what the beam carries: .*range_m"):
            estimate(disc(), OFF, range_m=1e-30)
    finally:
        lenient.undo()


def test_the_force_bound_is_the_beams_momentum_flux():
    """``check_force`` lets a force up to the beam's largest (its ions' momentum flux,
    above the thrust by their lateral momentum) through, and refuses more, or NaN."""
    for cut in (True, False):
        bound = TH.largest_force(cut)
        assert TH.total_thrust(cut) < bound < 1.01 * TH.total_thrust(cut)
        validators.check_force(np.array([0.0, 0.0, TH.total_thrust(cut)]), TH, cut, "apex")
        validators.check_force(np.array([0.0, 0.0, bound]), TH, cut, "apex")
        for F in ([0.0, 0.0, 1.05 * bound], [bound, 0.0, 0.3 * bound], [math.nan, 0.0, 0.0]):
            with pytest.raises(ValueError, match="the estimate exceeds what the beam carries"):
                validators.check_force(np.array(F), TH, cut, "depth")


def test_a_view_filled_by_the_target_is_within_the_bound():
    """The largest force an image can honestly show, the target filling the view of a camera
    that sees beyond the cut cone: within the bound, near the cut's thrust."""
    wide = camera_from_fov(SIZE, SIZE, 40.0)
    est = estimate(np.full((SIZE, SIZE), 200, np.uint8), wide)
    assert est.quality.flags == ["no_space_visible"]
    assert est.force_N[2] == pytest.approx(TH.total_thrust(cut=True), rel=1e-3)
