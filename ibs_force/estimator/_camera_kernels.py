"""Compiled loops of ``estimator.camera`` (numba): OpenCV's lens model inverted point by
point (``undistort_points``), and the silhouette's vertices through a camera at the
beam's apex to the force's moments and edge sensitivities in one pass (``apex_outline``,
for ``estimate``)."""

from __future__ import annotations

import math

import numpy as np

from ibs_force.estimator._jit import njit
from ibs_force.estimator._method3_kernels import _add_edge_sums, _add_segment_moments


@njit(cache=True, error_model="numpy")
def undistort_points(uv, fx, fy, cx, cy, dist, iterations, tol):
    """OpenCV's lens model inverted, point by point: pixels uv (n, 2) -> undistorted
    normalised coordinates (n, 2) (``camera.pixels_to_normalised``). dist: k1, k2, p1, p2,
    k3[, k4, k5, k6]. Newton's method on the forward model from the distorted point, with
    its exact Jacobian, until the step is below tol (normalised units) or after
    ``iterations``: a few steps where OpenCV's fixed-point iteration takes many."""
    out = np.empty((uv.shape[0], 2))
    for i in range(uv.shape[0]):
        out[i, 0], out[i, 1] = _undistort_one((uv[i, 0] - cx) / fx, (uv[i, 1] - cy) / fy, dist, iterations, tol)
    return out


@njit(cache=True, inline="always", error_model="numpy")
def _undistort_one(xd, yd, dist, iterations, tol):
    """``undistort_points`` for one distorted normalised point (xd, yd): (x, y)."""
    k1, k2, p1, p2, k3 = dist[0], dist[1], dist[2], dist[3], dist[4]
    k4 = k5 = k6 = 0.0
    if dist.shape[0] >= 8:
        k4, k5, k6 = dist[5], dist[6], dist[7]
    x, y = xd, yd
    for _ in range(iterations):
        r2 = x * x + y * y
        a = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3))
        b = 1.0 + r2 * (k4 + r2 * (k5 + r2 * k6))
        ib = 1.0 / b
        c = a * ib
        dc = ((k1 + r2 * (2 * k2 + 3 * k3 * r2)) - c * (k4 + r2 * (2 * k5 + 3 * k6 * r2))) * ib
        fx_ = x * c + 2 * p1 * x * y + p2 * (r2 + 2 * x * x) - xd
        fy_ = y * c + p1 * (r2 + 2 * y * y) + 2 * p2 * x * y - yd
        j11 = c + 2 * x * x * dc + 2 * p1 * y + 6 * p2 * x
        j12 = 2 * x * y * dc + 2 * p1 * x + 2 * p2 * y
        j22 = c + 2 * y * y * dc + 6 * p1 * y + 2 * p2 * x  # (j21 = j12)
        det = j11 * j22 - j12 * j12
        if det == 0.0 or not math.isfinite(det):
            break
        idet = 1.0 / det
        sx = (j22 * fx_ - j12 * fy_) * idet
        sy = (j11 * fy_ - j12 * fx_) * idet
        x -= sx
        y -= sy
        if abs(sx) + abs(sy) <= tol:
            break
    return x, y


@njit(cache=True, error_model="numpy")
def apex_outline(X, ends, fallback, fx, fy, cx, cy, dist, R, f, tan_a0, C, cut, ratio, iterations, tol, w, h):
    """From the silhouette's vertices X (k, 2) pixels and its segments ``ends`` (n, 2) to
    what a camera at the apex tells of the force, in one pass (``estimate``):

    * each vertex through the camera (K's fx, fy, cx, cy; dist (0,) or OpenCV's 5 or 8
      coefficients, ``_undistort_one``; R (3, 3) R_T_from_cam) onto the normalised beam
      plane: V_n (k, 2) = f-plane point / (f tan a0);
    * the segments' moments of exp(-C/2 r^2) (``_add_segment_moments``: the sum (3,) and
      the indices of those left to the exact path);
    * their edge sensitivity sums (``_add_edge_sums``, L_px each segment's length in
      pixels, fallback (n,) uint8);
    * whether a segment on the image's border (w x h, ``contour.on_border``) starts
      inside the cut circle; and whether any vertex's ray lies behind the apex (then
      V_n is not meaningful).

    Returns (V_n, moments, near, sg, sg2, sfb, border_in_cut, behind)."""
    k = X.shape[0]
    V = np.empty((k, 2))
    behind = False
    scale = f * tan_a0
    for i in range(k):
        x = (X[i, 0] - cx) / fx
        y = (X[i, 1] - cy) / fy
        if dist.shape[0] > 0:
            x, y = _undistort_one(x, y, dist, iterations, tol)
        rx = R[0, 0] * x + R[0, 1] * y + R[0, 2]
        ry = R[1, 0] * x + R[1, 1] * y + R[1, 2]
        rz = R[2, 0] * x + R[2, 1] * y + R[2, 2]
        if not rz > 0.0:
            behind = True
            rz = 1.0
        V[i, 0] = f * rx / rz / scale
        V[i, 1] = f * ry / rz / scale
    n = ends.shape[0]
    mom = np.zeros(3)
    near = np.empty(n, np.int64)
    n_near = 0
    sg = np.zeros(3)
    sg2 = np.zeros(3)
    sfb = np.zeros(3)
    a = 0.5 * C
    ea = math.exp(-a)
    border_in_cut = False
    for s in range(n):
        i, j = ends[s, 0], ends[s, 1]
        px, py, qx, qy = V[i, 0], V[i, 1], V[j, 0], V[j, 1]
        if not _add_segment_moments(mom, px, py, qx, qy, a, ea, cut, ratio):
            near[n_near] = s
            n_near += 1
        L_px = math.hypot(X[j, 0] - X[i, 0], X[j, 1] - X[i, 1])
        _add_edge_sums(sg, sg2, sfb, px, py, qx, qy, L_px, fallback[s] > 0, C, tan_a0, cut)
        if (
            not border_in_cut
            and (X[i, 0] <= 0 or X[i, 1] <= 0 or X[i, 0] >= w - 1 or X[i, 1] >= h - 1)
            and px * px + py * py <= 1.0
        ):
            border_in_cut = True
    return V, mom, near[:n_near], sg, sg2, sfb, border_in_cut, behind
