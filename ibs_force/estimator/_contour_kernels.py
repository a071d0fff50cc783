"""Compiled loops of ``estimator.contour``'s segmentation and sub-pixel edges (numba): the
mask by space's plane plus the threshold (``threshold_plane``), and the boundary's segments
by marching squares, each crossing placed by the area sums along or across its line of
pixel centres (``boundary_segments``, ``_crossing``, ``_area_sum``)."""

from __future__ import annotations

import numpy as np

from ibs_force.estimator._jit import njit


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
#: the plateau is the target's where the window's pixels next to it stand above it by less
#: than this share of the contrast (and half the threshold: noise)
PLATEAU_DROP = 0.25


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
    # the window's pixels next to the plateau stand above it: the level falls beyond the
    # window (a second edge: a part thinner than the window and its plateau)
    inner = max(
        _px(img, r - sgn * half * dr, c - sgn * half * dc, bgp),
        _px(img, r - sgn * (half - 1) * dr, c - sgn * (half - 1) * dc, bgp),
    )
    if inner - fg > max(PLATEAU_DROP * contrast, 0.5 * thr):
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
    g_across = 0.25 * abs(
        _px(img, r + ar, c + ac, bgp)
        - _px(img, r - ar, c - ac, bgp)
        + _px(img, r + dr + ar, c + dc + ac, bgp)
        - _px(img, r + dr - ar, c + dc - ac, bgp)
    )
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
def threshold_plane(gray, b0, bu, bv, mask):
    """mask[r, c] = 1 where gray[r, c] > b0 + bu c + bv r (space's plane plus the
    threshold's offset), else 0; mask (h, w) uint8, any strides."""
    h, w = gray.shape
    for r in range(h):
        t = b0 + bv * r
        for c in range(w):
            mask[r, c] = gray[r, c] > t + bu * c


#: the sub-pixel crossings are needed in blocks of 2**FINE_SHIFT pixels (``boundary_segments``' fine)
FINE_SHIFT = 3


@njit(cache=True, inline="always", error_model="numpy")
def _crossing_id(xid, xs, n_x, r, c, kind):
    """The index of the crossing on the line of pixel centres from (r, c) along +u (kind
    0) or +v (kind 1), r, c >= -1: from ``xid`` ((H + 2, W + 2, 2) int32, -1 where none
    yet), or the next index n_x, its line written to ``xs`` (k, 3) (r, c, kind).
    Returns (index, the next free index)."""
    q = xid[r + 1, c + 1, kind]
    if q >= 0:
        return q, n_x
    xid[r + 1, c + 1, kind] = n_x
    xs[n_x, 0] = r
    xs[n_x, 1] = c
    xs[n_x, 2] = kind
    return n_x, n_x + 1


@njit(cache=True, error_model="numpy")
def boundary_segments(img, mask, bpix, table, saddle, half, j0, bgp, thr, fine, visited, xid):
    """Oriented boundary segments (target on the left) of marching squares over the cells
    around the boundary pixels ``bpix`` (n, 2) int (x, y), each cell once, each crossing
    once: the cells are walked first, naming the crossings each segment joins; then the
    crossings are placed (``_crossing``), in one loop of their own.

    img, mask : (H, W) image and its 0/1 mask (outside: space). table : (16, 2, 2) edge
    pairs per code (-1: none); saddle : the same with a lit centre. half, j0 : the area
    sums' half-window and the plateau's start (``_area_sum``). bgp : (3,) space's level
    as a plane b0 + b_u u + b_v v; thr : the mask's threshold above it.
    fine : (ceil(H / 2**FINE_SHIFT), ceil(W / 2**FINE_SHIFT)) uint8, 1 for the blocks whose
    crossings are placed to sub-pixel accuracy; elsewhere the pixels' midpoint serves.
    visited : (H + 1, W + 1) uint8 and xid : (H + 2, W + 2, 2) int32 scratch, all zero and
    all -1, left so.
    Returns P, Q (m, 2) in (u, v) pixels; fallback (m,) uint8: how many of the segment's
    two ends came from the fallback (thin parts, corners); the crossings X (k, 2) (u, v)
    pixels and ends (m, 2), the crossings each segment joins (P = X[ends[:, 0]]).
    """
    n = bpix.shape[0]
    ends = np.empty((8 * n, 2), np.int64)
    seen = np.empty(4 * n, np.int64)
    xs = np.empty((16 * n, 3), np.int64)  # at most 4 cells per pixel, 4 crossings per cell
    n_seen = 0
    n_x = 0
    ids = np.empty(4, np.int64)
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
                    ids[0], n_x = _crossing_id(xid, xs, n_x, i, j, 0)
                if b1 != b2:  # column j + 1, from (i, j + 1) along +v
                    ids[1], n_x = _crossing_id(xid, xs, n_x, i, j + 1, 1)
                if b3 != b2:  # row i + 1
                    ids[2], n_x = _crossing_id(xid, xs, n_x, i + 1, j, 0)
                if b0 != b3:  # column j
                    ids[3], n_x = _crossing_id(xid, xs, n_x, i, j, 1)
                tab = table
                if code == 5 or code == 10:
                    centre = 0.25 * (
                        _px(img, i, j, bgp)
                        + _px(img, i, j + 1, bgp)
                        + _px(img, i + 1, j, bgp)
                        + _px(img, i + 1, j + 1, bgp)
                    )
                    if centre - _bg(bgp, i, j) > thr:
                        tab = saddle
                for s in range(2):
                    e_from = tab[code, s, 0]
                    if e_from < 0:
                        continue
                    ends[m, 0] = ids[e_from]
                    ends[m, 1] = ids[tab[code, s, 1]]
                    m += 1
    # the crossings, each once
    X = np.empty((n_x, 2))
    bad = np.empty(n_x, np.uint8)
    h, w = img.shape
    for q in range(n_x):
        r, c, kind = xs[q, 0], xs[q, 1], xs[q, 2]
        dr, dc = kind, 1 - kind
        if fine[min(max(r, 0), h - 1) >> FINE_SHIFT, min(max(c, 0), w - 1) >> FINE_SHIFT]:
            a, x, ok = _crossing(img, r, c, dr, dc, half, j0, bgp, thr)
        else:
            a, x, ok = 0.5, 0.0, True
        X[q, 0] = c + a * dc + x * dr
        X[q, 1] = r + a * dr + x * dc
        bad[q] = 0 if ok else 1
        xid[r + 1, c + 1, kind] = -1
    P = np.empty((m, 2))
    Q = np.empty((m, 2))
    fb = np.empty(m, np.uint8)
    for k in range(m):
        P[k, 0] = X[ends[k, 0], 0]
        P[k, 1] = X[ends[k, 0], 1]
        Q[k, 0] = X[ends[k, 1], 0]
        Q[k, 1] = X[ends[k, 1], 1]
        fb[k] = bad[ends[k, 0]] + bad[ends[k, 1]]
    flat = visited.ravel()
    for k in range(n_seen):
        flat[seen[k]] = 0
    return P, Q, fb, X, ends[:m]


@njit(cache=True, error_model="numpy")
def fallback_runs(ends, fallback, L_px, n_x):
    """The length (px) of the run of fallback segments each segment belongs to: segments
    with a fallback end (``fallback`` (m,) > 0) joined where they share a crossing (``ends``
    (m, 2), indices into the n_x crossings), their lengths L_px (m,) summed per run; 0 for
    the others. (m,) float64. A corner's fallback crossings make a short run, a part
    thinner than the area sums' window a run as long as its edges."""
    parent = np.arange(n_x)
    for k in range(ends.shape[0]):
        if fallback[k] == 0:
            continue
        a, b = ends[k, 0], ends[k, 1]
        while parent[a] != a:
            parent[a] = parent[parent[a]]
            a = parent[a]
        while parent[b] != b:
            parent[b] = parent[parent[b]]
            b = parent[b]
        if a != b:
            parent[a] = b
    root = np.empty(ends.shape[0], np.int64)
    total = np.zeros(n_x)
    for k in range(ends.shape[0]):
        a = ends[k, 0]
        while parent[a] != a:
            a = parent[a]
        root[k] = a
        if fallback[k] > 0:
            total[a] += L_px[k]
    out = np.zeros(ends.shape[0])
    for k in range(ends.shape[0]):
        if fallback[k] > 0:
            out[k] = total[root[k]]
    return out
