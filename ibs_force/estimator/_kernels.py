"""Compiled inner loops of the image pipeline (numba): the per-pixel work that numpy would
spread over a hundred array passes. Each mirrors a documented formula of
``estimator.contour`` or ``estimator.method3``."""
from __future__ import annotations

import math
import os
import sys
from pathlib import Path

import numpy as np


def _user_cache_dir() -> str:
    """Where the compiled kernels are cached: the user's cache folder, never the install
    (``$NUMBA_CACHE_DIR`` if set, else ``$XDG_CACHE_HOME/ibs-force/numba`` or
    ``~/.cache/ibs-force/numba``)."""
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return str(Path(base) / "ibs-force" / "numba")


if "numba" in sys.modules:  # numba read its configuration already: tell it directly
    import numba

    if not numba.config.CACHE_DIR:
        numba.config.CACHE_DIR = _user_cache_dir()
else:
    os.environ.setdefault("NUMBA_CACHE_DIR", _user_cache_dir())

from numba import njit  # noqa: E402  (after the cache folder is set)


#: the folder prefix of these kernels' content-keyed cache (``_cache_by_content``)
CACHE_FOLDER_PREFIX = "ibs_force_kernels_"


def _cache_by_content() -> None:
    """Numba names a module's cache folder after the module's path, so every clone and
    virtual environment would compile these kernels anew (about 30 s for the three image
    types). Their folder is named after this file's content instead (numba's own check of
    the content stays): every install of the same kernels shares one cache. A numba that
    stamps the source by its time (before 0.61) or lays its cache out otherwise: its own
    folders."""
    import hashlib

    from numba.core import caching

    base = getattr(caching, "UserProvidedCacheLocator", None) or getattr(caching, "_UserProvidedCacheLocator", None)
    impl = getattr(caching, "CacheImpl", None) or getattr(caching, "_CacheImpl", None)
    locators = getattr(impl, "_locator_classes", None)
    if base is None or not isinstance(locators, list) or not hasattr(caching, "_hash_source_file"):
        return
    here = os.path.abspath(__file__)
    folder = CACHE_FOLDER_PREFIX + hashlib.sha256(Path(here).read_bytes()).hexdigest()[:16]

    class _ContentKeyedLocator(base):
        @classmethod
        def get_suitable_cache_subpath(cls, py_file):
            return folder

        @classmethod
        def from_function(cls, py_func, py_file):
            return super().from_function(py_func, py_file) if os.path.abspath(py_file) == here else None

    if not any(c.__name__ == "_ContentKeyedLocator" for c in locators):
        locators.insert(0, _ContentKeyedLocator)


_cache_by_content()


def _serialise_cache_saves() -> None:
    """Numba saves a cache entry by reading the function's index, taking the first free
    data-file number and writing both back, with no lock: two processes compiling one
    kernel for two image types at once (the test controller's two compile steps, a Dask
    cluster's workers on a new machine) could both take the same number, and the index
    of one then names the other's code, for other array types. Saves into these kernels'
    cache hold an exclusive lock on a file beside the index (POSIX ``fcntl``; elsewhere,
    or for a numba laid out otherwise, numba's own saves)."""
    try:
        import fcntl
    except ImportError:
        return
    from numba.core import caching

    cls = getattr(caching, "IndexDataCacheFile", None)
    save = getattr(cls, "save", None)
    if save is None or getattr(save, "serialised", False):
        return

    def locked_save(self, key, data):
        index = getattr(self, "_index_path", "")
        if not os.path.basename(os.path.dirname(index)).startswith(CACHE_FOLDER_PREFIX):
            return save(self, key, data)
        with open(index + ".lock", "a") as lock:
            fcntl.flock(lock, fcntl.LOCK_EX)  # released when the file closes
            return save(self, key, data)

    locked_save.serialised = True
    cls.save = locked_save


_serialise_cache_saves()


def _register_numpy_without_blas_probe() -> None:
    """Numba registers its numpy implementations on the first call of a compiled kernel;
    the module of numpy's array functions probes for BLAS by importing ``scipy.linalg``
    (0.13-0.2 s of a one-image ``estimate``'s start-up). No kernel here uses BLAS, and
    scipy is a dependency, so that module is imported now with the probe answering yes
    at once; numba's linear algebra keeps its own check (restored at once)."""
    try:
        import numba.np.linalg as numba_linalg
    except ImportError:  # another numba layout: let it probe
        return
    probe = getattr(numba_linalg, "ensure_blas", None)
    if probe is None or "numba.np.arraymath" in sys.modules:
        return
    numba_linalg.ensure_blas = lambda: None
    try:
        import numba.np.arraymath  # noqa: F401
    finally:
        numba_linalg.ensure_blas = probe


_register_numpy_without_blas_probe()

# Gauss-Legendre, 3 points on [0, 1]
_GL_S = np.array([0.5 - 0.5 * math.sqrt(0.6), 0.5, 0.5 + 0.5 * math.sqrt(0.6)])
_GL_W = np.array([5.0 / 18.0, 8.0 / 18.0, 5.0 / 18.0])


@njit(cache=True, inline="always", error_model="numpy")
def _bg(bgp, r, c):
    """Space's level at pixel (r, c): the plane bgp = (b0, b_u, b_v)."""
    return bgp[0] + bgp[1] * c + bgp[2] * r


@njit(cache=True, inline="always", error_model="numpy")
def _px(img, r, c, bgp):
    """Pixel value, space's level outside the image."""
    if r < 0 or c < 0 or r >= img.shape[0] or c >= img.shape[1]:
        return _bg(bgp, r, c)
    return float(img[r, c])


@njit(cache=True, inline="always", error_model="numpy")
def _bit(mask, r, c):
    if r < 0 or c < 0 or r >= mask.shape[0] or c >= mask.shape[1]:
        return 0
    return 1 if mask[r, c] else 0


#: pixels from the window's bright end outwards that the target's level is fitted to, on
#: sharp images (from the window's last pixel) and on blurred ones (from the first beyond
#: it, each averaged over 2 ACROSS_BLURRED + 1 pixels across the line: the noise of the
#: shading's slope, extrapolated across the window, dominates there)
PLATEAU_SHARP = 2
PLATEAU_BLURRED = 3
ACROSS_BLURRED = 1


@njit(cache=True, error_model="numpy")
def _area_sum(img, r, c, dr, dc, half, j0, bgp, thr):
    """Edge position on the line through pixel (r, c) with step (dr, dc), from the window
    of 2 half + 1 pixels centred on it: the sum of each pixel's coverage. The target's
    level is a straight line fitted to the plateau's pixels from the window's bright end
    outwards (shading; PLATEAU_SHARP, PLATEAU_BLURRED), its slope kept where it is a
    plateau's (within a quarter of the contrast over the window); space's level is the
    plane bgp. (A noise floor on the slope would bias shaded edges: the slope's noise is
    left to the error model, ``estimate.crossing_noise_px``.)
    (offset, ok)."""
    v0 = _px(img, r - (half + 1) * dr, c - (half + 1) * dc, bgp)
    v1 = _px(img, r + (half + 1) * dr, c + (half + 1) * dc, bgp)
    bg = _bg(bgp, r, c)
    lo_fg = v0 >= v1
    sgn = 1 if lo_fg else -1  # from the bright end towards the edge
    far = v1 if lo_fg else v0
    # least-squares line through the plateau: level(j) = a + b j, j = 0 just beyond the
    # window's bright end; it starts at j0: -1, the window's last pixel, nearest the edge,
    # on sharp images; 0 on blurred ones, each pixel averaged with its neighbours across
    # the line (which, at j = -1, would reach into the edge on oblique edges)
    sj = 0.0
    sjj = 0.0
    sv = 0.0
    svj = 0.0
    npl = PLATEAU_SHARP if j0 < 0 else PLATEAU_BLURRED
    wa = 0 if j0 < 0 else ACROSS_BLURRED
    for jj in range(npl):
        j = jj + j0
        rj = r - sgn * (half + 1 + j) * dr
        cj = c - sgn * (half + 1 + j) * dc
        v = 0.0
        for q in range(-wa, wa + 1):  # clear of the edge: averaged across the line too
            v += _px(img, rj + q * dc, cj + q * dr, bgp)
        v /= 2 * wa + 1
        sj += j
        sjj += j * j
        sv += v
        svj += v * j
    b = (npl * svj - sj * sv) / (npl * sjj - sj * sj)
    fg = (sv - b * sj) / npl  # the line at j = 0
    contrast = fg - bg
    if not (contrast > thr and far - bg < thr and far - bg < 0.5 * contrast):
        return 0.0, False
    slope = -b  # change of the target's level per pixel towards the edge
    if abs(slope) * (half + 1) > 0.25 * contrast:
        slope = 0.0  # not a plateau (second edge, thin part)
    s = 0.0
    bg_step = sgn * (bgp[1] * dc + bgp[2] * dr)  # space's plane along the line
    if slope == 0.0:  # one level for the window: one division
        for k in range(-half, half + 1):  # k counts from the bright end's side
            s += _px(img, r + sgn * k * dr, c + sgn * k * dc, bgp) - (bg + k * bg_step)
        s /= contrast
    else:
        for k in range(-half, half + 1):
            level = contrast + (k + half + 1) * slope
            if level <= 0.0:
                return 0.0, False
            s += (_px(img, r + sgn * k * dr, c + sgn * k * dc, bgp) - (bg + k * bg_step)) / level
    e = s - (half + 0.5)
    return (e if lo_fg else -e), True


@njit(cache=True, error_model="numpy")
def _area_edge(img, r, c, dr, dc, half, j0, bgp, thr):
    """``_area_sum`` with its window re-centred once on the edge when the edge lies a
    pixel or more from (r, c): the mask's boundary pixel sits up to a few pixels off a
    blurred edge, and the window must hold the whole transition. (offset, ok)."""
    e, ok = _area_sum(img, r, c, dr, dc, half, j0, bgp, thr)
    if ok and abs(e) >= 1.0:
        k = int(round(e))
        e2, ok2 = _area_sum(img, r + k * dr, c + k * dc, dr, dc, half, j0, bgp, thr)
        if ok2 and abs(e2) < 1.0:
            return e2 + k, True
    return e, ok


@njit(cache=True, error_model="numpy")
def _mid_level(img, r, c, dr, dc, half, bgp, thr):
    """Fallback (thin parts, corners): where the line through (r, c) along (dr, dc)
    crosses the level half-way between space and the brightest pixel of the window,
    interpolated linearly between the two pixels around it nearest to (r, c)."""
    bg = _bg(bgp, r, c)
    top = bg
    for k in range(-half, half + 1):
        top = max(top, _px(img, r + k * dr, c + k * dc, bgp))
    mid = 0.5 * (bg + top)
    if top - bg <= thr:
        return 0.5
    best = 0.5
    dist = 1e9
    for k in range(-half, half):
        a = _px(img, r + k * dr, c + k * dc, bgp)
        b = _px(img, r + (k + 1) * dr, c + (k + 1) * dc, bgp)
        if (a - mid) * (b - mid) <= 0.0 and a != b:
            x = k + (mid - a) / (b - a)
            if abs(x - 0.5) < dist:
                dist = abs(x - 0.5)
                best = x
    return best


@njit(cache=True, error_model="numpy")
def _crossing(img, r, c, dr, dc, half, j0, bgp, thr):
    """Where the edge meets the line of pixel centres from (r, c) to (r + dr, c + dc):
    (offset along (dr, dc), offset across it, ok). Across the line's direction the edge
    is found by the area sum along the line; where the line runs nearly parallel to the
    edge, the point is put on the edge half-way between the two pixels, from the area
    sums across the line (a point anywhere on the edge serves: sliding along an edge
    changes no area). ok is False where the fallback ``_mid_level`` was used."""
    ar, ac = dc, dr  # across the line
    I1 = _px(img, r, c, bgp)
    I2 = _px(img, r + dr, c + dc, bgp)
    step = abs(I1 - I2)
    g_across = 0.25 * abs(_px(img, r + ar, c + ac, bgp) - _px(img, r - ar, c - ac, bgp)
                          + _px(img, r + dr + ar, c + dc + ac, bgp) - _px(img, r + dr - ar, c + dc - ac, bgp))
    if step >= g_across:
        if I1 >= I2:
            e, ok = _area_edge(img, r, c, dr, dc, half, j0, bgp, thr)
            if ok:
                return e, 0.0, True
        else:
            e, ok = _area_edge(img, r + dr, c + dc, dr, dc, half, j0, bgp, thr)
            if ok:
                return e + 1.0, 0.0, True
        return _mid_level(img, r, c, dr, dc, half, bgp, thr), 0.0, False
    x1, ok1 = _area_edge(img, r, c, ar, ac, half, j0, bgp, thr)
    x2, ok2 = _area_edge(img, r + dr, c + dc, ar, ac, half, j0, bgp, thr)
    if ok1 and ok2:
        return 0.5, 0.5 * (x1 + x2), True
    return _mid_level(img, r, c, dr, dc, half, bgp, thr), 0.0, False


@njit(cache=True, error_model="numpy")
def edge_sums(P_n, Q_n, L_px, fallback, C, tan_a0, cut):
    """``method3.edge_sensitivity_sums``' loop: per segment P_n -> Q_n (n, 2) of the
    normalised plane, g = (tan a0 m_x, tan a0 m_y, 1) exp(-C |m|^2 / 2) L_n^2 / L_px (m its
    midpoint, L its length; zero outside the cut circle if cut), the force change per pixel
    of outward shift over K. Returns (sum g, sum g^2, sum |g| where fallback), each (3,)."""
    sg = np.zeros(3)
    sg2 = np.zeros(3)
    sfb = np.zeros(3)
    for k in range(P_n.shape[0]):
        _add_edge_sums(sg, sg2, sfb, P_n[k, 0], P_n[k, 1], Q_n[k, 0], Q_n[k, 1], L_px[k], fallback[k], C, tan_a0,
                       cut)
    return sg, sg2, sfb


@njit(cache=True, inline="always", error_model="numpy")
def _add_edge_sums(sg, sg2, sfb, px, py, qx, qy, L_px, fallback, C, tan_a0, cut):
    """``edge_sums``' work on one segment, added to sg, sg2, sfb (3,)."""
    mx = 0.5 * (px + qx)
    my = 0.5 * (py + qy)
    r2 = mx * mx + my * my
    if (cut and r2 > 1.0) or L_px <= 0.0:
        return
    dx = qx - px
    dy = qy - py
    e = math.exp(-0.5 * C * r2) * (dx * dx + dy * dy) / L_px
    g0, g1, g2 = tan_a0 * mx * e, tan_a0 * my * e, e
    sg[0] += g0
    sg[1] += g1
    sg[2] += g2
    sg2[0] += g0 * g0
    sg2[1] += g1 * g1
    sg2[2] += g2 * g2
    if fallback:
        sfb[0] += abs(g0)
        sfb[1] += abs(g1)
        sfb[2] += abs(g2)


@njit(cache=True, error_model="numpy")
def _percentiles(vals, qs, counts):
    """np.percentile(vals, qs) (linear, qs in % ascending) of vals (k,) float32, k >= 1;
    counts: (0,), or a (256,) int64 scratch for 8-bit data (whole values 0-255): then the
    order statistics are counted, else sorted. (Not inlined: compiled and cached once for
    every image type's kernels. numba's own np.percentile took 4 s to compile, the sort
    1 s.)"""
    k = vals.shape[0]
    srt = vals[:0]
    if counts.shape[0] == 256:
        counts[:] = 0
        for i in range(k):
            counts[int(vals[i])] += 1
    else:
        srt = np.sort(vals)
    out = np.empty(qs.shape[0])
    for m in range(qs.shape[0]):
        pos = qs[m] / 100.0 * (k - 1)
        lo = int(math.floor(pos))
        hi = min(lo + 1, k - 1)
        if counts.shape[0] == 256:
            v_lo = v_hi = -1.0
            seen = 0
            for v in range(256):  # the lo-th and hi-th order statistics
                seen += counts[v]
                if v_lo < 0 and seen > lo:
                    v_lo = v
                if seen > hi:
                    v_hi = v
                    break
        else:
            v_lo, v_hi = float(srt[lo]), float(srt[hi])
        t = pos - lo  # numpy's linear interpolation, in its own form
        out[m] = v_lo + (v_hi - v_lo) * t if t < 0.5 else v_hi - (v_hi - v_lo) * (1.0 - t)
    return out


@njit(cache=True, error_model="numpy")
def _median(x):
    """np.median of x (k,) float64, finite: the middle order statistic, or the mean of
    the two middle ones; NaN for none. By selection, O(k) (``_select``). (Not inlined, as
    ``_percentiles``: numba's np.median was compiled into every kernel that called it,
    and into every image type's.)"""
    k = x.shape[0]
    if k == 0:
        return np.nan
    w = x.copy()
    m = k // 2
    upper = _select(w, m)
    if k % 2 == 1:
        return upper
    lower = w[0]  # the largest of w[:m], all at most w[m] after the selection
    for i in range(1, m):
        lower = max(lower, w[i])
    return 0.5 * (lower + upper)


@njit(cache=True, error_model="numpy")
def _select(w, m):
    """The m-th smallest of w (k,), 0 <= m < k, by quickselect with a three-way
    partition (quantised data repeat values): w is reordered so that w[:m] <= w[m] <=
    w[m + 1:]."""
    lo, hi = 0, w.shape[0] - 1
    while lo < hi:
        a, b, c = w[lo], w[(lo + hi) // 2], w[hi]
        pivot = max(min(a, b), min(max(a, b), c))  # the median of the three
        lt, i, gt = lo, lo, hi
        while i <= gt:  # w[lo:lt] < pivot, w[lt:i] == pivot, w[gt + 1:hi + 1] > pivot
            v = w[i]
            if v < pivot:
                w[i], w[lt] = w[lt], v
                lt += 1
                i += 1
            elif v > pivot:
                w[i], w[gt] = w[gt], v
                gt -= 1
            else:
                i += 1
        if m < lt:
            hi = lt - 1
        elif m > gt:
            lo = gt + 1
        else:
            return pivot
    return w[m]


@njit(cache=True, error_model="numpy")
def target_samples(gray, mask, step, saturation, counting):
    """``estimate._diagnose``'s look at the target: over every step-th pixel of gray (h,
    w) in both directions where mask (h, w) is lit, (their median, how many, the share at
    or above ``saturation``); and the share of the mask's border entries lit (its first
    and last rows, then columns: 2 w + 2 h entries). counting: 8-bit data (the median by
    counting values, else by sorting). The median of none is NaN."""
    h, w = gray.shape
    vals = np.empty(((h + step - 1) // step) * ((w + step - 1) // step), np.float32)
    k = 0
    sat = 0
    for i in range(0, h, step):
        for j in range(0, w, step):
            if mask[i, j]:
                v = gray[i, j]
                vals[k] = v
                sat += v >= saturation
                k += 1
    med = np.nan
    if k > 0:
        med = _percentiles(vals[:k], np.array([50.0]), np.empty(256 if counting else 0, np.int64))[0]
    lit = 0
    for j in range(w):
        lit += (mask[0, j] > 0) + (mask[h - 1, j] > 0)
    for i in range(h):
        lit += (mask[i, 0] > 0) + (mask[i, w - 1] > 0)
    return med, k, sat / max(k, 1), lit / (2 * (w + h))


@njit(cache=True, error_model="numpy")
def block_samples(gray, step, nb, counting):
    """``contour.estimate_levels``' samples: every step-th pixel of gray (h, w) in both
    directions, z (k,) float32 in raster order; their 0.1th and 99.9th percentiles; and on
    an nb x nb grid of blocks of them (block i nb + j: rows i, columns j), each block's
    centre (u, v) in pixels and 10th and 1st percentiles, pts (nb^2, 4), and 50th, (nb^2,).
    The percentiles are numpy's (linear); counting (8-bit data) counts the values, else they are sorted."""
    h, w = gray.shape
    hs, ws = (h + step - 1) // step, (w + step - 1) // step
    z = np.empty(hs * ws, np.float32)
    for i in range(hs):
        for j in range(ws):
            z[i * ws + j] = gray[i * step, j * step]
    counts = np.empty(256 if counting else 0, np.int64)
    ends = _percentiles(z, np.array([0.1, 99.9]), counts)
    bh, bw = max(1, hs // nb), max(1, ws // nb)
    pts = np.empty((nb * nb, 4))
    q50 = np.empty(nb * nb)
    buf = np.empty(bh * bw, np.float32)
    qs = np.array([1.0, 10.0, 50.0])
    for bi in range(nb):
        for bj in range(nb):
            k = 0
            for i in range(bi * bh, min((bi + 1) * bh, hs)):
                for j in range(bj * bw, min((bj + 1) * bw, ws)):
                    buf[k] = z[i * ws + j]
                    k += 1
            b = bi * nb + bj
            pts[b, 0] = (bj + 0.5) * bw * step
            pts[b, 1] = (bi + 0.5) * bh * step
            if k == 0:  # fewer sample rows or columns than blocks
                pts[b, 2] = pts[b, 3] = q50[b] = ends[0]
                continue
            q = _percentiles(buf[:k], qs, counts)
            pts[b, 2] = q[1]
            pts[b, 3] = q[0]
            q50[b] = q[2]
    return z, ends[0], ends[1], pts, q50


@njit(cache=True, error_model="numpy")
def undistort_points(uv, fx, fy, cx, cy, dist, iterations, tol):
    """OpenCV's lens model inverted, point by point: pixels uv (n, 2) -> undistorted
    normalised coordinates (n, 2) (``camera.pixels_to_normalised``). dist: k1, k2, p1, p2,
    k3[, k4, k5, k6]. Newton's method on the forward model from the distorted point, with
    its exact Jacobian, until the step is below tol (normalised units) or after
    ``iterations``: 3-5 steps where OpenCV's fixed-point iteration takes tens."""
    out = np.empty((uv.shape[0], 2))
    for i in range(uv.shape[0]):
        out[i, 0], out[i, 1] = _undistort_one((uv[i, 0] - cx) / fx, (uv[i, 1] - cy) / fy, dist, iterations, tol)
    return out


@njit(cache=True, inline="always", error_model="numpy")
def _undistort_one(xd, yd, dist, iterations, tol):
    """``undistort_points`` for one distorted normalised point (xd, yd): (x, y)."""
    k1, k2, p1, p2, k3 = dist[0], dist[1], dist[2], dist[3], dist[4]
    k4 = k5 = k6 = 0.0
    if dist.shape[0] >= 8:
        k4, k5, k6 = dist[5], dist[6], dist[7]
    x, y = xd, yd
    for _ in range(iterations):
        r2 = x * x + y * y
        a = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3))
        b = 1.0 + r2 * (k4 + r2 * (k5 + r2 * k6))
        ib = 1.0 / b
        c = a * ib
        dc = ((k1 + r2 * (2 * k2 + 3 * k3 * r2)) - c * (k4 + r2 * (2 * k5 + 3 * k6 * r2))) * ib
        fx_ = x * c + 2 * p1 * x * y + p2 * (r2 + 2 * x * x) - xd
        fy_ = y * c + p1 * (r2 + 2 * y * y) + 2 * p2 * x * y - yd
        j11 = c + 2 * x * x * dc + 2 * p1 * y + 6 * p2 * x
        j12 = 2 * x * y * dc + 2 * p1 * x + 2 * p2 * y
        j22 = c + 2 * y * y * dc + 6 * p1 * y + 2 * p2 * x  # (j21 = j12)
        det = j11 * j22 - j12 * j12
        if det == 0.0 or not math.isfinite(det):
            break
        idet = 1.0 / det
        sx = (j22 * fx_ - j12 * fy_) * idet
        sy = (j11 * fy_ - j12 * fx_) * idet
        x -= sx
        y -= sy
        if abs(sx) + abs(sy) <= tol:
            break
    return x, y


@njit(cache=True, error_model="numpy")
def apex_outline(X, ends, fallback, fx, fy, cx, cy, dist, R, f, tan_a0, C, cut, ratio, iterations, tol, w, h):
    """From the silhouette's vertices X (k, 2) pixels and its segments ``ends`` (n, 2) to
    what a camera at the apex tells of the force, in one pass (``estimate_force``):

    * each vertex through the camera (K's fx, fy, cx, cy; dist (0,) or OpenCV's 5 or 8
      coefficients, ``_undistort_one``; R (3, 3) R_T_from_cam) onto the normalised beam
      plane: V_n (k, 2) = f-plane point / (f tan a0);
    * the segments' moments of exp(-C/2 r^2) (``_add_segment_moments``: the sum (3,) and
      the indices of those left to the exact path);
    * their edge sensitivity sums (``_add_edge_sums``, L_px each segment's length in
      pixels, fallback (n,) uint8);
    * whether a segment on the image's border (w x h, ``contour.on_border``) starts
      inside the cut circle; and whether any vertex's ray lies behind the apex (then
      V_n is not meaningful).

    Returns (V_n, moments, near, sg, sg2, sfb, border_in_cut, behind)."""
    k = X.shape[0]
    V = np.empty((k, 2))
    behind = False
    scale = f * tan_a0
    for i in range(k):
        x = (X[i, 0] - cx) / fx
        y = (X[i, 1] - cy) / fy
        if dist.shape[0] > 0:
            x, y = _undistort_one(x, y, dist, iterations, tol)
        rx = R[0, 0] * x + R[0, 1] * y + R[0, 2]
        ry = R[1, 0] * x + R[1, 1] * y + R[1, 2]
        rz = R[2, 0] * x + R[2, 1] * y + R[2, 2]
        if not rz > 0.0:
            behind = True
            rz = 1.0
        V[i, 0] = f * rx / rz / scale
        V[i, 1] = f * ry / rz / scale
    n = ends.shape[0]
    mom = np.zeros(3)
    near = np.empty(n, np.int64)
    n_near = 0
    sg = np.zeros(3)
    sg2 = np.zeros(3)
    sfb = np.zeros(3)
    a = 0.5 * C
    ea = math.exp(-a)
    border_in_cut = False
    for s in range(n):
        i, j = ends[s, 0], ends[s, 1]
        px, py, qx, qy = V[i, 0], V[i, 1], V[j, 0], V[j, 1]
        if not _add_segment_moments(mom, px, py, qx, qy, a, ea, cut, ratio):
            near[n_near] = s
            n_near += 1
        L_px = math.hypot(X[j, 0] - X[i, 0], X[j, 1] - X[i, 1])
        _add_edge_sums(sg, sg2, sfb, px, py, qx, qy, L_px, fallback[s] > 0, C, tan_a0, cut)
        if not border_in_cut and (X[i, 0] <= 0 or X[i, 1] <= 0 or X[i, 0] >= w - 1 or X[i, 1] >= h - 1) \
                and px * px + py * py <= 1.0:
            border_in_cut = True
    return V, mom, near[:n_near], sg, sg2, sfb, border_in_cut, behind


@njit(cache=True, error_model="numpy")
def fit_plane(u, v, z, sel):
    """Least-squares plane z = a + b u + c v over the samples where sel (k,) bool:
    (3,) (normal equations about the samples' mean); the median, flat, where they do not
    span a plane (``contour._refine_space``)."""
    n = 0
    su = sv = sz = 0.0
    for k in range(z.shape[0]):
        if sel[k]:
            n += 1
            su += u[k]
            sv += v[k]
            sz += z[k]
    out = np.zeros(3)
    if n == 0:
        return out
    um, vm, zm = su / n, sv / n, sz / n
    a11 = a12 = a22 = b1 = b2 = 0.0
    for k in range(z.shape[0]):
        if sel[k]:
            du, dv, dz = u[k] - um, v[k] - vm, z[k] - zm
            a11 += du * du
            a12 += du * dv
            a22 += dv * dv
            b1 += du * dz
            b2 += dv * dz
    det = a11 * a22 - a12 * a12
    if n < 3 or det <= 1e-12 * (a11 * a22 + 1e-300):
        out[0] = _median(z[sel])
        return out
    b = (a22 * b1 - a12 * b2) / det
    c = (a11 * b2 - a12 * b1) / det
    out[0] = zm - b * um - c * vm
    out[1] = b
    out[2] = c
    return out


@njit(cache=True, error_model="numpy")
def refine_space(u, v, z, plane, noise, quantum, tilt_max, w, h, mad_quanta):
    """``contour._refine_space``, compiled: (plane (3,), noise)."""
    plane = plane.copy()
    prev = np.zeros(z.shape[0], np.bool_)
    near = np.zeros(z.shape[0], np.bool_)
    for it in range(3):
        band = 4 * noise + 2 * quantum
        same = it > 0
        cnt = 0
        for k in range(z.shape[0]):
            near[k] = abs(z[k] - (plane[0] + plane[1] * u[k] + plane[2] * v[k])) < band
            cnt += near[k]
            if near[k] != prev[k]:
                same = False
        if cnt < 3 or same:
            break  # too few, or the same samples as before: converged
        prev[:] = near
        plane = fit_plane(u, v, z, near)
        if abs(plane[1]) * w + abs(plane[2]) * h > tilt_max:
            plane[:] = 0.0
            plane[0] = _median(z[near])
        res = np.empty(cnt)
        m = 0
        for k in range(z.shape[0]):
            if near[k]:
                res[m] = z[k] - (plane[0] + plane[1] * u[k] + plane[2] * v[k])
                m += 1
        med = _median(res)
        noise = 1.4826 * _median(np.abs(res - med))
        if noise < mad_quanta * quantum:  # quantised: the MAD takes whole grey steps
            rms = math.sqrt(np.mean(res * res))  # a band of 4 deviations holds 99.99 %
            noise = rms if rms >= quantum else math.sqrt(max(rms * rms - quantum * quantum / 12, 0.0))
    return plane, noise


@njit(cache=True, error_model="numpy")
def edge_psf(img, bpix, n, window_max, pixel_var, dir_min):
    """``contour.edge_psf_sigma``, compiled: over up to n boundary pixels bpix (k, 2) (x, y)
    evenly spaced, at least window_max + 1 pixels from the image's border: (median sigma,
    the largest of the medians over four direction ranges holding at least dir_min and
    an eighth of the edges), pixels; (0, 0) without edges."""
    h, w = img.shape
    mg = window_max + 1
    inside = np.empty(bpix.shape[0], np.int64)
    k_in = 0
    for k in range(bpix.shape[0]):
        x, y = bpix[k, 0], bpix[k, 1]
        if x >= mg and x < w - mg and y >= mg and y < h - mg:
            inside[k_in] = k
            k_in += 1
    if k_in == 0:
        return 0.0, 0.0
    m = min(n, k_in)
    r = np.empty(m, np.int64)
    c = np.empty(m, np.int64)
    along_u = np.empty(m, np.bool_)
    cos2 = np.empty(m)
    gx = np.empty(m)
    gy = np.empty(m)
    step = (k_in - 1) / (m - 1) if m > 1 else 0.0
    for q in range(m):  # evenly spaced: np.linspace(0, k_in - 1, m), floored
        k = inside[k_in - 1 if q == m - 1 else int(q * step)]
        r[q], c[q] = bpix[k, 1], bpix[k, 0]
        gx[q] = float(img[r[q], c[q] + 1]) - float(img[r[q], c[q] - 1])
        gy[q] = float(img[r[q] + 1, c[q]]) - float(img[r[q] - 1, c[q]])
        g2 = gx[q] * gx[q] + gy[q] * gy[q]
        along_u[q] = abs(gx[q]) >= abs(gy[q])
        cos2[q] = (gx[q] * gx[q] if along_u[q] else gy[q] * gy[q]) / (g2 if g2 > 0 else 1.0)
    sig2, good = edge_spreads(img, r, c, along_u, cos2, 6, pixel_var)  # a first look, then a window to fit
    if good.any():
        W = int(min(max(math.ceil(4 * math.sqrt(max(_median(sig2[good]), 0.0))) + 2, 3), window_max))
        if W != 6:
            sig2, good = edge_spreads(img, r, c, along_u, cos2, W, pixel_var)
    if not good.any():
        return 0.0, 0.0
    sg = np.sqrt(np.maximum(sig2[good], 0.0))
    ang = np.empty(sg.shape[0], np.int64)
    g = 0
    for q in range(m):
        if good[q]:
            a = math.atan2(gy[q], gx[q]) % math.pi
            ang[g] = int(math.floor(a / (math.pi / 4) + 0.5)) % 4
            g += 1
    med = _median(sg)
    hi = -1.0
    for a in range(4):
        sel = sg[ang == a]
        if sel.shape[0] >= max(dir_min, sg.shape[0] // 8):
            hi = max(hi, _median(sel))
    return med, (hi if hi >= 0 else med)


@njit(cache=True, error_model="numpy")
def edge_spreads(img, r, c, along_u, cos2, W, pixel_var):
    """Per boundary pixel (r[k], c[k]): the variance across the edge (``contour.edge_psf_sigma``)
    from the profile of 2 W + 1 pixels along the row (along_u) or the column: the spread of
    its derivative on the space side of the derivative's peak, times cos2, less pixel_var.
    Returns (sig2 (n,), good (n,) bool)."""
    n = r.shape[0]
    h, w = img.shape
    sig2 = np.zeros(n)
    good = np.zeros(n, np.bool_)
    prof = np.empty(2 * W + 1)
    d = np.empty(2 * W)
    for k in range(n):
        for q in range(-W, W + 1):
            if along_u[k]:
                rr, cc = r[k], min(max(c[k] + q, 0), w - 1)
            else:
                rr, cc = min(max(r[k] + q, 0), h - 1), c[k]
            prof[q + W] = img[rr, cc]
        tot = 0.0
        for q in range(2 * W):
            d[q] = prof[q + 1] - prof[q]
            tot += d[q]
        if tot == 0.0 or cos2[k] <= 0.0:
            continue
        sgn = 1.0 if tot > 0 else -1.0  # rising towards the target
        jmax = 0
        for q in range(2 * W):
            d[q] *= sgn
            if d[q] > d[jmax]:
                jmax = q
        j = min(max(jmax, 1), 2 * W - 2)
        y0, y1, y2 = d[j - 1], d[j], d[j + 1]
        den = y0 - 2 * y1 + y2
        mu = (j - W + 0.5) + (0.5 * (y0 - y2) / den if den < 0 else 0.0)
        side = 1.0 if prof[2 * W] >= prof[0] else -1.0  # towards space from the peak: the darker side
        mass = 0.0
        mom = 0.0
        for q in range(2 * W):
            dist = ((q - W + 0.5) - mu) * side
            wgt = 1.0 if dist < -0.5 else (0.5 - dist if dist < 0.5 else 0.0)  # the peak's bin split
            mass += d[q] * wgt
            mom += d[q] * wgt * dist * dist
        if mass > 0:
            sig2[k] = mom / mass * cos2[k] - pixel_var
            good[k] = True
    return sig2, good


@njit(cache=True, error_model="numpy")
def threshold_plane(gray, b0, bu, bv, mask):
    """mask[r, c] = 1 where gray[r, c] > b0 + bu c + bv r (space's plane plus the
    threshold's offset), else 0; mask (h, w) uint8, any strides."""
    h, w = gray.shape
    for r in range(h):
        t = b0 + bv * r
        for c in range(w):
            mask[r, c] = gray[r, c] > t + bu * c


#: the sub-pixel crossings are needed in blocks of 2**FINE_SHIFT pixels (``boundary_segments``' fine)
FINE_SHIFT = 3


@njit(cache=True, inline="always", error_model="numpy")
def _crossing_id(xid, xs, n_x, r, c, kind):
    """The index of the crossing on the line of pixel centres from (r, c) along +u (kind
    0) or +v (kind 1), r, c >= -1: from ``xid`` ((H + 2, W + 2, 2) int32, -1 where none
    yet), or the next index n_x, its line written to ``xs`` (k, 3) (r, c, kind).
    Returns (index, the next free index)."""
    q = xid[r + 1, c + 1, kind]
    if q >= 0:
        return q, n_x
    xid[r + 1, c + 1, kind] = n_x
    xs[n_x, 0] = r
    xs[n_x, 1] = c
    xs[n_x, 2] = kind
    return n_x, n_x + 1


@njit(cache=True, error_model="numpy")
def boundary_segments(img, mask, bpix, table, saddle, half, j0, bgp, thr, fine, visited, xid):
    """Oriented boundary segments (target on the left) of marching squares over the cells
    around the boundary pixels ``bpix`` (n, 2) int (x, y), each cell once, each crossing
    once: the cells are walked first, naming the crossings each segment joins; then the
    crossings are placed (``_crossing``), in one loop of their own.

    img, mask : (H, W) image and its 0/1 mask (outside: space). table : (16, 2, 2) edge
    pairs per code (-1: none); saddle : the same with a lit centre. half, j0 : the area
    sums' half-window and the plateau's start (``_area_sum``). bgp : (3,) space's level
    as a plane b0 + b_u u + b_v v; thr : the mask's threshold above it.
    fine : (ceil(H / 2**FINE_SHIFT), ceil(W / 2**FINE_SHIFT)) uint8, 1 for the blocks whose
    crossings are placed to sub-pixel accuracy; elsewhere the pixels' midpoint serves.
    visited : (H + 1, W + 1) uint8 and xid : (H + 2, W + 2, 2) int32 scratch, all zero and
    all -1, left so.
    Returns P, Q (m, 2) in (u, v) pixels; fallback (m,) uint8: how many of the segment's
    two ends came from the fallback (thin parts, corners); the crossings X (k, 2) (u, v)
    pixels and ends (m, 2), the crossings each segment joins (P = X[ends[:, 0]]).
    """
    n = bpix.shape[0]
    ends = np.empty((8 * n, 2), np.int64)
    seen = np.empty(4 * n, np.int64)
    xs = np.empty((16 * n, 3), np.int64)  # at most 4 cells per pixel, 4 crossings per cell
    n_seen = 0
    n_x = 0
    ids = np.empty(4, np.int64)
    m = 0
    for k in range(n):
        for di in range(-1, 1):
            for dj in range(-1, 1):
                i = bpix[k, 1] + di
                j = bpix[k, 0] + dj
                if visited[i + 1, j + 1]:
                    continue
                visited[i + 1, j + 1] = 1
                seen[n_seen] = (i + 1) * visited.shape[1] + (j + 1)
                n_seen += 1
                b0 = _bit(mask, i, j)
                b1 = _bit(mask, i, j + 1)
                b2 = _bit(mask, i + 1, j + 1)
                b3 = _bit(mask, i + 1, j)
                code = b0 | (b1 << 1) | (b2 << 2) | (b3 << 3)
                if code == 0 or code == 15:
                    continue
                if b0 != b1:  # row i, from (i, j) along +u
                    ids[0], n_x = _crossing_id(xid, xs, n_x, i, j, 0)
                if b1 != b2:  # column j + 1, from (i, j + 1) along +v
                    ids[1], n_x = _crossing_id(xid, xs, n_x, i, j + 1, 1)
                if b3 != b2:  # row i + 1
                    ids[2], n_x = _crossing_id(xid, xs, n_x, i + 1, j, 0)
                if b0 != b3:  # column j
                    ids[3], n_x = _crossing_id(xid, xs, n_x, i, j, 1)
                tab = table
                if code == 5 or code == 10:
                    centre = 0.25 * (_px(img, i, j, bgp) + _px(img, i, j + 1, bgp) + _px(img, i + 1, j, bgp)
                                     + _px(img, i + 1, j + 1, bgp))
                    if centre - _bg(bgp, i, j) > thr:
                        tab = saddle
                for s in range(2):
                    e_from = tab[code, s, 0]
                    if e_from < 0:
                        continue
                    ends[m, 0] = ids[e_from]
                    ends[m, 1] = ids[tab[code, s, 1]]
                    m += 1
    # the crossings, each once
    X = np.empty((n_x, 2))
    bad = np.empty(n_x, np.uint8)
    h, w = img.shape
    for q in range(n_x):
        r, c, kind = xs[q, 0], xs[q, 1], xs[q, 2]
        dr, dc = kind, 1 - kind
        if fine[min(max(r, 0), h - 1) >> FINE_SHIFT, min(max(c, 0), w - 1) >> FINE_SHIFT]:
            a, x, ok = _crossing(img, r, c, dr, dc, half, j0, bgp, thr)
        else:
            a, x, ok = 0.5, 0.0, True
        X[q, 0] = c + a * dc + x * dr
        X[q, 1] = r + a * dr + x * dc
        bad[q] = 0 if ok else 1
        xid[r + 1, c + 1, kind] = -1
    P = np.empty((m, 2))
    Q = np.empty((m, 2))
    fb = np.empty(m, np.uint8)
    for k in range(m):
        P[k, 0] = X[ends[k, 0], 0]
        P[k, 1] = X[ends[k, 0], 1]
        Q[k, 0] = X[ends[k, 1], 0]
        Q[k, 1] = X[ends[k, 1], 1]
        fb[k] = bad[ends[k, 0]] + bad[ends[k, 1]]
    flat = visited.ravel()
    for k in range(n_seen):
        flat[seen[k]] = 0
    return P, Q, fb, X, ends[:m]


@njit(cache=True, inline="always", error_model="numpy")
def _add_segment_moments(out, px, py, qx, qy, a, ea, cut, ratio):
    """``segment_moments_fast``' work on one segment (px, py) -> (qx, qy): its moments
    added to out (3,); False (nothing added) where it is left to the exact path."""
    dx, dy = qx - px, qy - py
    A = dx * dx + dy * dy
    if A == 0.0:
        return True
    t = min(max(-(px * dx + py * dy) / A, 0.0), 1.0)  # nearest point to the origin
    cx, cy = px + t * dx, py + t * dy
    if A >= ratio * ratio * (cx * cx + cy * cy):
        return False  # the whole segment goes to the exact path
    # pieces [s0, s1] of the edge inside / outside the unit circle
    s_split0, s_split1 = 1.0, 1.0
    if cut:
        B = px * dx + py * dy
        Cc = px * px + py * py - 1.0
        disc = B * B - A * Cc
        if disc > 0.0:
            sq = math.sqrt(disc)
            s_split0 = min(max((-B - sq) / A, 0.0), 1.0)
            s_split1 = min(max((-B + sq) / A, 0.0), 1.0)
    bounds = (0.0, s_split0, s_split1, 1.0)
    for piece in range(3):
        s0, s1 = bounds[piece], bounds[piece + 1]
        if s1 <= s0:
            continue
        x0, y0 = px + s0 * dx, py + s0 * dy
        x1, y1 = px + s1 * dx, py + s1 * dy
        ex, ey = x1 - x0, y1 - y0
        dtheta = math.atan2(x0 * y1 - y0 * x1, x0 * x1 + y0 * y1)
        mx, my = 0.5 * (x0 + x1), 0.5 * (y0 + y1)
        if cut and mx * mx + my * my > 1.0:
            out[0] += -ea / (2 * a) * ey
            out[1] += ea / (2 * a) * ex
            out[2] += (1.0 - ea) / (2 * a) * dtheta
            continue
        cr = x0 * ey - y0 * ex
        Ie = 0.0
        Iez = 0.0
        for q in range(3):
            xs = x0 + _GL_S[q] * ex
            ys = y0 + _GL_S[q] * ey
            r2 = xs * xs + ys * ys
            g = math.exp(-a * r2)
            Ie += _GL_W[q] * g
            Iez += _GL_W[q] * g / r2
        out[0] += -ey * Ie / (2 * a)
        out[1] += ex * Ie / (2 * a)
        out[2] += (dtheta - cr * Iez) / (2 * a)
    return True


@njit(cache=True, error_model="numpy")
def segment_moments_fast(P, Q, a, cut, ratio):
    """[Int xi g, Int eta g, Int g] (g = exp(-a r^2)) of oriented segments P->Q (n, 2),
    normalised plane, as estimator.method3.segment_moments, for short pieces: each edge is
    split at the unit circle (cut), pieces outside take the frozen closed form, pieces
    inside whose length is below ``ratio`` times their distance to the origin take 3-point
    Gauss-Legendre (relative error ~ratio^6), the rest are returned for the exact formula.

    Returns (moments (3,), near (k,) indices into P of segments left to the exact path).
    """
    out = np.zeros(3)
    near = np.empty(P.shape[0], np.int64)
    n_near = 0
    ea = math.exp(-a)
    for k in range(P.shape[0]):
        if not _add_segment_moments(out, P[k, 0], P[k, 1], Q[k, 0], Q[k, 1], a, ea, cut, ratio):
            near[n_near] = k
            n_near += 1
    return out, near[:n_near]


@njit(cache=True, inline="always", error_model="numpy")
def _line_fit(x, a, m):
    """a = p + q x over the first m entries: p, q, residual sigma, sigma of p."""
    sx = sy = sxx = sxy = 0.0
    for k in range(m):
        sx += x[k]
        sy += a[k]
        sxx += x[k] * x[k]
        sxy += x[k] * a[k]
    det = m * sxx - sx * sx
    if abs(det) <= 1e-300:
        det = math.inf
    q = (m * sxy - sx * sy) / det
    p = (sy - q * sx) / max(m, 1)
    ss = 0.0
    for k in range(m):
        r = a[k] - p - q * x[k]
        ss += r * r
    sig = math.sqrt(ss / max(m - 2, 1))
    return p, q, sig, sig * math.sqrt(max(sxx / det, 0.0))


@njit(cache=True, error_model="numpy")
def depth_profile_fits(e, a, ok, var_e, windows, iterations):
    """``estimator.offset._fit_profiles`` for every row of e, a, ok, var_e (n, m) and every
    window (the first ``windows[j]`` samples): out (n, len(windows), 4) = a0, rho (0: a
    sharp edge), residual sigma, a0's sigma (NaN where fewer than 2 samples), and the
    samples used (n, len(windows))."""
    n, m = e.shape
    nw = windows.shape[0]
    out = np.full((n, nw, 4), np.nan)
    counts = np.zeros((n, nw), np.int64)
    ee = np.empty(m)
    aa = np.empty(m)
    vv = np.empty(m)
    ss = np.empty(m)
    for i in range(n):
        for j in range(nw):
            c = 0
            for k in range(min(windows[j], m)):
                if ok[i, k]:
                    ee[c] = e[i, k]
                    aa[c] = a[i, k]
                    vv[c] = var_e[i, k]
                    ss[c] = math.sqrt(max(e[i, k], 0.0))
                    c += 1
            counts[i, j] = c
            if c < 2:
                continue
            p_r, q_r, sig_r, psig_r = _line_fit(ss, aa, c)
            p_e, q_e, sig_e, psig_e = _line_fit(ee, aa, c)
            a0, rho = p_r, max(0.5 * q_r * q_r, 1e-6)
            M00 = M01 = M11 = 0.0
            det = math.inf
            for _ in range(iterations):
                M00 = M01 = M11 = b0 = b1 = 0.0
                for k in range(c):
                    root = math.sqrt(max(2 * rho * ee[k] - ee[k] * ee[k], 1e-18))
                    r = aa[k] - (a0 - root + 0.5 * rho * rho / root**3 * vv[k])
                    J1 = -ee[k] / root
                    M00 += 1.0
                    M01 += J1
                    M11 += J1 * J1
                    b0 += r
                    b1 += J1 * r
                det = M00 * M11 - M01 * M01
                if abs(det) <= 1e-300:
                    det = math.inf
                a0 = a0 + (M11 * b0 - M01 * b1) / det
                rho = max(rho + (M00 * b1 - M01 * b0) / det, 1e-6)
            sq = 0.0
            for k in range(c):
                root = math.sqrt(max(2 * rho * ee[k] - ee[k] * ee[k], 1e-18))
                r = aa[k] - (a0 - root + 0.5 * rho * rho / root**3 * vv[k])
                sq += r * r
            sig_c = math.sqrt(sq / max(c - 2, 1))
            psig_c = sig_c * math.sqrt(max(M11 / det, 0.0))
            if q_r < 0 and sig_c < sig_e and c >= 3:
                out[i, j, 0], out[i, j, 1], out[i, j, 2], out[i, j, 3] = a0, rho, sig_c, psig_c
            else:
                out[i, j, 0], out[i, j, 1], out[i, j, 2], out[i, j, 3] = p_e, 0.0, sig_e, psig_e
    return out, counts


@njit(cache=True, error_model="numpy")
def rim_median(idx, near, rho):
    """``estimator.offset._smooth_along``'s medians: for each row of neighbour indices idx
    (n, k) (``near`` where within reach), the median of their positive rho where they are
    most of the neighbours, else 0."""
    n, k = idx.shape
    out = np.zeros(n)
    buf = np.empty(k)
    for i in range(n):
        c = 0
        m = 0
        for j in range(k):
            if near[i, j]:
                m += 1
                r = rho[idx[i, j]]
                if r > 0:
                    buf[c] = r
                    c += 1
        if 2 * c > m:
            out[i] = _median(buf[:c])
    return out
