"""Compiled loop of ``estimator.wide_edges``: each segment's edge transition measured
across it (``transition_excess``)."""

from __future__ import annotations

import numpy as np

from ibs_force.estimator._contour_kernels import _bg
from ibs_force.estimator._jit import njit

#: pixels beyond the area sums' window on the target's side that its level is fitted to
#: (a straight line: shading)
PLATEAU_PX = 3


@njit(cache=True, error_model="numpy")
def _transition(img, plane, u0, v0, su, sv, half, a, b, lo, hi, noise, c):
    """The coverage's fall across the window of 2 half + 1 pixels from (u0, v0) outwards
    (step (su, sv)), the target's level the line a + b j held within [lo, hi] (where the
    line itself falls to space's, its value at the window's inner end): the fall's
    variance about its mean, px^2, and that figure's noise variance (NaN, 0 where the
    coverage falls by under half). ``c``: scratch (2 half + 1,)."""
    m_win = 2 * half + 1
    lev_min = 1e300
    for q in range(m_win):
        j = q - half
        uu, vv = u0 + su * j, v0 + sv * j
        level = min(max(a + b * j, lo), hi)
        if level <= 0:
            level = a + b * (-half)
        lev_min = min(lev_min, level)
        c[q] = (float(img[vv, uu]) - _bg(plane, vv, uu)) / level
    s0 = 0.0
    s1 = 0.0
    for q in range(m_win - 1):
        d = c[q] - c[q + 1]
        s0 += d
        s1 += d * (q + 0.5)
    if s0 < 0.5:
        return np.nan, 0.0
    mu = s1 / s0
    s2 = 0.0
    for q in range(m_win - 1):
        x = q + 0.5 - mu
        s2 += (c[q] - c[q + 1]) * x * x
    W2 = s2 / s0
    vd = 2.0 * (noise / lev_min) ** 2  # a fall's noise variance
    vw = 0.0
    for q in range(m_win - 1):
        x = q + 0.5 - mu
        t = (x * x - W2) / s0
        vw += t * t * vd
    return W2, vw


@njit(cache=True, error_model="numpy")
def transition_excess(img, mask, P_px, Q_px, half, plane, psf_var, pixel_var, noise):
    """Per segment P_px -> Q_px (n, 2) pixels (target on the left): how much wider the edge's
    transition is than a step blurred by the PSF, px^2, and that figure's noise variance.

    Along the row or the column nearer the segment's normal, through the pixel nearest
    its midpoint, the window of 2 half + 1 pixels is read from the target's side out,
    with PLATEAU_PX pixels beyond it on the target's side (the target's level there, a
    straight line) and one on space's: each pixel's coverage (its value less space's plane
    ``plane`` (b0, b_u, b_v), over the target's level), the coverage's fall from pixel to pixel, and that
    fall's variance about its mean (signed weights: noise adds no bias), times cos^2 of
    the angle between the line and the normal, less psf_var and pixel_var (what a step's
    transition shows). The level is taken two ways, the line carried across the window and
    the line held within its PLATEAU_PX pixels' range (facets darkening towards a limb:
    carried on, the line falls towards space's and hides the transition's width), and the
    larger excess kept. NaN where the line does not run from the mask's target into its
    space, or the target's level is not above space. noise: the pixels' noise sigma
    (image units). Returns (excess (n,), variance (n,), slope (n,), its variance (n,),
    further (n,)): slope, the fitted level's rise per pixel towards the edge along its
    normal over the level at the window's inner end (``wide_edges.limb_shift_factor``);
    further, the same from the PLATEAU_PX pixels further in to the plateau's; NaN where the
    line is not above space there, or those pixels are not the mask's."""
    h, w = img.shape
    n = P_px.shape[0]
    out = np.full(n, np.nan)
    var = np.full(n, np.nan)
    slope = np.full(n, np.nan)
    slope_var = np.full(n, np.nan)
    further = np.full(n, np.nan)
    m_win = 2 * half + 1
    c = np.empty(m_win)
    for k in range(n):
        tx, ty = Q_px[k, 0] - P_px[k, 0], Q_px[k, 1] - P_px[k, 1]
        L = np.hypot(tx, ty)
        if L <= 0:
            continue
        nx, ny = -ty / L, tx / L  # into the target
        along_u = abs(nx) >= abs(ny)
        du, dv = (1, 0) if along_u else (0, 1)
        sgn = -1 if (nx if along_u else ny) > 0 else 1  # outwards: from the target to space
        cos2 = nx * nx if along_u else ny * ny
        u0 = int(np.floor(0.5 * (P_px[k, 0] + Q_px[k, 0]) + 0.5))
        v0 = int(np.floor(0.5 * (P_px[k, 1] + Q_px[k, 1]) + 0.5))
        j_lo = -half - PLATEAU_PX
        j_hi = half + 1
        ua, va = u0 + sgn * du * j_lo, v0 + sgn * dv * j_lo
        ub, vb = u0 + sgn * du * j_hi, v0 + sgn * dv * j_hi
        if min(ua, ub) < 0 or min(va, vb) < 0 or max(ua, ub) >= w or max(va, vb) >= h:
            continue
        if mask[va, ua] == 0 or mask[vb, ub] != 0:
            continue
        # the target's level: a line through the PLATEAU_PX pixels beyond the window
        sj = 0.0
        sjj = 0.0
        sv = 0.0
        svj = 0.0
        p_lo = 1e300
        p_hi = -1e300
        for jj in range(PLATEAU_PX):
            j = j_lo + jj
            uu, vv = u0 + sgn * du * j, v0 + sgn * dv * j
            val = float(img[vv, uu]) - _bg(plane, vv, uu)
            p_lo = min(p_lo, val)
            p_hi = max(p_hi, val)
            sj += j
            sjj += j * j
            sv += val
            svj += val * j
        b = (PLATEAU_PX * svj - sj * sv) / (PLATEAU_PX * sjj - sj * sj)
        a = (sv - b * sj) / PLATEAU_PX
        line_ok = a + b * (-half) > 0
        # the level's slope towards the edge over the level at the window's end, along the normal,
        # and the slope on to PLATEAU_PX pixels further in (a limb's shading goes on rising
        # there; a second edge's or the blur's tail does not), where those are the target's too
        uf, vf = u0 + sgn * du * (j_lo - PLATEAU_PX), v0 + sgn * dv * (j_lo - PLATEAU_PX)
        if line_ok and 0 <= uf < w and 0 <= vf < h and mask[vf, uf] != 0:
            lev_in = a + b * (-half)
            sf = 0.0
            for jj in range(PLATEAU_PX):
                j = j_lo - PLATEAU_PX + jj
                uu, vv = u0 + sgn * du * j, v0 + sgn * dv * j
                sf += float(img[vv, uu]) - _bg(plane, vv, uu)
            scale = np.sqrt(cos2) / lev_in
            slope[k] = b * scale
            slope_var[k] = noise * noise / ((PLATEAU_PX * sjj - sj * sj) / PLATEAU_PX) * scale * scale
            further[k] = (sv - sf) / (PLATEAU_PX * PLATEAU_PX) * scale
        # the level two ways: the line as fitted, and the line held within the plateau's own
        # range (a face's shading beyond the window does not go on across it: a limb's facets);
        # the wider transition of the two is taken
        for clip in range(2):
            if (clip == 0 and not line_ok) or (clip == 1 and p_lo <= 0):
                continue
            lo, hi = (p_lo, p_hi) if clip == 1 else (-np.inf, np.inf)
            W2, vw = _transition(img, plane, u0, v0, sgn * du, sgn * dv, half, a, b, lo, hi, noise, c)
            ex = W2 * cos2 - psf_var - pixel_var
            if np.isfinite(W2) and (np.isnan(out[k]) or ex > out[k]):
                out[k] = ex
                var[k] = vw * cos2 * cos2
    return out, var, slope, slope_var, further
