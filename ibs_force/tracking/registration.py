"""The rigid motion between two depth images of the body: ICP (``register``).

The rigid motion p' = dR p + d laying a sample of one frame's surface points
(``surface.Sample``) onto another frame's surface (``surface.DepthFrame``), point to plane
(the two frames sample the surface at different points, which a point-to-point fit
mistakes for motion). A point's partner is the surface along its own ray (projective
association: no search, and none of a nearest-neighbour search's pull towards the
noise); pairs whose normals disagree (a face seen in one frame only) are dropped, and each
pair is weighed by Huber's function of its residual over its noise, so a stray return does
not drag the fit. The outline holds the directions a surface seen face-on leaves free:
each outline point's distance from the other frame's silhouette plane at its nearest
outline point (the plane through the camera's centre along the outline, so that the
partner's own depth does not enter), found among the cells around its own pixel. Each
row is weighed by its noise, fixed before the fit (the surface's from the depth noise,
the outline's from its pixels' sampling): a scale read off the fit's own residuals would
let a fit that has not converged keep its surface weak. The fit has converged when its
step is below ``ICP_TOL_SIGMA`` of its own sigma (or ``ICP_TOL``).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

#: a pair farther from its plane than this, or whose normals differ by more than this
#: angle, is not one point of the surface (m, degrees): a face seen in one frame and
#: not the next
PAIR_MAX_M = 0.05
NORMAL_MAX_DEG = 30.0
#: Huber's threshold on a pair's residual, in its noise's sigmas
HUBER = 2.0
#: the outline's weight against the surface's (rows of unit noise each), and its pairs'
#: largest distance (px)
OUTLINE_WEIGHT = 1.0
OUTLINE_PAIR_PX = 3.0
#: ICP's iterations at most; it has converged when every component of its step is below
#: this share of its sigma (the rest is below the noise), or below ICP_TOL (rad, m)
ICP_ITERATIONS = 30
ICP_TOL_SIGMA = 0.2
ICP_TOL = 1e-9


def _project(camera, p_cam: np.ndarray) -> np.ndarray:
    """Pixels (n, 2) of points (n, 3), camera frame (z > 0), lens distortion included
    (``estimator.camera.camera_to_pixels``; an undistorted lens by the pinhole's formula)."""
    from ibs_force.estimator.camera import camera_to_pixels

    return camera_to_pixels(camera, p_cam, distort=camera.distorted)


def _pairs(p: np.ndarray, dst, camera):
    """Each moved point's partner on ``dst`` along its ray: (indices into p, the partners'
    points (m, 3), normals (m, 3))."""
    uv = dst.cells_of(_project(camera, p))
    h, w = dst.ok.shape
    inside = (uv[:, 0] >= 0) & (uv[:, 0] < w) & (uv[:, 1] >= 0) & (uv[:, 1] < h) & (p[:, 2] > 0)
    idx = np.nonzero(inside)[0]
    uu, vv = uv[idx, 0], uv[idx, 1]
    keep = dst.ok[vv, uu]
    idx, uu, vv = idx[keep], uu[keep], vv[keep]
    return idx, dst.P[vv, uu], dst.N[vv, uu]


@dataclass
class Fit:
    """A registration: the motion ``R`` (3, 3), ``t`` (3,) m (camera frame; p' = R p + t),
    ``rms_m`` (the pairs' distances to their planes), ``share`` (of the points paired),
    and the covariance ``cov`` (6, 6) of its last step (rotation vector rad, translation
    m, camera frame) about the point ``centre`` (3,) m: the motion's error at a point x is
    w x (x - centre) + d, (w, d) of that covariance (the rows' noise as stated)."""

    R: np.ndarray
    t: np.ndarray
    rms_m: float
    share: float
    centre: np.ndarray
    cov: np.ndarray

    def point_cov(self, x: np.ndarray) -> np.ndarray:
        """The covariance (3, 3) m^2 of the motion's error at the point x (3,) m, camera
        frame."""
        a = np.asarray(x, float) - self.centre
        J = np.hstack([-np.array([[0.0, -a[2], a[1]], [a[2], 0.0, -a[0]], [-a[1], a[0], 0.0]]), np.eye(3)])
        return J @ self.cov @ J.T


def _cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Row-wise cross products (n, 3) of a (n, 3) and b (n, 3)."""
    out = np.empty_like(a)
    out[:, 0] = a[:, 1] * b[:, 2] - a[:, 2] * b[:, 1]
    out[:, 1] = a[:, 2] * b[:, 0] - a[:, 0] * b[:, 2]
    out[:, 2] = a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0]
    return out


def _outline_pairs(e: np.ndarray, dst, camera):
    """Each outline point e (k, 3) camera frame paired with the nearest of ``dst``'s
    outline points to its pixel (``surface.DepthFrame.outline_cell``), if within
    ``OUTLINE_PAIR_PX``: (indices into e, indices into dst's outline)."""
    if not len(e) or not len(dst.outline):
        return np.zeros(0, np.int64), np.zeros(0, np.int64)
    uv = _project(camera, e)
    cell = dst.cells_of(uv)
    h, w = dst.outline_cell.shape
    inside = (cell[:, 0] >= 0) & (cell[:, 0] < w) & (cell[:, 1] >= 0) & (cell[:, 1] < h)
    j = np.full(len(e), -1, np.int64)
    j[inside] = dst.outline_cell[cell[inside, 1], cell[inside, 0]]
    k = np.nonzero(j >= 0)[0]
    near = np.sum((dst.outline_uv[j[k]] - uv[k]) ** 2, axis=1) <= OUTLINE_PAIR_PX**2
    return k[near], j[k[near]]


def _normal_equations(rows: np.ndarray, rhs: np.ndarray, sigma: float):
    """H (6, 6) and g (6,) of rows (m, 6) and right-hand sides (residuals, m) over their
    noise ``sigma``, each weighed by Huber's function at ``HUBER`` sigmas."""
    b = rhs / sigma
    wt = np.minimum(1.0, HUBER / np.maximum(np.abs(b), 1e-300)) / sigma**2
    A = rows * wt[:, None]
    return A.T @ rows, A.T @ rhs


def register(src, dst, camera, R0=np.eye(3), t0=np.zeros(3)):
    """The rigid motion (R (3, 3), t (3,)), camera frame, laying ``src`` onto ``dst``,
    from the guess (R0, t0): see the module docstring. Returns a ``Fit``."""
    R, t = np.array(R0, float), np.array(t0, float)
    rms = share = np.nan
    cos_max = np.cos(np.radians(NORMAL_MAX_DEG))
    sigma_s = float(np.hypot(src.point_sigma_m, dst.point_sigma_m))
    for _ in range(ICP_ITERATIONS):
        p = src.points @ R.T + t
        idx, q, n = _pairs(p, dst, camera)
        p = p[idx]
        r = np.sum((p - q) * n, axis=1)
        near = (np.abs(r) < PAIR_MAX_M) & (np.sum((src.normals[idx] @ R.T) * n, axis=1) > cos_max)
        if near.sum() < 6:
            raise ValueError("the frames' surfaces do not overlap: too few pairs to register")
        p, n, r = p[near], n[near], r[near]
        c = p.mean(axis=0)  # rotations about the points' centre: rotation and translation apart
        H, g = _normal_equations(np.hstack([_cross(p - c, n), n]), -r, sigma_s)
        e = src.outline @ R.T + t
        ke, je = _outline_pairs(e, dst, camera)
        if len(ke):
            pe, ne = e[ke], dst.outline_n[je]
            He, ge = _normal_equations(np.hstack([_cross(pe - c, ne), ne]), -np.sum(pe * ne, axis=1),
                                       dst.outline_sigma_m)  # fmt: skip
            H, g = H + OUTLINE_WEIGHT**2 * He, g + OUTLINE_WEIGHT**2 * ge
        Hinv = np.linalg.pinv(H)  # 6 unknowns
        x = Hinv @ g
        dR = rotvec_to_R(x[:3])
        R, t = dR @ R, dR @ (t - c) + c + x[3:]
        rms, share = float(np.sqrt(np.mean(r**2))), len(r) / len(src.points)
        if np.all(np.abs(x) <= np.maximum(ICP_TOL_SIGMA * np.sqrt(np.maximum(np.diag(Hinv), 0.0)), ICP_TOL)):
            break
    return Fit(R, t, rms, share, c, Hinv)


def rotvec_to_R(w: np.ndarray) -> np.ndarray:
    """The rotation matrix (3, 3) of a rotation vector w (3,) rad (Rodrigues)."""
    a = float(np.sqrt(w @ w))
    if a < 1e-300:
        return np.eye(3)
    k = w / a
    K = np.array([[0.0, -k[2], k[1]], [k[2], 0.0, -k[0]], [-k[1], k[0], 0.0]])
    return np.eye(3) + np.sin(a) * K + (1.0 - np.cos(a)) * (K @ K)


def R_to_rotvec(R: np.ndarray) -> np.ndarray:
    """Rotation vector(s) (..., 3), rad, of rotation matrices (..., 3, 3)."""
    from scipy.spatial.transform import Rotation

    return Rotation.from_matrix(R).as_rotvec()
