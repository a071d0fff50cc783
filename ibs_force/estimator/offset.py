"""A camera away from the beam's apex: the silhouette lifted to 3-D, projected from the apex.

The camera at ``t_T_cam`` sees the target from elsewhere than the apex. Each vertex of its
sub-pixel outline lies on a ray of the camera; its depth along that ray puts it in 3-D, and
central projection from the apex puts it on the f-plane (physics notes §6, "A camera away
from the apex", which gives the steps). Two sources of depth:

* a depth image registered to the camera's image (``lift_with_depth``): at each vertex the
  depth is sampled on the target's side of the edge, along the inward normal (``a`` the
  distance along the camera ray, ``e`` the distance from it, inwards), and fitted by a
  sharp edge ``a = a0 + k e`` or a smooth rim, the circle ``a = a0 - sqrt(2 rho e - e^2)``
  tangent to the ray (``_fit_profiles``); ``a0`` is the outline's depth, free of the mixed
  pixels at the edge, ``rho`` the rim's radius across it (smoothed along the outline);
* one range (``lift_with_range``): every vertex on the plane ``z_cam = range``.

The rim slides: on a curved body the apex sees another rim than the camera. In the plane
normal to the rim the body is locally the circle of radius ``rho``; the vertex is moved to
where the apex's tangent touches it (``_to_apex``): exact for a sphere, second order in the
angle between the rays elsewhere. Surface inside the camera's outline that the apex sees
as its outline (a crease, a face behind) is reached from the depth samples (``_reach_out``).
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from ibs_force.estimator import depth_agreement
from ibs_force.estimator.camera import Camera, pixels_to_normalised
from ibs_force.estimator.contour import on_border
from ibs_force.estimator.frames import project_from_apex

#: the depth profile's samples along the inward normal, pixels from the edge: the first
#: beyond the mixed pixels (a PSF's reach), the last as far in as a rim's circle fit still
#: gains from (the rim's radius is what the depth's noise spoils, and a longer profile
#: averages more of the noise out of it)
DEPTH_S0_PX = 2.0
#: a profile with fewer than THIN_SAMPLES samples from DEPTH_S0_PX to its far side or the
#: first jump (a thin part: a plate seen nearly edge-on, a boom) is read from NEAR_S0_PX in
#: instead: its depth at the outline lies mostly in the pixels the fits elsewhere leave
#: out, and without them it is extrapolated from its middle (against space, a pixel at the
#: edge holds the target's depth alone, its covered part's mean; a rim's curvature biases
#: that mean, so elsewhere they stay out)
THIN_SAMPLES = 8
NEAR_S0_PX = 0.5
DEPTH_SAMPLES = 96
#: the fits' windows, samples from the edge: the longest whose residual is within
#: WINDOW_ACCEPT times the depth's noise (the median residual of the NOISE_WINDOW fits,
#: short enough to follow the surface; at least DEPTH_FLOOR_SHARE of the depth:
#: quantisation, facets)
DEPTH_WINDOWS = (96, 48, 16, 8, 3)
WINDOW_ACCEPT = 3.0
NOISE_WINDOW = 16
#: a window longer than NOISE_WINDOW is accepted only while its residual sigma stays
#: within this many of its own sampling errors (1 / sqrt(2 (n - 2)) of it) above the
#: noise: over the longest window a surface that is no circle across its rim (a
#: cylinder's side seen obliquely) hides in the depth's noise under WINDOW_ACCEPT alone
LONG_WINDOW_SIGMAS = 3.0
DEPTH_FLOOR_SHARE = 1e-6
#: the rim's radius: the median over the SMOOTH_K nearest vertices within SMOOTH_PX (fewer
#: leave more of the depth's noise in it)
SMOOTH_PX = 20.0
SMOOTH_K = 48
#: a vertex without a fit takes its nearest sample's depth, uncertain by this share of it
UNFITTED_SHARE = 0.01
#: Gauss-Newton steps of the rim's circle fit
RIM_ITERATIONS = 4
#: a depth jump between neighbouring pixels larger than this share of the depth: one
#: surface hides another (an occluding edge inside the silhouette)
JUMP_SHARE = 0.03
#: the edge's own pixels (px inside the outline, along the normal), read only to see
#: whether surface farther than the outline's point lies there: a band of surface beyond
#: a crease, narrower than the DEPTH_S0_PX the fits leave out (a cylinder's side seen
#: beyond its front rim; a rim or a plate's edge: never). Farther by more
#: than BAND_NOISE times the depth's noise and BAND_SHARE of the depth: such a band
BAND_S_PX = (0.0, 0.5, 1.0)
BAND_NOISE = 5.0
BAND_SHARE = 0.01
#: the surface the apex sees is looked for among the first REACH_SAMPLES samples, and read
#: on up to REACH_SPAN_PX in where it still stands out at the last of them (``_reach_out``)
REACH_SAMPLES = 16
REACH_SPAN_PX = 96


@dataclass
class Lifted:
    """Contour points lifted to 3-D (frame T, metres): the rim seen from the camera
    ``p_T`` (n, 3); the point the apex sees as its rim ``p_apex_T`` (n, 3); per point, the
    rim's radius of curvature ``rho_m`` (n,) (0: a sharp edge), the depth fit's 1-sigma
    along the ray ``sigma_m`` (n,), and ``fitted`` (n,) bool (False: too few valid depth
    samples, the nearest one's depth taken)."""

    p_T: np.ndarray
    p_apex_T: np.ndarray
    rho_m: np.ndarray
    sigma_m: np.ndarray
    fitted: np.ndarray
    band: np.ndarray = None  # (n,) bool: farther surface in the edge's own pixels (``BAND_S_PX``)
    band_sig_f: np.ndarray = None  # (n,) the crease's 1-sigma inwards there, on the unit plane z_T = 1
    xy_f: np.ndarray = None  # (n, 2) the outline on the unit plane z_T = 1 (times f: the f-plane)
    reach_f: np.ndarray = None  # (n,) how far xy_f was moved out to surface inside the camera's outline
    reach_sig_f: np.ndarray = None  # (n,) that move's 1-sigma (the samples' step there), the same unit plane
    rho_rel_err: np.ndarray = None  # (n,) the rim radius's relative error, at least RIM_REL_ERR (``depth_shifts``)
    mismatch_px: np.ndarray = None  # (n,) where the depth's edge is not the image's, how far, px (0: agrees)
    depth_span_m: np.ndarray = None  # (n,) how far the surface the depth profile saw goes on behind the vertex, m
    width_span_m: np.ndarray = None  # (n,) and how far inwards across the ray, m
    frames: tuple = None  # (d_C, n_s) of ``edge_frames`` at the vertices


#: a vertex's outward normal: the sum of the outward normals of the segments this many
#: steps along the outline each way (1: its own two). The marching squares leave spikes
#: where an edge meets a corner of the pixel grid (out and back in half a pixel); their
#: tip's own two segments point opposite ways, and a depth sampled along their sum may
#: land on space or another surface; the outline's direction over a few steps does not
NORMAL_STEPS = 3


def contour_vertices(P_px: np.ndarray, Q_px: np.ndarray):
    """The silhouette's segments P -> Q (n, 2) pixels (the target on their left,
    ``estimator.contour.Silhouette``) as vertices: the distinct points uv (k, 2), the
    index of each segment's P and Q among them (n,) each, and at each vertex the outward
    unit normal (k, 2): the sum of the outward normals of its segments and of their
    neighbours along the outline up to ``NORMAL_STEPS`` steps (each weighted by its
    length; compiled: ``_offset_kernels.vertex_normal_sums``)."""
    from ibs_force.estimator._offset_kernels import vertex_normal_sums

    pts = np.concatenate([P_px, Q_px])
    keys, inv = np.unique(pts[:, 0] + 1j * pts[:, 1], return_inverse=True)  # one sort, not a row sort
    uv = np.c_[keys.real, keys.imag]
    inv = inv.reshape(-1)
    n = len(P_px)
    iP, iQ = inv[:n], inv[n:]
    d = Q_px - P_px
    seg_out = np.c_[d[:, 1], -d[:, 0]]  # outward: the target lies on the segments' left
    # along the outline: the segment that starts where each one ends, and the one that
    # ends where it starts (-1: none, at an open end)
    starts = np.full(len(uv), -1)
    starts[iP] = np.arange(n)
    ends = np.full(len(uv), -1)
    ends[iQ] = np.arange(n)
    nxt, prv = starts[iQ], ends[iP]
    # a vertex's outgoing segment and those after it, its incoming one and those before
    acc = vertex_normal_sums(iP, iQ, nxt, prv, np.ascontiguousarray(seg_out, float), NORMAL_STEPS, len(uv))
    norm = np.linalg.norm(acc, axis=1)
    if np.any(norm == 0):  # no direction at all: the mean normal nearby
        good = norm > 0
        if not good.any():
            raise ValueError("the silhouette has no extent")
        from scipy.spatial import cKDTree

        _, k = cKDTree(uv[good]).query(uv[~good])
        acc[~good] = acc[good][k]
        norm = np.linalg.norm(acc, axis=1)
    return uv, iP, iQ, acc / norm[:, None]


def _rays_cam(cam: Camera, uv_px: np.ndarray) -> np.ndarray:
    """Rays (n, 3) of pixels, camera frame, z component 1 (z-depth 1)."""
    xy_n = pixels_to_normalised(cam, uv_px)
    return np.c_[xy_n, np.ones(len(xy_n))]


def _unit(v: np.ndarray) -> np.ndarray:
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


def edge_frames(cam: Camera, uv_px: np.ndarray, n_out_px: np.ndarray):
    """At contour points uv_px (n, 2) with outward image normals n_out_px (n, 2): the unit
    ray d_C (n, 3) and the unit outward normal n_s (n, 3) of the surface seen edge-on
    there (perpendicular to the ray and to the contour's tangent), camera frame."""
    r0 = _rays_cam(cam, uv_px)
    t_px = np.c_[-n_out_px[:, 1], n_out_px[:, 0]]
    dt = _rays_cam(cam, uv_px + 0.5 * t_px) - r0
    dn = _rays_cam(cam, uv_px + 0.5 * n_out_px) - r0
    d_C = _unit(r0)
    n_s = _unit(np.cross(d_C, dt))
    n_s *= np.sign(np.einsum("ij,ij->i", n_s, dn))[:, None]
    return d_C, n_s


def _fit_profiles(e: np.ndarray, a: np.ndarray, ok: np.ndarray, var_e: np.ndarray):
    """Least-squares fits of each row's valid samples (e, a, ok: (n, m)) over the windows
    ``DEPTH_WINDOWS`` (its first samples): a rim, the circle a = a0 - sqrt(2 rho e - e^2)
    (Gauss-Newton from the sqrt profile a0 - c sqrt(e), c > 0), or a sharp edge,
    a = a0 + k e; the better of the two (smaller residual) is kept. A depth pixel is the
    mean over its footprint: on the rim's curved profile that adds a''(e) var_e / 2
    (var_e (n, m): the footprint's variance across the edge, m^2).

    Each row's window is the longest whose fit is as good as the depth's noise (its
    residual sigma within ``_window_accept`` times ``sig_ref``, the median residual of the
    NOISE_WINDOW fits, at least DEPTH_FLOOR_SHARE of the depth): a shorter one where the
    profile bends (a crease, another face); where none is, the shortest with two samples.
    The windows are fitted from the longest down to the one taken (compiled:
    ``_rim_fit_kernels.depth_profile_fits``, ``chosen_profile_fits``).

    Returns fits (n, W, 4): a0, rho (0 for an edge), the residual sigma and a0's 1-sigma
    (NaN with fewer than 2 samples, or a window shorter than the one taken that was not
    fitted; the NOISE_WINDOW one always is); the samples each used (n, W); the window
    taken (n,) (-1: fewer than 2 samples in all); sig_ref, metres."""
    from ibs_force.estimator._offset_kernels import sample_spans
    from ibs_force.estimator._rim_fit_kernels import chosen_profile_fits, depth_profile_fits

    e, a, var_e = (np.ascontiguousarray(x, float) for x in (e, a, var_e))
    ok = np.ascontiguousarray(ok, np.bool_)
    jn = DEPTH_WINDOWS.index(NOISE_WINDOW)
    fits_n, counts_n = depth_profile_fits(e, a, ok, var_e, np.array([NOISE_WINDOW], np.int64), RIM_ITERATIONS)
    full = counts_n[:, 0] >= NOISE_WINDOW
    sig_fit = float(np.median(fits_n[full, 0, 2])) if np.any(full) else 0.0
    a_hi = sample_spans(a, ok)[2]
    # the floor, DEPTH_FLOOR_SHARE of the median depth, matters only where the largest depth's is above sig_fit
    floor_max = DEPTH_FLOOR_SHARE * float(np.nanmax(a_hi)) if np.isfinite(a_hi).any() else 0.0
    sig_ref = max(sig_fit, DEPTH_FLOOR_SHARE * float(np.median(a[ok])) if floor_max > sig_fit else 0.0)
    accept = np.array([_window_accept(w) * sig_ref for w in DEPTH_WINDOWS])
    fits, counts, chosen = chosen_profile_fits(
        e, a, ok, var_e, np.asarray(DEPTH_WINDOWS, np.int64), RIM_ITERATIONS, accept, fits_n[:, 0], counts_n[:, 0], jn
    )
    for j in reversed(range(len(DEPTH_WINDOWS))):  # none accepted: every window was fitted
        chosen[(chosen < 0) & (counts[:, j] >= 2)] = j
    return fits, counts, chosen, sig_ref


def _window_accept(n: int) -> float:
    """The largest residual sigma, in units of the depth's noise, a fit over a window of
    n samples may have (``WINDOW_ACCEPT``, ``LONG_WINDOW_SIGMAS``)."""
    return WINDOW_ACCEPT if n <= NOISE_WINDOW else 1.0 + LONG_WINDOW_SIGMAS / np.sqrt(2.0 * (n - 2))


def _smooth_along(uv_px: np.ndarray, rhos) -> list:
    """Each vertex's rim radius (n,), for each radius array of ``rhos`` ((n,) each, NaN:
    none), as the median over its ``SMOOTH_K`` nearest vertices within ``SMOOTH_PX``
    (uv_px (n, 2)), rims only, where most of them are rims; 0 (a sharp edge) where most
    are not (compiled: ``_offset_kernels.rim_medians``; where the nearest are not one set,
    equals at the last place, a k-d tree's query decides as ``rim_median``)."""
    from ibs_force.estimator._offset_kernels import rim_median, rim_medians

    rho = np.ascontiguousarray(np.nan_to_num(np.stack(rhos), nan=0.0))
    k = min(SMOOTH_K, len(uv_px))
    out, tie = rim_medians(np.ascontiguousarray(uv_px, float), rho, k, SMOOTH_PX)
    idx, near = np.zeros((0, k), np.int64), np.zeros((0, k), np.bool_)
    if np.any(tie):
        from scipy.spatial import cKDTree

        dist, idx = cKDTree(uv_px).query(uv_px[tie], k=k, distance_upper_bound=SMOOTH_PX)
        dist, idx = dist.reshape(-1, k), idx.reshape(-1, k)
        near = np.isfinite(dist)
        idx = np.where(near, idx, 0)
    for q in range(len(rho)):  # (on no vertices at all where there is no tie)
        out[q, tie] = rim_median(idx, near, rho[q])
    return list(out)


@lru_cache(maxsize=4)
def _pixel_rays(cam: Camera) -> np.ndarray:
    """For a distorted camera, its pixels' undistorted normalised coordinates (h, w, 2),
    NaN until the kernels first read a pixel (the inverse lens model once per pixel and
    camera object, not per frame: ``_offset_kernels._ray_at``); (0, 0, 2) without
    distortion (the kernels take the rays from the intrinsics)."""
    if not cam.distorted:
        return np.zeros((0, 0, 2))
    w, h = cam.image_size
    return np.full((h, w, 2), np.nan)


_NO_DEPTH32 = np.zeros((0, 0), np.float32)
_NO_DEPTH64 = np.zeros((0, 0), np.float64)


def _kernel_depth(depth_m: np.ndarray) -> tuple:
    """The depth image as the sampling kernels take it, one compiled version for every
    float type: (float32 (h, w), float64 (h, w)), one of them empty; float16 widened to
    float32, other floats taken as float64."""
    if depth_m.dtype in (np.float32, np.float16):
        return np.ascontiguousarray(depth_m, np.float32), _NO_DEPTH64
    return _NO_DEPTH32, np.ascontiguousarray(depth_m, np.float64)


def _kernel_args(cam: Camera, uv_px: np.ndarray, n_out_px: np.ndarray, depth_m: np.ndarray, s_px: np.ndarray):
    """The sampling kernels' arguments (``_offset_kernels.depth_samples``): the points, the
    depth image (``_kernel_depth``), s_px, the pixels' rays (``_pixel_rays``, those to be
    read filled in: ``_offset_kernels.fill_rays``) and (1 / fx, 1 / fy, cx, cy, fx, fy,
    the inverse lens model's steps and tolerance)."""
    from ibs_force.estimator._offset_kernels import fill_rays
    from ibs_force.estimator.camera import UNDISTORT_ITERATIONS, UNDISTORT_TOL

    K = cam.K
    inv = 1.0 / np.diag(K)[:2]
    lens = np.array([inv[0], inv[1], K[0, 2], K[1, 2], K[0, 0], K[1, 1], UNDISTORT_ITERATIONS, UNDISTORT_TOL])
    args = (
        np.ascontiguousarray(uv_px, float),
        np.ascontiguousarray(n_out_px, float),
        *_kernel_depth(depth_m),
        np.ascontiguousarray(s_px, float),
        _pixel_rays(cam),
        lens,
    )
    if cam.distorted:
        fill_rays(*args, np.ascontiguousarray(cam.dist, float))
    return args


def _depth_samples(cam: Camera, uv_px: np.ndarray, n_out_px: np.ndarray, depth_m: np.ndarray, s_px: np.ndarray):
    """The depth image read at the pixels s_px (m,) inside each point uv_px (n, 2) along
    -n_out_px (n, 2): the pixels' centres lifted with their depths, X (n, m, 3) camera
    frame metres, and ok (n, m) where there is a return (compiled:
    ``_offset_kernels.depth_samples``; only the pixels read are touched)."""
    from ibs_force.estimator._offset_kernels import depth_samples

    return depth_samples(*_kernel_args(cam, uv_px, n_out_px, depth_m, s_px))


def _depth_profiles(
    cam: Camera, uv_px: np.ndarray, n_out_px: np.ndarray, depth_m: np.ndarray, d_C, n_s, s0_px: float = DEPTH_S0_PX
):
    """The depth profiles across the outline uv_px (n, 2) (outward normals n_out_px (n, 2),
    rays d_C and surface normals n_s (n, 3), ``edge_frames``): at DEPTH_SAMPLES pixels from
    s0_px inside, the distance along the ray a and inwards across it e (n, m),
    metres; where the depth has a return, seen (n, m); the samples the fits use, ok (n, m):
    up to the first depth jump (another surface beyond an occluding edge); the first
    REACH_SAMPLES samples in the camera frame (n, REACH_SAMPLES, 3), metres; and var_e
    (n, m), m^2: a pixel's footprint's variance across any direction at a (compiled:
    ``_offset_kernels.depth_profiles``)."""
    from ibs_force.estimator._offset_kernels import depth_profiles

    s_px = s0_px + np.arange(DEPTH_SAMPLES, dtype=np.float64)
    args = _kernel_args(cam, uv_px, n_out_px, depth_m, s_px)
    return depth_profiles(
        *args, np.ascontiguousarray(d_C, float), np.ascontiguousarray(n_s, float), JUMP_SHARE, REACH_SAMPLES
    )


def lift_with_depth(
    cam: Camera, uv_px: np.ndarray, n_out_px: np.ndarray, depth_m: np.ndarray, mask: np.ndarray | None = None
) -> Lifted:
    """Contour points uv_px (n, 2), outward image normals n_out_px (n, 2) (unit), lifted
    to 3-D with the depth image ``depth_m`` (h, w) metres of z-depth, NaN where no return
    (``validators.check_depth_image``). ``mask``: the image's silhouette mask (h, w), for
    the depth's agreement with it (``depth_agreement.outline_agreement``). See the module
    docstring."""
    d_C, n_s = edge_frames(cam, uv_px, n_out_px)
    from ibs_force.estimator._offset_kernels import rim_refit, sample_spans

    # a along the rays, e inwards across them; ok: up to the first depth jump (another
    # surface beyond an occluding edge); seen: every return, beyond jumps too (``_reach_out``)
    a, e, seen, ok, X_reach, var_e = _depth_profiles(cam, uv_px, n_out_px, depth_m, d_C, n_s)
    _thin_from_the_edge(cam, uv_px, n_out_px, depth_m, d_C, n_s, (a, e, ok, var_e))
    fits, counts, chosen, sig_ref = _fit_profiles(e, a, ok, var_e)
    jn = DEPTH_WINDOWS.index(NOISE_WINDOW)
    a0, rho, sig, a0_sig = fits[np.arange(len(a)), np.maximum(chosen, 0)].T
    window = np.asarray(DEPTH_WINDOWS)[np.maximum(chosen, 0)]
    # a rim's curvature varies slowly along it: the median over the neighbours, then a0
    # refitted with it (one unknown: the noise's share of a0 shrinks, and rho's bias)
    # and the NOISE_WINDOW fit's radius, smoothed likewise, against it: where the surface
    # across the rim is no circle (a cylinder seen obliquely), they part by more than the noise
    short = np.maximum(chosen, jn)
    rho, rho_short = _smooth_along(uv_px, (rho, fits[np.arange(len(a)), short, 1]))
    rho_rel_err = np.where((rho > 0) & (rho_short > 0), np.abs(rho - rho_short) / np.where(rho > 0, rho, 1.0), 0.0)
    rim = rho > 0
    a0_rim, sig_rim, cnt = rim_refit(e, a, ok, var_e, rho, window)
    take = rim & (cnt >= 2)
    a0 = np.where(take, a0_rim, a0)
    a0_sig = np.where(take, sig_rim / np.sqrt(np.maximum(cnt, 1)), a0_sig)
    fitted = chosen >= 0
    # each row's samples: the first (the nearest the edge) and their range of depths
    first, a_lo, a_hi = sample_spans(a, ok)
    near = a[np.arange(len(a)), first]
    anyok = ~np.isnan(a_lo)
    if not np.all(fitted):  # too few samples (thin parts, holes in the depth): the nearest valid one
        a0 = np.where(fitted, a0, np.where(anyok, near, np.nan))
        rho = np.where(fitted, rho, 0.0)
        # the depth's error: the spread of the samples there are, at least UNFITTED_SHARE of it
        spread = np.where(anyok, np.maximum(a_hi - near, near - a_lo), 0.0)
        a0_sig = np.where(fitted, a0_sig, np.maximum(spread, UNFITTED_SHARE * np.abs(near)))
    # a fit far outside its own samples' depths (a degenerate profile) is no fit: the nearest sample
    span = np.nan_to_num(a_hi - a_lo, nan=0.0) + FIT_SLACK_SHARE * np.nan_to_num(a_hi, nan=0.0)
    wild = anyok & ~((a0 >= a_lo - span) & (a0 <= a_hi + span))
    if wild.any():
        a0[wild] = near[wild]
        rho[wild] = 0.0
        a0_sig[wild] = np.maximum(a_hi - a_lo, UNFITTED_SHARE * np.abs(near))[wild]
        fitted = fitted & ~wild
    if np.any(np.isnan(a0)):  # no depth at all: the nearest vertex's
        good = ~np.isnan(a0)
        if not good.any():
            raise ValueError("the depth image has no valid depth on the target's side of its edges")
        from scipy.spatial import cKDTree

        a0[~good] = a0[good][cKDTree(uv_px[good]).query(uv_px[~good])[1]]
    rho = np.where(on_border(uv_px, depth_m.shape), 0.0, rho)  # the frame is no rim
    p_cam = a0[:, None] * d_C
    # the depth's returns against the image's outline: refused where most disagree
    agreement = depth_agreement.outline_agreement(
        cam, uv_px, n_out_px, depth_m, p_cam[:, 2], seen, DEPTH_S0_PX, JUMP_SHARE, mask
    )
    depth_agreement.check_agreement(*agreement[:3], depth_m)
    lifted = _to_apex(cam, p_cam, d_C, n_s, rho, np.nan_to_num(a0_sig, nan=0.0), fitted)
    lifted.rho_rel_err = np.maximum(rho_rel_err, RIM_REL_ERR)
    lifted.mismatch_px = agreement[3]
    lifted.depth_span_m = np.nan_to_num(a_hi - a0, nan=0.0).clip(min=0.0)
    last = ok.shape[1] - 1 - np.argmax(ok[:, ::-1], axis=1)  # each row's farthest sample used (e grows along it)
    lifted.width_span_m = np.where(anyok, e[np.arange(len(e)), last], 0.0)
    lifted.frames = (d_C, n_s)
    lifted.band = _edge_band(cam, uv_px, n_out_px, depth_m, p_cam[:, 2], sig_ref * d_C[:, 2])
    _reach_out(lifted, cam, X_reach, seen[:, :REACH_SAMPLES], n_s, sig_ref, uv_px, n_out_px, depth_m)
    return lifted


def _thin_from_the_edge(cam: Camera, uv_px, n_out_px, depth_m, d_C, n_s, profiles: tuple) -> None:
    """The profiles (a, e, ok, var_e) (n, m) each (``_depth_profiles``) of the vertices with
    fewer than THIN_SAMPLES samples to fit (a thin part), read again from NEAR_S0_PX in and
    put in their rows, in place, where that holds more samples. (They stay below
    NOISE_WINDOW samples, so the depth's noise, ``_fit_profiles``' sig_ref, is the same.)"""
    a, e, ok, var_e = profiles
    n_ok = ok.sum(axis=1)
    thin = np.nonzero((n_ok > 0) & (n_ok < THIN_SAMPLES))[0]
    if not len(thin):
        return
    a_t, e_t, _, ok_t, _, var_t = _depth_profiles(
        cam, uv_px[thin], n_out_px[thin], depth_m, d_C[thin], n_s[thin], s0_px=NEAR_S0_PX
    )
    more = ok_t.sum(axis=1) > n_ok[thin]
    for full, part in zip(profiles, (a_t, e_t, ok_t, var_t)):
        full[thin[more]] = part[more]


def _edge_band(
    cam: Camera, uv_px: np.ndarray, n_out_px: np.ndarray, depth_m: np.ndarray, z_m: np.ndarray, sig_z_m: np.ndarray
) -> np.ndarray:
    """Per vertex (n,) bool: a depth in the edge's own pixels (``BAND_S_PX`` inside the
    outline uv_px (n, 2) along -n_out_px) farther than the vertex's own z-depth z_m (n,)
    by more than BAND_NOISE sig_z_m (the depth's noise, z) and BAND_SHARE z_m: a band of
    surface beyond a crease that the fits (from DEPTH_S0_PX in) cannot see."""
    X, ok = _depth_samples(cam, uv_px, n_out_px, depth_m, np.asarray(BAND_S_PX, np.float64))
    far = np.max(np.where(ok, X[..., 2], -np.inf), axis=1)
    return far - z_m > np.maximum(BAND_NOISE * sig_z_m, BAND_SHARE * z_m)


def _reach_out(
    lifted: Lifted,
    cam: Camera,
    X_cam: np.ndarray,
    ok: np.ndarray,
    n_s: np.ndarray,
    sig_m: float,
    uv_px: np.ndarray,
    n_out_px: np.ndarray,
    depth_m: np.ndarray,
) -> None:
    """Surface the camera sees inside its outline may stand out of the apex's: a crease
    or another face behind the outline (the camera's outline is another edge than the
    apex's). Each vertex's depth samples X_cam (n, m, 3) are projected from the apex too;
    where one lies further out along the f-plane's outward normal than the rim, by more
    than 3 times its noise (sig_m, metres along the ray, times the parallax), the vertex
    moves out to it. Sets ``xy_f``, ``reach_f`` (the shift) and ``reach_sig_f`` (its
    1-sigma: the RMS over the one sample step by which the true outline may stand out of
    the outermost sample, step / sqrt(3)), on the unit plane z_T = 1."""
    from ibs_force.estimator._offset_kernels import apex_outwardness

    f = 1.0  # unit plane; scaled by the caller
    R, t = cam.R_T_from_cam, cam.t_T_cam
    xy = project_from_apex(lifted.p_apex_T, f)
    n_T = n_s @ R.T
    xy_n = project_from_apex(lifted.p_apex_T + 1e-3 * lifted.p_apex_T[:, 2:3] * n_T, f) - xy
    n_f = xy_n / np.maximum(np.linalg.norm(xy_n, axis=1, keepdims=True), 1e-300)

    R_c, t_c = np.ascontiguousarray(R, float), np.ascontiguousarray(t, float)

    def outwardness(X, ok_, rows):  # the samples' apex projections out of the rim, along n_f (-inf: none)
        return apex_outwardness(
            np.ascontiguousarray(X), np.ascontiguousarray(ok_), R_c, t_c, np.ascontiguousarray(xy[rows]), n_f[rows]
        )

    rows = np.arange(len(xy))
    out = outwardness(X_cam, ok, rows)
    if not out.shape[1]:
        lifted.reach_f = lifted.reach_sig_f = lifted.band_sig_f = np.zeros(len(xy))
        lifted.xy_f = xy
        return
    j = np.argmax(out, axis=1)
    # still rising at the window's inner end: the surface the apex sees lies farther in
    # (a wide band of the side beyond a crease); read on up to REACH_SPAN_PX
    m0 = out.shape[1]
    open_ = (j == m0 - 1) & np.isfinite(out[rows, j])
    if np.any(open_) and REACH_SPAN_PX > DEPTH_S0_PX + m0:
        s_ext = np.arange(DEPTH_S0_PX + m0, REACH_SPAN_PX + 1.0)
        Xe, oke = _depth_samples(cam, uv_px[open_], n_out_px[open_], depth_m, s_ext)
        ext = np.full((len(xy), len(s_ext)), -np.inf)
        ext[open_] = outwardness(Xe, oke, rows[open_])
        out = np.concatenate([out, ext], axis=1)
        j = np.argmax(out, axis=1)
    reach = out[rows, j]
    # the surface's own outline (its crease) lies within a sample's step of the outermost
    # sample, outward or between it and the next one in: it stands out of that sample by
    # at most the surface's fall over one step inwards, read from the next two samples (the
    # outermost one may lie beyond the crease); DEPTH_S0_PX steps where it is the first
    m = out.shape[1]
    g1, g2 = out[rows, np.minimum(j + 1, m - 1)], out[rows, np.minimum(j + 2, m - 1)]
    ok1 = (j + 1 < m) & np.isfinite(g1)
    ok2 = ok1 & (j + 2 < m) & np.isfinite(g2)
    g1, g2 = np.where(ok1, g1, 0.0), np.where(ok2, g2, 0.0)
    fall = np.fmax(np.where(ok1, reach - g1, np.nan), np.where(ok2, g1 - g2, np.nan))
    step = np.where(j == 0, DEPTH_S0_PX, 1.0) * fall
    # still rising at the end of the span: the outline lies farther out by an unknown amount,
    # taken as much again
    step = np.where((j == m - 1) & (m > m0), np.sqrt(3.0) * np.maximum(reach, 0.0), step)
    # the samples' own noise on the plane: sigma along the ray times the rays' parallax over depth
    noise_f = 3.0 * sig_m * _parallax_over_depth(lifted, cam)
    moved = reach > noise_f
    reach = np.where(moved, reach, 0.0)
    lifted.reach_f = reach
    lifted.reach_sig_f = np.where(moved, np.nan_to_num(step, nan=0.0) / np.sqrt(3.0), 0.0)
    # a band beyond a crease at the edge (``_edge_band``), not reached: the crease lies
    # between the outline and the first sample, the RMS over that span from the outline
    first = out[rows, np.argmax(np.isfinite(out), axis=1)]
    band = lifted.band & ~moved & np.isfinite(first)  # set by lift_with_depth, the only caller
    lifted.band_sig_f = np.where(band, np.abs(np.where(np.isfinite(first), first, 0.0)) / np.sqrt(3.0), 0.0)
    lifted.xy_f = xy + reach[:, None] * n_f


def _parallax_over_depth(lifted: Lifted, cam: Camera) -> np.ndarray:
    """Per vertex (n,), 1/m: the sine of the angle between the camera's ray and the apex's
    to the lifted point, over its z_T: how far on the unit plane z_T = 1 a metre along the
    camera's ray moves the point as the apex sees it."""
    d_T = _unit(lifted.p_T - cam.t_T_cam)
    return np.linalg.norm(np.cross(d_T, _unit(lifted.p_T)), axis=1) / lifted.p_T[:, 2]


def lift_with_range(cam: Camera, uv_px: np.ndarray, n_out_px: np.ndarray, range_m: float, frames=None) -> Lifted:
    """Contour points uv_px (n, 2) on the plane z_cam = range_m (metres): no rim
    curvature (a plane's edge). ``frames``: their ``edge_frames`` (d_C, n_s), when known."""
    d_C, n_s = edge_frames(cam, uv_px, n_out_px) if frames is None else frames
    p_cam = (range_m / d_C[:, 2])[:, None] * d_C
    n = len(uv_px)
    lifted = _to_apex(cam, p_cam, d_C, n_s, np.zeros(n), np.zeros(n), np.zeros(n, bool))
    lifted.frames = (d_C, n_s)
    return lifted


#: a vertex's fitted depth lies within its samples' depth range widened by that range and
#: this share of their depth (``lift_with_depth``); beyond, the fit is degenerate
FIT_SLACK_SHARE = 0.1


def _to_apex(cam: Camera, p_cam, d_C, n_s, rho, sigma, fitted) -> Lifted:
    """Frame T, and the apex's rim on the local circle of radius rho (module docstring):
    in the plane of the ray d and the normal n through the circle's centre O = p - rho n,
    the apex A (projected on that plane) touches the circle where (p' - O).(p' - A) = 0,
    at the angle phi = psi + arccos(rho / |A - O|) from n (psi: A's direction from O; the
    camera's own tangent is phi = 0)."""
    R, t = cam.R_T_from_cam, cam.t_T_cam
    p_T = p_cam @ R.T + t
    d_T, n_T = d_C @ R.T, n_s @ R.T
    v = -(p_T - rho[:, None] * n_T)  # A - O, the apex at T's origin
    A_n, A_d = np.einsum("ij,ij->i", v, n_T), np.einsum("ij,ij->i", v, d_T)
    dist = np.hypot(A_n, A_d)
    ok = (rho > 0) & (dist > rho)
    phi = np.where(ok, np.arctan2(A_d, A_n) + np.arccos(np.clip(rho / np.where(ok, dist, 1.0), -1.0, 1.0)), 0.0)
    p_apex = p_T + rho[:, None] * ((np.cos(phi) - 1.0)[:, None] * n_T + np.sin(phi)[:, None] * d_T)
    return Lifted(p_T, p_apex, rho, sigma, fitted)


def lifted_to_f_plane(lifted: Lifted, f: float) -> np.ndarray:
    """The apex's outline on the f-plane, (n, 2) metres."""
    if lifted.xy_f is None:
        return project_from_apex(lifted.p_apex_T, f)
    return f * lifted.xy_f


#: the range model's unknowns: the outline's depth spread around the range, as a share of
#: the outline's half-width there (a body about as deep as it is wide), and a rim of that
#: radius (a curved body's rim slides by it)
RANGE_DEPTH_SHARE = 1.0
#: the range model's bound, every part of the outline at its own depth within the spread
#: (``range_segment_shifts``: each segment at its worst, to first order), is taken as this
#: many sigmas: the parts of a body are seldom all at their worst at once, and a bound
#: stated as one sigma would say far more than the error is
RANGE_BOUND_SIGMAS = 3.0
#: the rim correction's own error, share of the shift it makes (the radius's accuracy on
#: the study's sphere and cylinder, with and without depth noise, with a margin), at least;
#: more where the long and the NOISE_WINDOW fits' radii part
RIM_REL_ERR = 0.02


@dataclass
class Outline:
    """The silhouette's segments on the f-plane as the apex sees them: xy_P, xy_Q (n, 2)
    metres (frame T), from a camera away from the apex. ``lifted`` holds the vertices
    in 3-D, iP, iQ (n,) each segment's vertices among them; ``mode`` "depth" or "range";
    ``xy_rim`` (k, 2) the vertices before the crease reach, ``xy_cam_rim`` before the rim's
    slide too (f-plane); ``uv_px``, ``n_out_px`` (k, 2) the vertices in the image and their
    outward normals; for a range, ``range_m`` and the depth ``spread_m`` it assumes."""

    xy_P: np.ndarray
    xy_Q: np.ndarray
    lifted: Lifted
    iP: np.ndarray
    iQ: np.ndarray
    mode: str
    xy_rim: np.ndarray
    xy_cam_rim: np.ndarray
    uv_px: np.ndarray = None  # (k, 2) the vertices, pixels
    n_out_px: np.ndarray = None  # (k, 2) their outward normals
    range_m: float = 0.0
    spread_m: float = 0.0


def outline_to_f_plane(
    cam: Camera,
    P_px: np.ndarray,
    Q_px: np.ndarray,
    f: float,
    depth_m=None,
    range_m: float | None = None,
    mask: np.ndarray | None = None,
) -> Outline:
    """The silhouette's segments P_px -> Q_px (n, 2) (``Silhouette``) lifted to 3-D with a
    depth image (``validators.check_depth_image``) or one range (metres along the optical axis),
    projected from the apex onto the plane z_T = f; ``mask``: the silhouette's (``lift_with_depth``)."""
    if cam.R_T_from_cam[2, 2] <= 0:
        raise ValueError(
            "the camera looks back towards the shepherd (its optical axis has z_T <= 0): it must look along the beam"
        )
    uv, iP, iQ, n_out = contour_vertices(P_px, Q_px)
    if depth_m is not None:
        lifted = lift_with_depth(cam, uv, n_out, depth_m, mask)
        mode = "depth"
    else:
        lifted = lift_with_range(cam, uv, n_out, float(range_m))
        mode = "range"
    if np.any(lifted.p_T[:, 2] <= cam.t_T_cam[2]):
        raise ValueError(
            f"the target's outline lies (partly) between the apex and the camera (z_T <= "
            f"{cam.t_T_cam[2]:g} m): the camera must sit behind the target"
        )
    xy = lifted_to_f_plane(lifted, f)
    out = Outline(
        xy[iP],
        xy[iQ],
        lifted,
        iP,
        iQ,
        mode,
        project_from_apex(lifted.p_apex_T, f),
        project_from_apex(lifted.p_T, f),
        uv,
        n_out,
    )
    if mode == "range":
        p_cam = (lifted.p_T - cam.t_T_cam) @ cam.R_T_from_cam
        out.range_m = float(range_m)
        out.spread_m = RANGE_DEPTH_SHARE * 0.5 * float(max(np.ptp(p_cam[:, 0]), np.ptp(p_cam[:, 1])))
    return out


def range_variants(cam: Camera, f: float, outline: Outline):
    """The range model's alternatives, each (xy_P, xy_Q): the outline nearer and
    farther by its spread, and with a rim of that radius everywhere (``RANGE_DEPTH_SHARE``)."""
    uv, iP, iQ, n_out = outline.uv_px, outline.iP, outline.iQ, outline.n_out_px
    out = []
    L = outline.lifted
    frames = L.frames if L.frames is not None else edge_frames(cam, uv, n_out)
    for r in (outline.range_m - outline.spread_m, outline.range_m + outline.spread_m):
        if r > 0:
            xy = lifted_to_f_plane(lift_with_range(cam, uv, n_out, r, frames), f)
            out.append((xy[iP], xy[iQ]))
    d_C, n_s = frames
    rho = np.where(on_border(uv, (cam.height, cam.width)), 0.0, outline.spread_m)
    curved = _to_apex(cam, (L.p_T - cam.t_T_cam) @ cam.R_T_from_cam, d_C, n_s, rho, L.sigma_m, L.fitted)
    xy = lifted_to_f_plane(curved, f)
    out.append((xy[iP], xy[iQ]))
    return out


def range_segment_shifts(outline: Outline, moved) -> np.ndarray:
    """Per segment (n,), f-plane metres: the largest move of its midpoint along its normal
    among the outlines ``moved`` (each (xy_P, xy_Q): the same segments lifted at another
    depth, ``range_variants``' nearer and farther ones). A vertex's lift depends on its own
    depth alone, so this is how far the segment moves when its ends' depth is off by the
    spread while the rest of the outline's is not."""
    d = outline.xy_Q - outline.xy_P
    n = np.c_[d[:, 1], -d[:, 0]] / np.maximum(np.hypot(d[:, 0], d[:, 1]), 1e-300)[:, None]
    shift = np.zeros(len(d))
    for P, Q in moved:
        mid = 0.5 * ((P - outline.xy_P) + (Q - outline.xy_Q))
        shift = np.maximum(shift, np.abs(np.einsum("ij,ij->i", mid, n)))
    return shift


def depth_shifts(outline: Outline, cam: Camera, f: float):
    """Per segment, the outline's 1-sigma outward uncertainty on the f-plane from the
    depth, metres: (random (n,), systematic (n,)). Random: a0's fit error times the
    parallax between the camera's and the apex's rays (over the depth); where the vertex
    was moved out to a sample inside the camera's outline, that move's error
    (``reach_sig_f``). Systematic: the rim correction's error (its radius's relative
    error ``rho_rel_err``, at least ``RIM_REL_ERR``, of its shift), and where a band of
    farther surface lies at the edge, the crease's place (``band_sig_f``)."""
    L = outline.lifted
    rand_v = f * L.sigma_m * _parallax_over_depth(L, cam)
    rel = RIM_REL_ERR if L.rho_rel_err is None else L.rho_rel_err
    sys_v = rel * np.linalg.norm(outline.xy_rim - outline.xy_cam_rim, axis=1)
    if L.reach_f is not None:  # a vertex moved out to a sample: that sample's place, not a0, sets it
        rand_v = np.where(L.reach_f > 0, f * L.reach_sig_f, rand_v)
        sys_v = sys_v + f * L.band_sig_f
    return 0.5 * (rand_v[outline.iP] + rand_v[outline.iQ]), 0.5 * (sys_v[outline.iP] + sys_v[outline.iQ])
