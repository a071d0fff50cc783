"""The onboard pipeline: camera image -> silhouette -> f-plane -> exact method 3 -> force.

image (h, w) grey or colour -> levels and mask (OpenCV) -> sub-pixel boundary segments
-> undistortion and back-projection through the camera onto z_T = f -> exact method 3
(physics notes §4) -> force in T (N) and, given the CoM, torque -B x F about it. The
arguments are checked once, at ``estimate`` (``validators``); the error model and the
flags are ``quality``'s.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from functools import lru_cache

import numpy as np

from ibs_force.estimator import quality as qual
from ibs_force.estimator import unseen, wide_edges
from ibs_force.estimator._runtime import SerialOpenCV, keep_freed_memory
from ibs_force.estimator.camera import Camera, f_plane_to_pixels, pixels_to_f_plane
from ibs_force.estimator.contour import Silhouette, estimate_levels, levels_of_space, on_border, silhouette
from ibs_force.estimator.depth_outline import depth_beyond
from ibs_force.estimator.method3 import edge_sensitivity_sums, force_from_segments, torque_from_force
from ibs_force.estimator.quality import Quality
from ibs_force.estimator.thruster import Thruster
from ibs_force.estimator.validators import (
    check_camera,
    check_com,
    check_cut,
    check_depth_or_range,
    check_force,
    check_image,
    check_levels,
    check_threshold,
    check_thruster,
)

#: what an image without edges is: a uniform image brighter than FILLS_VIEW_LEVEL of full
#: scale is the target filling the view; one whose values all lie within UNIFORM_QUANTA
#: quanta is uniform; one whose noise exceeds NOISY_LEVEL of full scale, or whose values
#: spread over NOISY_SPREAD of it above space's, is noise, not a view of space
FILLS_VIEW_LEVEL = 0.06
UNIFORM_QUANTA = 3
NOISY_LEVEL = 0.05
NOISY_SPREAD = 0.2


@dataclass
class Estimate:
    """What ``estimate`` found in one image.

    Attributes
    ----------
    force_N : ndarray, shape (3,)
        Force on the target, newtons, frame T.
    torque_Nm : ndarray, shape (3,) or None
        Torque about the CoM, newton metres, frame T (None without a CoM).
    n_contours : int
        Outlines and holes of the silhouette.
    quality : Quality
        Self-diagnosis: contrast, blur, levels, the error estimate ``force_err_N``, and
        what was found wrong (``Quality.flag_details``).
    timings_ms : dict
        Milliseconds per stage: ``segmentation``, ``contour``, ``projection``,
        ``integration``, ``calibration``.
    sil : Silhouette or None
        The sub-pixel boundary (pixels) and mask, for overlays.
    cut_depth_m : float or None
        For a camera away from the apex, the depth z_T (m) where the cut cone was checked
        against the view: the target's nearest (None at the apex).
    warnings : list of str
        (Read only, from ``quality``.) What may make the force wrong, each a sentence.
    force_err_N : float
        (Read only, from ``quality``.) Estimated 1-sigma error of each force component, N.
    """

    force_N: np.ndarray
    torque_Nm: np.ndarray | None
    n_contours: int
    quality: Quality = field(default_factory=Quality)
    timings_ms: dict = field(default_factory=dict)
    sil: Silhouette | None = field(default=None, repr=False)
    cut_depth_m: float | None = None

    @property
    def warnings(self) -> list:
        """What may make the force wrong, each a sentence (``Quality.warnings``)."""
        return self.quality.warnings

    @property
    def force_err_N(self) -> float:
        """Estimated 1-sigma error of each force component, N."""
        return self.quality.force_err_N

    def to_dict(self) -> dict:
        """Plain JSON-ready values (lists and floats)."""
        return {
            "force_N": self.force_N.tolist(),
            "torque_Nm": None if self.torque_Nm is None else self.torque_Nm.tolist(),
            "force_err_N": float(self.quality.force_err_N),
            "contours": self.n_contours,
            "warnings": self.warnings,
            "quality": self.quality.to_dict(),
        }


def data_full_scale(gray: np.ndarray) -> float:
    """Full scale of an image's data, from its type and its largest value: 255 for 8
    bits; for 16-bit containers the smallest of 10, 12, 14 and 16 bits that holds the data;
    for floats 1, 255 or 65535 (or the largest value beyond)."""
    if gray.dtype == np.uint8:
        return 255.0
    top = float(gray.max())
    if np.issubdtype(gray.dtype, np.integer):
        for bits in (10, 12, 14, 16):
            if top <= (1 << bits) - 1:
                return float((1 << bits) - 1)
        return float(np.iinfo(gray.dtype).max)
    for full in (1.0, 255.0, 65535.0):
        if top <= full * (1 + 1e-6):
            return full
    return top


def cut_circle_px(cam: Camera, th: Thruster, r: float = 1.0, n: int = 720, z_T: float | None = None) -> np.ndarray:
    """The circle of normalised radius r (r = 1: the beam's cut cone) in pixels, (n, 2),
    where the cone meets the plane z_T (metres; default the f-plane: any plane for a
    camera at the apex, the target's depth for one elsewhere)."""
    z = th.f if z_T is None else float(z_T)
    t = 2 * np.pi * np.arange(n) / n
    xy = r * z * th.tan_a0 * np.c_[np.cos(t), np.sin(t)]
    return f_plane_to_pixels(cam, xy, z)


@lru_cache(maxsize=64)
def _cut_cone_in_view(cam: Camera, th: Thruster, z_T: float) -> bool:
    """True if the beam's cut cone, at z_T metres, lies wholly inside the camera's image
    (cached per camera object, thruster and depth)."""
    uv = cut_circle_px(cam, th, z_T=z_T)
    w, h = cam.image_size
    return bool(np.all((uv[:, 0] >= -0.5) & (uv[:, 0] <= w - 0.5) & (uv[:, 1] >= -0.5) & (uv[:, 1] <= h - 0.5)))


#: px: the outline is placed to sub-pixel accuracy within this distance of the cut cone.
#: Beyond it, the midpoint of a crossing's two pixels moves no segment across the cone
#: (it lies within HALF_MAX + 1 px of the sub-pixel crossing), and the force does not
#: depend on the position of the outline outside the cone: exact method 3's pieces
#: there telescope to their ends on the cone's circle (physics notes §4).
FINE_MARGIN_PX = 24


@lru_cache(maxsize=64)
def _fine_blocks(cam: Camera, th: Thruster):
    """The blocks of ``contour.silhouette``'s ``fine`` that lie within FINE_MARGIN_PX of
    the cut cone in the view of a camera at the apex ((rows, columns) uint8, cached per
    camera object and thruster); None (everywhere) for a lens whose distortion does not
    invert cleanly."""
    import cv2

    from ibs_force.estimator._contour_kernels import FINE_SHIFT
    from ibs_force.estimator.contour import fine_blocks_shape

    uv = cut_circle_px(cam, th)
    if _distortion_warning(cam) or not np.all(np.isfinite(uv)):
        return None
    w, h = cam.image_size
    b = 1 << FINE_SHIFT
    fine = np.zeros(fine_blocks_shape(w, h), np.uint8)
    sub = 16  # fillPoly's fixed point: 4 fractional bits
    pts = np.rint((uv + 0.5) / b * sub - 0.5 * sub).astype(np.int32)  # block (i, j) spans pixels b i - 0.5 ...
    cv2.fillPoly(fine, [pts], 1, lineType=cv2.LINE_8, shift=4)
    reach = int(np.ceil(FINE_MARGIN_PX / b)) + 1  # a block's centre may lie outside the circle by a block
    return cv2.dilate(fine, np.ones((2 * reach + 1, 2 * reach + 1), np.uint8))


@lru_cache(maxsize=64)
def _distortion_warning(cam: Camera):
    """camera.distortion_warning, cached per camera object."""
    from ibs_force.estimator.camera import distortion_warning

    return distortion_warning(cam)


def _border_inside_cut(sil: Silhouette, xy_P: np.ndarray, th: Thruster) -> bool:
    """True if the silhouette's closure along the image border enters the beam's cut cone
    (xy_P (n, 2): the segments' starts on the f-plane)."""
    m = sil.mask
    if not (m[0].any() or m[-1].any() or m[:, 0].any() or m[:, -1].any()):
        return False  # the target does not touch the border
    xy = xy_P[on_border(sil.P_px, m.shape)] / (th.f * th.tan_a0)
    return bool(np.any(np.einsum("ij,ij->i", xy, xy) <= 1.0))


def estimate(
    image,
    camera,
    *,
    thruster: Thruster | None = None,
    com=None,
    cut: bool = True,
    threshold: float | None = None,
    depth=None,
    range_m: float | None = None,
    levels=None,
) -> Estimate:
    """Force (and torque) of the ion beam on the target an image shows.

    The conical beam's force follows from the target's central projection (Fokov &
    Khoroshylov, 2016): the image's sub-pixel silhouette is taken through the camera onto
    the plane z_T = f and integrated in closed form (exact method 3, physics notes §4).

    Parameters
    ----------
    image : ndarray, shape (h, w), (h, w, 1), (h, w, 3) or (h, w, 4), or str or Path
        Grey, BGR or BGRA pixel values (uint8, uint16 or float32; other integers in
        0-65535 are read as uint16, every other number as float32), image units, or the
        path of an image file. Its size must be the camera's ``image_size``; every pixel
        must hold a number (no NaN).
    camera : Camera or str or Path
        The camera (``load_camera``) or the path of a camera file (physics notes §6): at
        the beam's apex, or anywhere with ``depth`` or ``range_m``.
    thruster : Thruster, optional
        Beam parameters; default the study's LEOSWEEP thruster. Conical model only.
    com : array_like, shape (3,), optional
        The target's centre of mass, metres, frame T: with it, the torque about it.
    cut : bool
        Count only the ions inside the cone of half-angle alpha0 (the study's cut).
    threshold : float, optional
        Grey level separating target from space, image units, between 0 and the data's
        full scale (``data_full_scale``); default automatic.
    depth : ndarray, shape (h, w), or str or Path, optional
        For a camera away from the apex: the depth image registered to ``image``, z-depth
        along the optical axis in metres (NaN or 0: no return), or the path of one (.npy
        metres, 16-bit PNG millimetres).
    range_m : float, optional
        For a camera away from the apex without depth: the target's distance along the
        optical axis, metres (the outline taken on that plane, its error stated). It must
        place the target beyond the thruster's exit (z_T >= ``Thruster.zN``).
    levels : contour.Levels, optional
        Space's levels (its plane, noise and the mask's threshold, image units, the plane
        about ``levels.centre`` in this image's pixels) to use instead of measuring them
        on the image: an earlier frame's (``Estimate.sil.levels``) in a stream, where
        space does not change from frame to frame. Not with ``threshold``. (Where what they
        make the target surrounds the frame, space is measured again at the border's level,
        as without them: ``bright_space``.)

    Returns
    -------
    Estimate
        ``force_N`` (3,) newtons and ``torque_Nm`` (3,) N m (None without ``com``), both
        in frame T; ``force_err_N``, its 1-sigma error per component, N; ``warnings``;
        ``quality`` (the error model, ``flags`` and ``flag_details``); ``to_dict()`` for
        JSON.

    Raises
    ------
    TypeError
        An argument of the wrong kind: ``camera`` neither a Camera nor a path, ``thruster``
        not a Thruster, ``image``, ``depth`` or ``com`` not numbers, ``threshold`` or
        ``range_m`` not a number, ``cut`` not a bool, ``levels`` not a ``Levels``
        (``validators``).
    ValueError
        An argument whose value cannot be right: a camera or image file that cannot be
        read, an image of another shape or size than the camera's or with NaN pixels,
        ``com`` not 3 finite values, ``threshold`` outside (0, full scale) or given with
        ``levels``, ``levels`` whose figures cannot be space's, ``range_m``
        not positive or short of the thruster's exit, ``depth`` or ``range_m`` beyond
        a shepherd's working distance (``validators.WORKING_DEPTH_MAX_M``: another unit
        than metres), ``depth`` not registered to the image (its size, or its returns'
        edges against the image's outline: ``depth_agreement``), both or (away from the
        apex) neither of ``depth`` and ``range_m``, a
        non-conical beam; and a force beyond what the beam carries
        (``Thruster.largest_force``: the camera, depth or range do not fit the image).

    Examples
    --------
    >>> import ibs_force
    >>> cam = ibs_force.load_camera("example.json")           # doctest: +SKIP
    >>> est = ibs_force.estimate("example.png", cam, com=(0, 1, 7))  # doctest: +SKIP
    >>> est.force_N                                           # doctest: +SKIP
    array([1.3e-04, 1.35e-04, 2.75e-02])
    """
    keep_freed_memory()
    with SerialOpenCV():
        cam = check_camera(camera)
        th = check_thruster(thruster)
        t0 = time.perf_counter()
        gray = check_image(image, cam)
        full = data_full_scale(gray)
        com_T = check_com(com)
        cut = check_cut(cut)
        threshold = check_threshold(threshold, full)
        levels = check_levels(levels, threshold, full)
        depth_m, range_m = check_depth_or_range(depth, range_m, cam, th)
        est = _estimate_force(gray, full, cam, th, com_T, threshold, cut, depth_m, range_m, t0, levels)
    source = "apex" if depth_m is None and range_m is None else ("depth" if range_m is None else "range")
    check_force(est.force_N, th, cut, source)
    return est


def _estimate_force(gray, full, cam: Camera, th: Thruster, com_T, threshold, cut: bool, depth_m, range_m, t0, levels):
    """``estimate``'s work on checked arguments (``gray`` (h, w) of full scale ``full``;
    t0: when it started, perf_counter; ``levels``: space's, or None to measure them): the
    stages, and their times."""
    at_apex = depth_m is None and range_m is None
    if levels is None:
        levels = estimate_levels(gray, threshold)
    t1 = time.perf_counter()
    fine = _fine_blocks(cam, th) if cut and at_apex else None
    sil = silhouette(gray, levels, fine=fine)
    inverted = threshold is None and qual.looks_inverted(sil.mask)
    if inverted:  # what was taken as space is darker parts of the target: space is the border's level
        levels = levels_of_space(gray, sil.mask)
        sil = silhouette(gray, levels, fine=fine, faint="anywhere")
    if depth_m is not None:  # the depth as a second eye: returns where the image loses the target
        extra = depth_beyond(depth_m, sil.mask)
        if extra is not None:
            sil = silhouette(gray, levels, fine=fine, faint="anywhere" if inverted else True, extra_px=extra)
    t2 = time.perf_counter()
    q = Quality(
        psf_sigma_px=sil.psf_sigma_px,
        background=levels.background / full,
        gradient=(abs(levels.slope_u) * gray.shape[1] + abs(levels.slope_v) * gray.shape[0]) / full,
        noise=levels.noise / full,
        full_scale=full,
    )
    if inverted:
        qual.bright_space(q, levels.background / full)
    edges = _has_edges(gray, levels, sil, full)
    if edges:
        pr = _outline_force(cam, th, sil, cut, depth_m, range_m)
        _diagnose_edges(gray, sil, pr, q, th, cut)
    else:
        pr = _no_edges(gray, levels, full, q, cam, th, cut, depth_m, range_m)
    if pr.outline is not None:
        qual.diagnose_lift(pr.outline, pr.F, q, cam, th, cut)
    t5 = time.perf_counter()
    if cam.intrinsics_cov is not None and edges:
        qual.diagnose_calibration(cam, pr.xy_P, pr.xy_Q, pr.outline, pr.F, q, th, cut)
    t6 = time.perf_counter()
    z_T = th.f if pr.outline is None else float(np.min(pr.outline.lifted.p_T[:, 2]))  # the cone's narrowest
    qual.view(q, _distortion_warning(cam), not cut or _cut_cone_in_view(cam, th, z_T))
    timings = {
        "segmentation": 1e3 * (t1 - t0),
        "contour": 1e3 * (t2 - t1),
        "projection": 1e3 * (pr.t_proj - t2),
        "integration": 1e3 * (pr.t_int - pr.t_proj),
        "calibration": 1e3 * (t6 - t5),
    }
    T = None if com_T is None else torque_from_force(com_T, pr.F)
    return Estimate(pr.F, T, sil.n_contours, q, timings, sil, None if pr.outline is None else z_T)


@dataclass
class _Projected:
    """The silhouette on the f-plane and its force: ``F`` (3,) N, frame T; the edge
    sensitivity sums (``method3.edge_sensitivity_sums``; None without edges); whether the
    border's closure enters the cut cone; the segments ``xy_P``, ``xy_Q`` (n, 2) f-plane
    metres (None where not needed); the ``offset.Outline`` (None at the apex); when the
    projection and the integration ended (perf_counter)."""

    F: np.ndarray
    sums: tuple | None
    border: bool
    xy_P: np.ndarray | None
    xy_Q: np.ndarray | None
    outline: object
    t_proj: float
    t_int: float


def _has_edges(gray, levels, sil: Silhouette, full: float) -> bool:
    """True if the silhouette has segments, and they are not specks a quantum above a
    uniform bright image (the target fills the view: no edges)."""
    if not len(sil.P_px):
        return False
    bright = levels.background / full >= FILLS_VIEW_LEVEL
    return not (bright and float(gray.max()) - float(gray.min()) <= UNIFORM_QUANTA * levels.quantum)


def _outline_force(cam: Camera, th: Thruster, sil: Silhouette, cut: bool, depth_m, range_m) -> _Projected:
    """The silhouette's segments onto the f-plane and exact method 3 on them: at the apex
    in one compiled pass from the vertices (``_apex_outline``), else lifted with the depth
    or the range (``_segments_to_f_plane``)."""
    if depth_m is None and range_m is None:
        F, sums, border, V_f, t_proj = _apex_outline(cam, th, sil, cut)
        xy_P, xy_Q = V_f[sil.ends[:, 0]], V_f[sil.ends[:, 1]]  # the segments, for their errors
        return _Projected(F, sums, border, xy_P, xy_Q, None, t_proj, time.perf_counter())
    xy_P, xy_Q, outline = _segments_to_f_plane(cam, sil.P_px, sil.Q_px, th, depth_m, range_m, sil.mask)
    t_proj = time.perf_counter()
    F = force_from_segments(th, xy_P, xy_Q, cut=cut, fast=True)
    t_int = time.perf_counter()
    d_px = sil.Q_px - sil.P_px
    sums = edge_sensitivity_sums(
        th,
        xy_P / (th.f * th.tan_a0),
        xy_Q / (th.f * th.tan_a0),
        np.hypot(d_px[:, 0], d_px[:, 1]),
        sil.fallback > 0,
        cut,
    )
    return _Projected(F, sums, _border_inside_cut(sil, xy_P, th), xy_P, xy_Q, outline, t_proj, t_int)


def _diagnose_edges(gray, sil: Silhouette, pr: _Projected, q: Quality, th: Thruster, cut: bool) -> None:
    """The quality of a silhouette with edges: an image without space (every pixel is
    target: the levels are not space's), or the image's diagnosis; the border."""
    if sil.mask[0].all() and int(sil.mask.min()) == 1:
        qual.no_space(q, float(np.median(gray[::8, ::8])) / q.full_scale, pr.F)
    else:
        qual.diagnose_image(gray, sil, pr.sums, pr.F, q, th, cut, pr.xy_P, pr.xy_Q, pr.outline is not None)
        wide_edges.diagnose(gray, sil, pr.xy_P, pr.xy_Q, pr.F, q, th, cut)
        if sil.faint is not None:
            unseen.faint_parts(sil, pr.xy_P, pr.xy_Q, pr.F, q, th, cut)
        if sil.depth_segments is not None:
            unseen.depth_outline(sil, pr.xy_P, pr.xy_Q, pr.F, q, th, cut)
        unseen.dark_side(gray, sil, pr.xy_P, pr.xy_Q, pr.F, q, th, cut, pr.outline)
        unseen.clipped_edges(gray, sil, pr.xy_P, pr.xy_Q, pr.F, q, th, cut)
    if pr.border:
        qual.border_inside_cut(q)


_NO_DISTORTION = np.zeros(0)


def _apex_outline(cam: Camera, th: Thruster, sil: Silhouette, cut: bool):
    """A camera at the apex: the silhouette's vertices onto the f-plane, exact method 3 on
    its segments and their edge sensitivities, in one compiled pass (``_camera_kernels.apex_outline``;
    the same steps as ``_segments_to_f_plane``, ``force_from_segments(fast=True)`` and
    ``method3.edge_sensitivity_sums``). Returns the force (3,) N, the sensitivity sums
    (sum g, sum g^2, sum |g| of the fallback's, each (3,), N per px), whether the
    border's closure enters the cut cone, the vertices on the f-plane (k, 2) metres, and
    the time the projection ended (perf_counter)."""
    from ibs_force.estimator._camera_kernels import apex_outline
    from ibs_force.estimator.camera import UNDISTORT_ITERATIONS, UNDISTORT_TOL
    from ibs_force.estimator.method3 import FAST_RATIO, force_from_moments, segment_moments

    K = cam.K
    h, w = sil.mask.shape
    V_n, mom, near, sg, sg2, sfb, border, behind = apex_outline(
        sil.vertices_px,
        sil.ends,
        sil.fallback,
        float(K[0, 0]),
        float(K[1, 1]),
        float(K[0, 2]),
        float(K[1, 2]),
        cam.dist if cam.distorted else _NO_DISTORTION,
        np.ascontiguousarray(cam.R_T_from_cam, float),
        float(th.f),
        float(th.tan_a0),
        float(th.C),
        bool(cut),
        FAST_RATIO,
        UNDISTORT_ITERATIONS,
        UNDISTORT_TOL,
        w,
        h,
    )
    if behind:
        pixels_to_f_plane(cam, sil.vertices_px, th.f)  # raises the clear error
    t_proj = time.perf_counter()
    if len(near):
        mom = mom + segment_moments(V_n[sil.ends[near, 0]], V_n[sil.ends[near, 1]], th.C / 2.0, cut)
    return force_from_moments(th, mom), (th.K * sg, th.K**2 * sg2, th.K * sfb), border, V_n * (th.f * th.tan_a0), t_proj


def _segments_to_f_plane(
    cam: Camera, P_px: np.ndarray, Q_px: np.ndarray, th: Thruster, depth_m, range_m, mask: np.ndarray | None = None
):
    """Segments P_px -> Q_px (n, 2) pixels onto the f-plane as the apex sees them: through
    the camera at the apex, or lifted with the depth image or the range (``offset``; mask:
    the silhouette's, for the depth's agreement with it). Returns (xy_P, xy_Q) (n, 2)
    metres and the ``offset.Outline`` (None at the apex)."""
    if depth_m is None and range_m is None:
        xy = pixels_to_f_plane(cam, np.concatenate([P_px, Q_px]), th.f)
        return xy[: len(P_px)], xy[len(P_px) :], None
    from ibs_force.estimator.offset import outline_to_f_plane

    outline = outline_to_f_plane(cam, P_px, Q_px, th.f, depth_m, range_m, mask)
    return outline.xy_P, outline.xy_Q, outline


def _no_edges(
    gray, levels, full, q: Quality, cam: Camera, th: Thruster, cut: bool, depth_m=None, range_m=None
) -> _Projected:
    """The force of an image without edges: zero (space only, or noise), or the whole beam
    in view when the image is uniformly bright (the target fills the view), flagged."""
    spread = (levels.top - levels.background) / full
    F, outline = np.zeros(3), None
    if levels.noise / full > NOISY_LEVEL or spread > NOISY_SPREAD:
        qual.noise_only(q)
    elif levels.background / full >= FILLS_VIEW_LEVEL:
        w, h = cam.image_size
        t = np.linspace(0.0, 1.0, 65)[:-1]
        frame_px = np.concatenate(
            [
                np.c_[t * (w - 1), 0 * t],
                np.c_[0 * t + w - 1, t * (h - 1)],
                np.c_[(1 - t) * (w - 1), 0 * t + h - 1],
                np.c_[0 * t, (1 - t) * (h - 1)],
            ]
        )
        xy_P, xy_Q, outline = _segments_to_f_plane(cam, frame_px, np.roll(frame_px, -1, axis=0), th, depth_m, range_m)
        F = force_from_segments(th, xy_P, xy_Q, cut=cut)
        qual.no_space(q, levels.background / full, F)
    else:
        qual.no_target(q)
    t = time.perf_counter()
    return _Projected(F, None, False, None, None, outline, t, t)
