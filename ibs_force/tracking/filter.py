"""The force over time: a Kalman smoother over the per-frame estimates, and the outliers.

Why a smoother, and this one: the force on a tumbling target changes smoothly with the
attitude, while each frame's estimate carries its own stated error (``force_err_N``,
1 sigma per component). A Rauch-Tung-Striebel smoother on a local constant-acceleration
model (state: the component, its rate and its second derivative; white jerk of spectral
density q) weighs each frame by exactly that stated variance, takes frames at any times,
treats a left-out frame as a missing measurement (its value then comes from its
neighbours, with the larger variance that has), and its variance is the posterior's
under the model, not a fit's scatter.

That posterior takes the frames' errors as independent, and they are not: a frame's
error comes mostly from its silhouette's edges, which change little from one frame to
the next, so neighbouring frames err alike and smoothing does not average it down. A
smoothed value's stated 1 sigma is therefore the larger of the posterior's and the
smoother applied to the frames' stated errors (their errors taken as fully correlated,
as for the sums below). A local regression would need a window chosen by
hand and gives no clean variance across overlapping windows. q, the one free number, is
chosen per component by maximum likelihood of the innovations (a grid of ``Q_GRID``
values): the data say how fast the force changes, not a constant typed here.

Outliers: a frame's standardised smoothed residual (z - x_s) / sqrt(r - p_s) equals, for
this linear Gaussian model, its deleted residual standardised (the residual against the
prediction from all the other frames), so it tests the frame against its neighbours
without refitting once per frame. The worst frame beyond ``REJECT_SIGMA`` is left out,
q fitted again and the test repeated, until none is beyond.

Sums over frames (the impulse) are linear in the measurements, x_s = A z for fixed q:
``Smooth.sum_errors`` gives the 1-sigma error of any weighted sum of the smoothed force
from each frame's stated error, both with the frames' errors taken as independent and as
fully correlated. The latter is the one to state: a frame's error comes mostly from its
silhouette's edges, which change little from one frame to the next, so neighbouring
frames err alike and averaging over them does not shrink it.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

#: a frame whose standardised residual against its neighbours exceeds this (any
#: component) is left out: 5 sigma, which an honest Gaussian error passes in all but
#: about 1 in 10^6 frames per component
REJECT_SIGMA = 5.0
#: the grid of q (normalised units: the force by its spread, time in frame intervals) the
#: maximum likelihood is taken over: from an all but constant force to one that jumps
#: from frame to frame
Q_GRID = 10.0 ** np.arange(-18.0, 2.01, 1.0 / 3.0)
#: the search over it: every Q_COARSE-th value first, then those about the best
Q_COARSE = 3
#: the diffuse prior's variance (normalised units): the first frames set the state
DIFFUSE = 1e6


def _transition(dt: float, q: np.ndarray):
    """Transition (3, 3) and process noise (c, 3, 3) of white jerk q (c,) over dt."""
    Phi = np.array([[1.0, dt, dt * dt / 2], [0.0, 1.0, dt], [0.0, 0.0, 1.0]])
    Q1 = np.array(
        [
            [dt**5 / 20, dt**4 / 8, dt**3 / 6],
            [dt**4 / 8, dt**3 / 3, dt**2 / 2],
            [dt**3 / 6, dt**2 / 2, dt],
        ]
    )
    return Phi, q[:, None, None] * Q1


def _kalman(t_s, Z, r, valid, q, smooth: bool = True, gains: bool = False):
    """Forward filter and RTS smoother of channels c with columns m.

    t_s (n,) times (the caller's unit: ``smooth`` gives frame intervals); Z (n, c, m)
    measurements; r (n, c) their variances; valid (n, c) bool; q (c,) white-jerk
    densities. Returns the smoothed positions (n, c, m), their variances (n, c) and the
    log-likelihood of the innovations (c,) (the first 3 valid frames of each channel,
    which the diffuse prior leaves free, left out); with ``gains``, also the linear
    map's gains (``Gains``)."""
    n, c, m = Z.shape
    x = np.zeros((c, 3, m))
    P = np.broadcast_to(DIFFUSE * np.eye(3), (c, 3, 3)).copy()
    xp, Pp, xf, Pf, Phis = (np.empty((n, c, 3, m)), np.empty((n, c, 3, 3)), np.empty((n, c, 3, m)),
                            np.empty((n, c, 3, 3)), np.empty((n, 3, 3)))  # fmt: skip
    loglik, seen = np.zeros(c), np.zeros(c, int)
    for k in range(n):
        if k > 0:
            Phi, Qk = _transition(t_s[k] - t_s[k - 1], q)
            x = np.einsum("ij,cjm->cim", Phi, x)
            P = np.einsum("ij,cjk,lk->cil", Phi, P, Phi) + Qk
            Phis[k] = Phi
        xp[k], Pp[k] = x, P
        S = P[:, 0, 0] + r[k]
        v = valid[k]
        innov = Z[k] - x[:, 0, :]  # (c, m)
        use = v & (seen >= 3)
        loglik[use] -= 0.5 * (np.log(2 * np.pi * S[use]) + innov[use, 0] ** 2 / S[use])
        seen += v
        K = np.where(v[:, None], P[:, :, 0] / S[:, None], 0.0)  # (c, 3)
        x = x + K[:, :, None] * innov[:, None, :]
        IKH = np.eye(3) - K[:, :, None] * np.array([1.0, 0.0, 0.0])  # Joseph form: stays symmetric, positive
        P = np.einsum("cij,cjk,clk->cil", IKH, P, IKH) + r[k][:, None, None] * K[:, :, None] * K[:, None, :]
        xf[k], Pf[k] = x, P
    if not smooth:
        return None, None, loglik
    xs, Ps = xf.copy(), Pf.copy()
    Cs = np.empty((max(n - 1, 0), c, 3, 3))
    for k in range(n - 2, -1, -1):
        Cg = np.einsum("cij,kj,ckl->cil", Pf[k], Phis[k + 1], np.linalg.inv(Pp[k + 1]))
        Cs[k] = Cg
        xs[k] = xf[k] + np.einsum("cij,cjm->cim", Cg, xs[k + 1] - xp[k + 1])
        Ps[k] = Pf[k] + np.einsum("cij,cjk,clk->cil", Cg, Ps[k + 1] - Pp[k + 1], Cg)
    if gains:
        Ks = (Pp[:, :, :, 0] / (Pp[:, :, 0, 0] + r)[:, :, None]) * valid[:, :, None]
        return xs[:, :, 0, :], Ps[:, :, 0, 0], loglik, Gains(Phis, Ks, Cs)
    return xs[:, :, 0, :], Ps[:, :, 0, 0], loglik


@dataclass
class Gains:
    """The smoother's gains, which make it a linear map z -> x_s: the transitions ``Phi``
    (n, 3, 3) (frame k-1 to k; row 0 unused), the filter's gains ``K`` (n, c, 3) (zero
    where a frame is missing) and the smoother's ``C`` (n - 1, c, 3, 3)."""

    Phi: np.ndarray
    K: np.ndarray
    C: np.ndarray

    def adjoint(self, W: np.ndarray, j: int) -> np.ndarray:
        """A_j^T W (n, m) for weights W (n, m) on channel j's smoothed positions: the
        derivatives of sum_k W[k] . x_s[k] with respect to each measurement, by the
        map's transposed recursions (one pass each way). The map: f_k = M_k f_(k-1) +
        K_k z_k with M_k = (I - K_k H) Phi_k; s_k = (I - C_k Phi_(k+1)) f_k + C_k s_(k+1);
        x_s[k] = H s_k (H = e_0^T)."""
        n, m = W.shape
        K, C = self.K[:, j], self.C[:, j]
        lam = np.zeros((n, 3, m))  # d/ds_k
        lam[0, 0] = W[0]
        for k in range(1, n):
            lam[k] = C[k - 1].T @ lam[k - 1]
            lam[k, 0] += W[k]
        g = np.zeros((n, m))
        mu = lam[n - 1]  # d/df_k, from s_k and f_(k+1)
        g[n - 1] = K[n - 1] @ mu
        for k in range(n - 2, -1, -1):
            back = mu.copy()
            back[0] -= K[k + 1] @ mu
            mu = lam[k] - (C[k] @ self.Phi[k + 1]).T @ lam[k] + self.Phi[k + 1].T @ back
            g[k] = K[k] @ mu
        return g


def _scales(z: np.ndarray, sig: np.ndarray, valid: np.ndarray) -> np.ndarray:
    """Each channel's normalising scale (c,): the spread of its valid values, at least
    their median stated error (a constant or zero component)."""
    out = np.ones(z.shape[1])
    for j in range(z.shape[1]):
        v = valid[:, j]
        if v.any():
            out[j] = max(float(np.std(z[v, j])), float(np.median(sig[v, j])), 1e-300)
    return out


@dataclass
class Smooth:
    """The smoothed force: ``force_N`` (n, 3) N and ``force_sd_N`` (n, 3) its 1-sigma per
    component (frame T: see the module docstring), ``force_sd_indep_N`` (n, 3) the
    posterior's alone (the frames' errors independent); ``chi`` (n,) each used frame's largest
    standardised residual (NaN where left out); ``q`` (3,) the chosen white-jerk
    densities (N^2 / s^5)."""

    force_N: np.ndarray
    force_sd_N: np.ndarray
    force_sd_indep_N: np.ndarray
    chi: np.ndarray
    q: np.ndarray
    t_s: np.ndarray
    r: np.ndarray
    valid: np.ndarray
    gains: Gains

    def adjoint(self, W: np.ndarray) -> np.ndarray:
        """u (3, n, m): u[i] = A_i^T W, the derivatives of the weighted sums
        sum_k W[k, j] F_s[k, i] of the smoothed force (W (n, m)) with respect to each
        frame's measured component i (zero for frames left out); A_i, the smoother's
        linear map of component i (x_s = A_i z for the chosen q)."""
        n = len(self.t_s)
        W = np.asarray(W, float).reshape(n, -1)
        return np.stack([np.where(self.valid[:, i, None], self.gains.adjoint(W, i), 0.0) for i in range(3)])

    def sum_errors(self, W: np.ndarray):
        """1-sigma errors (3, m) of the weighted sums sum_k W[k, j] F_s[k, i]: (independent,
        correlated): the frames' errors taken as independent, and as fully correlated
        (each frame off by its stated sigma, all one way: sum_k |u_k| sigma_k)."""
        u = self.adjoint(W)
        sig = np.sqrt(self.r).T[:, :, None]  # (3, n, 1)
        return np.sqrt(((u * sig) ** 2).sum(axis=1)), np.abs(u * sig).sum(axis=1)


def _likeliest(tau, zn, rn, v, grids: np.ndarray) -> np.ndarray:
    """Per component, the q of its grid (grids (3, g)) of the largest likelihood (3,)."""
    g = grids.shape[1]
    rep = np.repeat(np.arange(3), g)
    _, _, ll = _kalman(tau, zn[:, rep, None], rn[:, rep], v[:, rep], grids.reshape(-1), smooth=False)
    return np.argmax(ll.reshape(3, g), axis=1)


def _best_q(tau, zn, rn, v) -> np.ndarray:
    """Each component's q of ``Q_GRID`` (normalised units) of the largest likelihood:
    over every third value first, then over the values either side of the best of those
    (the likelihood is single-peaked in log q)."""
    coarse = Q_GRID[::Q_COARSE]
    j = Q_COARSE * _likeliest(tau, zn, rn, v, np.tile(coarse, (3, 1)))
    lo = np.clip(j - Q_COARSE + 1, 0, len(Q_GRID) - 2 * Q_COARSE + 1)
    idx = lo[:, None] + np.arange(2 * Q_COARSE - 1)
    return Q_GRID[idx[np.arange(3), _likeliest(tau, zn, rn, v, Q_GRID[idx])]]


def smooth(t_s, force_N, sigma_N, valid) -> Smooth:
    """Smooth per-frame forces.

    Parameters
    ----------
    t_s : array_like, shape (n,)
        Frame times, seconds, increasing.
    force_N : array_like, shape (n, 3)
        Per-frame forces, N, frame T.
    sigma_N : array_like, shape (n,) or (n, 3)
        Their stated 1-sigma errors per component, N (> 0).
    valid : array_like of bool, shape (n,)
        Frames to use; the others are smoothed over as missing.

    Returns
    -------
    Smooth
    """
    t_s = np.asarray(t_s, float)
    z = np.asarray(force_N, float)
    n = len(t_s)
    sig = np.broadcast_to(np.asarray(sigma_N, float).reshape(n, -1), (n, 3))
    v = np.broadcast_to(np.asarray(valid, bool)[:, None], (n, 3))
    s = _scales(z, sig, v)
    zn, rn = z / s, (sig / s) ** 2
    dt = float(np.median(np.diff(t_s))) if n > 1 else 1.0
    tau = (t_s - t_s[0]) / dt
    q_best = _best_q(tau, zn, rn, v)
    xs, Ps, _, gains = _kalman(tau, zn[:, :, None], rn, v, q_best, gains=True)
    F, var = xs[:, :, 0] * s, Ps * s**2
    resid_var = np.maximum(sig**2 - var, 1e-300)
    chi = np.where(v[:, 0], np.max(np.abs(z - F) / np.sqrt(resid_var), axis=1), np.nan)
    q_SI = q_best * s**2 / dt**5
    xs_sig, _, _ = _kalman(tau, (sig / s)[:, :, None], rn, v, q_best)  # the smoother applied to the errors
    sd_indep = np.sqrt(np.maximum(var, 0.0))
    sd = np.maximum(sd_indep, np.abs(xs_sig[:, :, 0]) * s)
    return Smooth(F, sd, sd_indep, chi, q_SI, t_s, sig**2, np.array(v), gains)


def smooth_rejecting(t_s, force_N, sigma_N, valid, threshold: float = REJECT_SIGMA):
    """``smooth``, leaving out the worst frame beyond ``threshold`` standardised residual
    and smoothing again, until none is beyond. Returns (Smooth, [(frame, chi), ...] in the
    order left out)."""
    keep = np.array(valid, bool)
    out = []
    while True:
        sm = smooth(t_s, force_N, sigma_N, keep)
        if keep.sum() <= 4:
            return sm, out
        k = int(np.nanargmax(sm.chi))
        if not sm.chi[k] > threshold:
            return sm, out
        out.append((k, float(sm.chi[k])))
        keep[k] = False
