"""Frames and rotations.

T: thruster frame (origin at the beam apex, z_T along the beam axis). M: target frame
(origin at the CoM, principal axes). cam: OpenCV camera frame (x right, y down, z
forward). gl: OpenGL camera frame (x right, y up, looking down -z).
"""

from __future__ import annotations

import numpy as np


def _rx(a: float) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def _ry(a: float) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def _rz(a: float) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def R_T_from_M_krylov(theta_deg: float, phi_deg: float, psi_deg: float) -> np.ndarray:
    """Rotation M -> T from Krylov angles (physics notes §1): Ry(theta) Rx(phi) Rz(psi).

    Returns (3, 3) float; ``p_T = B + R @ p_M``.
    """
    th, ph, ps = np.radians([theta_deg, phi_deg, psi_deg])
    return _ry(th) @ _rx(ph) @ _rz(ps)


def Rz(angle_rad: float) -> np.ndarray:
    """Right-handed rotation about z by ``angle_rad``; (3, 3) float."""
    return _rz(angle_rad)


def check_ahead_of_apex(p_T: np.ndarray, what: str = "target") -> None:
    """ValueError unless every point (n, 3), frame T, lies ahead of the beam's apex
    (z_T > 0): the central projection from the apex needs it. The one such check."""
    if np.any(np.asarray(p_T, float)[..., 2] <= 0):
        raise ValueError(f"{what} lies (partly) behind the beam's apex (z_T <= 0)")


def project_from_apex(p_T: np.ndarray, f: float) -> np.ndarray:
    """Central projection of points p_T (n, 3), frame T, metres, from the apex onto the
    plane z_T = f: xy_f (n, 2), metres (physics notes §4)."""
    p_T = np.asarray(p_T, float)
    check_ahead_of_apex(p_T)
    return f * p_T[:, :2] / p_T[:, 2:3]


#: OpenCV camera axes -> OpenGL camera axes (and back: it is its own inverse).
GL_FROM_CV = np.diag([1.0, -1.0, -1.0])


def pose_gl_from_cv(R_T_from_cam: np.ndarray, t_T_cam: np.ndarray) -> np.ndarray:
    """The one place where OpenCV and OpenGL camera axes meet (physics notes §6).

    R_T_from_cam : (3, 3) rotation of the OpenCV camera frame into T.
    t_T_cam : (3,) camera centre in T, metres.
    Returns the (4, 4) pose of the OpenGL camera in T, as pyrender wants it
    (the OpenCV pose times diag(1, -1, -1, 1)).
    """
    pose = np.eye(4)
    pose[:3, :3] = np.asarray(R_T_from_cam, float) @ GL_FROM_CV
    pose[:3, 3] = np.asarray(t_T_cam, float)
    return pose


def look_at(c_T: np.ndarray, target_T: np.ndarray) -> np.ndarray:
    """R_T_from_cam (3, 3) of an OpenCV camera at c_T (3,) whose optical axis points at
    target_T (3,), both in T (metres), its x axis in the plane normal to y_T (no roll
    about y_T's direction); ValueError if they coincide or the axis lies along y_T."""
    z = np.asarray(target_T, float) - np.asarray(c_T, float)
    if np.linalg.norm(z) < 1e-9:
        raise ValueError("the camera sits at the point it should look at")
    z = z / np.linalg.norm(z)
    x = np.cross([0.0, 1.0, 0.0], z)
    if np.linalg.norm(x) < 1e-9:
        raise ValueError("the camera would look along y_T: its roll is undefined")
    x /= np.linalg.norm(x)
    return np.c_[x, np.cross(z, x), z]
