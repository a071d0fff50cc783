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
        mx = 0.5 * (P_n[k, 0] + Q_n[k, 0])
        my = 0.5 * (P_n[k, 1] + Q_n[k, 1])
        r2 = mx * mx + my * my
        if (cut and r2 > 1.0) or L_px[k] <= 0.0:
            continue
        dx = Q_n[k, 0] - P_n[k, 0]
        dy = Q_n[k, 1] - P_n[k, 1]
        e = math.exp(-0.5 * C * r2) * (dx * dx + dy * dy) / L_px[k]
        g0, g1, g2 = tan_a0 * mx * e, tan_a0 * my * e, e
        sg[0] += g0
        sg[1] += g1
        sg[2] += g2
        sg2[0] += g0 * g0
        sg2[1] += g1 * g1
        sg2[2] += g2 * g2
        if fallback[k]:
            sfb[0] += abs(g0)
            sfb[1] += abs(g1)
            sfb[2] += abs(g2)
    return sg, sg2, sfb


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
        out[0] = np.median(z[sel])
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
            plane[0] = np.median(z[near])
        res = np.empty(cnt)
        m = 0
        for k in range(z.shape[0]):
            if near[k]:
                res[m] = z[k] - (plane[0] + plane[1] * u[k] + plane[2] * v[k])
                m += 1
        med = np.median(res)
        noise = 1.4826 * np.median(np.abs(res - med))
        if noise < mad_quanta * quantum:  # quantised: the MAD takes whole grey steps
            rms = math.sqrt(np.mean(res * res))  # a band of 4 deviations holds 99.99 %
            noise = rms if rms >= quantum else math.sqrt(max(rms * rms - quantum * quantum / 12, 0.0))
    return plane, noise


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


#: entries of the crossings' cache (a power of 2): direct-mapped, small enough to stay in cache
MEMO_SIZE = 1 << 13


@njit(cache=True, inline="always", error_model="numpy")
def _memo_crossing(keys, store, kind, img, r, c, dr, dc, half, j0, bgp, thr):
    """``_crossing`` of the line of pixel centres from (r, c) along +u (kind 0) or +v
    (kind 1), kept in a small direct-mapped cache (keys (MEMO_SIZE,), store (MEMO_SIZE, 3)):
    the two cells that share a crossing are met one after the other along the contour, so
    the second reads it; a collision only costs a recomputation."""
    key = ((r + 2) * (img.shape[1] + 4) + (c + 2)) * 2 + kind
    slot = (key * 2654435761) & (MEMO_SIZE - 1)
    if keys[slot] == key:
        return store[slot, 0], store[slot, 1], store[slot, 2] > 0.0
    a, x, ok = _crossing(img, r, c, dr, dc, half, j0, bgp, thr)
    keys[slot] = key
    store[slot, 0] = a
    store[slot, 1] = x
    store[slot, 2] = 1.0 if ok else 0.0
    return a, x, ok


@njit(cache=True, error_model="numpy")
def boundary_segments(img, mask, bpix, table, saddle, half, j0, bgp, thr, visited):
    """Oriented boundary segments (target on the left) of marching squares over the cells
    around the boundary pixels ``bpix`` (n, 2) int (x, y), each cell once, a crossing two
    cells share mostly once (``_memo_crossing``).

    img, mask : (H, W) image and its 0/1 mask (outside: space). table : (16, 2, 2) edge
    pairs per code (-1: none); saddle : the same with a lit centre. half, j0 : the area
    sums' half-window and the plateau's start (``_area_sum``). bgp : (3,) space's level
    as a plane b0 + b_u u + b_v v; thr : the mask's threshold above it.
    visited : (H + 1, W + 1) uint8 scratch, all zero, left all zero.
    Returns P, Q (m, 2) in (u, v) pixels, and fallback (m,) uint8: how many of the
    segment's two ends came from the fallback (thin parts, corners).
    """
    n = bpix.shape[0]
    P = np.empty((8 * n, 2))
    Q = np.empty((8 * n, 2))
    fb = np.empty(8 * n, np.uint8)
    seen = np.empty(4 * n, np.int64)
    keys = np.full(MEMO_SIZE, -1, np.int64)
    store = np.empty((MEMO_SIZE, 3))
    n_seen = 0
    pts = np.empty((4, 2))
    bad = np.zeros(4, np.uint8)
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
                    a, x, ok = _memo_crossing(keys, store, 0, img, i, j, 0, 1, half, j0, bgp, thr)
                    pts[0, 0] = j + a
                    pts[0, 1] = i + x
                    bad[0] = 0 if ok else 1
                if b1 != b2:  # column j + 1, from (i, j + 1) along +v
                    a, x, ok = _memo_crossing(keys, store, 1, img, i, j + 1, 1, 0, half, j0, bgp, thr)
                    pts[1, 0] = j + 1 + x
                    pts[1, 1] = i + a
                    bad[1] = 0 if ok else 1
                if b3 != b2:  # row i + 1
                    a, x, ok = _memo_crossing(keys, store, 0, img, i + 1, j, 0, 1, half, j0, bgp, thr)
                    pts[2, 0] = j + a
                    pts[2, 1] = i + 1 + x
                    bad[2] = 0 if ok else 1
                if b0 != b3:  # column j
                    a, x, ok = _memo_crossing(keys, store, 1, img, i, j, 1, 0, half, j0, bgp, thr)
                    pts[3, 0] = j + x
                    pts[3, 1] = i + a
                    bad[3] = 0 if ok else 1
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
                    e_to = tab[code, s, 1]
                    P[m, 0] = pts[e_from, 0]
                    P[m, 1] = pts[e_from, 1]
                    Q[m, 0] = pts[e_to, 0]
                    Q[m, 1] = pts[e_to, 1]
                    fb[m] = bad[e_from] + bad[e_to]
                    m += 1
    flat = visited.ravel()
    for k in range(n_seen):
        flat[seen[k]] = 0
    return P[:m], Q[:m], fb[:m]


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
        px, py = P[k, 0], P[k, 1]
        dx, dy = Q[k, 0] - px, Q[k, 1] - py
        A = dx * dx + dy * dy
        if A == 0.0:
            continue
        t = min(max(-(px * dx + py * dy) / A, 0.0), 1.0)  # nearest point to the origin
        cx, cy = px + t * dx, py + t * dy
        if A >= ratio * ratio * (cx * cx + cy * cy):
            near[n_near] = k  # the whole segment goes to the exact path
            n_near += 1
            continue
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
            s = np.sort(buf[:c])
            out[i] = 0.5 * (s[(c - 1) // 2] + s[c // 2])
    return out
