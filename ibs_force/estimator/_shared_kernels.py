"""Compiled helpers of several kernel modules (numba): numpy's median, linear
percentiles and pairwise sum of a sample, bit for bit (``_median``, ``_percentiles``,
``_pairwise_sum``), the look at the target's pixels that ``estimate`` reports
(``target_samples``), and the percentiles of a mask's pixels (``masked_percentiles``,
``terminator.weak_edges``)."""

from __future__ import annotations

import math

import numpy as np

from ibs_force.estimator._jit import njit


@njit(cache=True, error_model="numpy")
def _percentiles(vals, qs, counts):
    """np.percentile(vals, qs) (linear, qs in % ascending) of vals (k,) float32, k >= 1;
    counts: (0,), or a (256,) int64 scratch for 8-bit data (whole values 0-255): then the
    order statistics are counted, else sorted. (Not inlined: compiled and cached once for
    every image type's kernels, where numba's own np.percentile, slow to compile, would be
    compiled into each.)"""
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
    """``quality.diagnose_image``'s look at the target: over every step-th pixel of gray (h,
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
def masked_percentiles(gray, mask, step, qs, counting):
    """np.percentile (linear, qs (m,) in % ascending) of every step-th pixel of gray (h, w)
    in both directions where mask (h, w) is lit, and how many there are: ((m,), k); NaN
    for none. For integer data (numpy's interpolation then runs in float64, as here);
    counting: 8-bit data (the order statistics counted, else sorted)."""
    h, w = gray.shape
    vals = np.empty(((h + step - 1) // step) * ((w + step - 1) // step), np.float32)
    k = 0
    for i in range(0, h, step):
        for j in range(0, w, step):
            if mask[i, j]:
                vals[k] = gray[i, j]
                k += 1
    if k == 0:
        return np.full(qs.shape[0], np.nan), 0
    return _percentiles(vals[:k], qs, np.empty(256 if counting else 0, np.int64)), k


#: numpy's pairwise summation: blocks of up to this many values are summed in 8 partial sums
_PW_BLOCK = 128


@njit(cache=True, error_model="numpy")
def _pairwise_block(a, lo, n):
    """np.sum of a[lo:lo + n], n <= _PW_BLOCK, in numpy's order: 8 partial sums, then the rest."""
    if n < 8:
        res = 0.0
        for i in range(lo, lo + n):
            res += a[i]
        return res
    r0, r1, r2, r3 = a[lo], a[lo + 1], a[lo + 2], a[lo + 3]
    r4, r5, r6, r7 = a[lo + 4], a[lo + 5], a[lo + 6], a[lo + 7]
    i = 8
    while i < n - n % 8:
        r0 += a[lo + i]
        r1 += a[lo + i + 1]
        r2 += a[lo + i + 2]
        r3 += a[lo + i + 3]
        r4 += a[lo + i + 4]
        r5 += a[lo + i + 5]
        r6 += a[lo + i + 6]
        r7 += a[lo + i + 7]
        i += 8
    res = ((r0 + r1) + (r2 + r3)) + ((r4 + r5) + (r6 + r7))
    while i < n:
        res += a[lo + i]
        i += 1
    return res


@njit(cache=True, error_model="numpy")
def _pairwise_sum(a, lo, n):
    """np.sum of a[lo:lo + n] (float64) in numpy's own order, bit for bit: its pairwise
    summation, blocks of up to _PW_BLOCK values (``_pairwise_block``), longer runs split in
    two at a multiple of 8 below the half and the halves' sums added (the tree walked
    with a stack: numba's cache does not hold recursive kernels)."""
    if n <= _PW_BLOCK:
        return _pairwise_block(a, lo, n)
    seg = np.empty((130, 3), np.int64)  # (lo, n, halves pushed): depth ~ 2 log2(n)
    vals = np.empty(130)
    top = 0
    nv = 0
    seg[0, 0], seg[0, 1], seg[0, 2] = lo, n, 0
    while top >= 0:
        s_lo, s_n, done = seg[top, 0], seg[top, 1], seg[top, 2]
        if s_n <= _PW_BLOCK:
            vals[nv] = _pairwise_block(a, s_lo, s_n)
            nv += 1
            top -= 1
        elif done:
            vals[nv - 2] = vals[nv - 2] + vals[nv - 1]
            nv -= 1
            top -= 1
        else:
            n2 = s_n // 2
            n2 -= n2 % 8
            seg[top, 2] = 1
            seg[top + 1, 0], seg[top + 1, 1], seg[top + 1, 2] = s_lo + n2, s_n - n2, 0
            seg[top + 2, 0], seg[top + 2, 1], seg[top + 2, 2] = s_lo, n2, 0
            top += 2
    return vals[0]
