"""Compiled loops of ``estimator.depth_outline`` (numba): the depth image read only where
the target's returns can be, around the image's mask and along the returns attached to
it, never over the whole frame. The depth image comes as ``offset._kernel_depth`` gives
it (depth32 float32, or depth64 float64 where depth32 is (0, 0): one compiled version
for both); a pixel is "near" where it has a return within [lo, hi] metres."""

from __future__ import annotations

import numpy as np

from ibs_force.estimator._jit import njit


@njit(cache=True, inline="always", error_model="numpy")
def _near(depth32, depth64, j, i, lo, hi):
    """Whether pixel (row j, column i) has a return (> 0; NaN compares False) within [lo, hi]."""
    z = np.float64(depth32[j, i]) if depth32.shape[0] else depth64[j, i]
    return z > 0 and z >= lo and z <= hi


@njit(cache=True, error_model="numpy")
def frame_filled(depth32, depth64, lo, hi, step, share):
    """Whether more than ``share`` of the pixels on every ``step``-th row and column of
    the frame (from the first) are near: that share as float64, compared as
    ``np.mean(near[::step, ::step]) > share``; the rows are read from the top only until
    the pixels read without a near return decide it."""
    h, w = depth32.shape if depth32.shape[0] else depth64.shape
    n = ((h + step - 1) // step) * ((w + step - 1) // step)
    far = 0
    for j in range(0, h, step):
        for i in range(0, w, step):
            if not _near(depth32, depth64, j, i, lo, hi):
                far += 1
        if float(n - far) / n <= share:  # at most this share near, whatever the rest holds
            return False
    return float(n - far) / n > share


@njit(cache=True, error_model="numpy")
def attached_seeds(depth32, depth64, lo, hi, grown, ring, y0, x0):
    """The near pixels of ``ring`` (the crop's (rows, columns) offset (y0, x0), uint8)
    outside ``grown`` (the same crop, uint8): their flat indices in the frame (k,) int64,
    row by row."""
    w = depth32.shape[1] if depth32.shape[0] else depth64.shape[1]
    hc, wc = grown.shape
    out = np.empty(hc * wc, np.int64)
    k = 0
    for jc in range(hc):
        for ic in range(wc):
            if ring[jc, ic] and not grown[jc, ic] and _near(depth32, depth64, y0 + jc, x0 + ic, lo, hi):
                out[k] = (y0 + jc) * w + x0 + ic
                k += 1
    return out[:k]


@njit(cache=True, inline="always", error_model="numpy")
def _grown_at(grown, jc, ic):
    """Whether ``grown`` (uint8, a crop) is set at its row jc, column ic (False outside it)."""
    h, w = grown.shape
    if jc < 0 or jc >= h or ic < 0 or ic >= w:
        return False
    return grown[jc, ic] != 0


@njit(cache=True, error_model="numpy")
def flood_attached(depth32, depth64, lo, hi, grown, y0, x0, seeds, out):
    """Marks in out (h, w) uint8 (zero at the start) the 8-connected components of the
    near pixels outside ``grown`` (uint8, the crop at rows, columns (y0, x0); nothing is
    grown outside it) that hold a pixel of ``seeds`` (flat indices, ``attached_seeds``),
    a row's run at a time. Returns the pixels marked and their bounding box (row0, row1,
    col0, col1), ends exclusive. (Each pixel's test is written out where it is made: a
    helper passing the arrays on to further helpers made these loops many times slower.)"""
    h, w = out.shape
    stack = np.empty((max(seeds.shape[0], 1024), 2), np.int64)
    for k in range(seeds.shape[0]):
        stack[k, 0], stack[k, 1] = seeds[k] // w, seeds[k] % w
    top = seeds.shape[0]
    count = 0
    r0, r1, c0, c1 = h, 0, w, 0
    while top:
        top -= 1
        j, i = stack[top, 0], stack[top, 1]
        if out[j, i]:
            continue
        left, right = i, i  # the run through (j, i)
        while left > 0 and not out[j, left - 1]:
            if _grown_at(grown, j - y0, left - 1 - x0) or not _near(depth32, depth64, j, left - 1, lo, hi):
                break
            left -= 1
        while right < w - 1 and not out[j, right + 1]:
            if _grown_at(grown, j - y0, right + 1 - x0) or not _near(depth32, depth64, j, right + 1, lo, hi):
                break
            right += 1
        out[j, left : right + 1] = 1
        count += right - left + 1
        r0, r1, c0, c1 = min(r0, j), max(r1, j + 1), min(c0, left), max(c1, right + 1)
        for jj in (j - 1, j + 1):  # a seed for each run next to it (diagonals too) in the rows either side
            if jj < 0 or jj >= h:
                continue
            fresh = True
            for ii in range(max(left - 1, 0), min(right + 2, w)):
                if out[jj, ii] or _grown_at(grown, jj - y0, ii - x0) or not _near(depth32, depth64, jj, ii, lo, hi):
                    fresh = True
                elif fresh:
                    if top == stack.shape[0]:
                        bigger = np.empty((2 * top, 2), np.int64)
                        bigger[:top] = stack
                        stack = bigger
                    stack[top, 0], stack[top, 1] = jj, ii
                    top += 1
                    fresh = False
    return count, r0, r1, c0, c1


@njit(cache=True, error_model="numpy")
def crop_near(depth32, depth64, lo, hi, y0, y1, x0, x1):
    """The near pixels of the frame's rows y0:y1 and columns x0:x1, (y1 - y0, x1 - x0) bool."""
    out = np.zeros((y1 - y0, x1 - x0), np.bool_)
    for j in range(y0, y1):
        for i in range(x0, x1):
            out[j - y0, i - x0] = _near(depth32, depth64, j, i, lo, hi)
    return out
