"""Compiled loops of ``estimator.contour``'s look at the image before its edges are placed
(numba): the samples and percentiles space's level is estimated from (``block_samples``),
the lower envelope's plane (``envelope_best``), space's plane and noise (``fit_plane``,
``refine_space``), the edges' blur (``edge_psf``, ``edge_spreads``), and the block means
``estimator.faint`` looks for faint parts on (``block_means``, ``blocks_stand_out``)."""

from __future__ import annotations

import math

import numpy as np

from ibs_force.estimator._contour_kernels import _bg
from ibs_force.estimator._jit import njit
from ibs_force.estimator._shared_kernels import _median, _pairwise_sum, _percentiles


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


#: pixels each way of ``edge_psf``'s first look at an edge's profile
FIRST_LOOK = 6


@njit(cache=True, error_model="numpy")
def edge_psf(img, bpix, n, window_max, pixel_var, dir_min, peak_share, peak_min):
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
    # a first look, then a window to fit
    sig2, good = edge_spreads(img, r, c, along_u, cos2, FIRST_LOOK, pixel_var, peak_share, peak_min)
    if good.any():
        W = int(min(max(math.ceil(4 * math.sqrt(max(_median(sig2[good]), 0.0))) + 2, 3), window_max))
        if W != FIRST_LOOK:
            sig2, good = edge_spreads(img, r, c, along_u, cos2, W, pixel_var, peak_share, peak_min)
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
def _outer_peak(d, jmax, side, lim):
    """The index of the derivative d's (2 W,) peak nearest space (side: +1 where space lies
    towards index 0) among its local maxima at least lim, jmax (the largest) if none is
    nearer: the outline's own step. A face darker than the target's brightest lying along
    the outline makes a second step inside it, often the larger one; the space side of
    that one would hold the dark face's whole width."""
    m = d.shape[0]
    if side > 0:
        for q in range(jmax):
            if d[q] >= lim and d[q] >= d[q + 1] and (q == 0 or d[q] >= d[q - 1]):
                return q
    else:
        for q in range(m - 1, jmax, -1):
            if d[q] >= lim and d[q] >= d[q - 1] and (q == m - 1 or d[q] >= d[q + 1]):
                return q
    return jmax


@njit(cache=True, error_model="numpy")
def edge_spreads(img, r, c, along_u, cos2, W, pixel_var, peak_share, peak_min):
    """Per boundary pixel (r[k], c[k]): the variance across the edge (``contour.edge_psf_sigma``)
    from the profile of 2 W + 1 pixels along the row (along_u) or the column: the spread of
    its derivative on the space side of the outline's own step (``_outer_peak``: the peak
    nearest space of at least peak_share of the largest and peak_min), times cos2, less
    pixel_var. Returns (sig2 (n,), good (n,) bool)."""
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
        side = 1.0 if prof[2 * W] >= prof[0] else -1.0  # towards space from the peak: the darker side
        jmax = _outer_peak(d, jmax, side, max(peak_share * d[jmax], peak_min))
        j = min(max(jmax, 1), 2 * W - 2)
        y0, y1, y2 = d[j - 1], d[j], d[j + 1]
        den = y0 - 2 * y1 + y2
        mu = (j - W + 0.5) + (0.5 * (y0 - y2) / den if den < 0 else 0.0)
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
def block_means(gray, mask, b, row_step, col):
    """Means of gray (h, w) over blocks of b x b pixels, read on every row_step-th row
    (block (i, j): rows b i, b i + row_step, .. < b i + b, columns b j .. b j + b - 1; the
    last blocks of a side not divisible by b left out), (h // b, w // b) float64; and
    whether each block holds a pixel of mask (h, w) uint8 on those rows, same shape uint8
    (``faint.faint_parts``). Rows are summed column by column first (contiguous), into
    col (w,): an integer scratch wide enough for the sums of integer data (``faint.block_sums_type``:
    exact, so the columns are then summed pairwise, in halves, for b a power of two), float64
    for float data (summed in order)."""
    hb, wb = gray.shape[0] // b, gray.shape[1] // b
    n = wb * b
    out = np.empty((hb, wb))
    hit = np.empty((hb, wb), np.uint8)
    colm = np.empty(n, np.uint8)
    rows = (b + row_step - 1) // row_step
    halves = not col.dtype == np.dtype(np.float64) and b & (b - 1) == 0  # (numba types dtype ==, not !=)
    for bi in range(hb):
        col[:n] = 0
        colm[:] = 0
        for i in range(bi * b, bi * b + b, row_step):
            g = gray[i]
            for j in range(n):
                col[j] += g[j]
            m = mask[i]
            for j in range(n):
                colm[j] |= m[j]
        if halves:  # contiguous pairs, in place: n -> n / 2 -> .. -> wb (vectorised)
            k = n
            while k > wb:
                k //= 2
                for j in range(k):
                    col[j] = col[2 * j] + col[2 * j + 1]
                for j in range(k):
                    colm[j] = colm[2 * j] | colm[2 * j + 1]
            for bj in range(wb):
                out[bi, bj] = col[bj] / (rows * b)
                hit[bi, bj] = 1 if colm[bj] else 0
            continue
        for bj in range(wb):
            acc = 0.0
            any_m = 0
            for j in range(bj * b, bj * b + b):
                acc += col[j]
                any_m |= colm[j]
            out[bi, bj] = acc / (rows * b)
            hit[bi, bj] = 1 if any_m else 0
    return out, hit


@njit(cache=True, error_model="numpy")
def blocks_stand_out(means, near, b, plane, thr, thr2):
    """``faint.faint_parts``' first look at its block means (hb, wb) of b x b pixels:
    whether any block clear of the mask's (near (hb, wb) bool) has a residual from space's
    plane (3,) beyond thr, or any 2 x 2 of them (the first 2 (hb // 2) rows, 2 (wb // 2)
    columns) clear of them, beyond thr2 (``faint._core``'s test, in its arithmetic): where
    none does, there are no faint parts."""
    hb, wb = means.shape
    res = np.empty((hb, wb))
    out = False
    for i in range(hb):
        v = b * i + 0.5 * (b - 1)  # the block's centre, px
        for j in range(wb):
            u = b * j + 0.5 * (b - 1)
            res[i, j] = means[i, j] - _bg(plane, v, u)
            out |= (abs(res[i, j]) > thr) & (not near[i, j])
    for i in range(hb // 2):
        for j in range(wb // 2):
            r2 = 0.25 * (res[2 * i, 2 * j] + res[2 * i + 1, 2 * j] + res[2 * i, 2 * j + 1] + res[2 * i + 1, 2 * j + 1])
            n2 = near[2 * i, 2 * j] | near[2 * i + 1, 2 * j] | near[2 * i, 2 * j + 1] | near[2 * i + 1, 2 * j + 1]
            out |= (abs(r2) > thr2) & (not n2)
    return out


@njit(cache=True, error_model="numpy")
def envelope_best(C, pts, tol, tilt_max, w, h):
    """``contour._lower_envelope_plane``'s choice among the planes C (t, 3) (b0, b_u, b_v)
    under the blocks' levels pts (k, 4) (u, v, 10th and 1st percentile), in numpy's
    arithmetic (its sums pairwise, ``_pairwise_sum``): of those that change by at most
    tilt_max over the frame (w x h pixels) and that no block's 1st percentile lies below
    by more than tol, the first with the most block levels within tol, less their
    residuals' sum over tol (2 k + 1). Returns (its index, -1 for none; (k,) bool, the
    blocks whose 1st percentile it holds)."""
    k = pts.shape[0]
    res = np.empty(2 * k)
    held = np.zeros(k, np.bool_)
    best, top = -1, -np.inf
    for c in range(C.shape[0]):
        if not np.abs(C[c, 1]) * w + np.abs(C[c, 2]) * h <= tilt_max:
            continue
        low = np.inf
        count = 0
        for b in range(k):
            at = C[c, 0] + C[c, 1] * pts[b, 0] + C[c, 2] * pts[b, 1]
            low = min(low, pts[b, 3] - at)
            res[b] = pts[b, 2] - at
            res[k + b] = pts[b, 3] - at
        if not low >= -tol:
            continue
        for q in range(2 * k):
            inl = np.abs(res[q]) <= tol
            count += inl
            res[q] = np.abs(res[q]) if inl else 0.0
        score = count - _pairwise_sum(res, 0, 2 * k) / (tol * (2 * k + 1))
        if score > top or best < 0:
            best, top = c, score
    if best >= 0:
        for b in range(k):
            at = C[best, 0] + C[best, 1] * pts[b, 0] + C[best, 2] * pts[b, 1]
            held[b] = np.abs(pts[b, 3] - at) <= tol
    return best, held
