"""How the body turns, from its depth images: its attitude over time, its angular velocity,
its spin and its CoM.

**Keyframes.** A slowly turning body turns little from one frame to the next (Envisat at
a 135 s period: 0.27 degrees per frame at 10 frames a second), so a rotation measured
frame to frame is mostly the registration's noise, and chaining such steps adds that
noise up. Each frame is therefore registered (``registration.register``) to a keyframe,
the last frame at which the body had turned ``KEY_ANGLE_RAD`` since the keyframe before
(or ``KEY_MAX_FRAMES`` had passed, or fewer than ``KEY_MIN_SHARE`` of its points still
paired): each measured rotation is then large against its noise, and the attitudes are
chained through the keyframes alone. The guess for each registration is the last one
carried on by the last frame-to-frame step.

**Angular velocity.** Each interval's angular velocity is the slope of a quadratic fit, in
time, of the rotation vectors of the attitudes around the interval's middle, taken
relative to the attitude there (so the slope is the angular velocity itself, not the
rotation vector's rate); the fit spans the frames within which the body turns
``OMEGA_WINDOW_RAD`` either side (at least the interval's own two frames). Where the
attitudes are exact, two frames give the interval's rotation exactly; where they are
noisy, the span averages the noise down, at the price of a bias of the third order in
the span.

**The CoM** is the point about which the body turns. Free of torque it drifts in a
straight line, c(t) = c0 + v t, and each registered motion (keyframe j to frame k:
p_k = dR p_j + d) carries it on: c(t_k) = dR c(t_j) + d, so
(I - dR) c0 + (tau_k I - tau_j dR) v = d for every frame: linear in (c0, v)
(``com_from_motions``), each frame weighed by its registration's own covariance (a
direction its view leaves free weighs little there), scaled to the residuals. The frames
registered to one keyframe share that keyframe's errors, so the covariance is the
cluster-robust (sandwich) one, the clusters the keyframes. It needs the spin axis to move
(a tumble): about a fixed axis, the CoM's place along it is not seen, and the fit says so
(``RankError``).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ibs_force.tracking.registration import R_to_rotvec, register, rotvec_to_R
from ibs_force.tracking.surface import depth_frame

#: a frame becomes the next keyframe once the body has turned this much (rad) since the
#: keyframe, or this many frames have passed, or fewer than this share of the
#: keyframe's points pair with the frame's surface
KEY_ANGLE_RAD = 0.35
KEY_MAX_FRAMES = 100
KEY_MIN_SHARE = 0.6
#: the angular velocity's fit spans the frames within which the body turns this much
#: (rad) either side of the interval
OMEGA_WINDOW_RAD = 0.1
#: the CoM's fit: its rows' covariances read off the residuals and the fit repeated, this
#: many times
COM_REWEIGHTS = 2
#: no registered motion is taken to be known better than this share of a pixel's
#: footprint at the body (the renderer's and the outline's own limits): each row adds
#: such an error, independent, to the CoM's stated covariance
ROW_FLOOR_PX = 0.02


class RankError(ValueError):
    """The frames' motions do not fix the CoM (the body turned about one fixed axis)."""


@dataclass
class Motions:
    """The body's motion over n frames, frame T: ``ref`` (n,) int, the keyframe each frame
    was registered to (frame 0: itself); ``dR`` (n, 3, 3) and ``d`` (n, 3) m, that motion
    (p_k = dR_k p_ref + d_k); ``R`` (n, 3, 3) and ``t`` (n, 3) m, the motion from frame 0
    (p_k = R_k p_0 + t_k); ``omega_T`` (n - 1, 3) rad/s, each interval's angular velocity;
    ``rms_m`` (n,), each registration's residual (0 for frame 0); ``fit_cov``, each
    registration's (centre (n, 3) m, covariance (n, 6, 6)) in T (``registration.Fit``),
    or None; ``pixel_m``, a pixel's footprint at the body (m, 0: unknown)."""

    ref: np.ndarray
    dR: np.ndarray
    d: np.ndarray
    R: np.ndarray
    t: np.ndarray
    omega_T: np.ndarray
    rms_m: np.ndarray
    fit_cov: tuple = None
    pixel_m: float = 0.0


def _compose(a, b):
    """The motion a after b, each (R (3, 3), t (3,))."""
    return a[0] @ b[0], a[0] @ b[1] + a[1]


def _inverse(a):
    return a[0].T, -a[0].T @ a[1]


def _to_T(camera, R_c: np.ndarray, t_c: np.ndarray):
    """Motions R_c (n, 3, 3), t_c (n, 3) of points in the camera frame as motions in T."""
    Rc, tc = camera.R_T_from_cam, np.asarray(camera.t_T_cam, float)
    R = np.einsum("ij,kjl,ml->kim", Rc, R_c, Rc)  # Rc R_c Rc^T
    return R, t_c @ Rc.T + tc - R @ tc


def _fits_to_T(camera, fits: list):
    """Each registration's step covariance in T: (centres (n, 3) m, covariances (n, 6, 6)),
    frame 0's zero."""
    Rc, tc = camera.R_T_from_cam, np.asarray(camera.t_T_cam, float)
    n = len(fits)
    centres, covs = np.zeros((n, 3)), np.zeros((n, 6, 6))
    B = np.kron(np.eye(2), Rc)  # rotation vector and translation both turn with the frame
    for k, f in enumerate(fits):
        if f is not None:
            centres[k], covs[k] = Rc @ f.centre + tc, B @ f.cov @ B.T
    return centres, covs


def register_frames(depths, camera, t_s) -> Motions:
    """Register each depth image (n of (h, w) z-depth metres) to its keyframe (see the
    module docstring). t_s (n,) the frames' times, seconds."""
    n = len(depths)
    ref = np.zeros(n, np.int64)
    rel = [(np.eye(3), np.zeros(3))] * n  # keyframe -> frame, camera frame
    absolute = [(np.eye(3), np.zeros(3))] * n  # frame 0 -> frame, camera frame
    rms = np.zeros(n)
    fits = [None] * n
    try:
        first = depth_frame(depths[0], camera)
    except ValueError as exc:
        raise ValueError(f"depth frame 0: {exc}") from None
    key, key_src, box = 0, first.sample(), first.box
    for k in range(1, n):
        try:
            cur = depth_frame(depths[k], camera, hint=box)
        except ValueError as exc:
            raise ValueError(f"depth frame {k}: {exc}") from None
        box = cur.box
        guess = absolute[k - 1]
        if k >= 2:  # the last step again
            guess = _compose(_compose(absolute[k - 1], _inverse(absolute[k - 2])), absolute[k - 1])
        R0, t0 = _compose(guess, _inverse(absolute[key]))
        R0 = rotvec_to_R(R_to_rotvec(R0))  # back onto the rotations: the chain's rounding would grow
        try:
            fit = register(key_src, cur, camera, R0, t0)
        except ValueError as exc:
            raise ValueError(f"depth frame {k}: {exc}") from None
        R, t, rms[k], share = fit.R, fit.t, fit.rms_m, fit.share
        ref[k], rel[k], fits[k] = key, (R, t), fit
        absolute[k] = _compose((R, t), absolute[key])
        if np.linalg.norm(R_to_rotvec(R)) > KEY_ANGLE_RAD or k - key >= KEY_MAX_FRAMES or share < KEY_MIN_SHARE:
            key, key_src = k, cur.sample()
    dR, d = _to_T(camera, np.array([a[0] for a in rel]), np.array([a[1] for a in rel]))
    R_abs, t_abs = _to_T(camera, np.array([a[0] for a in absolute]), np.array([a[1] for a in absolute]))
    pixel_m = float(np.median([f.centre[2] for f in fits[1:]])) / float(np.sqrt(camera.K[0, 0] * camera.K[1, 1]))
    omega = angular_velocity(R_abs, t_s)
    return Motions(ref, dR, d, R_abs, t_abs, omega, rms, _fits_to_T(camera, fits), pixel_m)


def angular_velocity(R: np.ndarray, t_s) -> np.ndarray:
    """Each interval's angular velocity (n - 1, 3) rad/s, frame T, from the attitudes R
    (n, 3, 3) (any fixed reference) at times t_s (n,) s: see the module docstring."""
    from scipy.spatial.transform import Rotation

    t_s = np.asarray(t_s, float)
    n = len(t_s)
    if n < 2:
        return np.zeros((0, 3))
    step = R_to_rotvec(np.einsum("kij,klj->kil", R[1:], R[:-1]))  # R_(k+1) R_k^T
    rate = float(np.median(np.linalg.norm(step, axis=1) / np.diff(t_s)))
    dt = float(np.median(np.diff(t_s)))
    h = int(np.clip(np.ceil(OMEGA_WINDOW_RAD / max(rate * dt, 1e-300)), 1, max(1, n // 2)))
    i = np.arange(n - 1)
    lo = np.clip(i + 1 - h, 0, n - 2 * h) if n >= 2 * h else np.zeros(n - 1, np.int64)
    idx = lo[:, None] + np.arange(min(2 * h, n))  # (n - 1, m) frames of each interval's fit
    mid = Rotation.from_rotvec(0.5 * step) * Rotation.from_matrix(R[:-1])  # the attitude halfway
    rel = np.einsum("kmij,klj->kmil", R[idx], mid.as_matrix())  # R_j R_mid^T
    phi = R_to_rotvec(rel.reshape(-1, 3, 3)).reshape(idx.shape + (3,))
    tau = t_s[idx] - 0.5 * (t_s[:-1] + t_s[1:])[:, None]  # (n - 1, m)
    deg = 2 if idx.shape[1] >= 4 else 1
    V = np.stack([tau**p for p in range(deg + 1)], axis=2)  # (n - 1, m, deg + 1)
    coef = np.linalg.solve(np.einsum("kmp,kmq->kpq", V, V), np.einsum("kmp,kmc->kpc", V, phi))
    return coef[:, 1, :]


def _row_covariances(m: Motions, k: np.ndarray, c_T: np.ndarray) -> np.ndarray:
    """The registrations' own covariances (N, 3, 3) m^2 of their motions' errors at the CoM
    c_T (N, 3) m of each frame k (N,) (``registration.Fit``), or the identity without
    them."""
    if m.fit_cov is None:
        return np.broadcast_to(np.eye(3), (len(k), 3, 3)).copy()
    centres, covs = m.fit_cov
    a = c_T - centres[k]
    z = np.zeros(len(k))
    ax = np.stack([np.stack([z, -a[:, 2], a[:, 1]], -1), np.stack([a[:, 2], z, -a[:, 0]], -1),
                   np.stack([-a[:, 1], a[:, 0], z], -1)], -2)  # fmt: skip
    J = np.concatenate([-ax, np.broadcast_to(np.eye(3), (len(k), 3, 3))], axis=2)  # (N, 3, 6)
    return np.einsum("kia,kab,kjb->kij", J, covs[k], J)


def _variance_components(res: np.ndarray, C: np.ndarray, floor_m: float) -> np.ndarray:
    """The rows' covariances S_k = alpha C_k + beta I (N, 3, 3) of the residuals res
    (N, 3), alpha and beta (>= 0) by maximum likelihood: the registrations' own
    covariances C (N, 3, 3), scaled, and an error they do not hold (isotropic), at least
    ``floor_m`` (m, 1 sigma)."""
    from scipy.optimize import minimize

    I3 = np.eye(3)
    scale_c = float(np.median(np.trace(C, axis1=1, axis2=2))) or 1.0
    scale_r = float(np.mean(np.sum(res**2, axis=1))) / 3 or 1e-30
    Cn = C / scale_c

    def nll(p):
        S = np.exp(p[0]) * Cn + np.exp(p[1]) * I3
        L = np.linalg.cholesky(S)
        y = np.linalg.solve(L, res[:, :, None] / np.sqrt(scale_r))[..., 0]
        return float(np.sum(y * y) + 2 * np.sum(np.log(np.abs(np.diagonal(L, axis1=1, axis2=2)))))

    p = minimize(nll, np.log([0.5, 0.5]), method="Nelder-Mead", options={"xatol": 1e-3, "fatol": 1e-6}).x
    return scale_r * np.exp(p[0]) * Cn + max(scale_r * np.exp(p[1]), floor_m**2) * I3


def com_from_motions(m: Motions, t_s):
    """The CoM's place c0 (3,) m at t_s[0] and drift v (3,) m/s, frame T, and their
    covariance (6, 6), by least squares over the registered motions,
    (I - dR) c0 + (tau_k I - tau_ref dR) v = d (see the module docstring).

    Each row is weighed by its covariance S_k = alpha C_k + beta I: C_k the registration's
    own (its motion's error at the CoM: a direction the frame's view leaves free, such as
    a slide along a face, weighs little), alpha and beta by maximum likelihood from the
    residuals of a first, ordinary fit (``_variance_components``), then the fit repeated
    with them. Its covariance is the cluster-robust one over the keyframes (with the
    small-sample factor G / (G - 1) (N - 1) / (N - 6)), plus each row's floor
    (``ROW_FLOOR_PX``) carried through the fit."""
    tau = np.asarray(t_s, float) - t_s[0]
    k = np.nonzero(m.ref != np.arange(len(tau)))[0]
    I3 = np.eye(3)[None]
    dR, j = m.dR[k], m.ref[k]
    A = np.concatenate([I3 - dR, tau[k, None, None] * I3 - tau[j, None, None] * dR], axis=2)  # (N, 3, 6)
    A2, b = A.reshape(-1, 6), m.d[k].reshape(-1)
    sv = np.linalg.svd(A2, compute_uv=False) if len(k) else np.zeros(1)
    groups = np.unique(j)
    if len(k) < 4 or len(groups) < 2 or sv[-1] < 1e-6 * sv[0]:
        raise RankError(
            "the depth frames do not fix the CoM: the body turned about one fixed axis, or too little over the run "
            "(fewer than two keyframes), so its place is not seen: give the CoM"
        )
    x = np.linalg.lstsq(A2, b, rcond=None)[0]
    for _ in range(COM_REWEIGHTS):
        res = (b - A2 @ x).reshape(-1, 3)
        S = _variance_components(res, _row_covariances(m, k, x[:3] + tau[k, None] * x[3:]), 1e-3 * m.pixel_m)
        Wh = np.linalg.inv(np.linalg.cholesky(S))  # Wh S Wh^T = I
        Aw, bw = np.einsum("kij,kjl->kil", Wh, A), np.einsum("kij,kj->ki", Wh, m.d[k])
        x = np.linalg.lstsq(Aw.reshape(-1, 6), bw.reshape(-1), rcond=None)[0]
    bread = np.linalg.inv(np.einsum("kia,kib->ab", Aw, Aw))
    score = np.einsum("kia,ki->ka", Aw, bw - Aw @ x)  # each row's part of the gradient
    per_group = np.array([score[j == g].sum(axis=0) for g in groups])
    G, N = len(groups), 3 * len(k)
    meat = per_group.T @ per_group * G / (G - 1) * (N - 1) / max(N - 6, 1)
    WhWh = np.einsum("kij,klj->kil", Wh, Wh)
    meat += (ROW_FLOOR_PX * m.pixel_m) ** 2 * np.einsum("kia,kij,kjb->ab", Aw, WhWh, Aw)  # the rows' floor
    return x[:3], x[3:], bread @ meat @ bread


def spin(omega_T: np.ndarray):
    """The spin over a run from the intervals' angular velocities (n, 3) rad/s, frame T:
    (rate rad/s, the mean of |omega|; axis (3,), the unit mean of omega)."""
    w = np.asarray(omega_T, float)
    mean = w.mean(axis=0)
    return float(np.linalg.norm(w, axis=1).mean()), mean / np.linalg.norm(mean)
