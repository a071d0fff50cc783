"""The onboard pipeline: camera image -> silhouette -> f-plane -> exact method 3 -> force.

image (h, w) grey or colour -> levels and mask (OpenCV) -> sub-pixel boundary segments
-> undistortion and back-projection through the camera onto z_T = f -> exact method 3
(physics notes §4) -> force in T (N) and, given the CoM, torque -B x F about it.
"""
from __future__ import annotations

import time
from dataclasses import dataclass, field
from functools import lru_cache
from typing import Optional

import numpy as np

from ibs_force.estimator.camera import Camera, f_plane_to_pixels, pixels_to_f_plane
from ibs_force.estimator._kernels import ACROSS_BLURRED, PLATEAU_BLURRED, PLATEAU_SHARP
from ibs_force.estimator.contour import HALF_MIN, Silhouette, as_gray, estimate_levels, on_border, silhouette
from ibs_force.estimator.method3 import edge_sensitivity_sums, force_from_segments, torque_from_force
from ibs_force.estimator.thruster import Thruster


#: the error model's systematic edge shift, px: a floor, and a share of the PSF's variance
#: (residual blur bias: curvature, tails beyond the window), measured on the study's cases
EDGE_BIAS_PX = 0.003
EDGE_BIAS_PER_SIGMA2 = 0.004
#: the error's floor, share of |F| (the integration's own accuracy on pixel-size segments),
#: |F| taken at least as this share of the beam's thrust (a target the beam misses)
ERR_FLOOR_REL = 1e-6
ERR_FLOOR_THRUST = 1e-3
#: neighbouring crossings share pixels: their noise is correlated, as if fewer were summed
NOISE_CORRELATION = 1.5
#: edges placed by the fallback (thin parts, corners): their shift, px, at least
FALLBACK_SHIFT_PX = 0.3
#: the target's level and saturation are read on every TARGET_STEP-th pixel of its mask
TARGET_STEP = 8
#: thresholds of the warnings
THIN_SHARE_WARN = 1e-3  # share of |F|
CONTRAST_WARN = 10.0  # noise deviations
SATURATED_WARN = 0.01  # share of the target's pixels at full scale
FILLS_VIEW_LEVEL = 0.06  # a uniform image brighter than this share of full scale: the target fills the view
UNIFORM_QUANTA = 3  # an image whose values all lie within this many quanta is uniform
INVERTED_BORDER = 0.5  # the target covers more than this share of the border ...
INVERTED_SPACE = 0.1  # ... and space is brighter than this share of full scale, and what is
# taken as space is the more convex of the two (its largest blob's solidity): inverted?


@dataclass
class Quality:
    """How far the force can be trusted.

    Attributes
    ----------
    contrast_sigma : float
        Target against space at the edges, in noise deviations (inf without noise).
    psf_sigma_px : float
        Blur of the image's edges (Gaussian sigma, pixels), measured on them.
    background : float
        Space's level at the image centre, fraction of full scale (``full_scale``).
    gradient : float
        Change of space's level across the frame, fraction of full scale.
    noise : float
        Noise of space, fraction of full scale.
    full_scale : float
        The data's full scale (255; 1023, 4095, 16383 or 65535 for 16-bit files by their
        largest value; 1, 255 or 65535 for floats).
    saturated : float
        Share of the target's pixels at full scale.
    thin_share : float
        Share of |F| within the area-sum window of edges placed by the fallback: parts
        thinner than the edge model needs, or corners.
    dilation_N : ndarray, shape (3,)
        Force change, N, frame T, for a 0.01 px dilation of the silhouette.
    force_err_N : float
        Estimated 1-sigma error of each force component, N.
    depth_err_N : float
        Its part from a camera away from the apex: the depth's, or the range model's, N.
    force_err_calib_N : float or None
        Its part from the camera file's calibration uncertainty (``intrinsics_cov``, or
        ``K_std`` and ``dist_std``), propagated through the estimator, N; None when the
        camera file states no uncertainty (then the error does not include it).
    flags : list of str
        Short names of what was found wrong (``no_space_visible``, ``inverted``,
        ``noise_only``, ``saturated``, ``thin_parts``, ``low_contrast``, ``border``,
        ``cut_out_of_view``, ``distortion``, ``no_target``; a camera away from the apex:
        ``hidden_parts``, ``depth_gaps``, ``range_only``).
    """

    contrast_sigma: float = float("inf")
    psf_sigma_px: float = 0.0
    background: float = 0.0
    gradient: float = 0.0
    noise: float = 0.0
    full_scale: float = 255.0
    saturated: float = 0.0
    thin_share: float = 0.0
    dilation_N: np.ndarray = field(default_factory=lambda: np.zeros(3))
    force_err_N: float = 0.0
    depth_err_N: float = 0.0
    force_err_calib_N: Optional[float] = None
    flags: list = field(default_factory=list)

    def to_dict(self) -> dict:
        d = {k: getattr(self, k) for k in ("psf_sigma_px", "background", "gradient", "noise", "full_scale",
                                            "saturated", "thin_share", "force_err_N", "depth_err_N",
                                            "force_err_calib_N")}
        d["contrast_sigma"] = None if not np.isfinite(self.contrast_sigma) else float(self.contrast_sigma)
        d["dilation_0.01px_N"] = self.dilation_N.tolist()
        d["flags"] = list(self.flags)
        return {k: (float(v) if isinstance(v, (float, np.floating)) else v) for k, v in d.items()}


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
    warnings : list of str
        What may make the force wrong, each a sentence.
    quality : Quality
        Self-diagnosis: contrast, blur, levels, the error estimate ``force_err_N``.
    timings_ms : dict
        Milliseconds per stage.
    sil : Silhouette or None
        The sub-pixel boundary (pixels) and mask, for overlays.
    cut_depth_m : float or None
        For a camera away from the apex, the depth z_T (m) where the cut cone was checked
        against the view: the target's nearest (None at the apex).
    """

    force_N: np.ndarray
    torque_Nm: Optional[np.ndarray]
    n_contours: int
    warnings: list
    quality: Quality = field(default_factory=Quality)
    timings_ms: dict = field(default_factory=dict)
    sil: Optional[Silhouette] = field(default=None, repr=False)
    cut_depth_m: Optional[float] = None

    @property
    def force_err_N(self) -> float:
        """Estimated 1-sigma error of each force component, N."""
        return self.quality.force_err_N

    def to_dict(self) -> dict:
        """Plain JSON-ready values (lists and floats)."""
        return {"force_N": self.force_N.tolist(),
                "torque_Nm": None if self.torque_Nm is None else self.torque_Nm.tolist(),
                "force_err_N": float(self.quality.force_err_N),
                "contours": self.n_contours, "warnings": list(self.warnings),
                "quality": self.quality.to_dict()}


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

    from ibs_force.estimator._kernels import FINE_SHIFT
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


def check_conical(th: Thruster) -> None:
    """ValueError unless the beam is conical: method 3's identity between a surface and its
    central projection holds for it only (physics notes §4)."""
    if th.model != "conical":
        raise ValueError(f"the {th.model} beam (--set model={th.model}) cannot be estimated from an image: method "
                         "3's identity between a surface and its central projection holds for the conical beam only")


def _no_space(q: Quality, warnings: list, level_share: float, F: np.ndarray) -> None:
    """Flag an image without space: the target taken as filling the view, its force in doubt."""
    q.flags.append("no_space_visible")
    warnings.append(f"no space visible: the image is uniform at {100 * level_share:.0f} % of full scale; taken as "
                    "the target filling the whole view (if it does not, the force is wrong)")
    q.force_err_N = float(np.max(np.abs(F)))


#: glibc's allocator: blocks below this many bytes come from the heap, and up to
#: KEEP_FREED_BYTES of freed heap stay with the process (``keep_freed_memory``)
HEAP_BLOCK_BYTES = 32 << 20
KEEP_FREED_BYTES = 64 << 20


@lru_cache(maxsize=1)
def keep_freed_memory() -> bool:
    """Keep a frame's buffers for the next frame (glibc on Linux; elsewhere nothing).

    By default glibc hands every buffer over 128 KiB back to the system when it is freed
    and maps fresh pages for the next, so each frame's masks and OpenCV's work buffers
    (about 2 MB at 1024 x 1024) page-fault again: about 480 faults and 0.5-1 ms per
    frame on this project's machine. Called on the first ``estimate_force``; it raises
    glibc's mmap threshold to HEAP_BLOCK_BYTES and its trim threshold to
    KEEP_FREED_BYTES for the whole process, which then keeps up to that much freed
    memory. Returns True if the allocator was tuned."""
    import ctypes
    import sys

    if not sys.platform.startswith("linux"):
        return False
    try:
        libc = ctypes.CDLL("libc.so.6")
        mallopt = libc.mallopt
    except (OSError, AttributeError):  # not glibc
        return False
    M_TRIM_THRESHOLD, M_MMAP_THRESHOLD = -1, -3  # glibc's malloc.h
    return bool(mallopt(M_MMAP_THRESHOLD, HEAP_BLOCK_BYTES)) and bool(mallopt(M_TRIM_THRESHOLD, KEEP_FREED_BYTES))


class _SerialOpenCV:
    """OpenCV on one thread for the duration (then as it was): on a frame's small
    operations its thread pool's hand-offs cost more than they gain (0.3 ms of system
    time per 1024 px frame on 2 cores)."""

    def __enter__(self):
        import cv2

        self._n = cv2.getNumThreads()
        cv2.setNumThreads(1)

    def __exit__(self, *exc):
        import cv2

        cv2.setNumThreads(self._n)


def estimate_force(image: np.ndarray, cam: Camera, th: Thruster = Thruster(), com_T=None,
                   threshold: float | None = None, cut: bool = True, depth_m=None,
                   range_m: float | None = None) -> Estimate:
    """Force on the target that ``image`` shows, frame T, N (conical beam, method 3).

    image : (h, w) grey or (h, w, 3) BGR, uint8/uint16/float, of size cam.image_size.
    com_T : (3,) CoM in T, metres, for the torque; None for no torque.
    threshold : grey level separating target from space; None picks it (estimate_levels).
    depth_m : (h, w) z-depth registered to the image, metres (NaN or 0: no return), or
    range_m : one range along the optical axis, metres: for a camera away from the apex
    (``estimator.offset``); either is needed there.
    OpenCV runs on one thread meanwhile; the first call tunes the allocator
    (``keep_freed_memory``).
    """
    keep_freed_memory()
    with _SerialOpenCV():
        return _estimate_force(image, cam, th, com_T, threshold, cut, depth_m, range_m)


def _estimate_force(image, cam: Camera, th: Thruster, com_T, threshold, cut: bool, depth_m, range_m) -> Estimate:
    """``estimate_force``'s work."""
    t0 = time.perf_counter()
    check_conical(th)
    gray = as_gray(image)
    if (gray.shape[1], gray.shape[0]) != tuple(cam.image_size):
        raise ValueError(f"image is {gray.shape[1]} x {gray.shape[0]} pixels but the camera file says "
                         f"{cam.image_size[0]} x {cam.image_size[1]}")
    if depth_m is not None:
        from ibs_force.estimator.offset import check_depth_image

        depth_m = check_depth_image(depth_m, cam)
    elif range_m is not None:
        check_range(range_m)
    elif not cam.at_apex:
        pixels_to_f_plane(cam, np.zeros((1, 2)), th.f)  # raises the clear error
    levels = estimate_levels(gray, threshold)
    t1 = time.perf_counter()
    sil = silhouette(gray, levels, fine=_fine_blocks(cam, th) if cut and depth_m is None and range_m is None else None)
    t2 = time.perf_counter()
    full = data_full_scale(gray)
    q = Quality(psf_sigma_px=sil.psf_sigma_px, background=levels.background / full,
                gradient=(abs(levels.slope_u) * gray.shape[1] + abs(levels.slope_v) * gray.shape[0]) / full,
                noise=levels.noise / full, full_scale=full)
    warnings = []
    n = len(sil.P_px)
    if n and levels.background / full >= FILLS_VIEW_LEVEL and float(gray.max()) - float(gray.min()) <= \
            UNIFORM_QUANTA * levels.quantum:
        n = 0  # specks a quantum above a uniform bright image: no edges (the target fills the view)
    outline = None
    if n == 0:
        F, outline = _no_edges(gray, levels, full, q, warnings, cam, th, cut, depth_m, range_m)
        t3 = t4 = time.perf_counter()
    elif depth_m is None and range_m is None:  # at the apex: one compiled pass from the vertices
        F, sums, border, V_f, t3 = _apex_outline(cam, th, sil, cut)
        xy_P, xy_Q = (V_f[sil.ends[:, 0]], V_f[sil.ends[:, 1]]) if cam.intrinsics_cov is not None else (None, None)
        t4 = time.perf_counter()
    else:
        xy_P, xy_Q, outline = _segments_to_f_plane(cam, sil.P_px, sil.Q_px, th, depth_m, range_m)
        t3 = time.perf_counter()
        F = force_from_segments(th, xy_P, xy_Q, cut=cut, fast=True)
        t4 = time.perf_counter()
        d_px = sil.Q_px - sil.P_px
        sums = edge_sensitivity_sums(th, xy_P / (th.f * th.tan_a0), xy_Q / (th.f * th.tan_a0),
                                     np.hypot(d_px[:, 0], d_px[:, 1]), sil.fallback > 0, cut)
        border = _border_inside_cut(sil, xy_P, th)
    if n:
        if sil.mask[0].all() and int(sil.mask.min()) == 1:  # every pixel is target: the levels are not space's
            _no_space(q, warnings, float(np.median(gray[::8, ::8])) / full, F)
        else:
            _diagnose(gray, sil, sums, F, q, warnings, th, cut)
        if border:
            q.flags.append("border")
            warnings.append("the silhouette touches the image border inside the beam's cut cone: "
                            "the force is a lower bound")
    if outline is not None:
        _diagnose_lift(outline, F, q, warnings, cam, th, cut)
    t5 = time.perf_counter()
    if cam.intrinsics_cov is not None and n:
        _diagnose_calibration(cam, sil, xy_P, xy_Q, outline, F, q, warnings, th, cut)
    t6 = time.perf_counter()
    dist_warn = _distortion_warning(cam)
    if dist_warn:
        q.flags.append("distortion")
        warnings.append(dist_warn)
    z_T = th.f if outline is None else float(np.min(outline.lifted.p_T[:, 2]))  # the cone's narrowest
    if cut and not _cut_cone_in_view(cam, th, z_T):
        q.flags.append("cut_out_of_view")
        warnings.append("the beam's cut cone leaves the camera's field of view: the force is a lower bound")
    T = None if com_T is None else torque_from_force(com_T, F)
    timings = {"segmentation": 1e3 * (t1 - t0), "contour": 1e3 * (t2 - t1), "projection": 1e3 * (t3 - t2),
               "integration": 1e3 * (t4 - t3), "calibration": 1e3 * (t6 - t5)}
    return Estimate(F, T, sil.n_contours, warnings, q, timings, sil, None if outline is None else z_T)


def _force_scale(F: np.ndarray, th: Thruster, cut: bool) -> float:
    """|F|, N, or ERR_FLOOR_THRUST of the thrust if that is larger: what shares of the
    force are taken of (a target the beam hardly reaches has a tiny |F|)."""
    return max(float(np.linalg.norm(F)), ERR_FLOOR_THRUST * th.total_thrust(cut))


_NO_DISTORTION = np.zeros(0)


def _apex_outline(cam: Camera, th: Thruster, sil: Silhouette, cut: bool):
    """A camera at the apex: the silhouette's vertices onto the f-plane, exact method 3 on
    its segments and their edge sensitivities, in one compiled pass (``_kernels.apex_outline``;
    the same steps as ``_segments_to_f_plane``, ``force_from_segments(fast=True)`` and
    ``method3.edge_sensitivity_sums``). Returns the force (3,) N, the sensitivity sums
    (sum g, sum g^2, sum |g| of the fallback's, each (3,), N per px), whether the
    border's closure enters the cut cone, the vertices on the f-plane (k, 2) metres, and
    the time the projection ended (perf_counter)."""
    from ibs_force.estimator._kernels import apex_outline
    from ibs_force.estimator.camera import UNDISTORT_ITERATIONS, UNDISTORT_TOL
    from ibs_force.estimator.method3 import FAST_RATIO, force_from_moments, segment_moments

    K = cam.K
    h, w = sil.mask.shape
    V_n, mom, near, sg, sg2, sfb, border, behind = apex_outline(
        sil.vertices_px, sil.ends, sil.fallback, float(K[0, 0]), float(K[1, 1]), float(K[0, 2]), float(K[1, 2]),
        cam.dist if cam.distorted else _NO_DISTORTION, np.ascontiguousarray(cam.R_T_from_cam, float), float(th.f),
        float(th.tan_a0), float(th.C), bool(cut), FAST_RATIO, UNDISTORT_ITERATIONS, UNDISTORT_TOL, w, h)
    if behind:
        pixels_to_f_plane(cam, sil.vertices_px, th.f)  # raises the clear error
    t_proj = time.perf_counter()
    if len(near):
        mom = mom + segment_moments(V_n[sil.ends[near, 0]], V_n[sil.ends[near, 1]], th.C / 2.0, cut)
    return force_from_moments(th, mom), (th.K * sg, th.K**2 * sg2, th.K * sfb), border, \
        V_n * (th.f * th.tan_a0), t_proj


def _segments_to_f_plane(cam: Camera, P_px: np.ndarray, Q_px: np.ndarray, th: Thruster, depth_m, range_m):
    """Segments P_px -> Q_px (n, 2) pixels onto the f-plane as the apex sees them: through
    the camera at the apex, or lifted with the depth image or the range (``offset``).
    Returns (xy_P, xy_Q) (n, 2) metres and the ``offset.Outline`` (None at the apex)."""
    if depth_m is None and range_m is None:
        xy = pixels_to_f_plane(cam, np.concatenate([P_px, Q_px]), th.f)
        return xy[: len(P_px)], xy[len(P_px):], None
    from ibs_force.estimator.offset import outline_to_f_plane

    outline = outline_to_f_plane(cam, P_px, Q_px, th.f, depth_m, range_m)
    return outline.xy_P, outline.xy_Q, outline


def _no_edges(gray, levels, full, q: Quality, warnings: list, cam: Camera, th: Thruster, cut: bool,
              depth_m=None, range_m=None):
    """The force of an image without edges: zero (space only), or the whole beam in view
    when the image is uniformly bright (the target fills the view), with a warning.
    Returns (F, the frame's ``offset.Outline`` or None)."""
    spread = (levels.top - levels.background) / full
    if levels.noise / full > 0.05 or spread > 0.2:
        q.flags.append("noise_only")
        warnings.append(f"no target found, and the image is noisy (noise {100 * levels.noise / full:.1f} % "
                        "of full scale): it may be noise, not a view of space; force zero")
        return np.zeros(3), None
    if levels.background / full >= FILLS_VIEW_LEVEL:
        w, h = cam.image_size
        t = np.linspace(0.0, 1.0, 65)[:-1]
        frame_px = np.concatenate([np.c_[t * (w - 1), 0 * t], np.c_[0 * t + w - 1, t * (h - 1)],
                                   np.c_[(1 - t) * (w - 1), 0 * t + h - 1], np.c_[0 * t, (1 - t) * (h - 1)]])
        xy_P, xy_Q, outline = _segments_to_f_plane(cam, frame_px, np.roll(frame_px, -1, axis=0), th, depth_m, range_m)
        F = force_from_segments(th, xy_P, xy_Q, cut=cut)
        _no_space(q, warnings, levels.background / full, F)
        return F, outline
    q.flags.append("no_target")
    warnings.append("no target found in the image: force is zero")
    return np.zeros(3), None


def check_range(range_m) -> None:
    """ValueError unless a range is a positive finite number of metres."""
    if not (isinstance(range_m, (int, float, np.floating)) and np.isfinite(range_m) and range_m > 0):
        raise ValueError(f"the range must be a positive number of metres, got {range_m!r}")


#: the outline's vertices without depth fit, share beyond which a warning says so
UNFITTED_WARN = 0.05
#: share of the force beyond which depth-dependent corrections get a warning
LIFT_SHARE_WARN = 1e-3


def _diagnose_lift(outline, F, q: Quality, warnings: list, cam: Camera, th: Thruster, cut: bool) -> None:
    """The error of a camera away from the apex: the depth's (its fit's noise, the rim
    correction's error, surface reached behind the outline) or the range model's, added
    to ``force_err_N``; warnings where they matter."""
    from ibs_force.estimator import offset

    normF = _force_scale(F, th, cut)
    scale = th.f * th.tan_a0
    P_n, Q_n = outline.xy_P / scale, outline.xy_Q / scale
    L_n = np.linalg.norm(Q_n - P_n, axis=1)
    fb = np.zeros(len(P_n), bool)

    def sums(shift_f):  # sum g shift and sum (g shift)^2 over the segments, shift (n,) f-plane metres
        shift_n = shift_f / scale
        L = np.where(shift_n > 0, L_n / np.where(shift_n > 0, shift_n, 1.0), np.inf)
        sg, sg2, _ = edge_sensitivity_sums(th, P_n, Q_n, L, fb, cut)
        return sg, sg2

    if outline.mode == "depth":
        rand_f, sys_f = offset.depth_shifts(outline, cam, th.f)
        _, rg2 = sums(rand_f)
        sg, _ = sums(sys_f)
        err = np.sqrt(NOISE_CORRELATION**2 * rg2 + sg**2)
        reach = outline.lifted.reach_f
        if np.any(reach > 0):
            xy_no = outline.xy_rim
            F_no = force_from_segments(th, xy_no[outline.iP], xy_no[outline.iQ], cut=cut)
            share = float(np.linalg.norm(F - F_no)) / normF  # (the move's own error: offset.depth_shifts)
            if share > LIFT_SHARE_WARN:
                q.flags.append("hidden_parts")
                warnings.append(f"the apex sees surface that is not on the camera's outline (a crease or a face "
                                f"behind it, taken from the depth inside the outline): {100 * share:.2f} % of the "
                                "force rests on it")
        band_v = th.f * outline.lifted.band_sig_f
        if np.any(band_v > 0):
            sb, _ = sums(0.5 * (band_v[outline.iP] + band_v[outline.iQ]))
            share = float(np.linalg.norm(sb)) / normF
            if share > LIFT_SHARE_WARN:
                if "hidden_parts" not in q.flags:
                    q.flags.append("hidden_parts")
                warnings.append(f"farther surface lies in the edge's own pixels along "
                                f"{100 * float(np.mean(band_v > 0)):.1f} % of the outline (a crease within "
                                f"{offset.DEPTH_S0_PX:g} px of the camera's edge, which the depth image cannot place): "
                                f"the force is uncertain by {100 * share:.2f} % of |F| there")
        unfitted = 1.0 - float(np.mean(outline.lifted.fitted))
        if unfitted > UNFITTED_WARN:
            q.flags.append("depth_gaps")
            warnings.append(f"{100 * unfitted:.1f} % of the outline has too few depth returns beside it: "
                            "their depth is the nearest return's")
    else:
        from ibs_force.estimator.offset import range_variants

        dev = [np.abs(force_from_segments(th, a, b, cut=cut) - F) for a, b in range_variants(cam, th.f, outline)]
        err = np.max(dev[:-1], axis=0) + dev[-1] if len(dev) > 1 else dev[-1]
        q.flags.append("range_only")
        warnings.append(f"range only: the outline is taken on the plane {outline.range_m:g} m ahead of the camera; "
                        f"with its depth unknown by +-{outline.spread_m:.2g} m (and rims that may slide) the force "
                        f"is uncertain by {100 * float(np.max(err)) / normF:.2f} % of |F|")
    q.depth_err_N = float(np.max(err))
    q.force_err_N = float(np.hypot(q.force_err_N, np.max(err)))


#: share of |F| beyond which the calibration's uncertainty gets a warning
CALIB_SHARE_WARN = 1e-3


def _diagnose_calibration(cam: Camera, sil: Silhouette, xy_P: np.ndarray, xy_Q: np.ndarray, outline,
                          F: np.ndarray, q: Quality, warnings: list, th: Thruster, cut: bool) -> None:
    """The force's 1-sigma error from the camera's calibration uncertainty, linearised
    along each principal axis of ``cam.intrinsics_cov`` (steps delta_i of one sigma;
    var F = sum_i dF_i^2), added to ``force_err_N``; a warning where it matters.

    The outline's points move with the intrinsics as fixed pixels' rays do (the
    projection's Jacobian, ``camera.normalised_sensitivity``): at the apex straight onto
    the f-plane; from elsewhere at their depth along the camera's axis (``outline``'s
    lifted points), then projected from the apex. A segment of length L whose midpoint
    moves outward by s changes the force by the pressure there times L s
    (``method3.boundary_pressure``)."""
    from ibs_force.estimator.camera import (f_plane_jacobian, f_plane_to_normalised, intrinsics_sigma_deltas,
                                            normalised_sensitivity, pixels_to_normalised)
    from ibs_force.estimator.method3 import boundary_pressure

    deltas = intrinsics_sigma_deltas(cam)
    if outline is None:
        mid_f = 0.5 * (xy_P + xy_Q)
        xy_n = f_plane_to_normalised(cam, mid_f, th.f)
        dmid_dp = f_plane_jacobian(cam, xy_n, th.f) @ normalised_sensitivity(cam, xy_n)  # (n, 2, m) metres
    else:
        R, c_T = cam.R_T_from_cam, cam.t_T_cam
        p_T = outline.lifted.p_T
        z_cam = (p_T - c_T) @ R[:, 2]  # depth along the camera's axis, held
        dxn_dp = normalised_sensitivity(cam, pixels_to_normalised(cam, outline.uv_px))
        dp_dp = z_cam[:, None, None] * np.einsum("ij,kjm->kim", R[:, :2], dxn_dp)  # (k, 3, m)
        pz = p_T[:, 2][:, None, None]
        dv_dp = th.f * (dp_dp[:, :2] * pz - p_T[:, :2, None] * dp_dp[:, 2:3]) / pz**2  # (k, 2, m)
        dmid_dp = 0.5 * (dv_dp[outline.iP] + dv_dp[outline.iQ])
    d = xy_Q - xy_P
    out_L = np.c_[d[:, 1], -d[:, 0]]  # outward normal times length (the target on the left), metres
    scale = th.f * th.tan_a0  # metres per normalised unit
    shift = np.einsum("ni,nik,jk->nj", out_L, dmid_dp, deltas) / scale**2  # (n, steps): L s, normalised
    dF = boundary_pressure(th, 0.5 * (xy_P + xy_Q) / scale, cut).T @ shift  # (3, steps)
    err = float(np.sqrt(np.max(np.sum(dF**2, axis=1))))
    q.force_err_calib_N = err
    q.force_err_N = float(np.hypot(q.force_err_N, err))
    normF = _force_scale(F, th, cut)
    if err > CALIB_SHARE_WARN * normF:
        warnings.append(f"the camera's calibration is uncertain enough to move the force by {100 * err / normF:.2f} % "
                        "of |F| (1 sigma): calibrate with more or wider views of the board")


def crossing_noise_px(half: int, noise: float, contrast: float) -> float:
    """1-sigma noise of one crossing's position, pixels, for the area sum over 2 half + 1
    pixels of noise ``noise`` against ``contrast`` (image units): the window's pixels, and
    the target's level (a line fitted to the plateau's pixels, extrapolated over the
    window's target side), by linear propagation (``estimator._kernels._area_sum``);
    neighbouring crossings share pixels (``NOISE_CORRELATION``)."""
    if contrast <= 0:
        return 1.0
    return float(NOISE_CORRELATION * noise / contrast * _crossing_noise_factor(half))


@lru_cache(maxsize=16)
def _crossing_noise_factor(half: int) -> float:
    """sqrt of the summed variances per noise^2 over contrast^2 (``crossing_noise_px``)."""
    sharp = half == HALF_MIN
    n = PLATEAU_SHARP if sharp else PLATEAU_BLURRED
    navg = 1 if sharp else 2 * ACROSS_BLURRED + 1
    j = np.arange(n) + (-1 if sharp else 0)  # the plateau's pixels, j = 0 just beyond the window
    m = np.arange(1, half + 2)  # the window's target side: level(j = -m) weighs in with its coverage
    w_m = np.where(m <= half, 1.0, 0.5)
    dj = j - j.mean()
    coef = (w_m[:, None] * (1.0 / n + np.outer(-m - j.mean(), dj) / (dj @ dj))).sum(axis=0)
    lvl_var = float(coef @ coef) / navg  # the target side's summed level error, per noise^2
    return float(np.sqrt(2 * half + 1 + lvl_var))


def _diagnose(gray, sil: Silhouette, sums, F, q: Quality, warnings: list, th: Thruster, cut: bool) -> None:
    """Fill in the quality of an estimate: contrast, saturation, inversion, thin parts,
    and the error model from the segments' sensitivities to an edge shift, ``sums``
    (``method3.edge_sensitivity_sums``: sum g, sum g^2, sum |g| of the fallback's)."""
    from ibs_force.estimator._kernels import target_samples

    lv = sil.levels
    full = q.full_scale
    # the target's level: the mask's pixels, every TARGET_STEP-th; the mask's border
    med, n_tgt, saturated, border_share = target_samples(gray, sil.mask, TARGET_STEP, full - 0.5 * lv.quantum,
                                                         gray.dtype == np.uint8)
    contrast = float(med) - lv.background if n_tgt else 0.0
    q.contrast_sigma = contrast / lv.noise if lv.noise > 0 else float("inf")
    if n_tgt:
        q.saturated = float(saturated)
    # sensitivities: the force's change per pixel of outward shift, summed over the segments
    sum_g, sum_g2, sum_fb = sums
    q.dilation_N = 0.01 * sum_g
    normF = float(np.linalg.norm(F)) or 1.0
    q.thin_share = float(np.linalg.norm(sum_fb) * sil.half / normF)
    # the error model: a systematic shift common to all edges, noise per crossing, the fallback's
    bias = EDGE_BIAS_PX + EDGE_BIAS_PER_SIGMA2 * sil.psf_sigma_px**2
    if lv.noise < lv.quantum and contrast > 0:  # no dither: quantisation biases the area sums
        bias += (sil.half + 0.5) * 0.25 * lv.quantum / contrast
    sys_N = bias * np.abs(sum_g)
    sigma_pos = crossing_noise_px(sil.half, lv.noise, contrast)
    rand_N = sigma_pos * np.sqrt(sum_g2)
    fb_N = max(FALLBACK_SHIFT_PX, sil.psf_sigma_px) * sum_fb
    if q.thin_share > THIN_SHARE_WARN:  # thin parts: half the force they may carry is in doubt
        fb_N = np.maximum(fb_N, 0.5 * q.thin_share * np.abs(F))
    floor = ERR_FLOOR_REL * _force_scale(F, th, cut)
    q.force_err_N = float(max(np.max(np.sqrt(sys_N**2 + rand_N**2) + fb_N), floor))
    # warnings
    if q.contrast_sigma < CONTRAST_WARN:
        q.flags.append("low_contrast")
        warnings.append(f"low contrast: the target stands {q.contrast_sigma:.1f} noise deviations above space")
    if q.saturated > SATURATED_WARN:
        q.flags.append("saturated")
        warnings.append(f"{100 * q.saturated:.1f} % of the target's pixels are saturated: edges next to them "
                        "may be placed too far out")
    if q.thin_share > THIN_SHARE_WARN:
        q.flags.append("thin_parts")
        warnings.append(f"parts thinner than the edge model needs ({2 * sil.half + 1} px at PSF sigma "
                        f"{sil.psf_sigma_px:.2f} px) carry up to {100 * q.thin_share:.2f} % of the force inside "
                        "the cut: their edges are less accurate")
    m = sil.mask
    if border_share > INVERTED_BORDER and q.background > INVERTED_SPACE and _solidity(1 - m) > _solidity(m) + 0.05:
        q.flags.append("inverted")
        warnings.append(f"the image may be inverted: what is taken as target covers {100 * border_share:.0f} % "
                        f"of the image border and what is taken as space is at {100 * q.background:.0f} % of "
                        "full scale (space brighter than the target?); if so, the force is wrong")


def _solidity(mask: np.ndarray) -> float:
    """Pixels over convex-hull area of the largest blob of a 0/1 mask, holes counted out
    (1 for none): a target is mostly convex, space around it is not."""
    import cv2

    n, labels, stats, _ = cv2.connectedComponentsWithStats(np.ascontiguousarray(mask, np.uint8), connectivity=8)
    if n < 2:
        return 1.0
    k = 1 + int(np.argmax(stats[1:, cv2.CC_STAT_AREA]))
    pts = cv2.findNonZero((labels == k).astype(np.uint8))
    hull = cv2.contourArea(cv2.convexHull(pts)) + 0.5 * cv2.arcLength(cv2.convexHull(pts), True) + 1.0
    return float(stats[k, cv2.CC_STAT_AREA] / hull)


def estimate(image, camera, *, thruster: Thruster | None = None, com=None, cut: bool = True,
             threshold: float | None = None, depth=None, range_m: float | None = None) -> Estimate:
    """Force (and torque) of the ion beam on the target an image shows.

    The conical beam's force follows from the target's central projection (Fokov &
    Khoroshylov, 2016): the image's sub-pixel silhouette is taken through the camera onto
    the plane z_T = f and integrated in closed form (exact method 3, physics notes §4).

    Parameters
    ----------
    image : ndarray, shape (h, w) or (h, w, 3), or str or Path
        Grey or BGR image (uint8, uint16 or float32; other integers in 0-65535 are read
        as uint16, everything else as float32), or the path of an image file. Its size
        must be the camera's ``image_size``.
    camera : Camera or str or Path
        The camera (``load_camera``) or the path of a camera file (physics notes §6): at
        the beam's apex, or anywhere with ``depth`` or ``range_m``.
    thruster : Thruster, optional
        Beam parameters; default the study's LEOSWEEP thruster. Conical model only.
    com : array_like, shape (3,), optional
        The target's centre of mass in T, metres: with it, the torque about it.
    cut : bool
        Count only the ions inside the cone of half-angle alpha0 (the study's cut).
    threshold : float, optional
        Grey level separating target from space, image units; default automatic.
    depth : ndarray, shape (h, w), or str or Path, optional
        For a camera away from the apex: the depth image registered to ``image``, z-depth
        along the optical axis in metres (NaN or 0: no return), or the path of one (.npy
        metres, 16-bit PNG millimetres).
    range_m : float, optional
        For a camera away from the apex without depth: the target's distance along the
        optical axis, metres (the outline taken on that plane, its error stated).

    Returns
    -------
    Estimate
        ``force_N`` (3,) newtons and ``torque_Nm`` (3,) N m, both in frame T; ``warnings``; ``to_dict()``
        for JSON.

    Examples
    --------
    >>> import ibs_force
    >>> cam = ibs_force.load_camera("example.json")           # doctest: +SKIP
    >>> est = ibs_force.estimate("example.png", cam, com=(0, 1, 7))  # doctest: +SKIP
    >>> est.force_N                                           # doctest: +SKIP
    array([1.3e-04, 1.35e-04, 2.75e-02])
    """
    from pathlib import Path

    from ibs_force.estimator.camera import load_camera

    if isinstance(camera, (str, Path)):
        camera = load_camera(camera)
    if isinstance(image, (str, Path)):
        from ibs_force.estimator.io import read_image

        image = read_image(image)
    if isinstance(depth, (str, Path)):
        from ibs_force.estimator.io import read_depth

        depth = read_depth(depth)
    th = Thruster() if thruster is None else thruster
    return estimate_force(image, camera, th, com_T=com, threshold=threshold, cut=cut, depth_m=depth, range_m=range_m)
