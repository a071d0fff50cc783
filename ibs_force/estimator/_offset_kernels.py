"""Compiled loops of ``estimator.offset`` (numba), each over the whole outline at once: the
depth image read along the vertices' normals (``depth_samples``), the profiles along and
across the rays (``depth_profiles``) and each one's range of depths (``sample_spans``);
the rim's radius smoothed along the outline (``rim_medians``, ``rim_median``) and a0
refitted with it (``rim_refit``); the samples seen from the apex (``apex_outwardness``);
the vertices' normals (``vertex_normal_sums``). The profiles' fits across the rim are
``_rim_fit_kernels``'."""

from __future__ import annotations

import math

import numpy as np

from ibs_force.estimator._camera_kernels import _undistort_one
from ibs_force.estimator._jit import njit
from ibs_force.estimator._rim_fit_kernels import _circle, _row_samples
from ibs_force.estimator._shared_kernels import _median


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


@njit(cache=True, inline="always", error_model="numpy")
def _depth_at(i, j, depth32, depth64):
    """The depth image's pixel (column i, row j, whole numbers as floats): its depth
    (0 where no return: outside the image, NaN, <= 0) and whether it has a return. The
    depth image is depth32 (h, w) float32, or depth64 float64 where depth32 is (0, 0)
    (one compiled version for both types)."""
    h, w = depth32.shape if depth32.shape[0] else depth64.shape
    if i < 0 or i >= w or j < 0 or j >= h:
        return 0.0, False
    z = np.float64(depth32[int(j), int(i)]) if depth32.shape[0] else depth64[int(j), int(i)]
    if not (math.isfinite(z) and z > 0):
        return 0.0, False
    return z, True


@njit(cache=True, inline="always", error_model="numpy")
def _ray_at(i, j, rays, lens):
    """The undistorted normalised coordinates (x, y) of the pixel (column i, row j, whole
    numbers as floats, within the image): from the intrinsics lens = (1 / fx, 1 / fy,
    cx, cy, fx, fy, Newton's steps, their tolerance) without distortion (rays (0, 0, 2));
    with it, read from rays (h, w, 2), filled by ``fill_rays``. (Every array passed
    through these inlined helpers is used: an unused one costs the sampling loops
    several times their time.)"""
    if not rays.shape[0]:
        return (i - lens[2]) * lens[0], (j - lens[3]) * lens[1]
    return rays[int(j), int(i), 0], rays[int(j), int(i), 1]


@njit(cache=True, error_model="numpy")
def _read_row(uv, n_out, p, depth32, depth64, s_px, rays, lens, xs, ys, zs, ok, fi, fj):
    """Point p's samples: the depth image's pixel nearest uv[p] - s n_out[p] for each s
    of s_px (m,) (``_depth_at``), its ray (``_ray_at``) times its depth into xs, ys, zs
    (m,) (0 where no return) and whether it has a return into ok[p] (ok (n, m) bool);
    fi, fj (m,): the pixels' columns and rows. Step by step over the row, each step a
    loop of its own: the rounding and the rays then run several samples at a time."""
    m = s_px.shape[0]
    for k in range(m):
        fi[k] = np.rint(uv[p, 0] - s_px[k] * n_out[p, 0])
        fj[k] = np.rint(uv[p, 1] - s_px[k] * n_out[p, 1])
    for k in range(m):
        zs[k], ok[p, k] = _depth_at(fi[k], fj[k], depth32, depth64)
    for k in range(m):
        xs[k] = ys[k] = 0.0
        if ok[p, k]:
            x, y = _ray_at(fi[k], fj[k], rays, lens)
            xs[k], ys[k] = x * zs[k], y * zs[k]


@njit(cache=True, error_model="numpy")
def fill_rays(uv, n_out, depth32, depth64, s_px, rays, lens, dist):
    """For a distorted camera (dist: its coefficients), the rays (h, w, 2) of the pixels
    ``depth_samples`` will read with a return (the same arguments) that are not yet in the
    table (NaN): OpenCV's lens model inverted (``_camera_kernels._undistort_one``), once
    per pixel and camera."""
    for p in range(uv.shape[0]):
        for k in range(s_px.shape[0]):
            i = np.rint(uv[p, 0] - s_px[k] * n_out[p, 0])
            j = np.rint(uv[p, 1] - s_px[k] * n_out[p, 1])
            _, hit = _depth_at(i, j, depth32, depth64)
            if hit and math.isnan(rays[int(j), int(i), 0]):
                rays[int(j), int(i), 0], rays[int(j), int(i), 1] = _undistort_one(
                    (i - lens[2]) / lens[4], (j - lens[3]) / lens[5], dist, int(lens[6]), lens[7]
                )


@njit(cache=True, error_model="numpy")
def depth_samples(uv, n_out, depth32, depth64, s_px, rays, lens):
    """``estimator.offset._depth_samples``: the depth image (h, w) (depth32 float32, or
    depth64 float64 where depth32 is (0, 0)) read at the pixels nearest uv - s n_out for
    each s of s_px (m,) and each point uv, n_out (n, 2): the pixels' rays (x, y, 1) times
    their depth, X (n, m, 3) camera frame metres (0 where no return), and ok (n, m).
    rays, lens: the camera (``_ray_at``)."""
    n, m = uv.shape[0], s_px.shape[0]
    X = np.zeros((n, m, 3))
    ok = np.zeros((n, m), np.bool_)
    # sample by sample, not by _read_row: a call per row costs a row of a few samples more than its read
    for p in range(n):
        for k in range(m):
            i = np.rint(uv[p, 0] - s_px[k] * n_out[p, 0])
            j = np.rint(uv[p, 1] - s_px[k] * n_out[p, 1])
            z, ok[p, k] = _depth_at(i, j, depth32, depth64)
            if ok[p, k]:
                x, y = _ray_at(i, j, rays, lens)
                X[p, k, 0], X[p, k, 1], X[p, k, 2] = x * z, y * z, z
    return X, ok


@njit(cache=True, error_model="numpy")
def depth_profiles(uv, n_out, depth32, depth64, s_px, rays, lens, d_C, n_s, jump_share, keep):
    """The depth image read as ``depth_samples`` (same arguments) and each sample X taken
    along its vertex's ray d_C (n, 3), a = X . d_C, and inwards across it, e = -X . n_s
    (n, m) each; where there is a return, seen (n, m); the samples the fits use (n, m):
    a return and e > 0, up to the first depth jump (more than ``jump_share`` of the depth
    from the last such sample: another surface beyond an occluding edge); the first
    ``keep`` samples' X (n, keep, 3); and a pixel's footprint across the edge at a, its
    variance (a / fx)^2 / 12 (n, m), m^2 (fx: the focal length, px, ``_ray_at``'s lens)."""
    n, m = uv.shape[0], s_px.shape[0]
    var_e = np.empty((n, m))
    a = np.empty((n, m))
    e = np.empty((n, m))
    seen = np.empty((n, m), np.bool_)
    use = np.zeros((n, m), np.bool_)
    X = np.zeros((n, keep, 3))
    xs, ys, zs, fi, fj = np.empty(m), np.empty(m), np.empty(m), np.empty(m), np.empty(m)
    for p in range(n):
        _read_row(uv, n_out, p, depth32, depth64, s_px, rays, lens, xs, ys, zs, seen, fi, fj)
        for k in range(min(keep, m)):
            X[p, k, 0], X[p, k, 1], X[p, k, 2] = xs[k], ys[k], zs[k]
        d0, d1, d2, n0, n1, n2 = d_C[p, 0], d_C[p, 1], d_C[p, 2], n_s[p, 0], n_s[p, 1], n_s[p, 2]
        for k in range(m):
            a[p, k] = xs[k] * d0 + ys[k] * d1 + zs[k] * d2
            e[p, k] = -(xs[k] * n0 + ys[k] * n1 + zs[k] * n2)
            var_e[p, k] = (a[p, k] / lens[4]) ** 2 / 12.0
        last = math.nan
        for k in range(m):  # up to the first jump
            if seen[p, k] and e[p, k] > 0:
                if math.isfinite(last) and abs(a[p, k] - last) > jump_share * abs(a[p, k]):
                    break
                use[p, k] = True
                last = a[p, k]
    return a, e, seen, use, X, var_e


@njit(cache=True, error_model="numpy")
def sample_spans(a, ok):
    """Per row of a, ok (n, m): the first valid sample (its index, 0 where none: as
    np.argmax), the smallest and the largest valid a (NaN where none)."""
    n, m = a.shape
    first = np.zeros(n, np.int64)
    lo = np.full(n, np.nan)
    hi = np.full(n, np.nan)
    for p in range(n):
        f = 0
        while f < m and not ok[p, f]:
            f += 1
        if f == m:
            continue
        low = high = a[p, f]
        for k in range(f + 1, m):
            if ok[p, k]:
                low, high = min(low, a[p, k]), max(high, a[p, k])
        first[p], lo[p], hi[p] = f, low, high
    return first, lo, hi


@njit(cache=True, error_model="numpy")
def rim_refit(e, a, ok, var_e, rho, window):
    """a0 refitted on each rim (rho > 0) with its radius rho (n,) fixed over the first
    window (n,) valid samples of e, a, ok, var_e (n, m): a0 (n,), the residual sigma
    (n,), the samples used (n,) (``estimator.offset.lift_with_depth``)."""
    n, m = ok.shape
    a0 = np.zeros(n)
    sig = np.zeros(n)
    cnt = np.zeros(n, np.int64)
    ee, aa, vv = np.empty(m), np.empty(m), np.empty(m)
    for p in range(n):
        if not rho[p] > 0:
            continue
        c = _row_samples(e, a, ok, var_e, p, window[p], ee, aa, vv)
        for k in range(c):  # a less the circle's profile (a loop without sums: several samples at a time)
            aa[k] = aa[k] - _circle(0.0, rho[p], ee[k], vv[k])[0]
        s = 0.0
        for k in range(c):
            s += aa[k]
        a0[p] = s / max(c, 1)
        ss = 0.0
        for k in range(c):
            r = aa[k] - a0[p]
            ss += r * r
        sig[p] = math.sqrt(ss / max(c - 1, 1))
        cnt[p] = c
    return a0, sig, cnt


@njit(cache=True, error_model="numpy")
def apex_outwardness(X, ok, R, t, xy, n_f):
    """How far each sample X (n, m, 3) (camera frame, metres; ok (n, m)) lies, seen from
    the apex on the unit plane z_T = 1, out of its vertex's point xy (n, 2) along the
    outward unit normal n_f (n, 2) there: (n, m), -inf where no sample or behind the
    apex (R, t: the camera's rotation and place in T; ``estimator.offset._reach_out``)."""
    n, m = ok.shape
    out = np.full((n, m), -np.inf)
    for p in range(n):
        for k in range(m):
            if not ok[p, k]:
                continue
            x, y, z = X[p, k, 0], X[p, k, 1], X[p, k, 2]
            sx = x * R[0, 0] + y * R[0, 1] + z * R[0, 2] + t[0]
            sy = x * R[1, 0] + y * R[1, 1] + z * R[1, 2] + t[1]
            sz = x * R[2, 0] + y * R[2, 1] + z * R[2, 2] + t[2]
            if sz > 1e-9:
                out[p, k] = (sx / sz - xy[p, 0]) * n_f[p, 0] + (sy / sz - xy[p, 1]) * n_f[p, 1]
    return out


@njit(cache=True, error_model="numpy")
def vertex_normal_sums(iP, iQ, nxt, prv, seg_out, steps, n_vertices):
    """``estimator.offset.contour_vertices``'s sums: at each of n_vertices vertices, the
    outward normals seg_out (n, 2) of its outgoing segment and the ``steps`` - 1 after it
    (nxt (n,): the segment after each, -1: none), and of its incoming one and those
    before it (prv), each segment's P and Q at the vertices iP, iQ (n,). (k, 2)."""
    acc = np.zeros((n_vertices, 2))
    n = iP.shape[0]
    k = np.empty(n, np.int64)
    for own, step in ((iP, nxt), (iQ, prv)):
        for s in range(n):
            k[s] = s
        for _ in range(steps):
            for s in range(n):
                if k[s] >= 0:
                    acc[own[s], 0] += seg_out[k[s], 0]
                    acc[own[s], 1] += seg_out[k[s], 1]
            for s in range(n):
                k[s] = step[k[s]] if k[s] >= 0 else -1
    return acc


@njit(cache=True, error_model="numpy")
def _grid(uv, cell):
    """The points uv (n, 2) in square cells of side ``cell``: each point's cell column and
    row (n,) each, the number of columns and rows, the points in cell order (n,) and each
    cell's first place in that order (cells + 1,)."""
    n = uv.shape[0]
    u0, v0 = uv[:, 0].min(), uv[:, 1].min()
    gx = np.empty(n, np.int64)
    gy = np.empty(n, np.int64)
    for i in range(n):
        gx[i] = int((uv[i, 0] - u0) // cell)
        gy[i] = int((uv[i, 1] - v0) // cell)
    nx, ny = gx.max() + 1, gy.max() + 1
    start = np.zeros(nx * ny + 1, np.int64)
    for i in range(n):
        start[gy[i] * nx + gx[i] + 1] += 1
    for c in range(nx * ny):
        start[c + 1] += start[c]
    fill = start[:-1].copy()
    order = np.empty(n, np.int64)
    for i in range(n):
        c = gy[i] * nx + gx[i]
        order[fill[c]] = i
        fill[c] += 1
    return gx, gy, nx, ny, order, start


@njit(cache=True, error_model="numpy")
def _kth_near(buf, c, m, guess, work):
    """The m-th smallest (from 0) of buf[:c] (finite), exactly, from a guess of it: the
    values between the guess and it are ranked by counting (few where the guess is
    close; no branches to mispredict). work: scratch (c,)."""
    below = upto = 0
    for i in range(c):
        below += buf[i] < guess
        upto += buf[i] <= guess
    if below <= m and m < upto:  # the guess is it
        return guess
    cnt = 0
    if m < below:  # among those below the guess
        for i in range(c):
            work[cnt] = buf[i]
            cnt += buf[i] < guess
        m_left = m
    else:  # above it
        for i in range(c):
            work[cnt] = buf[i]
            cnt += buf[i] > guess
        m_left = m - upto
    for i in range(cnt):
        x = work[i]
        below = upto = 0
        for j in range(cnt):
            below += work[j] < x
            upto += work[j] <= x
        if below <= m_left and m_left < upto:
            return x
    return np.nan


@njit(cache=True, error_model="numpy")
def _median_near(buf, c, guess, work):
    """np.median of buf[:c] (finite; NaN for none) from a guess of it (``_kth_near``;
    NaN: none)."""
    if c == 0:
        return np.nan
    m = c // 2
    upper = _kth_near(buf, c, m, guess if math.isfinite(guess) else buf[0], work)
    if c % 2 == 1:
        return upper
    below = 0  # the (m - 1)-th: upper itself where it repeats below it, else the largest below it
    lower = -math.inf
    for i in range(c):
        if buf[i] < upper:
            below += 1
            lower = max(lower, buf[i])
    return 0.5 * ((upper if below <= m - 1 else lower) + upper)


@njit(cache=True, error_model="numpy")
def _candidates(uv, i, xs, ys, gx, gy, nx, ny, start, b2, cand_d, cand_s):
    """The vertices closer to vertex i than the bound (b2: its square): their squared
    distances and places in cell order (xs, ys: the vertices' coordinates in that order)
    into cand_d, cand_s; returns how many, and whether one lies within rounding of the
    bound (the k-d tree's own test: closer than it)."""
    b2_in = b2 * (1.0 - 1e-12)
    u, v = uv[i, 0], uv[i, 1]
    cx0, cx1 = max(gx[i] - 1, 0), min(gx[i] + 1, nx - 1)
    c = 0
    edge = False
    for cy in range(max(gy[i] - 1, 0), min(gy[i] + 2, ny)):
        for s in range(start[cy * nx + cx0], start[cy * nx + cx1 + 1]):  # a row of cells: one run in cell order
            du = u - xs[s]
            dv = v - ys[s]
            d2 = du * du + dv * dv
            if d2 < b2_in:
                cand_d[c] = d2
                cand_s[c] = s
                c += 1
            elif d2 < b2:
                edge = True
    return c, edge


@njit(cache=True, error_model="numpy")
def rim_medians(uv, rho, k, bound):
    """``rim_median`` over each vertex's k nearest vertices closer than ``bound`` (uv
    (n, 2), the vertex itself among them), for each row of rho (r, n): out (r, n). Where
    that set is not unique (the k-th and the next are as far, or a vertex lies within
    rounding of ``bound``), ``tie`` (n,) is set and out left 0 there: those vertices are
    for a k-d tree's query, whose choice among equals decides."""
    n = uv.shape[0]
    r = rho.shape[0]
    out = np.zeros((r, n))
    tie = np.zeros(n, np.bool_)
    if n == 0:
        return out, tie
    gx, gy, nx, ny, order, start = _grid(uv, bound)
    xs, ys, rs = np.empty(n), np.empty(n), np.empty((r, n))  # in cell order
    for s in range(n):
        xs[s], ys[s] = uv[order[s], 0], uv[order[s], 1]
        for q in range(r):
            rs[q, s] = rho[q, order[s]]
    cand_d, cand_s = np.empty(n), np.empty(n, np.int64)
    work, buf = np.empty(n), np.empty(n)
    # in cell order, each vertex's k-th distance and medians guessed from the last vertex's
    guess_d, guess = bound * bound, np.full(r, np.nan)
    for i in order:
        c, tie[i] = _candidates(uv, i, xs, ys, gx, gy, nx, ny, start, bound * bound, cand_d, cand_s)
        kth = math.inf
        if c > k:
            kth = guess_d = _kth_near(cand_d, c, k - 1, guess_d, work)
            upto = 0
            for t in range(c):
                upto += cand_d[t] <= kth
            tie[i] |= upto > k  # the k-th and the next as far
        if tie[i]:
            continue
        for q in range(r):
            cpos = 0
            for t in range(c):
                if cand_d[t] <= kth and rs[q, cand_s[t]] > 0:
                    buf[cpos] = rs[q, cand_s[t]]
                    cpos += 1
            if 2 * cpos > min(c, k):
                out[q, i] = guess[q] = _median_near(buf, cpos, guess[q], work)
    return out, tie
