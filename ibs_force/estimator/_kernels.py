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
def _px(img, r, c, bg):
    """Pixel value, background outside the image."""
    if r < 0 or c < 0 or r >= img.shape[0] or c >= img.shape[1]:
        return bg
    return float(img[r, c])


@njit(cache=True, inline="always", error_model="numpy")
def _bit(mask, r, c):
    if r < 0 or c < 0 or r >= mask.shape[0] or c >= mask.shape[1]:
        return 0
    return 1 if mask[r, c] else 0


@njit(cache=True, inline="always", error_model="numpy")
def _area_edge(img, r, c, dr, dc, half, bg, thr, slope_floor):
    """Edge position on the line through pixel (r, c) with step (dr, dc): the sum over
    2 half + 1 pixels of each pixel's coverage, the target's level modelled as linear along
    the line from the two pixels at the window's bright end (shading) where their difference
    exceeds slope_floor (noise). (offset, ok)."""
    v0 = _px(img, r - (half + 1) * dr, c - (half + 1) * dc, bg)
    v1 = _px(img, r + (half + 1) * dr, c + (half + 1) * dc, bg)
    lo_fg = v0 >= v1
    sgn = 1 if lo_fg else -1  # from the bright end towards the edge
    fg = v0 if lo_fg else v1
    far = v1 if lo_fg else v0
    contrast = fg - bg
    if not (fg > thr and far < thr and far - bg < 0.5 * contrast):
        return 0.0, False
    nxt = _px(img, r - half * sgn * dr, c - half * sgn * dc, bg)
    slope = nxt - fg  # change of the target's level per pixel towards the edge
    if abs(slope) > 0.25 * contrast or abs(slope) < slope_floor:
        slope = 0.0  # not a plateau (second edge, thin part), or within the noise
    s = 0.0
    for k in range(-half, half + 1):  # k counts from the bright end's side
        level = contrast + (k + half + 1) * slope
        if level <= 0.0:
            return 0.0, False
        s += (_px(img, r + sgn * k * dr, c + sgn * k * dc, bg) - bg) / level
    e = s - (half + 0.5)
    return (e if lo_fg else -e), True


@njit(cache=True, error_model="numpy")
def _crossing(img, r, c, dr, dc, half, slide, bg, thr, slope_floor):
    """Offset along (dr, dc) from pixel (r, c) where the edge crosses the line of pixel
    centres between (r, c) and (r + dr, c + dc) (see estimator.contour)."""
    ar, ac = dc, dr  # across the line
    I1 = _px(img, r, c, bg)
    I2 = _px(img, r + dr, c + dc, bg)
    a1 = I1 > thr
    step = abs(I1 - I2)
    lin = (I1 - thr) / step if a1 else 1.0 - (I2 - thr) / step
    g_across = 0.25 * abs(_px(img, r + ar, c + ac, bg) - _px(img, r - ar, c - ac, bg)
                          + _px(img, r + dr + ar, c + dc + ac, bg) - _px(img, r + dr - ar, c + dc - ac, bg))
    if step >= g_across:
        if a1:
            e, ok = _area_edge(img, r, c, dr, dc, half, bg, thr, slope_floor)
            return e if ok else lin
        e, ok = _area_edge(img, r + dr, c + dc, dr, dc, half, bg, thr, slope_floor)
        return e + 1.0 if ok else lin
    x1, ok1 = _area_edge(img, r, c, ar, ac, half, bg, thr, slope_floor)
    x2, ok2 = _area_edge(img, r + dr, c + dc, ar, ac, half, bg, thr, slope_floor)
    if ok1 and ok2 and x2 != x1:
        t = -x1 / (x2 - x1)
        return min(max(t, -slide), 1.0 + slide)
    return lin


@njit(cache=True, error_model="numpy")
def boundary_segments(img, mask, bpix, table, saddle, half, slide, bg, thr, slope_floor, visited):
    """Oriented boundary segments (target on the left) of marching squares over the cells
    around the boundary pixels ``bpix`` (n, 2) int (x, y), each cell once.

    img, mask : (H, W) image and its 0/1 mask (outside: background). table : (16, 2, 2) edge
    pairs per code (-1: none); saddle : the same with a lit centre. visited : (H + 1, W + 1)
    uint8 scratch, all zero, left all zero. Returns P, Q (m, 2) in (u, v) pixels.
    """
    n = bpix.shape[0]
    P = np.empty((8 * n, 2))
    Q = np.empty((8 * n, 2))
    seen = np.empty(4 * n, np.int64)
    n_seen = 0
    pts = np.empty((4, 2))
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
                if b0 != b1:
                    pts[0, 0] = j + _crossing(img, i, j, 0, 1, half, slide, bg, thr, slope_floor)
                    pts[0, 1] = i
                if b1 != b2:
                    pts[1, 0] = j + 1
                    pts[1, 1] = i + _crossing(img, i, j + 1, 1, 0, half, slide, bg, thr, slope_floor)
                if b3 != b2:
                    pts[2, 0] = j + _crossing(img, i + 1, j, 0, 1, half, slide, bg, thr, slope_floor)
                    pts[2, 1] = i + 1
                if b0 != b3:
                    pts[3, 0] = j
                    pts[3, 1] = i + _crossing(img, i, j, 1, 0, half, slide, bg, thr, slope_floor)
                tab = table
                if code == 5 or code == 10:
                    centre = 0.25 * (_px(img, i, j, bg) + _px(img, i, j + 1, bg) + _px(img, i + 1, j, bg)
                                     + _px(img, i + 1, j + 1, bg))
                    if centre > thr:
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
                    m += 1
    flat = visited.ravel()
    for k in range(n_seen):
        flat[seen[k]] = 0
    return P[:m], Q[:m]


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
