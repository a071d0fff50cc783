"""Streams of frames: one estimate per image, or per (image, depth) pair of an RGB-D camera.

``estimate_stream`` checks the camera and the beam once and hands every frame the same
``Camera`` object, so what ``estimate`` keeps per camera object (the cut cone's blocks,
the pixels' rays of a distorted lens, the cone's place in the view) is built on the first
frame and reused on the others. A frame that cannot be estimated (an unreadable image, a
depth image of another size, one that disagrees with its image) yields a ``FrameError``
and the stream goes on.

With ``roi=True`` the stream tracks a region of interest (``estimator.roi``): after a
frame estimated whole, the next ones are estimated on a crop around its silhouette,
through the camera of the crop (its principal point moved by the crop's offset: exact
for a distorted lens too, ``roi``), their depth images cropped alike, so that a big
sensor's frame costs what the target's outline costs, not what its pixels do. A frame is
estimated whole again every ``roi_full_every`` frames, and whenever its crop's estimate
cannot stand for the frame's (``RegionTracker``). A crop is estimated with the last full
frame's levels of space (``estimate``'s ``levels``): space's plane, noise and threshold are
measured on the whole frame, and the crop's answer is the whole frame's with those levels.
"""

from __future__ import annotations

import os
from collections.abc import Iterable, Iterator
from dataclasses import dataclass, replace

import numpy as np

from ibs_force.estimator import io
from ibs_force.estimator import roi as roi_
from ibs_force.estimator.estimate import Estimate, estimate
from ibs_force.estimator.validators import check_camera, check_thruster

#: a stream with ``roi`` estimates a frame whole at least every ROI_FULL_EVERY frames: what
#: enters the view away from the target (another object, a star, the target's part beyond
#: the crop that does not touch it) is seen within that many frames (a second at 30 frames
#: per second), and space's statistics across the frame are refreshed as often
ROI_FULL_EVERY = 30


@dataclass
class FrameError:
    """A frame of a stream without an estimate: its ``index`` (0-based, in the stream's
    order), the exception's type name ``kind`` and its message ``error``."""

    index: int
    kind: str
    error: str

    def to_dict(self) -> dict:
        """Plain JSON-ready values."""
        return {"frame": self.index, "error": self.error, "kind": self.kind}


def _split(frame):
    """A frame as (image, depth): an image alone, or an (image, depth) pair (a tuple or
    list of two)."""
    if isinstance(frame, (tuple, list)) and len(frame) == 2:
        return frame[0], frame[1]
    return frame, None


def estimate_stream(
    frames: Iterable,
    camera,
    *,
    thruster=None,
    com=None,
    cut: bool = True,
    threshold: float | None = None,
    range_m: float | None = None,
    roi: bool = False,
    roi_full_every: int = ROI_FULL_EVERY,
) -> Iterator[Estimate | FrameError]:
    """One ``estimate`` per frame of ``frames``, lazily, in order.

    Parameters
    ----------
    frames : iterable
        Images (each as ``estimate``'s ``image``: an array (h, w[, c]) or a path), or
        ``(image, depth)`` pairs (``depth`` as ``estimate``'s: (h, w) z-depth, metres, or
        a path; None for an image alone).
    camera : Camera or str or Path
        The camera of every frame (read once when a path).
    thruster, com, cut, threshold, range_m
        As ``estimate``'s, the same for every frame (``range_m`` for frames without depth).
    roi : bool
        Track a region of interest (module docstring): the frames after one estimated
        whole are estimated on a crop around the target, when the target is small in the
        view (the crop within ``roi.WORTH_SHARE`` of the frame) and clear of the frame's
        border. A cropped frame's estimate stands for the frame's only if its silhouette
        stays clear of the crop's border by what the estimate reads (``roi.EDGE_REACH_PX``,
        ``roi.DEPTH_REACH_PX``), it raises nothing, and its data's full scale and its
        flags are the last full frame's (else the frame is estimated whole). Its force,
        error and flags are then those of the whole frame estimated with the last full
        frame's levels of space (``estimate``'s ``levels``: space does not change from
        frame to frame; the force moves by a small share of its stated error against the
        frame's own levels) but, with a depth image, for the rim
        radii's medians over equidistant vertices, whose ties the pixel coordinates'
        rounding breaks (``offset._smooth_along``: a crop's coordinates round otherwise);
        space's level at the frame's centre and its change across the frame
        (``Quality.background``, ``gradient``) are the last full frame's; the view's flags
        (``cut_out_of_view``, ``distortion``) the frame's camera's. What lies outside the
        crop and does not touch the target (another object, a star; the pixels' values:
        a NaN there) is not read until the next full frame. A cropped frame's ``sil``
        holds the outline and the last full frame's ``levels`` in the frame's pixels, its mask
        the crop's (the mask's shape tells a cropped frame from a full one). Default
        False: every frame whole, as ``estimate`` would.
    roi_full_every : int
        With ``roi``: a frame estimated whole at least every this many frames.

    Yields
    ------
    Estimate or FrameError
        The frame's estimate (force_N (3,) N, frame T, ...), or why it has none.

    Raises
    ------
    TypeError, ValueError
        A camera or thruster that is not one, ``roi`` not a bool, ``roi_full_every`` not
        a whole number >= 1 (checked before the first frame).
    """
    cam = check_camera(camera)
    th = check_thruster(thruster)
    if not isinstance(roi, (bool, np.bool_)):
        raise TypeError(f"roi must be True or False (track a region of interest), got {type(roi).__name__}")
    if isinstance(roi_full_every, (bool, np.bool_)) or not isinstance(roi_full_every, (int, np.integer)):
        raise TypeError(f"roi_full_every must be a whole number of frames, got {type(roi_full_every).__name__}")
    if roi_full_every < 1:
        raise ValueError(f"roi_full_every must be at least 1 frame, got {roi_full_every}")
    tracker = RegionTracker(cam, th, cut, int(roi_full_every)) if roi else None
    kw = dict(thruster=th, com=com, cut=cut, threshold=threshold)
    for k, frame in enumerate(frames):
        image, depth = _split(frame)
        rng = None if depth is not None else range_m
        try:
            if tracker is None:
                est = estimate(image, cam, depth=depth, range_m=rng, **kw)
            else:  # the image read once, for the crop and the whole frame
                est = tracker.frame(_read(image, io.read_image), _read(depth, io.read_depth), rng, kw, depth)
            yield est
        except (TypeError, ValueError, OSError) as exc:
            yield FrameError(k, type(exc).__name__, str(exc))


def _read(value, reader):
    """A frame's image or depth image as an array where it is a path (``reader``: an
    ``io`` reader); a file that cannot be read is left as its path, for ``estimate`` to
    refuse."""
    if value is None or not isinstance(value, (str, os.PathLike)):
        return value
    try:
        return reader(value)
    except (ValueError, OSError):
        return value


def _frame_sized(a, cam) -> bool:
    """True if ``a`` is an array (h, w[, c]) of the camera's size (else the frame is
    estimated whole, and ``estimate`` says what is wrong with it)."""
    w, h = cam.image_size
    return isinstance(a, np.ndarray) and a.ndim in (2, 3) and a.shape[:2] == (h, w)


class RegionTracker:
    """The region of interest of a stream (``estimate_stream``'s ``roi``): the crop of the
    next frame (None: estimate it whole), the last frame estimated whole and the frames
    since. ``frame`` estimates the next frame; ``cam``, ``th``: checked; ``kw``: the
    other arguments of ``estimate``."""

    def __init__(self, cam, th, cut: bool, full_every: int):
        self.cam, self.th, self.cut, self.full_every = cam, th, cut, full_every
        self.crop: roi_.Crop | None = None
        self.full: Estimate | None = None
        self.since = 0

    @staticmethod
    def reach_px(depth) -> int:
        """How far from its silhouette a frame's estimate reads: with a depth image or not."""
        return roi_.DEPTH_REACH_PX if depth is not None else roi_.EDGE_REACH_PX

    def frame(self, image, depth, range_m, kw: dict, depth_given=None) -> Estimate:
        """The frame's estimate: on the crop where that stands for the frame's
        (``cropped``), else on the whole frame (``depth_given``: its depth image as the
        caller gave it, a path kept for ``estimate``'s messages; default ``depth``). A
        frame that raises leaves the next one to be estimated whole."""
        try:
            est = self.cropped(image, depth, range_m, kw)
            if est is None:
                given = depth if depth_given is None else depth_given
                est = estimate(image, self.cam, depth=given, range_m=range_m, **kw)
                self.whole(est, depth)
            return est
        except (TypeError, ValueError, OSError):
            self.lost()
            raise

    def whole(self, est: Estimate, depth) -> None:
        """After a frame estimated whole: the next frame's crop around its silhouette."""
        self.full, self.since = est, 0
        V_px = None if est.sil is None else est.sil.vertices_px
        has_outline = V_px is not None and len(V_px) > 0
        self.crop = roi_.next_crop(self.crop, V_px, self.reach_px(depth), self.cam) if has_outline else None

    def lost(self) -> None:
        """After a frame without an estimate: the next one whole."""
        self.crop, self.full = None, None

    def cropped(self, image, depth, range_m, kw: dict) -> Estimate | None:
        """The frame's estimate on the crop, standing for the frame's; None where the
        frame is to be estimated whole (no crop, the periodic check, a frame that is not
        an array of the camera's size, an estimate that raises or differs: ``_stands``)."""
        if self.crop is None or self.since + 1 >= self.full_every:
            return None
        crop, cam_c = self.crop, roi_.crop_camera(self.cam, self.crop)
        if cam_c is None or not _frame_sized(image, self.cam) or not (depth is None or _frame_sized(depth, self.cam)):
            return None
        full_levels, off = self.full.sil.levels, crop.offset_px
        levels = replace(full_levels, centre=tuple(float(c) for c in np.subtract(full_levels.centre, off)))
        try:  # space's levels the last full frame's (they hold its threshold), in the crop's pixels
            est = estimate(
                crop.of(image),
                cam_c,
                depth=None if depth is None else crop.of(depth),
                range_m=range_m,
                **{**kw, "threshold": None, "levels": levels},
            )
        except (TypeError, ValueError, OSError):
            return None
        reach = self.reach_px(depth)
        if not self._stands(est, cam_c, reach):
            return None
        sil = est.sil
        est.sil = replace(
            sil,
            P_px=sil.P_px + off,
            Q_px=sil.Q_px + off,
            vertices_px=sil.vertices_px + off,
            levels=full_levels,
        )
        self.since += 1
        self.crop = roi_.next_crop(crop, est.sil.vertices_px, reach, self.cam)
        return est

    def _stands(self, est: Estimate, cam_c, reach: int) -> bool:
        """True if the crop's estimate stands for the frame's: its silhouette clear of the
        crop's border by ``reach``, the data's full scale the last full frame's, its flags
        (with the view's of the frame's camera, ``_frame_view``) the last full frame's;
        then space's figures across the frame are set to the last full frame's."""
        sil, q, q_full = est.sil, est.quality, self.full.quality
        if sil is None or not len(sil.P_px) or not roi_.clear_of_border(sil.mask, reach):
            return False
        if q.full_scale != q_full.full_scale or not _frame_view(est, cam_c, self.cam, self.th, self.cut):
            return False
        if q.flags != q_full.flags:
            return False
        q.background, q.gradient = q_full.background, q_full.gradient
        return True


def _frame_view(est: Estimate, cam_c, cam, th, cut: bool) -> bool:
    """The view's flags of a crop's estimate (``quality.view``: the distortion, the cut
    cone in view) replaced by those of the frame's camera ``cam`` (the crop's camera
    ``cam_c`` sees less of the cone); False where the crop's are not in its quality."""
    from ibs_force.estimator import quality as qual
    from ibs_force.estimator.estimate import _cut_cone_in_view, _distortion_warning

    z_T = th.f if est.cut_depth_m is None else est.cut_depth_m
    q = est.quality
    seen = qual.Quality()
    qual.view(seen, _distortion_warning(cam_c), not cut or _cut_cone_in_view(cam_c, th, z_T))
    for f in seen.flag_details:
        if f not in q.flag_details:
            return False
        q.flag_details.remove(f)
    qual.view(q, _distortion_warning(cam), not cut or _cut_cone_in_view(cam, th, z_T))
    return True
