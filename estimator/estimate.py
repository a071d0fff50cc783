"""The onboard pipeline: camera image -> silhouette -> f-plane -> exact method 3 -> force.

image (h, w) grey or colour -> levels and mask (OpenCV) -> sub-pixel boundary segments
-> undistortion and back-projection through the camera onto z_T = f -> exact method 3
(SPEC section 4) -> force in T (N) and, given the CoM, torque -B x F about it.
"""
from __future__ import annotations

import time
from dataclasses import dataclass, field
from functools import lru_cache
from typing import Optional

import numpy as np

from estimator.camera import Camera, f_plane_to_pixels, pixels_to_f_plane
from estimator.contour import Silhouette, as_gray, estimate_levels, silhouette
from estimator.method3 import force_from_segments, torque_from_force
from estimator.thruster import Thruster


@dataclass
class Estimate:
    force_N: np.ndarray  # (3,), frame T
    torque_Nm: Optional[np.ndarray]  # (3,), about the CoM, frame T
    n_contours: int
    warnings: list
    timings_ms: dict = field(default_factory=dict)
    sil: Optional[Silhouette] = None

    def to_json(self) -> dict:
        return {"force_N": self.force_N.tolist(),
                "torque_Nm": None if self.torque_Nm is None else self.torque_Nm.tolist(),
                "contours": self.n_contours, "warnings": list(self.warnings)}


def cut_circle_px(cam: Camera, th: Thruster, r: float = 1.0, n: int = 720) -> np.ndarray:
    """The circle of normalised radius r (r = 1: the beam's cut cone) in pixels, (n, 2)."""
    t = 2 * np.pi * np.arange(n) / n
    xy_f = r * th.f * th.tan_a0 * np.c_[np.cos(t), np.sin(t)]
    return f_plane_to_pixels(cam, xy_f, th.f)


@lru_cache(maxsize=64)
def _cut_cone_in_view(cam: Camera, th: Thruster) -> bool:
    """True if the beam's cut cone lies wholly inside the camera's image (cached per
    camera object and thruster)."""
    uv = cut_circle_px(cam, th)
    w, h = cam.image_size
    return bool(np.all((uv[:, 0] >= -0.5) & (uv[:, 0] <= w - 0.5) & (uv[:, 1] >= -0.5) & (uv[:, 1] <= h - 0.5)))


def _border_inside_cut(sil: Silhouette, cam: Camera, th: Thruster) -> bool:
    """True if the silhouette's closure along the image border enters the beam's cut cone."""
    uv = sil.border_points_px()
    if len(uv) == 0:
        return False
    xy = pixels_to_f_plane(cam, uv, th.f) / (th.f * th.tan_a0)
    return bool(np.any(np.einsum("ij,ij->i", xy, xy) <= 1.0))


def estimate_force(image: np.ndarray, cam: Camera, th: Thruster = Thruster(), com_T=None,
                   threshold: float | None = None, cut: bool = True) -> Estimate:
    """Force on the target that ``image`` shows, frame T, N (conical beam, method 3).

    image : (h, w) grey or (h, w, 3) BGR, uint8/uint16/float, of size cam.image_size.
    com_T : (3,) CoM in T, metres, for the torque; None for no torque.
    threshold : grey level separating target from space; None picks it (estimate_levels).
    """
    t0 = time.perf_counter()
    gray = as_gray(image)
    if (gray.shape[1], gray.shape[0]) != tuple(cam.image_size):
        raise ValueError(f"image is {gray.shape[1]} x {gray.shape[0]} pixels but the camera file says "
                         f"{cam.image_size[0]} x {cam.image_size[1]}")
    if not cam.at_apex:
        pixels_to_f_plane(cam, np.zeros((1, 2)), th.f)  # raises the clear error
    levels = estimate_levels(gray, threshold)
    t1 = time.perf_counter()
    sil = silhouette(gray, levels)
    t2 = time.perf_counter()
    warnings = []
    if len(sil.P_px) == 0:
        warnings.append("no target found in the image: force is zero")
        F = np.zeros(3)
        t3 = t4 = time.perf_counter()
    else:
        uv = np.concatenate([sil.P_px, sil.Q_px])
        xy = pixels_to_f_plane(cam, uv, th.f)
        n = len(sil.P_px)
        t3 = time.perf_counter()
        F = force_from_segments(th, xy[:n], xy[n:], cut=cut, fast=True)
        t4 = time.perf_counter()
        if _border_inside_cut(sil, cam, th):
            warnings.append("the silhouette touches the image border inside the beam's cut cone: "
                            "the force is a lower bound")
    if cut and not _cut_cone_in_view(cam, th):
        warnings.append("the beam's cut cone leaves the camera's field of view: the force is a lower bound")
    T = None if com_T is None else torque_from_force(com_T, F)
    timings = {"segmentation": 1e3 * (t1 - t0), "contour": 1e3 * (t2 - t1), "projection": 1e3 * (t3 - t2),
               "integration": 1e3 * (t4 - t3)}
    return Estimate(F, T, sil.n_contours, warnings, timings, sil)
