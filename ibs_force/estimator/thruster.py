"""Thruster parameters and beam models (physics notes §2).

Frames: every position is in the thruster frame T (metres), origin at the apex of the
beam's cone, z_T along the beam axis.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields, replace
from functools import lru_cache

import numpy as np

ELEMENTARY_CHARGE = 1.602176634e-19  # C, exact (SI 2019)
BEAM_MODELS = ("conical", "selfsimilar")


@dataclass(frozen=True)
class Thruster:
    """Beam parameters; the defaults are the study's LEOSWEEP thruster (physics notes §2).

    R0 : m, beam radius where the far region starts.  m_ion : kg.  n0 : m^-3.
    u0 : m/s.  alpha0_deg : initial divergence, degrees.  C : flux-concentration constant.
    Te_eV : electron temperature, eV (self-similar model only).  f : projection plane, m.
    model : "conical" (the study's, for methods 1 and 3) or "selfsimilar".
    """

    R0: float = 0.0805
    m_ion: float = 2.18e-25
    n0: float = 4.13e15
    u0: float = 71580.0
    alpha0_deg: float = 7.0
    C: float = 6.0
    Te_eV: float = 0.001
    f: float = 0.2
    model: str = "conical"

    def __post_init__(self) -> None:
        for fld in fields(self):
            if fld.name == "model":
                continue
            v = getattr(self, fld.name)
            if not isinstance(v, (int, float)) or not math.isfinite(v) or v <= 0:
                raise ValueError(f"thruster parameter {fld.name} must be a positive finite number, got {v!r}")
        if not 0.0 < self.alpha0_deg < 60.0:
            raise ValueError(f"alpha0_deg must lie in (0, 60) degrees, got {self.alpha0_deg}")
        if self.model not in BEAM_MODELS:
            raise ValueError(f"beam model must be one of {BEAM_MODELS}, got {self.model!r}")
        try:
            scales = (self.K, self.M0, self.total_thrust())
        except (OverflowError, ZeroDivisionError):
            scales = (math.inf,)
        if not all(math.isfinite(v) and v > 0 for v in scales):
            raise ValueError(
                "thruster parameters out of range: the force scale m_ion n0 u0^2 R0^2 or the Mach "
                "number is not a finite positive number"
            )

    def with_(self, **changes) -> Thruster:
        """A copy with some parameters changed (validated again)."""
        return replace(self, **changes)

    # --- derived quantities -------------------------------------------------------
    @property
    def tan_a0(self) -> float:
        return math.tan(math.radians(self.alpha0_deg))

    @property
    def zN(self) -> float:
        """m, start of the far region on the axis: R0 / tan(alpha0)."""
        return self.R0 / self.tan_a0

    @property
    def M0(self) -> float:
        """Ion Mach number u0 / sqrt(e Te / m)."""
        return self.u0 / math.sqrt(ELEMENTARY_CHARGE * self.Te_eV / self.m_ion)

    @property
    def K(self) -> float:
        """N, force scale m n0 u0^2 R0^2 of the conical beam on the normalised f-plane."""
        return self.m_ion * self.n0 * self.u0**2 * self.R0**2

    def total_thrust(self, cut: bool = False) -> float:
        """N, m n0 u0^2 pi R0^2 (2/C), times 1 - exp(-C/2) inside the cut (physics notes §3)."""
        total = self.K * math.pi * 2.0 / self.C
        return total * (1.0 - math.exp(-self.C / 2.0)) if cut else total

    def largest_force(self, cut: bool = False) -> float:
        """N, the most force the conical beam can exert on any target: the ions' momentum
        flux summed in magnitude (the axial part is ``total_thrust``; the rest is their
        lateral momentum). On the normalised f-plane an ion at radius r moves at u0
        sqrt(1 + tan^2 a0 r^2) <= u0 (1 + tan^2 a0 r^2 / 2), so with u = r^2 this is at
        most K pi Int exp(-C u / 2) (1 + tan^2 a0 u / 2) du over u >= 0, or u <= 1 inside
        the cut (physics notes §3)."""
        a = self.C / 2.0
        lateral = (1.0 - math.exp(-a) * (1.0 + a)) / a**2 if cut else 1.0 / a**2  # Int u exp(-a u) du
        return self.total_thrust(cut) + self.K * math.pi * 0.5 * self.tan_a0**2 * lateral


# --- self-similar beam: h(z~) from h' = sqrt(tan^2 a0 + (2C/M0^2) ln h), h(0) = 1 -------
_Z_MAX = 5000.0  # in units of R0 (400 m for the study's thruster)


@lru_cache(maxsize=32)
def _h_table(tan_a0: float, k: float):
    """Splines of h and h' on z~ in [0, _Z_MAX]; k = 2C/M0^2."""
    from scipy.integrate import solve_ivp

    def rhs(_z, y):
        return [math.sqrt(tan_a0**2 + k * math.log(max(y[0], 1.0)))]

    from scipy.interpolate import CubicSpline

    z = np.concatenate([np.linspace(0.0, 50.0, 2001), np.geomspace(50.0, _Z_MAX, 4000)[1:]])
    sol = solve_ivp(rhs, (0.0, _Z_MAX), [1.0], t_eval=z, rtol=1e-12, atol=1e-12, method="DOP853")
    h = sol.y[0]
    dh = np.sqrt(tan_a0**2 + k * np.log(h))
    # h is smooth and nearly linear in z: cubic interpolation is accurate to ~1e-12
    return CubicSpline(z, h), CubicSpline(z, dh)


def h_profile(th: Thruster, z_T: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Self-similar scale h and its slope h' at axial positions z_T (m, frame T).

    Conical model: h = z_T tan(a0) / R0, h' = tan(a0). Self-similar: the ODE of physics notes §2,
    with z~ = (z_T - zN) / R0. Returns two arrays of z_T's shape.
    """
    z_T = np.asarray(z_T, float)
    if th.model == "conical":
        return z_T * th.tan_a0 / th.R0, np.full_like(z_T, th.tan_a0)
    zt = (z_T - th.zN) / th.R0
    if np.any(zt < 0) or np.any(zt > _Z_MAX):
        raise ValueError(
            "self-similar beam evaluated outside its far region "
            f"(z_T must lie in [{th.zN:.3f}, {th.zN + _Z_MAX * th.R0:.0f}] m)"
        )
    h, dh = _h_table(th.tan_a0, 2.0 * th.C / th.M0**2)
    return h(zt), dh(zt)


def beam_at(th: Thruster, x_T: np.ndarray, y_T: np.ndarray, z_T: np.ndarray):
    """The beam at points of T given by their coordinates (arrays of one shape, metres):
    the ion number density n (m^-3) and the velocity's radial rate s (1/m), the velocity
    being u0 (x s, y s, 1) (physics notes §2: u_z = u0, u_r = u0 r~ h'/h)."""
    h, dh = h_profile(th, z_T)
    r2 = (x_T * x_T + y_T * y_T) / th.R0**2
    return th.n0 / h**2 * np.exp(-th.C * r2 / (2.0 * h**2)), dh / (h * th.R0)
