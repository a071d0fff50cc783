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
    length)."""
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
    acc = np.zeros((len(uv), 2))
    # a vertex's outgoing segment and those after it, its incoming one and those before
    for own, step in ((iP, nxt), (iQ, prv)):
        k = np.arange(n)
        for _ in range(NORMAL_STEPS):
            ok = k >= 0
            np.add.at(acc, own[ok], seg_out[k[ok]])
            k = np.where(ok, step[np.maximum(k, 0)], -1)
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
    """Least-squares fits of each row's valid samples (e, a, ok: (n, m)) over each of the
    windows ``DEPTH_WINDOWS`` (its first samples): a rim, the circle a = a0 - sqrt(2 rho e
    - e^2) (Gauss-Newton from the sqrt profile a0 - c sqrt(e), c > 0), or a sharp edge,
    a = a0 + k e; the better of the two (smaller residual) is kept. A depth pixel is the
    mean over its footprint: on the rim's curved profile that adds a''(e) var_e / 2
    (var_e (n, m): the footprint's variance across the edge, m^2). Returns fits (n, W, 4):
    a0, rho (0 for an edge), the residual sigma and a0's 1-sigma (NaN with fewer than 2
    samples); and the samples each used (n, W) (compiled: ``_offset_kernels.depth_profile_fits``)."""
    from ibs_force.estimator._offset_kernels import depth_profile_fits

    return depth_profile_fits(
        np.ascontiguousarray(e, float),
        np.ascontiguousarray(a, float),
        np.ascontiguousarray(ok, np.bool_),
        np.ascontiguousarray(var_e, float),
        np.asarray(DEPTH_WINDOWS, np.int64),
        RIM_ITERATIONS,
    )


def _window_accept(n: int) -> float:
    """The largest residual sigma, in units of the depth's noise, a fit over a window of
    n samples may have (``WINDOW_ACCEPT``, ``LONG_WINDOW_SIGMAS``)."""
    return WINDOW_ACCEPT if n <= NOISE_WINDOW else 1.0 + LONG_WINDOW_SIGMAS / np.sqrt(2.0 * (n - 2))


def _neighbours_along(uv_px: np.ndarray):
    """Each vertex's ``SMOOTH_K`` nearest vertices within ``SMOOTH_PX`` (uv_px (n, 2)):
    their indices (n, k) and where they are within reach (n, k) bool."""
    from scipy.spatial import cKDTree

    k = min(SMOOTH_K, len(uv_px))
    dist, idx = cKDTree(uv_px).query(uv_px, k=k, distance_upper_bound=SMOOTH_PX)
    dist, idx = dist.reshape(len(uv_px), k), idx.reshape(len(uv_px), k)
    near = np.isfinite(dist)
    return np.where(near, idx, 0), near


def _smooth_along(neighbours, rho: np.ndarray) -> np.ndarray:
    """Each vertex's rim radius (n,) as the median over its neighbours along the outline
    (``_neighbours_along``), rims only, where most of them are rims; 0 (a sharp edge) where
    most are not (compiled: ``_offset_kernels.rim_median``)."""
    from ibs_force.estimator._offset_kernels import rim_median

    idx, near = neighbours
    return rim_median(idx, near, np.nan_to_num(rho, nan=0.0))


def _until_jump(a: np.ndarray, ok: np.ndarray) -> np.ndarray:
    """The valid samples of each row up to the first depth jump (another surface beyond
    an occluding edge): a (n, m) along-ray distances, ok (n, m)."""
    prev = np.where(ok, a, np.nan)
    # the last valid value before each sample, carried forward
    idx = np.where(ok, np.arange(a.shape[1])[None, :], 0)
    np.maximum.accumulate(idx, axis=1, out=idx)
    last = np.take_along_axis(prev, idx, axis=1)
    last = np.concatenate([last[:, :1], last[:, :-1]], axis=1)
    jump = ok & np.isfinite(last) & (np.abs(a - last) > JUMP_SHARE * np.abs(a))
    return ok & (np.cumsum(jump, axis=1) == 0)


def _depth_samples(cam: Camera, uv_px: np.ndarray, n_out_px: np.ndarray, depth_m: np.ndarray, s_px: np.ndarray):
    """The depth image read at the pixels s_px (m,) inside each point uv_px (n, 2) along
    -n_out_px (n, 2): the pixels' centres lifted with their depths, X (n, m, 3) camera
    frame metres, and ok (n, m) where there is a return."""
    h, w = depth_m.shape
    ij = np.rint(uv_px[:, None, :] - s_px[None, :, None] * n_out_px[:, None, :]).astype(np.int64)
    inside = (ij[..., 0] >= 0) & (ij[..., 0] < w) & (ij[..., 1] >= 0) & (ij[..., 1] < h)
    ij[..., 0] = np.clip(ij[..., 0], 0, w - 1)
    ij[..., 1] = np.clip(ij[..., 1], 0, h - 1)
    z = np.where(inside, depth_m[ij[..., 1], ij[..., 0]], np.nan).astype(np.float64)
    ok = np.isfinite(z) & (z > 0)
    X = _rays_cam(cam, ij.reshape(-1, 2).astype(np.float64)).reshape(*ij.shape[:2], 3) * np.where(ok, z, 0.0)[..., None]
    return X, ok


def lift_with_depth(cam: Camera, uv_px: np.ndarray, n_out_px: np.ndarray, depth_m: np.ndarray) -> Lifted:
    """Contour points uv_px (n, 2), outward image normals n_out_px (n, 2) (unit), lifted
    to 3-D with the depth image ``depth_m`` (h, w) metres of z-depth, NaN where no return
    (``validators.check_depth_image``). See the module docstring."""
    d_C, n_s = edge_frames(cam, uv_px, n_out_px)
    X, ok = _depth_samples(cam, uv_px, n_out_px, depth_m, DEPTH_S0_PX + np.arange(DEPTH_SAMPLES, dtype=np.float64))
    a = np.einsum("nmk,nk->nm", X, d_C)
    e = -np.einsum("nmk,nk->nm", X, n_s)
    seen = ok.copy()  # every return, beyond jumps too (``_reach_out``)
    ok = _until_jump(a, ok & (e > 0))
    var_e = (a / cam.K[0, 0]) ** 2 / 12.0  # a pixel's footprint, metres^2 across any direction
    # the longest window along the normal whose fit is as good as the depth's noise: a
    # shorter one where the profile bends (a crease, another face)
    fits, counts = _fit_profiles(e, a, ok, var_e)
    jn = DEPTH_WINDOWS.index(NOISE_WINDOW)
    full = counts[:, jn] >= NOISE_WINDOW
    sig_ref = max(
        float(np.median(fits[full, jn, 2])) if np.any(full) else 0.0,
        DEPTH_FLOOR_SHARE * float(np.nanmedian(np.where(ok, a, np.nan))) if ok.any() else 0.0,
    )
    # the longest window accepted; where none is, the shortest with two samples
    chosen = np.full(len(a), -1)
    for j in range(len(DEPTH_WINDOWS)):
        chosen[(chosen < 0) & (counts[:, j] >= 2) & (fits[:, j, 2] <= _window_accept(DEPTH_WINDOWS[j]) * sig_ref)] = j
    for j in reversed(range(len(DEPTH_WINDOWS))):
        chosen[(chosen < 0) & (counts[:, j] >= 2)] = j
    a0, rho, sig, a0_sig = fits[np.arange(len(a)), np.maximum(chosen, 0)].T
    window = np.asarray(DEPTH_WINDOWS)[np.maximum(chosen, 0)]
    # a rim's curvature varies slowly along it: the median over the neighbours, then a0
    # refitted with it (one unknown: the noise's share of a0 shrinks, and rho's bias)
    neighbours = _neighbours_along(uv_px)
    rho = _smooth_along(neighbours, rho)
    # the long window's radius against the NOISE_WINDOW one's: where the surface across the
    # rim is no circle (a cylinder seen obliquely), they part by more than the noise
    short = np.maximum(chosen, jn)
    rho_short = _smooth_along(neighbours, fits[np.arange(len(a)), short, 1])
    rho_rel_err = np.where((rho > 0) & (rho_short > 0), np.abs(rho - rho_short) / np.where(rho > 0, rho, 1.0), 0.0)
    rim = rho > 0
    if np.any(rim):
        use = ok & (np.arange(DEPTH_SAMPLES)[None, :] < window[:, None]) & rim[:, None]
        root = np.sqrt(np.maximum(2 * rho[:, None] * e - e * e, 1e-18))
        model = -root + 0.5 * rho[:, None] ** 2 / root**3 * var_e
        cnt = use.sum(axis=1)
        a0_rim = np.where(use, a - model, 0.0).sum(axis=1) / np.maximum(cnt, 1)
        res = np.where(use, a - model - a0_rim[:, None], 0.0)
        sig_rim = np.sqrt((res * res).sum(axis=1) / np.maximum(cnt - 1, 1))
        take = rim & (cnt >= 2)
        a0 = np.where(take, a0_rim, a0)
        a0_sig = np.where(take, sig_rim / np.sqrt(np.maximum(cnt, 1)), a0_sig)
    fitted = chosen >= 0
    if not np.all(fitted):  # too few samples (thin parts, holes in the depth): the nearest valid one
        first = np.argmax(ok, axis=1)
        near = a[np.arange(len(a)), first]
        anyok = ok.any(axis=1)
        a0 = np.where(fitted, a0, np.where(anyok, near, np.nan))
        rho = np.where(fitted, rho, 0.0)
        # the depth's error: the spread of the samples there are, at least UNFITTED_SHARE of it
        spread = np.where(ok, np.abs(a - near[:, None]), 0.0).max(axis=1)
        a0_sig = np.where(fitted, a0_sig, np.maximum(spread, UNFITTED_SHARE * np.abs(near)))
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
        cam, uv_px, n_out_px, depth_m, p_cam[:, 2], seen, DEPTH_S0_PX, JUMP_SHARE
    )
    depth_agreement.check_agreement(*agreement[:3], depth_m)
    lifted = _to_apex(cam, p_cam, d_C, n_s, rho, np.nan_to_num(a0_sig, nan=0.0), fitted)
    lifted.rho_rel_err = np.maximum(rho_rel_err, RIM_REL_ERR)
    lifted.mismatch_px = agreement[3]
    lifted.band = _edge_band(cam, uv_px, n_out_px, depth_m, p_cam[:, 2], sig_ref * d_C[:, 2])
    _reach_out(lifted, cam, X[:, :REACH_SAMPLES], seen[:, :REACH_SAMPLES], n_s, sig_ref, uv_px, n_out_px, depth_m)
    return lifted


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
    f = 1.0  # unit plane; scaled by the caller
    R, t = cam.R_T_from_cam, cam.t_T_cam
    xy = project_from_apex(lifted.p_apex_T, f)
    n_T = n_s @ R.T
    xy_n = project_from_apex(lifted.p_apex_T + 1e-3 * lifted.p_apex_T[:, 2:3] * n_T, f) - xy
    n_f = xy_n / np.maximum(np.linalg.norm(xy_n, axis=1, keepdims=True), 1e-300)

    def outwardness(X, ok_, rows):  # the samples' apex projections out of the rim, along n_f (-inf: none)
        S_T = X @ R.T + t
        z = np.where(ok_, S_T[..., 2], 1.0)
        xy_s = f * S_T[..., :2] / np.where(z > 1e-9, z, 1.0)[..., None]
        return np.where(ok_ & (z > 1e-9), np.einsum("nmk,nk->nm", xy_s - xy[rows, None, :], n_f[rows]), -np.inf)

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


def lift_with_range(cam: Camera, uv_px: np.ndarray, n_out_px: np.ndarray, range_m: float) -> Lifted:
    """Contour points uv_px (n, 2) on the plane z_cam = range_m (metres): no rim
    curvature (a plane's edge)."""
    d_C, n_s = edge_frames(cam, uv_px, n_out_px)
    p_cam = (range_m / d_C[:, 2])[:, None] * d_C
    n = len(uv_px)
    return _to_apex(cam, p_cam, d_C, n_s, np.zeros(n), np.zeros(n), np.zeros(n, bool))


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
    cam: Camera, P_px: np.ndarray, Q_px: np.ndarray, f: float, depth_m=None, range_m: float | None = None
) -> Outline:
    """The silhouette's segments P_px -> Q_px (n, 2) (``Silhouette``) lifted to 3-D with a
    depth image (``validators.check_depth_image``) or one range (metres along the optical axis),
    projected from the apex onto the plane z_T = f."""
    if cam.R_T_from_cam[2, 2] <= 0:
        raise ValueError(
            "the camera looks back towards the shepherd (its optical axis has z_T <= 0): it must look along the beam"
        )
    uv, iP, iQ, n_out = contour_vertices(P_px, Q_px)
    if depth_m is not None:
        lifted = lift_with_depth(cam, uv, n_out, depth_m)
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
    for r in (outline.range_m - outline.spread_m, outline.range_m + outline.spread_m):
        if r > 0:
            xy = lifted_to_f_plane(lift_with_range(cam, uv, n_out, r), f)
            out.append((xy[iP], xy[iQ]))
    d_C, n_s = edge_frames(cam, uv, n_out)
    L = outline.lifted
    rho = np.where(on_border(uv, (cam.height, cam.width)), 0.0, outline.spread_m)
    curved = _to_apex(cam, (L.p_T - cam.t_T_cam) @ cam.R_T_from_cam, d_C, n_s, rho, L.sigma_m, L.fitted)
    xy = lifted_to_f_plane(curved, f)
    out.append((xy[iP], xy[iQ]))
    return out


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
