"""Compiled loops of ``estimator.offset`` (numba): the fits of the depth image's profiles
across the rim (``depth_profile_fits``) and their smoothing along it (``rim_median``)."""

from __future__ import annotations

import math

import numpy as np

from ibs_force.estimator._jit import njit
from ibs_force.estimator._shared_kernels import _median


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
