"""Compiled helpers of several kernel modules (numba): numpy's median and linear
percentiles of a sample, and the look at the target's pixels that ``estimate`` reports
(``target_samples``)."""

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
