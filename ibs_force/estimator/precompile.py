"""Compile the image pipeline's kernels ahead of the first frame.

The kernels (numba; the ``estimator._*_kernels`` modules, set up by ``estimator._jit``)
are compiled on their first call, once per image type (``contour.KERNEL_IMAGE_TYPES``),
and cached in the user's cache folder: the first ``estimate`` on a machine, and its first
of each further image type, spend seconds compiling. ``compile_kernels`` pays that once, at
install or deployment time, by running the whole pipeline on a small synthetic frame of
each type: a blurred disc on glowing space, seen by a camera at the beam's apex and, with
``offset=True``, by a distorted camera beside it with a depth image (the kernels of
``estimator.offset``).
"""

from __future__ import annotations

import time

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
#: both cameras' field of view, degrees: the beam's cut cone (the study's 2 x 7 degrees)
#: with a margin, from the apex and from OFFSET_T_M beside it, looking at the plate
FOV_DEG = 18.0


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
    from ibs_force.estimator.camera import camera_from_fov
    from ibs_force.estimator.estimate import estimate
    from ibs_force.estimator.frames import look_at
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
    cam = camera_from_fov(FRAME_PX, FRAME_PX, FOV_DEG)
    for t in types:
        t0 = time.perf_counter()
        estimate(_disc_frame(t), cam, thruster=th, com=(0.0, 0.0, PLATE_DEPTH_M))
        out[t.name] = time.perf_counter() - t0
    if offset:
        c_T = np.asarray(OFFSET_T_M, float)
        R = look_at(c_T, np.array([0.0, 0.0, PLATE_DEPTH_M]))
        cam_off = camera_from_fov(
            FRAME_PX, FRAME_PX, FOV_DEG, R_T_from_cam=R, t_T_cam=c_T, dist=np.asarray(OFFSET_DIST, float)
        )
        img = _disc_frame(types[0])
        depth_m = np.where(img > img.max() / 2, PLATE_DEPTH_M, np.nan)
        t0 = time.perf_counter()
        estimate(img, cam_off, thruster=th, depth=depth_m)
        out["offset"] = time.perf_counter() - t0
    return out


def kernel_dispatchers() -> dict:
    """Every compiled kernel: {``module.name`` (``_contour_kernels.boundary_segments``, ...):
    its numba dispatcher}, over ``_jit.KERNEL_MODULES``, each kernel once (under the module
    that defines it, not those that import it)."""
    import importlib

    from ibs_force.estimator._jit import KERNEL_MODULES

    out = {}
    for name in KERNEL_MODULES:
        module = importlib.import_module(name)
        for attr, f in vars(module).items():
            if hasattr(f, "signatures") and getattr(getattr(f, "py_func", None), "__module__", None) == name:
                out[f"{name.rsplit('.', 1)[-1]}.{attr}"] = f
    return out


def kernels_compiled() -> int:
    """How many kernel versions this process has compiled so far (numba's cache misses
    of ``kernel_dispatchers``): nonzero where a run's times include compilation."""
    return sum(
        sum(f.stats.cache_misses.values())
        for f in kernel_dispatchers().values()
        if hasattr(getattr(f, "stats", None), "cache_misses")
    )
