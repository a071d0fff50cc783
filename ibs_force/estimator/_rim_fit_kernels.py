"""Compiled fits of ``estimator.offset``'s depth profiles across the rim (numba), each over
the whole outline at once: every row's fits over the given windows (``depth_profile_fits``),
and from the longest window down to the first accepted (``chosen_profile_fits``). A row's
valid samples are gathered once (``_fit_samples``); every window fits the first of them.
Sums run in sample order, so the results do not depend on how the loops are compiled."""

from __future__ import annotations

import math

import numpy as np

from ibs_force.estimator._jit import njit


@njit(cache=True, inline="always", error_model="numpy")
def _line(sx, sy, sxx, sxy, m):
    """a = p + q x from the sums of x, a, x^2, x a over m samples: p, q and the
    determinant m sxx - sx^2 (inf where it vanishes)."""
    det = m * sxx - sx * sx
    if abs(det) <= 1e-300:
        det = math.inf
    q = (m * sxy - sx * sy) / det
    p = (sy - q * sx) / max(m, 1)
    return p, q, det


@njit(cache=True, error_model="numpy")
def _row_samples(e, a, ok, var_e, i, m, ee, aa, vv):
    """Row i's valid samples among its first m, in order, into ee, aa, vv (m,) each;
    returns how many. A window of w samples fits the first (number valid among the
    row's first w) of them."""
    c = 0
    for k in range(min(m, e.shape[1])):
        if ok[i, k]:
            ee[c] = e[i, k]
            aa[c] = a[i, k]
            vv[c] = var_e[i, k]
            c += 1
    return c


@njit(cache=True, error_model="numpy")
def _fit_samples(e, a, ok, var_e, i, m, ee, aa, vv, ss):
    """``_row_samples``, and the square root of each e (at least 0) into ss (m,)."""
    c = _row_samples(e, a, ok, var_e, i, m, ee, aa, vv)
    for k in range(c):
        ss[k] = math.sqrt(max(ee[k], 0.0))
    return c


@njit(cache=True, inline="always", error_model="numpy")
def _circle(a0, rho, e, var_e):
    """The rim's circle a = a0 - sqrt(2 rho e - e^2) with the footprint's term (rho^2 /
    root^3 var_e / 2) at one sample (e, var_e): (a, root), root = sqrt(2 rho e - e^2)
    (at least 1e-9)."""
    root = math.sqrt(max(2 * rho * e - e * e, 1e-18))
    return a0 - root + 0.5 * rho * rho / root**3 * var_e, root


@njit(cache=True, inline="always", error_model="numpy")
def _residuals(ee, aa, vv, c, a0, rho, rr, jj):
    """The rim's circle (``_circle``) at the first c samples: residuals into rr, d/d rho
    into jj (c,) (a loop without sums: the compiler runs it several samples at a time)."""
    for k in range(c):
        a, root = _circle(a0, rho, ee[k], vv[k])
        rr[k] = aa[k] - a
        jj[k] = -ee[k] / root


@njit(cache=True, error_model="numpy")
def _window_fit(ee, aa, vv, ss, c, iterations, rr, jj, out):
    """The fits over the first c >= 2 samples of ee, aa, vv, ss (``_fit_samples``) into
    out (4,): a0, rho, residual sigma, a0's sigma. The sharp edge a = p + q e, and the
    rim's circle by ``iterations`` Gauss-Newton steps from the sqrt profile a0 - k sqrt(e)
    where that falls inwards (k > 0) over 3 samples or more; the circle where its
    residual is the smaller. rr, jj: scratch (m,). Sums in sample order (the results do
    not depend on how the loops are compiled)."""
    sx = sy = sxx = sxy = 0.0  # the sqrt profile's (sy shared)
    tx = txx = txy = 0.0  # the edge's
    for k in range(c):
        sx += ss[k]
        sy += aa[k]
        sxx += ss[k] * ss[k]
        sxy += ss[k] * aa[k]
        tx += ee[k]
        txx += ee[k] * ee[k]
        txy += ee[k] * aa[k]
    p_r, q_r, _ = _line(sx, sy, sxx, sxy, c)
    p_e, q_e, det_e = _line(tx, sy, txx, txy, c)
    sq = 0.0
    for k in range(c):
        r = aa[k] - p_e - q_e * ee[k]
        sq += r * r
    sig_e = math.sqrt(sq / max(c - 2, 1))
    out[0], out[1], out[2], out[3] = p_e, 0.0, sig_e, sig_e * math.sqrt(max(txx / det_e, 0.0))
    if not (q_r < 0 and c >= 3):
        return
    a0, rho = p_r, max(0.5 * q_r * q_r, 1e-6)
    M11 = 0.0
    det = math.inf
    for _ in range(iterations):
        _residuals(ee, aa, vv, c, a0, rho, rr, jj)
        M01 = M11 = b0 = b1 = 0.0
        for k in range(c):
            M01 += jj[k]
            M11 += jj[k] * jj[k]
            b0 += rr[k]
            b1 += jj[k] * rr[k]
        M00 = float(c)
        det = M00 * M11 - M01 * M01
        if abs(det) <= 1e-300:
            det = math.inf
        a0 = a0 + (M11 * b0 - M01 * b1) / det
        rho = max(rho + (M00 * b1 - M01 * b0) / det, 1e-6)
    _residuals(ee, aa, vv, c, a0, rho, rr, jj)
    sq = 0.0
    for k in range(c):
        sq += rr[k] * rr[k]
    sig_c = math.sqrt(sq / max(c - 2, 1))
    if sig_c < sig_e:
        out[0], out[1], out[2], out[3] = a0, rho, sig_c, sig_c * math.sqrt(max(M11 / det, 0.0))


@njit(cache=True, error_model="numpy")
def _window_counts(ok, i, windows, rising, counts):
    """How many of row i's first windows[j] samples are valid, into counts[i, j]
    (rising: the windows' order from the shortest, np.argsort)."""
    m = ok.shape[1]
    c = 0
    done = 0  # samples counted
    for j in rising:
        for k in range(done, min(windows[j], m)):
            c += ok[i, k]
        done = max(done, min(windows[j], m))
        counts[i, j] = c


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
    ee, aa, vv, ss, rr, jj = np.empty(m), np.empty(m), np.empty(m), np.empty(m), np.empty(m), np.empty(m)
    rising = np.argsort(windows)
    for i in range(n):
        _fit_samples(e, a, ok, var_e, i, windows.max(), ee, aa, vv, ss)
        _window_counts(ok, i, windows, rising, counts)
        for j in range(nw):
            if counts[i, j] >= 2:
                _window_fit(ee, aa, vv, ss, counts[i, j], iterations, rr, jj, out[i, j])
    return out, counts


@njit(cache=True, error_model="numpy")
def chosen_profile_fits(e, a, ok, var_e, windows, iterations, accept, known, known_counts, jn):
    """The fits of ``depth_profile_fits`` from the longest window down, each row's
    stopping at the first accepted (at least 2 samples, residual sigma <= accept[j]
    (len(windows),), metres); window jn's fits and counts are ``known`` (n, 4) and
    ``known_counts`` (n,). Returns out (n, len(windows), 4) (NaN: not fitted: shorter
    than the accepted window and not jn, or fewer than 2 samples), the counts (n,
    len(windows)) (0 where not fitted) and the accepted window (n,) (-1: none; every window was then fitted)."""
    n, m = e.shape
    nw = windows.shape[0]
    out = np.full((n, nw, 4), np.nan)
    counts = np.zeros((n, nw), np.int64)
    valid = np.zeros((n, nw), np.int64)
    chosen = np.full(n, -1, np.int64)
    ee, aa, vv, ss, rr, jj = np.empty(m), np.empty(m), np.empty(m), np.empty(m), np.empty(m), np.empty(m)
    rising = np.argsort(windows)
    for i in range(n):
        out[i, jn, :] = known[i]
        counts[i, jn] = known_counts[i]
        _fit_samples(e, a, ok, var_e, i, windows.max(), ee, aa, vv, ss)
        _window_counts(ok, i, windows, rising, valid)
        for j in range(nw):
            if j != jn:
                counts[i, j] = valid[i, j]
                if valid[i, j] >= 2:
                    _window_fit(ee, aa, vv, ss, valid[i, j], iterations, rr, jj, out[i, j])
            if counts[i, j] >= 2 and out[i, j, 2] <= accept[j]:
                chosen[i] = j
                break
    return out, counts, chosen
