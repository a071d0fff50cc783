"""Compiled loops of ``estimator.method3`` (numba): the silhouette's moments of the beam's
Gaussian by short segments (``segment_moments_fast``) and its edge sensitivity sums
(``edge_sums``); their per-segment work is inlined into ``_camera_kernels.apex_outline``
too."""

from __future__ import annotations

import math

import numpy as np

from ibs_force.estimator._jit import njit

# Gauss-Legendre, 3 points on [0, 1]
_GL_S = np.array([0.5 - 0.5 * math.sqrt(0.6), 0.5, 0.5 + 0.5 * math.sqrt(0.6)])
_GL_W = np.array([5.0 / 18.0, 8.0 / 18.0, 5.0 / 18.0])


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
        _add_edge_sums(sg, sg2, sfb, P_n[k, 0], P_n[k, 1], Q_n[k, 0], Q_n[k, 1], L_px[k], fallback[k], C, tan_a0, cut)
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
