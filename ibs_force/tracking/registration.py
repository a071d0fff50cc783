"""The body's turning from depth images: rotations frame to frame, its spin and its CoM.

Each depth image gives the visible surface as points in T with their normals (``surface``).
Consecutive frames are registered by point-to-plane ICP (``register``): the rigid motion
p_k = dR_k p_(k-1) + dt_k (frame T) that lays frame k-1's points onto frame k's surface.
Point to plane, not point to point: the two frames sample the surface at different
points, which a point-to-point fit mistakes for motion; a plane does not care.

The CoM is the point about which the body turns. Free of torque it drifts in a straight
line, c(t) = c0 + v t, and is carried by each frame's motion from frame 0:
c(t_k) = R_k c0 + t_k, so (I - R_k) c0 + t_k v = t_k for every frame k (R_k, t_k the
motions chained from frame 0): linear least squares in (c0, v) over all frames
(``com_from_motions``). It needs the spin axis to move (a tumble): about a fixed axis,
the CoM's place along it is not seen, and the fit says so (``RankError``).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

#: a pixel's normal from its neighbours NORMAL_STEP px away; kept where all of them see the
#: body (not across its outline). Creases keep their blended normals: they move with the
#: body and hold the fit where its flat faces alone would let it slide
NORMAL_STEP = 1
#: ICP: pairs farther apart than this are not one point of the surface (m); iterations
#: and the step (rad, m) below which the fit has converged
PAIR_MAX_M = 0.05
ICP_ITERATIONS = 30
ICP_TOL = 1e-10
#: the outline's weight in the fit, against the surface's: it holds the directions the
#: surface leaves free (a body seen face-on slides along its face), at the price of its
#: points' sampling (half a pixel), so it is kept small
OUTLINE_WEIGHT = 0.1
#: at most this many points of the earlier frame of a pair take part (every n-th; the
#: later frame's are all kept: thinning them costs the CoM accuracy): the fit's cost
MAX_POINTS = 2000


class RankError(ValueError):
    """The frames' motions do not fix the CoM (the body turned about one fixed axis)."""


def surface(depth_m: np.ndarray, camera):
    """The visible surface of a depth image (h, w) z-depth metres (NaN or 0: none):
    points (n, 3) m and unit normals (n, 3) towards the camera, frame T, at every pixel
    whose neighbours (``NORMAL_STEP``) all see the body; and the outline's points (k, 3)
    m, frame T: pixels of the body beside one that is not (inside the view's border)."""
    from ibs_force.estimator.camera import pixels_to_normalised

    z = np.asarray(depth_m, float)
    z = np.where(np.isfinite(z) & (z > 0), z, np.nan)
    rows, cols = np.nonzero(np.isfinite(z))
    if len(rows) == 0:
        raise ValueError("a depth image without the target (no return)")
    v0, u0 = max(rows.min() - 2, 0), max(cols.min() - 2, 0)  # the body's box, 2 px around it
    z = z[v0 : rows.max() + 3, u0 : cols.max() + 3]
    h, w = z.shape
    v, u = np.mgrid[v0 : v0 + h, u0 : u0 + w]
    xy = pixels_to_normalised(camera, np.c_[u.ravel(), v.ravel()].astype(float)).reshape(h, w, 2)
    P = np.dstack([xy * z[..., None], z])  # camera frame
    s = NORMAL_STEP
    N = np.full_like(P, np.nan)
    dx, dy = P[s:-s, 2 * s :] - P[s:-s, : -2 * s], P[2 * s :, s:-s] - P[: -2 * s, s:-s]
    n = np.cross(dx, dy)
    n /= np.linalg.norm(n, axis=2, keepdims=True)
    n *= -np.sign(np.sum(n * P[s:-s, s:-s], axis=2, keepdims=True))  # towards the camera
    N[s:-s, s:-s] = n
    ok = np.isfinite(N).all(axis=2)
    seen = np.isfinite(z)
    inner = seen.copy()
    inner[1:-1, 1:-1] &= seen[:-2, 1:-1] & seen[2:, 1:-1] & seen[1:-1, :-2] & seen[1:-1, 2:]
    edge = seen & ~inner
    H, W = np.shape(depth_m)
    at_border = (v == 0) | (v == H - 1) | (u == 0) | (u == W - 1)
    edge &= ~at_border  # the view's own border is not the body's
    R = camera.R_T_from_cam
    return P[ok] @ R.T + camera.t_T_cam, N[ok] @ R.T, P[edge] @ R.T + camera.t_T_cam


def _rotvec_to_R(w: np.ndarray) -> np.ndarray:
    from scipy.spatial.transform import Rotation

    return Rotation.from_rotvec(w).as_matrix()


def R_to_rotvec(R: np.ndarray) -> np.ndarray:
    """Rotation vector(s) (..., 3), rad, of rotation matrices (..., 3, 3)."""
    from scipy.spatial.transform import Rotation

    return Rotation.from_matrix(R).as_rotvec()


def register(src, dst, R0=np.eye(3), t0=np.zeros(3)):
    """The rigid motion (R (3, 3), t (3,)) laying ``src`` onto ``dst`` (each a
    ``surface``: points, normals, outline points), from the guess (R0, t0): point-to-plane
    ICP on the surface, point to point (``OUTLINE_WEIGHT``) on the outline. Returns
    (R, t, rms_m: the surface pairs' distance to their planes)."""
    from scipy.spatial import cKDTree

    q_dst, n_dst, e_dst = dst
    tree, tree_e = cKDTree(q_dst), cKDTree(e_dst) if len(e_dst) else None
    R, t = np.array(R0, float), np.array(t0, float)
    rms = np.nan
    for _ in range(ICP_ITERATIONS):
        p = src[0] @ R.T + t
        d, j = tree.query(p, distance_upper_bound=PAIR_MAX_M)
        keep = np.isfinite(d)
        if keep.sum() < 6:
            raise ValueError("the frames' surfaces do not overlap: too few pairs to register")
        p, q, n = p[keep], q_dst[j[keep]], n_dst[j[keep]]
        A, b = np.c_[np.cross(p, n), n], -np.sum((p - q) * n, axis=1)
        if tree_e is not None and len(src[2]):
            A_e, b_e = _outline_rows(src[2] @ R.T + t, tree_e, e_dst)
            A, b = np.r_[A, OUTLINE_WEIGHT * A_e], np.r_[b, OUTLINE_WEIGHT * b_e]
        x = np.linalg.solve(A.T @ A, A.T @ b)  # the normal equations: 6 unknowns, many rows
        dR = _rotvec_to_R(x[:3])
        R, t = dR @ R, dR @ t + x[3:]
        rms = float(np.sqrt(np.mean((b[: len(p)] - A[: len(p)] @ x) ** 2)))
        if np.linalg.norm(x[:3]) < ICP_TOL and np.linalg.norm(x[3:]) < ICP_TOL:
            break
    return R, t, rms


def _outline_rows(p, tree, e_dst):
    """Point-to-point rows (3k, 6) and right-hand sides (3k,) of outline points p (k, 3)
    paired with their nearest outline points of the other frame."""
    d, j = tree.query(p, distance_upper_bound=PAIR_MAX_M)
    keep = np.isfinite(d)
    p, q = p[keep], e_dst[j[keep]]
    rows = [np.c_[np.cross(p, e), np.broadcast_to(e, p.shape)] for e in np.eye(3)]
    return np.concatenate(rows), np.concatenate([-(p - q)[:, a] for a in range(3)])


@dataclass
class Motions:
    """Each frame's motion from frame 0 (``R`` (n, 3, 3), ``t`` (n, 3) m, frame T:
    p_k = R_k p_0 + t_k) and the increments' angular velocities ``omega_T`` (n - 1, 3)
    rad/s (the rotation vector of frame k-1 -> k over its interval), frame T."""

    R: np.ndarray
    t: np.ndarray
    omega_T: np.ndarray
    rms_m: np.ndarray


def chain_motions(depths, camera, t_s) -> Motions:
    """Register each depth image (n of (h, w) metres) onto the next (``register``), each
    from the previous interval's motion as its guess, and chain the motions from frame 0.
    t_s (n,) the frames' times, seconds."""
    n = len(depths)
    R, t = np.empty((n, 3, 3)), np.empty((n, 3))
    R[0], t[0] = np.eye(3), np.zeros(3)
    omega, rms = np.empty((n - 1, 3)), np.empty(n - 1)
    prev = surface(depths[0], camera)
    dR, dt = np.eye(3), np.zeros(3)
    for k in range(1, n):
        cur = surface(depths[k], camera)
        src = (prev[0][:: max(1, len(prev[0]) // MAX_POINTS)], None, prev[2])
        dR, dt, rms[k - 1] = register(src, cur, dR, dt)
        R[k], t[k] = dR @ R[k - 1], dR @ t[k - 1] + dt
        omega[k - 1] = R_to_rotvec(dR) / (t_s[k] - t_s[k - 1])
        prev = cur
    return Motions(R, t, omega, rms)


def com_from_motions(m: Motions, t_s):
    """The CoM's place c0 (3,) m at t_s[0] and drift v (3,) m/s, frame T, and their
    covariance (6, 6), by linear least squares over (I - R_k) c0 + (t_k - t_0) v = t_k
    (see the module docstring).

    The covariance: each interval's motion errs on its own, so the chained t_k are a
    random walk of the intervals' errors, t = G d (G's block (k, j) = R_k R_j^T, j <= k;
    d the intervals' translations). Their covariance, Sigma_d (3, 3), is read off the
    intervals' own residuals against the fit, c_k - dR_k c_(k-1) - d_k, and carried
    through G and the least squares."""
    n = len(t_s)
    tau = np.asarray(t_s, float) - t_s[0]
    I3 = np.eye(3)[None]
    A = np.zeros((3 * n, 6))
    A[:, :3] = (I3 - m.R).reshape(3 * n, 3)
    A[:, 3:] = (tau[:, None, None] * I3).reshape(3 * n, 3)
    sv = np.linalg.svd(A, compute_uv=False)
    if n < 5 or sv[-1] < 1e-6 * sv[0]:
        raise RankError(
            "the depth frames do not fix the CoM: the body turned about one fixed axis (or too few frames), "
            "so its place along that axis is not seen: give the CoM"
        )
    pinv = np.linalg.pinv(A)
    x = pinv @ m.t.reshape(3 * n)
    c = x[:3] + tau[:, None] * x[3:]  # (n, 3)
    dR = np.einsum("kij,klj->kil", m.R[1:], m.R[:-1])  # R_k R_(k-1)^T
    d = m.t[1:] - np.einsum("kij,kj->ki", dR, m.t[:-1])
    res = c[1:] - np.einsum("kij,kj->ki", dR, c[:-1]) - d
    Sigma_d = res.T @ res / max(n - 1 - 6, 1)
    B = np.einsum("akj,kjl->akl", pinv.reshape(6, n, 3), m.R)  # pinv's block k times R_k
    S = np.cumsum(B[:, ::-1], axis=1)[:, ::-1]  # sum over k >= j
    PG = np.einsum("ajl,jml->ajm", S[:, 1:], m.R[1:]).reshape(6, 3 * (n - 1))  # pinv G: block j, S_j R_j^T
    cov = PG @ np.kron(np.eye(n - 1), Sigma_d) @ PG.T
    return x[:3], x[3:], cov


def spin(omega_T: np.ndarray):
    """The spin over a run from the intervals' angular velocities (n, 3) rad/s, frame T:
    (rate rad/s, the mean of |omega|; axis (3,), the unit mean of omega)."""
    w = np.asarray(omega_T, float)
    mean = w.mean(axis=0)
    return float(np.linalg.norm(w, axis=1).mean()), mean / np.linalg.norm(mean)
