"""A tracked region of interest: the crop of a frame around the target, and its camera.

After a full frame, a stream (``estimator.stream``) estimates the next frames on a crop
around the previous silhouette: its outline's bounding box plus a margin that holds
every pixel the estimate reads for the outline (``EDGE_REACH_PX``, and
``DEPTH_REACH_PX`` with a depth image) and the target's motion between frames
(``MOTION_SHARE``, ``MOTION_MIN_PX``). The crop is estimated through ``crop_camera``: the
camera with its principal point moved by the crop's offset. That is exact for a distorted
lens too: OpenCV's lens model is a function of the normalised coordinates
((u - cx) / fx, (v - cy) / fy) alone, which a shift of the pixels and of the principal
point by the same whole number of pixels leaves bit for bit as they were.

Pure functions on arrays and the small ``Crop`` record; the stream decides when to crop.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from ibs_force.estimator._contour_kernels import FINE_SHIFT, PLATEAU_BLURRED
from ibs_force.estimator.camera import Camera
from ibs_force.estimator.contour import EDGE_WINDOW_MAX, HALF_MAX
from ibs_force.estimator.depth_agreement import AGREE_OUTSIDE_PX, MISMATCH_SPAN_PX
from ibs_force.estimator.faint import FAINT_BLOCK_PX
from ibs_force.estimator.offset import DEPTH_S0_PX, DEPTH_SAMPLES, REACH_SPAN_PX
from ibs_force.estimator.quality import TARGET_STEP

#: px: how far from the mask's boundary pixels the estimate reads the image. A crossing's
#: area sum starts at most a pixel off the boundary pixel's cell, reads HALF_MAX pixels
#: and the PLATEAU_BLURRED beyond them (ACROSS_BLURRED across the line: less), and is
#: re-centred on the edge by up to HALF_MAX + 1 pixels; the blur is measured on boundary
#: pixels at least EDGE_WINDOW_MAX + 1 pixels from the image's border. A mask this far
#: inside the crop is read as in the full frame
EDGE_REACH_PX = max(2 * HALF_MAX + PLATEAU_BLURRED + 3, EDGE_WINDOW_MAX + 1)
#: px: the same with a depth image: its profiles run DEPTH_SAMPLES pixels in from
#: DEPTH_S0_PX, the surface the apex sees is read REACH_SPAN_PX in, and a vertex whose
#: depth disagrees with the image is read on MISMATCH_SPAN_PX beyond AGREE_OUTSIDE_PX out
#: (``offset``, ``depth_agreement``), from the outline's vertices (within a pixel of the
#: mask's boundary pixels), each sample rounded to the nearest pixel
_DEPTH_READ_PX = max(DEPTH_S0_PX + DEPTH_SAMPLES, REACH_SPAN_PX, AGREE_OUTSIDE_PX + MISMATCH_SPAN_PX)
DEPTH_REACH_PX = int(math.ceil(_DEPTH_READ_PX)) + 2
#: the target's motion from one frame to the next that the crop holds: this share of the
#: outline's larger side, at least MOTION_MIN_PX pixels (beyond, the outline comes within
#: the reach of the crop's border and the frame is estimated whole). A target drifting or
#: tumbling at a few degrees per second moves its outline by well under a percent of its
#: size per frame at video rates. The margin also keeps space in the crop for its levels
#: (``contour.estimate_levels``): a sixth of it, at least, around a target that fills its
#: box, in every block along the crop's border
MOTION_SHARE = 0.05
MOTION_MIN_PX = 16
#: px: a crop's corner and size are multiples of this: the grids the estimate reads on
#: (the sub-pixel blocks of 2**FINE_SHIFT pixels, the target's samples every TARGET_STEP-th
#: pixel, the faint parts' blocks of FAINT_BLOCK_PX) then fall on the full frame's
ALIGN_PX = math.lcm(1 << FINE_SHIFT, TARGET_STEP, FAINT_BLOCK_PX)
#: a crop of more than this share of the frame's pixels is not worth it: it saves less
#: than half the frame's per-pixel work, which the full-frame checks and the frames
#: estimated twice (a target that large soon reaches the crop's border) eat
WORTH_SHARE = 0.5
#: a crop is kept while the outline stays within it (and its reach), unless it has grown
#: this many times the area a crop made now would have (a target that shrank, or left)
LOOSE_AREA = 2.0


@dataclass(frozen=True)
class Crop:
    """A region of a frame: pixels x0 <= u < x0 + width, y0 <= v < y0 + height."""

    x0: int
    y0: int
    width: int
    height: int

    @property
    def x1(self) -> int:
        return self.x0 + self.width

    @property
    def y1(self) -> int:
        return self.y0 + self.height

    @property
    def offset_px(self) -> np.ndarray:
        """(2,) (x0, y0): a pixel of the crop plus this is the frame's."""
        return np.array([self.x0, self.y0], float)

    def of(self, a: np.ndarray) -> np.ndarray:
        """The crop of an array (h, w, ...) of the frame's size (a view)."""
        return a[self.y0 : self.y1, self.x0 : self.x1]


def motion_px(box_px: tuple) -> int:
    """The target's motion (px) from one frame to the next that a crop around an outline of
    bounding box ``box_px`` (u0, v0, u1, v1), pixels, holds (``MOTION_SHARE``)."""
    side = max(box_px[2] - box_px[0], box_px[3] - box_px[1])
    return int(max(MOTION_MIN_PX, math.ceil(MOTION_SHARE * side)))


def outline_box(vertices_px: np.ndarray) -> tuple:
    """The bounding box (u0, v0, u1, v1), whole pixels, of the outline's vertices (k, 2),
    (u, v) pixels: the pixels u0 <= u < u1, v0 <= v < v1 hold the silhouette."""
    u, v = vertices_px[:, 0], vertices_px[:, 1]  # (a column at a time: numpy's axis-0 reductions stride)
    return (
        math.floor(u.min()),
        math.floor(v.min()),
        math.ceil(u.max()) + 1,
        math.ceil(v.max()) + 1,
    )


def within(crop: Crop, box_px: tuple, reach_px: int) -> bool:
    """True if the bounding box ``box_px`` (``outline_box``, the frame's pixels) lies at
    least ``reach_px`` inside the crop's border."""
    u0, v0, u1, v1 = box_px
    return min(u0 - crop.x0, v0 - crop.y0, crop.x1 - u1, crop.y1 - v1) >= reach_px


def clear_of_border(mask: np.ndarray, reach_px: int) -> bool:
    """True if no pixel of the mask (h, w) (non-zero: target) lies within ``reach_px`` of
    its border: every pixel the estimate reads for the outline (``EDGE_REACH_PX``,
    ``DEPTH_REACH_PX``) then lies in the image, and reads as it would in a larger one."""
    r = reach_px
    if 2 * r >= min(mask.shape):
        return False
    return not (mask[:r].any() or mask[-r:].any() or mask[r:-r, :r].any() or mask[r:-r, -r:].any())


def _span(lo: int, hi: int, size: int, c: float) -> tuple:
    """One axis of ``crop_around``: [lo, hi) grown so that the principal point ``c`` lies
    within one crop size of it (a camera's check), aligned to ALIGN_PX, clipped to [0, size]."""
    lo = min(lo, math.floor((c + hi) / 2))  # c - lo >= -(hi - lo)
    hi = max(hi, math.ceil((c + lo) / 2))  # c - lo <= 2 (hi - lo)
    lo = max(0, (lo // ALIGN_PX) * ALIGN_PX)
    hi = min(size, -(-hi // ALIGN_PX) * ALIGN_PX)
    return lo, hi


def crop_around(box_px: tuple, reach_px: int, cam: Camera) -> Crop | None:
    """The crop for an outline of bounding box ``box_px`` (``outline_box``) in a frame of
    camera ``cam``: the box plus ``reach_px`` and ``motion_px``, aligned to ALIGN_PX, within the frame, its
    principal point within a crop's size of it (``crop_camera``). None where it would hold
    more than WORTH_SHARE of the frame's pixels, or the outline within ``reach_px`` of the
    frame's border (a target cut by the border: its closure is the frame's)."""
    w, h = cam.image_size
    u0, v0, u1, v1 = box_px
    if u0 < reach_px or v0 < reach_px or u1 > w - reach_px or v1 > h - reach_px:
        return None
    m = reach_px + motion_px(box_px)
    x0, x1 = _span(u0 - m, u1 + m, w, float(cam.K[0, 2]))
    y0, y1 = _span(v0 - m, v1 + m, h, float(cam.K[1, 2]))
    if (x1 - x0) * (y1 - y0) > WORTH_SHARE * w * h:
        return None
    return Crop(x0, y0, x1 - x0, y1 - y0)


def next_crop(crop: Crop | None, vertices_px: np.ndarray, reach_px: int, cam: Camera) -> Crop | None:
    """The crop for the next frame, from this frame's outline vertices (k, 2), the frame's
    pixels: ``crop`` kept while the outline lies within it by ``reach_px`` and the motion
    it holds (``within``, ``motion_px``) and it is not LOOSE_AREA times the area of a crop
    made now (a kept crop keeps its camera, and what ``estimate`` caches per camera
    object); else a new one (``crop_around``), or None."""
    if not len(vertices_px):
        return None
    box = outline_box(vertices_px)
    fresh = crop_around(box, reach_px, cam)
    if fresh is None or crop is None:
        return fresh
    inside = within(crop, box, reach_px + motion_px(box))
    if inside and crop.width * crop.height <= LOOSE_AREA * fresh.width * fresh.height:
        return crop
    return fresh


@lru_cache(maxsize=8)
def crop_camera(cam: Camera, crop: Crop) -> Camera | None:
    """The camera of a crop: ``cam`` with the crop's size and its principal point moved by
    the crop's offset (distortion, pose and the intrinsics' covariance kept: a shift moves
    no pixel's ray, so cx and cy are as uncertain as they were). None where the camera's
    checks refuse it (``camera._check_camera``). Cached: the same crop of the same camera
    object is the same camera object."""
    K = cam.K.copy()
    K[0, 2] -= crop.x0
    K[1, 2] -= crop.y0
    try:
        return Camera((crop.width, crop.height), K, cam.dist, cam.R_T_from_cam, cam.t_T_cam, cam.intrinsics_cov)
    except ValueError:
        return None
