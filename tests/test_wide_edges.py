"""Edges wider than a step (``estimator.wide_edges``): a narrow face along the outline,
at another level than the face beyond it, through a real camera's sensor.

The target is drawn analytically (a rotated rectangle, each pixel's coverage exact) with
a narrow face 2 px wide along one long side at WIDE_FACE_LEVEL of the main face's
radiance; the truth is exact method 3 on the rectangle's outline, taken onto the
f-plane through the camera (no image involved). The area sums take the target's level
from beyond the window and place that side's edge inside the narrow face: the estimate
must say so in its stated error, and must not where the edges are plain steps.
"""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from ibs_force.estimator import wide_edges
from ibs_force.estimator.camera import pixels_to_f_plane
from ibs_force.estimator.estimate import estimate
from ibs_force.estimator.method3 import force_exact
from ibs_force.estimator.thruster import Thruster
from ibs_force.render.sensor import Sensor, expose
from ibs_force.study import validation_camera
from ibs_force.tolerances import ERR_HONEST_FACTOR

TH = Thruster()
SIZE = 512
CAM = validation_camera(SIZE, TH.alpha0_deg)
#: the narrow face: its width (px) and its radiance over the main face's
WIDE_FACE_PX = 2.0
WIDE_FACE_LEVEL = 0.45
MAIN_LEVEL = 0.8


def _rectangle(w_px, h_px, angle_deg, centre=(262.3, 241.7)):
    """The corners (4, 2) of a w x h px rectangle turned by angle, pixels."""
    a = np.radians(angle_deg)
    R = np.array([[np.cos(a), -np.sin(a)], [np.sin(a), np.cos(a)]])
    half = 0.5 * np.array([[-w_px, -h_px], [w_px, -h_px], [w_px, h_px], [-w_px, h_px]])
    return half @ R.T + np.asarray(centre)


def _fill(poly_px):
    """Coverage (SIZE, SIZE) float32 of a convex polygon in pixels (pixel (u, v) spans
    u +- 0.5, v +- 0.5): exact, each pixel near the outline cut by it (shapely)."""
    from shapely.geometry import Polygon, box

    poly = Polygon(poly_px)
    inside = cv2.fillConvexPoly(np.zeros((SIZE, SIZE), np.uint8), np.rint(poly_px * 256).astype(np.int32), 1, shift=8)
    near = cv2.dilate(inside, np.ones((5, 5), np.uint8)) & (1 - cv2.erode(inside, np.ones((5, 5), np.uint8)))
    cover = inside.astype(np.float32)
    for vv, uu in zip(*np.nonzero(near)):
        cover[vv, uu] = poly.intersection(box(uu - 0.5, vv - 0.5, uu + 0.5, vv + 0.5)).area
    return cover


def _scene(narrow: bool, seed: int = 0):
    """(image, true force (3,) N): the rectangle, with the narrow face along its first side."""
    corners = _rectangle(170.0, 110.0, 17.0)
    cover = _fill(corners)
    radiance = MAIN_LEVEL * cover
    if narrow:
        p0, p1 = corners[0], corners[1]
        inward = corners[3] - corners[0]
        inward = inward / np.linalg.norm(inward) * WIDE_FACE_PX
        strip = _fill(np.array([p0, p1, p1 + inward, p0 + inward]))
        radiance = radiance - (MAIN_LEVEL - WIDE_FACE_LEVEL * MAIN_LEVEL) * strip
    img = expose(radiance, cover, Sensor.real_camera(seed=seed))
    F_true = force_exact(TH, [pixels_to_f_plane(CAM, corners, TH.f)])
    return img, F_true


#: a limb's facets along the same side, from the outline inwards: (width px, radiance
#: over the main face's), each darker towards the outline, the main face beyond them at
#: FACETS_MAIN: the target's level beyond the window is no line that goes on across it
LIMB_FACETS = ((3.0, 0.25 / 0.65), (4.0, 0.46 / 0.65), (3.0, 0.6 / 0.65))
FACETS_MAIN = 0.65


def _faceted_scene(seed: int):
    """(image, true force (3,) N): the rectangle with ``LIMB_FACETS`` along its first side."""
    corners = _rectangle(170.0, 110.0, 17.0)
    cover = _fill(corners)
    radiance = FACETS_MAIN * cover
    p0, p1 = corners[0], corners[1]
    inward = (corners[3] - corners[0]) / np.linalg.norm(corners[3] - corners[0])
    at = 0.0
    for width, level in LIMB_FACETS:
        a, b = at * inward, (at + width) * inward
        radiance = radiance - FACETS_MAIN * (1.0 - level) * _fill(np.array([p0 + a, p1 + a, p1 + b, p0 + b]))
        at += width
    img = expose(radiance, cover, Sensor.real_camera(seed=seed))
    return img, force_exact(TH, [pixels_to_f_plane(CAM, corners, TH.f)])


#: a dark face along the outline wider than WIDE_FACE_PX: (width px, radiance over the
#: main face's) (the worked tracking example's bus under a sun: 5 px at about a third)
DARK_FACE = (5.0, 0.25)


def _dark_face_scene(seed: int, width_px: float = DARK_FACE[0], level: float = DARK_FACE[1]):
    """(image, true force (3,) N): the rectangle with a face of ``level`` along its first
    side, ``width_px`` wide (none for width 0)."""
    corners = _rectangle(170.0, 110.0, 17.0)
    cover = _fill(corners)
    radiance = MAIN_LEVEL * cover
    if width_px > 0:
        p0, p1 = corners[0], corners[1]
        inward = (corners[3] - corners[0]) / np.linalg.norm(corners[3] - corners[0]) * width_px
        radiance = radiance - MAIN_LEVEL * (1.0 - level) * _fill(np.array([p0, p1, p1 + inward, p0 + inward]))
    img = expose(radiance, cover, Sensor.real_camera(seed=seed))
    return img, force_exact(TH, [pixels_to_f_plane(CAM, corners, TH.f)])


def _ratio(est, F_true) -> float:
    return float(np.max(np.abs(est.force_N - F_true))) / est.force_err_N


@pytest.mark.parametrize("seed", [0, 1])
def test_a_narrow_face_along_the_outline_is_in_the_stated_error(seed, monkeypatch):
    img, F_true = _scene(narrow=True, seed=seed)
    est = estimate(img, CAM, thruster=TH)
    assert est.quality.wide_share > 0
    assert _ratio(est, F_true) <= ERR_HONEST_FACTOR
    with monkeypatch.context() as m:  # without it, the same answer is confidently wrong
        m.setattr(wide_edges, "diagnose", lambda *a, **k: None)
        blind = estimate(img, CAM, thruster=TH)
    assert np.array_equal(blind.force_N, est.force_N)
    assert _ratio(blind, F_true) > ERR_HONEST_FACTOR  # the error without it does not hold the bloom


@pytest.mark.parametrize("seed", [0, 1])
def test_a_limb_s_facets_darkening_to_the_outline_are_in_the_stated_error(seed, monkeypatch):
    """Facets darkening towards the outline (a cylinder's limb under a sun): the line fitted
    to the target's level beyond the window, carried across it, falls towards space's and
    hides the transition's width; the level held within its own pixels' range shows it.
    Without the wide edges' error the answer is confidently wrong; with it, honest."""
    img, F_true = _faceted_scene(seed)
    est = estimate(img, CAM, thruster=TH)
    assert est.quality.wide_share > 0 and not est.quality.flags
    assert _ratio(est, F_true) <= ERR_HONEST_FACTOR
    with monkeypatch.context() as m:
        m.setattr(wide_edges, "diagnose", lambda *a, **k: None)
        blind = estimate(img, CAM, thruster=TH)
    assert _ratio(blind, F_true) > ERR_HONEST_FACTOR


@pytest.mark.parametrize("seed", [0, 1])
def test_plain_steps_add_nothing(seed):
    """The plain rectangle: no edge wider than a step; its corners' fallback edges carry
    more than THIN_SHARE_WARN of the force but make no thin part (no flag, and their error
    is the fallback's shift, not half the force they carry)."""
    from ibs_force.estimator.quality import THIN_SHARE_WARN

    img, F_true = _scene(narrow=False, seed=seed)
    est = estimate(img, CAM, thruster=TH)
    q = est.quality
    assert q.wide_share == 0.0
    assert q.thin_share > THIN_SHARE_WARN and q.thin_run_share == 0.0 and not q.flags
    assert est.force_err_N < 0.5 * q.thin_share * np.linalg.norm(F_true)
    assert _ratio(est, F_true) <= ERR_HONEST_FACTOR


def test_a_glint_on_the_outline_is_flagged_and_in_the_error(monkeypatch):
    """A saturated disc of 8 px (``tracking.sequence.add_glint``) on the plain rectangle's edge: its
    bloom bulges the outline. The edges next to the saturated pixels are flagged
    ``saturated`` with their shift in the stated error, which then holds the truth (the
    rectangle's); without that part the stated error does not hold it."""
    from ibs_force.estimator import unseen
    from ibs_force.tracking.sequence import add_glint

    img, F_true = _scene(narrow=False)
    glint = add_glint(img, radius_px=8.0)
    est = estimate(glint, CAM, thruster=TH)
    assert "saturated" in est.quality.flags and _ratio(est, F_true) <= ERR_HONEST_FACTOR
    with monkeypatch.context() as m:
        m.setattr(unseen, "clipped_edges", lambda *a, **k: None)
        blind = estimate(glint, CAM, thruster=TH)
    assert _ratio(blind, F_true) > ERR_HONEST_FACTOR  # the error without it does not hold the bloom
    assert "saturated" not in estimate(img, CAM, thruster=TH).quality.flags


@pytest.mark.parametrize("case", [7, 10])
def test_a_sunlit_limb_s_shading_is_in_the_stated_error(case, monkeypatch):
    """The study's sphere under a sun (Lambert, flat per face) through a real camera, against
    method 1 on the mesh: the shading rises from the limb as the root of the distance, the
    area sums' line through the plateau misses the fall at the edge and puts the limb's
    edges a few hundredths of a pixel inside. Without the limb's part of the error the
    answer is beyond 3x its stated error, unflagged; with it, within 3x."""
    pytest.importorskip("pyrender")
    from ibs_force.render.images import Lighting, render_target
    from ibs_force.render.targets import method1, study_target
    from ibs_force.study import get_case

    cam = validation_camera(1024, TH.alpha0_deg)
    target, pose = study_target("sphere"), get_case("sphere", case).pose
    img = render_target(target, pose, cam, lighting=Lighting("sun"), sensor=Sensor(psf_sigma_px=0.6, noise=0.005))
    F_true = method1(TH, target, pose).force_N
    est = estimate(img, cam, thruster=TH)
    assert not est.quality.flags and _ratio(est, F_true) <= ERR_HONEST_FACTOR
    with monkeypatch.context() as m:
        m.setattr(wide_edges, "LIMB_GOES_ON", np.inf)
        blind = estimate(img, cam, thruster=TH)
    assert not blind.quality.flags and _ratio(blind, F_true) > ERR_HONEST_FACTOR


@pytest.mark.parametrize("seed", [0, 1])
def test_a_dark_face_along_the_outline_is_no_blur(seed, monkeypatch):
    """The edges' blur is measured on the outline's own step, not on the step from a dark
    face along it to the brighter face beyond (``contour.EDGE_PEAK_SHARE``): the window
    is the plain rectangle's, and the force's error shrinks against the blur measured on
    the larger step (the area sums' window then as wide as HALF_MAX, its plateau on the
    bright face); the stated error holds the truth."""
    from ibs_force.estimator import contour

    plain = estimate(_dark_face_scene(seed, 0.0)[0], CAM, thruster=TH)
    img, F_true = _dark_face_scene(seed)
    est = estimate(img, CAM, thruster=TH)
    assert est.sil.half == plain.sil.half
    assert abs(est.sil.psf_sigma_px - plain.sil.psf_sigma_px) <= 0.1
    assert _ratio(est, F_true) <= ERR_HONEST_FACTOR
    monkeypatch.setattr(contour, "EDGE_PEAK_SHARE", np.inf)  # the largest step's blur
    wide = estimate(img, CAM, thruster=TH)
    assert wide.sil.half == contour.HALF_MAX
    err, err_wide = (float(np.max(np.abs(e.force_N - F_true))) for e in (est, wide))
    assert err < 0.6 * err_wide, (err, err_wide)
