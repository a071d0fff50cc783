"""The onboard pipeline: camera image -> silhouette -> f-plane -> exact method 3 -> force.

image (h, w) grey or colour -> levels and mask (OpenCV) -> sub-pixel boundary segments
-> undistortion and back-projection through the camera onto z_T = f -> exact method 3
(physics notes §4) -> force in T (N) and, given the CoM, torque -B x F about it.
"""
from __future__ import annotations

import time
from dataclasses import dataclass, field
from functools import lru_cache
from typing import Optional

import numpy as np

from ibs_force.estimator.camera import Camera, f_plane_to_pixels, pixels_to_f_plane
from ibs_force.estimator.contour import Silhouette, as_gray, estimate_levels, silhouette
from ibs_force.estimator.method3 import force_from_segments, torque_from_force
from ibs_force.estimator.thruster import Thruster


@dataclass
class Estimate:
    """What ``estimate`` found in one image.

    Attributes
    ----------
    force_N : ndarray, shape (3,)
        Force on the target, newtons, frame T.
    torque_Nm : ndarray, shape (3,) or None
        Torque about the CoM, newton metres, frame T (None without a CoM).
    n_contours : int
        Outlines and holes of the silhouette.
    warnings : list of str
        What may make the force wrong, each a sentence.
    timings_ms : dict
        Milliseconds per stage.
    sil : Silhouette or None
        The sub-pixel boundary (pixels) and mask, for overlays.
    """

    force_N: np.ndarray
    torque_Nm: Optional[np.ndarray]
    n_contours: int
    warnings: list
    timings_ms: dict = field(default_factory=dict)
    sil: Optional[Silhouette] = field(default=None, repr=False)

    def to_dict(self) -> dict:
        """Plain JSON-ready values (lists and floats)."""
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


def estimate(image, camera, *, thruster: Thruster | None = None, com=None, cut: bool = True,
             threshold: float | None = None) -> Estimate:
    """Force (and torque) of the ion beam on the target an image shows.

    The conical beam's force follows from the target's central projection (Fokov &
    Khoroshylov, 2016): the image's sub-pixel silhouette is taken through the camera onto
    the plane z_T = f and integrated in closed form (exact method 3, physics notes §4).

    Parameters
    ----------
    image : ndarray, shape (h, w) or (h, w, 3), or str or Path
        Grey or BGR image (uint8, uint16 or float), or the path of an image file. Its size
        must be the camera's ``image_size``.
    camera : Camera or str or Path
        The camera (``load_camera``) or the path of a camera file (physics notes §6). The
        camera's centre must be at the beam's apex.
    thruster : Thruster, optional
        Beam parameters; default the study's LEOSWEEP thruster. Conical model only.
    com : array_like, shape (3,), optional
        The target's centre of mass in T, metres: with it, the torque about it.
    cut : bool
        Count only the ions inside the cone of half-angle alpha0 (the study's cut).
    threshold : float, optional
        Grey level separating target from space, image units; default automatic.

    Returns
    -------
    Estimate
        ``force_N`` (3,) newtons and ``torque_Nm`` (3,) N m, both in frame T; ``warnings``; ``to_dict()``
        for JSON.

    Examples
    --------
    >>> import ibs_force
    >>> cam = ibs_force.load_camera("example.json")           # doctest: +SKIP
    >>> est = ibs_force.estimate("example.png", cam, com=(0, 1, 7))  # doctest: +SKIP
    >>> est.force_N                                           # doctest: +SKIP
    array([1.3e-04, 1.35e-04, 2.75e-02])
    """
    from pathlib import Path

    from ibs_force.estimator.camera import load_camera

    if isinstance(camera, (str, Path)):
        camera = load_camera(camera)
    if isinstance(image, (str, Path)):
        from ibs_force.estimator.io import read_image

        image = read_image(image)
    th = Thruster() if thruster is None else thruster
    return estimate_force(image, camera, th, com_T=com, threshold=threshold, cut=cut)
