"""Compiled loops of ``estimator.offset`` (numba), each over the whole outline at once: the
depth image read along the vertices' normals (``depth_samples``), the profiles along and
across the rays (``depth_profiles``), their fits across the rim (``depth_profile_fits``,
``chosen_profile_fits``),
the radius's smoothing along it (``rim_median``) and a0's refit with it (``rim_refit``)."""

from __future__ import annotations

import math

import numpy as np

from ibs_force.estimator._camera_kernels import _undistort_one
from ibs_force.estimator._jit import njit
from ibs_force.estimator._shared_kernels import _median, _select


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


@njit(cache=True, inline="always", error_model="numpy")
def _window_fit(e, a, ok, var_e, i, w, iterations, ee, aa, vv, ss, out):
    """Row i's fits over its first w samples (``depth_profile_fits``) into out (4,):
    a0, rho, residual sigma, a0's sigma (left as they are with fewer than 2 valid
    samples); returns the valid samples' count. ee, aa, vv, ss: scratch (m,)."""
    c = 0
    for k in range(min(w, e.shape[1])):
        if ok[i, k]:
            ee[c] = e[i, k]
            aa[c] = a[i, k]
            vv[c] = var_e[i, k]
            ss[c] = math.sqrt(max(e[i, k], 0.0))
            c += 1
    if c < 2:
        return c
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
        out[0], out[1], out[2], out[3] = a0, rho, sig_c, psig_c
    else:
        out[0], out[1], out[2], out[3] = p_e, 0.0, sig_e, psig_e
    return c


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
    ee, aa, vv, ss = np.empty(m), np.empty(m), np.empty(m), np.empty(m)
    for i in range(n):
        for j in range(nw):
            counts[i, j] = _window_fit(e, a, ok, var_e, i, windows[j], iterations, ee, aa, vv, ss, out[i, j])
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
    chosen = np.full(n, -1, np.int64)
    ee, aa, vv, ss = np.empty(m), np.empty(m), np.empty(m), np.empty(m)
    for i in range(n):
        out[i, jn, :] = known[i]
        counts[i, jn] = known_counts[i]
        for j in range(nw):
            if j != jn:
                counts[i, j] = _window_fit(e, a, ok, var_e, i, windows[j], iterations, ee, aa, vv, ss, out[i, j])
            if counts[i, j] >= 2 and out[i, j, 2] <= accept[j]:
                chosen[i] = j
                break
    return out, counts, chosen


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
def _pixel_depth(u, v, depth32, depth64, rays, lens):
    """The depth image's pixel nearest (u, v) px: its ray (x, y, 1) times its depth
    (0 where no return: outside the image, NaN, <= 0), and whether it has a return. The
    depth image is depth32 (h, w) float32, or depth64 float64 where depth32 is (0, 0)
    (one compiled version for both types). The ray: ``_pixel_ray``."""
    h, w = depth32.shape if depth32.shape[0] else depth64.shape
    i = np.rint(u)
    j = np.rint(v)
    if i < 0 or i >= w or j < 0 or j >= h:
        return 0.0, 0.0, 0.0, False
    ii, jj = int(i), int(j)
    z = np.float64(depth32[jj, ii]) if depth32.shape[0] else depth64[jj, ii]
    if not (math.isfinite(z) and z > 0):
        return 0.0, 0.0, 0.0, False
    x, y = _pixel_ray(i, j, ii, jj, rays, lens)
    return x * z, y * z, z, True


@njit(cache=True, inline="always", error_model="numpy")
def _pixel_ray(u, v, ii, jj, rays, lens):
    """The undistorted normalised coordinates of the pixel (u, v) = (ii, jj): from the
    intrinsics lens = (1 / fx, 1 / fy, cx, cy, fx, fy, Newton's steps, their tolerance)
    without distortion (rays (0, 0, 2)); with it, read from rays (h, w, 2), filled by
    ``fill_rays``. (Every array passed through these inlined helpers is used: an unused one
    costs the sampling loops several times their time.)"""
    if not rays.shape[0]:
        return (u - lens[2]) * lens[0], (v - lens[3]) * lens[1]
    return rays[jj, ii, 0], rays[jj, ii, 1]


@njit(cache=True, error_model="numpy")
def fill_rays(uv, n_out, depth32, depth64, s_px, rays, lens, dist):
    """For a distorted camera (dist: its coefficients), the rays (h, w, 2) of the pixels
    ``depth_samples`` will read with a return (the same arguments) that are not yet in the
    table (NaN): OpenCV's lens model inverted (``_camera_kernels._undistort_one``), once
    per pixel and camera."""
    h, w = depth32.shape if depth32.shape[0] else depth64.shape
    for p in range(uv.shape[0]):
        for k in range(s_px.shape[0]):
            i = np.rint(uv[p, 0] - s_px[k] * n_out[p, 0])
            j = np.rint(uv[p, 1] - s_px[k] * n_out[p, 1])
            if i < 0 or i >= w or j < 0 or j >= h:
                continue
            ii, jj = int(i), int(j)
            z = np.float64(depth32[jj, ii]) if depth32.shape[0] else depth64[jj, ii]
            if math.isfinite(z) and z > 0 and math.isnan(rays[jj, ii, 0]):
                rays[jj, ii, 0], rays[jj, ii, 1] = _undistort_one(
                    (i - lens[2]) / lens[4], (j - lens[3]) / lens[5], dist, int(lens[6]), lens[7]
                )


@njit(cache=True, error_model="numpy")
def depth_samples(uv, n_out, depth32, depth64, s_px, rays, lens):
    """``estimator.offset._depth_samples``: the depth image (h, w) (depth32 float32, or
    depth64 float64 where depth32 is (0, 0)) read at the pixels nearest uv - s n_out for
    each s of s_px (m,) and each point uv, n_out (n, 2): the pixels' rays (x, y, 1) times
    their depth, X (n, m, 3) camera frame metres (0 where no return), and ok (n, m).
    rays, lens: the camera (``_pixel_ray``)."""
    n, m = uv.shape[0], s_px.shape[0]
    X = np.zeros((n, m, 3))
    ok = np.zeros((n, m), np.bool_)
    for p in range(n):
        for k in range(m):
            u = uv[p, 0] - s_px[k] * n_out[p, 0]
            v = uv[p, 1] - s_px[k] * n_out[p, 1]
            X[p, k, 0], X[p, k, 1], X[p, k, 2], ok[p, k] = _pixel_depth(u, v, depth32, depth64, rays, lens)
    return X, ok


@njit(cache=True, error_model="numpy")
def depth_profiles(uv, n_out, depth32, depth64, s_px, rays, lens, d_C, n_s, jump_share, keep):
    """The depth image read as ``depth_samples`` (same arguments) and each sample X taken
    along its vertex's ray d_C (n, 3), a = X . d_C, and inwards across it, e = -X . n_s
    (n, m) each; where there is a return, seen (n, m); the samples the fits use (n, m):
    a return and e > 0, up to the first depth jump (more than ``jump_share`` of the depth
    from the last such sample: another surface beyond an occluding edge); the first
    ``keep`` samples' X (n, keep, 3); and a pixel's footprint across the edge at a, its
    variance (a / fx)^2 / 12 (n, m), m^2 (fx: the focal length, px, ``_pixel_ray``'s lens)."""
    n, m = uv.shape[0], s_px.shape[0]
    var_e = np.empty((n, m))
    a = np.empty((n, m))
    e = np.empty((n, m))
    seen = np.zeros((n, m), np.bool_)
    use = np.zeros((n, m), np.bool_)
    X = np.zeros((n, keep, 3))
    for p in range(n):
        last = math.nan
        going = True
        for k in range(m):
            u = uv[p, 0] - s_px[k] * n_out[p, 0]
            v = uv[p, 1] - s_px[k] * n_out[p, 1]
            x, y, z, ok = _pixel_depth(u, v, depth32, depth64, rays, lens)
            if k < keep:
                X[p, k, 0], X[p, k, 1], X[p, k, 2] = x, y, z
            seen[p, k] = ok
            a[p, k] = x * d_C[p, 0] + y * d_C[p, 1] + z * d_C[p, 2]
            e[p, k] = -(x * n_s[p, 0] + y * n_s[p, 1] + z * n_s[p, 2])
            var_e[p, k] = (a[p, k] / lens[4]) ** 2 / 12.0
            if going and ok and e[p, k] > 0:
                if math.isfinite(last) and abs(a[p, k] - last) > jump_share * abs(a[p, k]):
                    going = False
                else:
                    use[p, k] = True
                    last = a[p, k]
    return a, e, seen, use, X, var_e


@njit(cache=True, error_model="numpy")
def rim_refit(e, a, ok, var_e, rho, window):
    """a0 refitted on each rim (rho > 0) with its radius rho (n,) fixed over the first
    window (n,) valid samples of e, a, ok, var_e (n, m): a0 (n,), the residual sigma
    (n,), the samples used (n,) (``estimator.offset.lift_with_depth``)."""
    n, m = ok.shape
    a0 = np.zeros(n)
    sig = np.zeros(n)
    cnt = np.zeros(n, np.int64)
    for p in range(n):
        if not rho[p] > 0:
            continue
        s = 0.0
        c = 0
        for k in range(min(window[p], m)):
            if ok[p, k]:
                root = math.sqrt(max(2 * rho[p] * e[p, k] - e[p, k] * e[p, k], 1e-18))
                s += a[p, k] - (-root + 0.5 * rho[p] ** 2 / root**3 * var_e[p, k])
                c += 1
        a0[p] = s / max(c, 1)
        ss = 0.0
        for k in range(min(window[p], m)):
            if ok[p, k]:
                root = math.sqrt(max(2 * rho[p] * e[p, k] - e[p, k] * e[p, k], 1e-18))
                r = a[p, k] - (-root + 0.5 * rho[p] ** 2 / root**3 * var_e[p, k]) - a0[p]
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
    b2 = bound * bound
    b2_in = b2 * (1.0 - 1e-12)
    cand_d = np.empty(n)
    cand_i = np.empty(n, np.int64)
    work = np.empty(n)
    buf = np.empty(n)
    for i in range(n):
        c = 0
        for cy in range(max(gy[i] - 1, 0), min(gy[i] + 2, ny)):
            for cx in range(max(gx[i] - 1, 0), min(gx[i] + 2, nx)):
                cell = cy * nx + cx
                for s in range(start[cell], start[cell + 1]):
                    j = order[s]
                    du = uv[i, 0] - uv[j, 0]
                    dv = uv[i, 1] - uv[j, 1]
                    d2 = du * du + dv * dv
                    if d2 < b2_in:
                        cand_d[c] = d2
                        cand_i[c] = j
                        c += 1
                    elif d2 < b2:  # within rounding of the bound (the tree's own test: closer than it)
                        tie[i] = True
        kth = math.inf
        if c > k:
            work[:c] = cand_d[:c]
            kth = _select(work[:c], k - 1)
            if work[k:c].min() == kth:
                tie[i] = True
        if tie[i]:
            continue
        m = min(c, k)
        for q in range(r):
            cpos = 0
            for s in range(c):
                if cand_d[s] <= kth:
                    v = rho[q, cand_i[s]]
                    if v > 0:
                        buf[cpos] = v
                        cpos += 1
            if 2 * cpos > m:
                out[q, i] = _median(buf[:cpos])
    return out, tie
