"""Method 2: the spherical-cap integrals of Bombardelli et al. (2012), as physics notes §4
states them (sphere only, no cut)."""

from __future__ import annotations

import numpy as np

from ibs_force.estimator.thruster import Thruster, h_profile


def force_sphere_cap(th: Thruster, centre_T: np.ndarray, radius: float, n_a: int = 96, n_l: int = 192) -> np.ndarray:
    """Force (3,) in N, frame T, on a sphere of ``radius`` (m) centred at ``centre_T`` (m).

    The sphere's centre must lie in the x_T-z_T plane (the study's sphere cases); the cap
    integrals are taken by Gauss-Legendre in a and the periodic trapezoid rule in l, both
    spectrally convergent. h' is the beam's slope at the sphere's centre (tan a0 for the
    conical beam).
    """
    c = np.asarray(centre_T, float)
    if abs(c[1]) > 1e-12 * max(1.0, np.linalg.norm(c)):
        raise ValueError("method 2 takes a sphere centred in the x_T-z_T plane (y_T = 0)")
    rho_m = np.linalg.norm(c)
    if rho_m <= radius:
        raise ValueError("the beam's apex lies inside the sphere")
    _, dh = h_profile(th, np.array([c[2]]))
    dh = float(dh[0])
    b = np.arctan2(c[0], c[2])
    rho, R = rho_m / th.R0, radius / th.R0
    d = rho * (1 - R**2 / rho**2)
    Rhat = np.sqrt(R**2 - R**4 / rho**2)
    xg, wg = np.polynomial.legendre.leggauss(n_a)
    a = 0.5 * Rhat * (xg + 1)
    wa = 0.5 * Rhat * wg
    l = 2 * np.pi * np.arange(n_l) / n_l
    wl = 2 * np.pi / n_l
    A, Lm = np.meshgrid(a, l, indexing="ij")
    xP = d * np.sin(b) + A * np.cos(b) * np.cos(Lm)
    yP = A * np.sin(Lm)
    zP = d * np.cos(b) - A * np.sin(b) * np.cos(Lm)
    g = np.exp(-(th.C / 2) * (xP**2 + yP**2) / (dh**2 * zP**2))
    W = wa[:, None] * wl
    K = th.m_ion * th.n0 * th.u0**2 * th.R0**2 / dh**2
    Ft = K * d * np.sum(W * g * A**2 * np.cos(Lm) / zP**4)
    Fv = K * d**2 * np.sum(W * g * A / zP**4)
    nu = np.array([np.sin(b), 0.0, np.cos(b)])
    return Fv * nu + Ft * np.array([np.cos(b), 0.0, -np.sin(b)])
