"""The checks at the API's boundary: what ``estimate`` is given, checked once, before any work.

Each ``check_*`` takes what a caller passed and returns it in the form the pipeline uses
(an array of a kernel's type, a float, a ``Camera``), or raises: ``TypeError`` for an
argument of the wrong kind, ``ValueError`` for one of the right kind whose value cannot
be right. Either names the argument and says what it got. ``check_force`` is the last
check of every estimate: a force the beam cannot exert is refused, not returned.
"""

from __future__ import annotations

import math
import os
from numbers import Real

import numpy as np

from ibs_force.estimator.camera import Camera
from ibs_force.estimator.thruster import Thruster

#: the default beam: the study's LEOSWEEP thruster
STUDY_THRUSTER = Thruster()
#: image channels ``estimate`` reads: grey, grey in one channel, BGR, BGRA
IMAGE_CHANNELS = (1, 3, 4)
#: numpy's kinds of numbers an image or a depth image may hold: unsigned, signed, float, bool
NUMBER_KINDS = "uifb"
#: share of the beam's largest force (``Thruster.largest_force``) by which an estimate may
#: exceed it before it is refused: rounding, and the estimate's own error on a target
#: that fills the whole beam
FORCE_BOUND_TOL = 0.01
#: metres: the farthest a depth image's returns or a range may place the target. The beam
#: (a cone of half-angle alpha0, several degrees) must fall on the target, so a shepherd
#: works within a few of its sizes of it (the study's targets lie 3-7 m ahead); at 100 m a
#: 7 degree cone is already 25 m across, as wide as the largest debris. A depth beyond is
#: in another unit than metres (millimetres, centimetres)
WORKING_DEPTH_MAX_M = 100.0
#: the units a depth beyond WORKING_DEPTH_MAX_M may be in, and their metres
OTHER_UNITS = (("millimetres", 1e-3), ("centimetres", 1e-2))
#: a depth image's returns are read on every DEPTH_STEP-th pixel for their median (all of
#: them where fewer than DEPTH_MIN_READ are there: a small target)
DEPTH_STEP = 4
DEPTH_MIN_READ = 64


def _kind(value) -> str:
    return type(value).__name__


def _is_path(value) -> bool:
    return isinstance(value, (str, os.PathLike))


def check_camera(camera) -> Camera:
    """The camera: a ``Camera``, or a camera file's path (read with ``load_camera``).

    TypeError for anything else; ValueError (``load_camera``) for a file that is not a
    camera file."""
    if isinstance(camera, Camera):
        return camera
    if _is_path(camera):
        from ibs_force.estimator.camera import load_camera

        return load_camera(camera)
    raise TypeError(f"camera must be a Camera or a camera file's path, got {_kind(camera)}")


def check_conical(th: Thruster) -> None:
    """ValueError unless the beam is conical: method 3's identity between a surface and its
    central projection holds for it only (physics notes §4)."""
    if th.model != "conical":
        raise ValueError(
            f"the {th.model} beam (--set model={th.model}) cannot be estimated from an image: method "
            "3's identity between a surface and its central projection holds for the conical beam only"
        )


def check_thruster(thruster) -> Thruster:
    """The beam: a conical ``Thruster``, or None for the study's (``STUDY_THRUSTER``).

    TypeError for anything else (a name such as "LEOSWEEP" is not a thruster);
    ValueError for a beam model other than the conical (``check_conical``)."""
    if thruster is None:
        return STUDY_THRUSTER
    if not isinstance(thruster, Thruster):
        raise TypeError(
            f"thruster must be a Thruster (ibs_force.Thruster(...), the beam's parameters) or None for "
            f"the study's LEOSWEEP thruster, got {_kind(thruster)}"
        )
    check_conical(thruster)
    return thruster


def _numbers(value, name: str, what: str) -> np.ndarray:
    """value as an array of numbers, or TypeError naming ``name`` and ``what`` it should be."""
    try:
        a = np.asarray(value)
    except (TypeError, ValueError):  # ragged nested lists
        a = None
    if a is None or a.dtype.kind not in NUMBER_KINDS:
        raise TypeError(f"{name} must be {what}, got {_kind(value)}")
    return a


def check_image(image, cam: Camera) -> np.ndarray:
    """The image as (h, w) grey of a type the kernels read (``contour.as_gray``).

    Parameters
    ----------
    image : array_like, shape (h, w), (h, w, 1), (h, w, 3) or (h, w, 4), or str or Path
        Grey, BGR or BGRA pixel values, or an image file's path (``io.read_image``).
    cam : Camera
        Its size must be the camera's ``image_size`` (w, h).

    Returns
    -------
    ndarray, shape (h, w)
        uint8, uint16 or float32, C-ordered.

    Raises
    ------
    TypeError
        Not an array of numbers (nor a path).
    ValueError
        Another shape, fewer than 2 x 2 pixels, not the camera's size, or pixels that
        hold no value (NaN, infinite).
    """
    from ibs_force.estimator.contour import as_gray

    if _is_path(image):
        from ibs_force.estimator.io import read_image

        image = read_image(image)
    a = _numbers(image, "image", "an array of pixel values (h, w) or (h, w, 3), or an image file's path")
    shape_ok = a.ndim == 2 or (a.ndim == 3 and a.shape[2] in IMAGE_CHANNELS)
    if not shape_ok or a.shape[0] < 2 or a.shape[1] < 2:
        raise ValueError(
            "image must be (h, w) grey or (h, w, 3) BGR ((h, w, 1) grey, (h, w, 4) BGRA), at least 2 x 2 "
            f"pixels, got shape {a.shape}"
        )
    gray = as_gray(a)
    if gray.dtype.kind == "f" and not (math.isfinite(gray.min()) and math.isfinite(gray.max())):
        nan, inf = float(np.mean(np.isnan(gray))), float(np.mean(np.isinf(gray)))
        what = " and ".join(
            s for s, share in ((f"{100 * nan:.3g} % NaN", nan), (f"{100 * inf:.3g} % infinite", inf)) if share
        )
        raise ValueError(f"image: {what} of its pixels hold no value: give an image whose every pixel is a number")
    if (gray.shape[1], gray.shape[0]) != tuple(cam.image_size):
        raise ValueError(
            f"image is {gray.shape[1]} x {gray.shape[0]} pixels but the camera file says "
            f"{cam.image_size[0]} x {cam.image_size[1]}"
        )
    return gray


def check_com(com) -> np.ndarray | None:
    """The target's centre of mass: None, or (3,) float metres in frame T.

    TypeError for what is not numbers; ValueError for other than 3 values or a value that
    is not finite."""
    if com is None:
        return None
    what = "3 numbers (x, y, z): the target's centre of mass, metres, frame T"
    c = _numbers(com, "com", what)
    if c.shape != (3,):
        raise ValueError(f"com must be {what}, got shape {c.shape}")
    c = c.astype(float)
    if not np.all(np.isfinite(c)):
        raise ValueError(f"com must be finite, got {c.tolist()}")
    return c


def check_cut(cut) -> bool:
    """``cut`` as a bool; TypeError for anything else."""
    if not isinstance(cut, (bool, np.bool_)):
        raise TypeError(f"cut must be True or False (count only the ions inside the cut cone), got {_kind(cut)}")
    return bool(cut)


def _real(value, name: str, what: str) -> float:
    """value as a float, or TypeError (not a real number: a string, a bool, None)."""
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, Real):
        raise TypeError(f"{name} must be {what}, got {_kind(value)}")
    return float(value)


def check_threshold(threshold, full_scale: float):
    """The mask's grey level: None (automatic), or a number of image units in (0, full_scale).

    TypeError for what is not a number; ValueError for NaN, infinite, or outside
    (0, full_scale) (``full_scale``: the data's, ``estimate.data_full_scale``)."""
    if threshold is None:
        return None
    t = _real(threshold, "threshold", "a grey level (a number, image units) or None")
    if not (math.isfinite(t) and 0 < t < full_scale):
        raise ValueError(f"threshold must lie between 0 and the image's full scale ({full_scale:g}), got {t:g}")
    return threshold


def check_levels(levels, threshold, full_scale: float):
    """Space's levels given for an image: None (measured on the image), or a
    ``contour.Levels`` whose figures are finite, with noise >= 0, a grey step > 0 and the
    threshold above space and under ``full_scale``; not together with ``threshold`` (the
    levels hold the mask's threshold). Returned with every figure a float (the kernels are
    compiled for those).

    TypeError for what is not a ``Levels``; ValueError for figures that cannot be space's,
    or both given."""
    if levels is None:
        return None
    from ibs_force.estimator.contour import Levels

    if not isinstance(levels, Levels):
        kind = type(levels).__name__
        raise TypeError(f"levels must be a contour.Levels (an earlier estimate's sil.levels) or None, got {kind}")
    if threshold is not None:
        raise ValueError("give levels or threshold, not both: the levels hold the mask's threshold")
    figures = (levels.background, levels.threshold, levels.noise, levels.slope_u, levels.slope_v, *levels.centre)
    if not all(math.isfinite(float(x)) for x in figures) or levels.noise < 0 or not levels.quantum > 0:
        raise ValueError(f"levels must hold finite figures, noise >= 0 and a grey step > 0, got {levels}")
    if not levels.background < levels.threshold < full_scale:
        raise ValueError(
            f"levels: the threshold ({levels.threshold:g}) must lie above space ({levels.background:g}) "
            f"and under the image's full scale ({full_scale:g})"
        )
    from dataclasses import fields, replace

    floats = {f.name: float(getattr(levels, f.name)) for f in fields(levels) if f.name != "centre"}
    return replace(levels, centre=tuple(float(c) for c in levels.centre), **floats)


def check_depth_image(depth_m, cam: Camera, name: str = "depth image") -> np.ndarray:
    """The depth image, (h, w) z-depth in metres registered to the camera's image, as a
    float array (kept as given: 0, negative and non-finite values are no return, read so
    where sampled).

    TypeError if it holds no numbers; ValueError if its size is not the camera's, it
    holds no return, or its returns' median lies beyond WORKING_DEPTH_MAX_M (another unit
    than metres: the message says what it would be in millimetres or centimetres)."""
    z = _numbers(depth_m, name, "an array (h, w) of z-depths in metres, or a depth image's path")
    if not np.issubdtype(z.dtype, np.floating):
        z = z.astype(np.float64)
    if z.ndim != 2:
        raise ValueError(f"{name}: expected one channel of depth, got an array of shape {z.shape}")
    if (z.shape[1], z.shape[0]) != tuple(cam.image_size):
        raise ValueError(
            f"{name} is {z.shape[1]} x {z.shape[0]} pixels but the camera's image is "
            f"{cam.image_size[0]} x {cam.image_size[1]}: it must be registered to the image"
        )
    if not np.any(z > 0):  # NaN compares False
        raise ValueError(f"{name} holds no valid depth (every pixel is 0, NaN or negative)")
    sub = z[::DEPTH_STEP, ::DEPTH_STEP]
    returns = sub[sub > 0]
    if returns.size < DEPTH_MIN_READ:
        returns = z[z > 0]
    median = float(np.median(returns[np.isfinite(returns)])) if np.isfinite(returns).any() else math.inf
    if median > WORKING_DEPTH_MAX_M:
        raise ValueError(f"{name}: its returns' median depth is {median:.4g}, {_beyond_working(median)}")
    return z


def _beyond_working(value: float) -> str:
    """The end of the sentence refusing a depth of ``value`` beyond WORKING_DEPTH_MAX_M: why,
    and what it would be in the other units (``OTHER_UNITS``) that place it within."""
    why = f"as metres, beyond the {WORKING_DEPTH_MAX_M:g} m a shepherd works within"
    alt = [f"in {unit} {value * k:.3g} m" for unit, k in OTHER_UNITS if value * k <= WORKING_DEPTH_MAX_M]
    return f"{why} (if it is {', '.join(alt)}: convert it to metres)" if alt else why


def check_range(range_m, cam: Camera, th: Thruster) -> float:
    """The target's distance along the camera's optical axis, metres, as a float.

    TypeError for what is not a number; ValueError unless it is positive, finite, within
    WORKING_DEPTH_MAX_M (metres, no other unit) and places the target on the axis at or
    beyond the thruster's exit, z_T >= zN = R0 / tan alpha0 (where the beam is R0 wide and
    its far region starts, ``Thruster.zN``): nearer, the target would sit inside the
    thruster, where no conical beam reaches it."""
    r = _real(range_m, "range_m", "a distance in metres (a number) or None")
    if not (math.isfinite(r) and r > 0):
        raise ValueError(f"range_m must be a positive finite number of metres, got {range_m!r}")
    if r > WORKING_DEPTH_MAX_M:
        raise ValueError(f"range_m = {r:g} is, {_beyond_working(r)}")
    z_T = float(cam.t_T_cam[2] + r * cam.R_T_from_cam[2, 2])
    if z_T < th.zN:
        raise ValueError(
            f"range_m = {r:g} m places the target at z_T = {z_T:.3g} m on the camera's axis, short of the "
            f"thruster's exit at z_T = {th.zN:.3g} m (R0 / tan alpha0): the target would be inside the thruster"
        )
    return r


def check_depth_or_range(depth, range_m, cam: Camera, th: Thruster):
    """The target's depth for a camera away from the apex: (depth_m, range_m), at most one
    of them not None (``check_depth_image``, ``check_range``); ``depth`` may be a depth
    image's path (``io.read_depth``).

    ValueError for both, or for neither with a camera away from the apex."""
    if depth is not None and range_m is not None:
        raise ValueError("depth and range_m are two sources of the target's depth: give one")
    if depth is not None:
        if _is_path(depth):
            from ibs_force.estimator.io import read_depth

            return check_depth_image(read_depth(depth), cam, name=f"depth image {depth}"), None
        return check_depth_image(depth, cam), None
    if range_m is not None:
        return None, check_range(range_m, cam, th)
    if not cam.at_apex:
        raise ValueError(
            "a camera away from the beam's apex (t_T_cam = "
            f"{', '.join(f'{v:g}' for v in cam.t_T_cam)} m) needs the target's depth: give depth (a depth "
            "image registered to the image) or range_m (the target's distance along the optical axis)"
        )
    return None, None


#: why a force beyond the beam's can come about, by where the outline's depth came from
_IMPLAUSIBLE_WHY = {
    "apex": "the camera model maps the image's outline onto more of the beam than it holds (check the camera file)",
    "depth": "the depth image places the outline where no target the beam reaches can be (does it fit the image "
    "and the camera's pose?)",
    "range": "the plane range_m ahead of the camera places the outline where no target the beam reaches can be "
    "(does the range fit the image and the camera's pose?)",
}


def check_force(force_N: np.ndarray, th: Thruster, cut: bool, source: str) -> None:
    """ValueError unless |force_N| (3,), N, frame T, is within what the beam carries:
    ``th.largest_force(cut)`` (its ions' momentum flux) times 1 + FORCE_BOUND_TOL.
    ``source`` ("apex", "depth" or "range"): where the outline's depth came from, for
    the message's reason."""
    norm = float(np.linalg.norm(force_N))
    bound = th.largest_force(cut)
    if not norm <= bound * (1.0 + FORCE_BOUND_TOL):  # (NaN fails too)
        inside = " inside the cut cone" if cut else ""
        raise ValueError(
            f"the estimate exceeds what the beam carries: |F| = {norm:.3g} N, but the beam's ions carry at most "
            f"{bound:.3g} N{inside} (its thrust {th.total_thrust(cut):.3g} N): {_IMPLAUSIBLE_WHY[source]}"
        )
