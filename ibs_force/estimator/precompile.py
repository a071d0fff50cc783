"""Compile the image pipeline's kernels ahead of the first frame.

The kernels (``estimator._kernels``, numba) are compiled on their first call, once per
image type (``contour.KERNEL_IMAGE_TYPES``), and cached in the user's cache folder: the
first ``estimate`` on a machine takes about 15 s, each further image type about 7 s.
``compile_kernels`` pays that once, at install or deployment time, by running the whole
pipeline on a small synthetic frame of each type: a blurred disc on glowing space, seen by a
camera at the beam's apex and, with ``offset=True``, by a distorted camera beside it with
a depth image (the kernels of ``estimator.offset``).
"""
from __future__ import annotations

import time
from dataclasses import replace

import numpy as np

from ibs_force.estimator.contour import KERNEL_IMAGE_TYPES

#: the synthetic frame: size (pixels), the disc's radius (a fraction of the size) and
#: its edge's blur (pixels); the disc as a plate facing the camera, metres
FRAME_PX = 128
DISC_RADIUS = 0.2
BLUR_PX = 0.8
PLATE_DEPTH_M = 10.0
OFFSET_T_M = (0.5, 0.0, 0.0)
#: a mild lens (k1, k2, p1, p2, k3) for the offset camera: its points are undistorted
OFFSET_DIST = (-0.05, 0.01, 0.0, 0.0, 0.0)


def _disc_frame(dtype, size: int = FRAME_PX) -> np.ndarray:
    """(size, size) frame of ``dtype``: a disc of DISC_RADIUS x size at the centre, lit at
    80 % of the type's full scale (1 for floats), on space glowing from 5 to 15 % across
    the frame (the threshold then follows space's plane), edges blurred by BLUR_PX."""
    import cv2

    yy, xx = np.mgrid[0:size, 0:size]
    c = (size - 1) / 2.0
    inside = (np.hypot(xx - c, yy - c) <= DISC_RADIUS * size).astype(np.float32)
    level = cv2.GaussianBlur(0.05 + 0.1 * xx.astype(np.float32) / size + 0.65 * inside, (0, 0), BLUR_PX)
    if np.issubdtype(np.dtype(dtype), np.integer):
        return np.round(level * np.iinfo(dtype).max).astype(dtype)
    return level.astype(dtype)


def compile_kernels(image_types=KERNEL_IMAGE_TYPES, offset: bool = True) -> dict:
    """Compile (or load from the cache) every kernel the pipeline runs, for each image
    type of ``image_types`` (numpy dtypes or their names).

    Returns {type name: seconds}, plus ``"offset"`` (seconds, the camera beside the
    apex, on the first type's frame) if ``offset``. ValueError for none or for a type
    the kernels do not read (``contour.KERNEL_IMAGE_TYPES``)."""
    from ibs_force.estimator.camera import offset_camera, validation_camera
    from ibs_force.estimator.estimate import estimate_force
    from ibs_force.estimator.thruster import Thruster

    names = {np.dtype(t).name: np.dtype(t) for t in KERNEL_IMAGE_TYPES}
    types = []
    for t in image_types:
        name = str(t) if isinstance(t, str) else np.dtype(t).name
        if name not in names:
            raise ValueError(f"{name!r} is not an image type the kernels read: choose among {', '.join(names)}")
        types.append(names[name])
    if not types:
        raise ValueError(f"no image type given: choose among {', '.join(names)}")
    th = Thruster()
    out = {}
    cam = validation_camera(FRAME_PX, th.alpha0_deg)
    for t in types:
        t0 = time.perf_counter()
        estimate_force(_disc_frame(t), cam, th, com_T=(0.0, 0.0, PLATE_DEPTH_M))
        out[t.name] = time.perf_counter() - t0
    if offset:
        cam_off = replace(offset_camera(FRAME_PX, th.alpha0_deg, OFFSET_T_M, (0.0, 0.0, PLATE_DEPTH_M)),
                          dist=np.asarray(OFFSET_DIST, float))
        img = _disc_frame(types[0])
        depth_m = np.where(img > img.max() / 2, PLATE_DEPTH_M, np.nan)
        t0 = time.perf_counter()
        estimate_force(img, cam_off, th, depth_m=depth_m)
        out["offset"] = time.perf_counter() - t0
    return out


def kernels_compiled() -> int:
    """How many kernel versions this process has compiled so far (numba's cache misses
    of ``estimator._kernels``): nonzero where a run's times include compilation."""
    from ibs_force.estimator import _kernels

    return sum(sum(f.stats.cache_misses.values()) for f in vars(_kernels).values()
               if hasattr(f, "stats") and hasattr(f.stats, "cache_misses"))
