"""A target tumbling free of torque, drifting at a constant velocity: its poses over time.

The attitude follows Euler's equations for a rigid body with no external torque,
``I w_dot = (I w) x w`` (body rates ``w_M``, rad/s, frame M), with the attitude quaternion
``q_dot = q (x) (0, w_M) / 2`` (``R_T_from_M`` of q); both integrated together by
``scipy.integrate.solve_ivp``. The inertia is the mesh's at uniform density (trimesh), or
given. The CoM drifts in a straight line, ``c(t) = c0 + v t`` (frame T): the plume's own
push over a short run is left out (it is what the tracker measures, not what moves the
simulated body).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

#: the integrator's relative and absolute tolerances: far below what the tracker resolves
RTOL, ATOL = 1e-11, 1e-13


def inertia_of(target) -> np.ndarray:
    """Inertia tensor (3, 3), frame M, about the CoM, of a ``render.targets.Target`` of unit
    density (kg m^2 per kg/m^3): only its ratios matter for the motion."""
    tm = target.trimesh
    if not tm.is_volume:
        raise ValueError(f"target {target.name}: the mesh is not a closed volume: give the inertia")
    I_M = np.asarray(tm.moment_inertia, float)
    c = np.asarray(tm.center_mass, float)
    if np.linalg.norm(c) > 1e-6 * max(tm.scale, 1.0):  # moment_inertia is about the centre of mass
        raise ValueError(f"target {target.name}: frame M's origin is {c} m off its centre of mass")
    return I_M


def quat_to_R(q: np.ndarray) -> np.ndarray:
    """Rotation matrices (..., 3, 3) of unit quaternions q (..., 4) as (w, x, y, z)."""
    q = np.asarray(q, float)
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    w, x, y, z = np.moveaxis(q, -1, 0)
    return np.stack(
        [
            np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], -1),
            np.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], -1),
            np.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], -1),
        ],
        -2,
    )


def R_to_quat(R: np.ndarray) -> np.ndarray:
    """Unit quaternion (4,) (w, x, y, z), w >= 0, of a rotation matrix R (3, 3)."""
    from scipy.spatial.transform import Rotation

    x, y, z, w = Rotation.from_matrix(np.asarray(R, float)).as_quat()
    q = np.array([w, x, y, z])
    return q if w >= 0 else -q


def _rhs(I_M: np.ndarray, I_inv: np.ndarray):
    def f(_t, y):
        q, w = y[:4], y[4:]
        dw = I_inv @ np.cross(I_M @ w, w)
        qw, qx, qy, qz = q
        dq = 0.5 * np.array(
            [
                -qx * w[0] - qy * w[1] - qz * w[2],
                qw * w[0] + qy * w[2] - qz * w[1],
                qw * w[1] - qx * w[2] + qz * w[0],
                qw * w[2] + qx * w[1] - qy * w[0],
            ]
        )
        return np.concatenate([dq, dw])

    return f


@dataclass(frozen=True)
class BodyPose:
    """A pose in T given by its rotation matrix: CoM ``com_T`` (3,) m and ``R`` (3, 3),
    R_T_from_M. It stands wherever ``study.Pose`` does (``to_T``, ``com_T``,
    ``R_T_from_M``)."""

    com_T: tuple
    R: np.ndarray

    @property
    def R_T_from_M(self) -> np.ndarray:
        return np.asarray(self.R, float)

    def to_T(self, p_M: np.ndarray) -> np.ndarray:
        """Points p_M (n, 3) in M -> (n, 3) in T, metres."""
        return np.asarray(self.com_T, float) + np.asarray(p_M, float) @ self.R_T_from_M.T


@dataclass(frozen=True)
class Tumble:
    """Torque-free motion: inertia ``I_M`` (3, 3) frame M (any unit: its ratios matter),
    initial attitude ``R0`` (3, 3) R_T_from_M, initial body rates ``omega0_M`` (3,) rad/s,
    initial CoM ``com0_T`` (3,) m and drift ``v_T`` (3,) m/s, frame T."""

    I_M: np.ndarray
    R0: np.ndarray
    omega0_M: tuple
    com0_T: tuple
    v_T: tuple = (0.0, 0.0, 0.0)

    def states(self, t_s: np.ndarray):
        """At times t_s (n,) seconds (from 0, increasing): attitudes R_T_from_M (n, 3, 3),
        CoMs (n, 3) m frame T and angular velocities (n, 3) rad/s frame T."""
        from scipy.integrate import solve_ivp

        t_s = np.asarray(t_s, float)
        if t_s.ndim != 1 or len(t_s) == 0 or t_s[0] < 0 or np.any(np.diff(t_s) <= 0):
            raise ValueError("times must be a non-empty increasing sequence from t >= 0")
        I_M = np.asarray(self.I_M, float)
        y0 = np.concatenate([R_to_quat(self.R0), np.asarray(self.omega0_M, float)])
        if t_s[-1] == 0:
            Y = y0[:, None]
        else:
            sol = solve_ivp(
                _rhs(I_M, np.linalg.inv(I_M)), (0.0, t_s[-1]), y0, t_eval=t_s, rtol=RTOL, atol=ATOL, method="DOP853"
            )
            if not sol.success:
                raise RuntimeError(f"the attitude's integration failed: {sol.message}")
            Y = sol.y
        R = quat_to_R(Y[:4].T)
        omega_T = np.einsum("nij,jn->ni", R, Y[4:])
        com_T = np.asarray(self.com0_T, float) + t_s[:, None] * np.asarray(self.v_T, float)
        return R, com_T, omega_T

    def poses(self, t_s: np.ndarray) -> list:
        """``BodyPose`` at each of times t_s (n,) seconds."""
        R, com_T, _ = self.states(t_s)
        return [BodyPose(tuple(c), r) for c, r in zip(com_T, R)]
