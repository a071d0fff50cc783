"""Depth as a second eye: the target where the image loses it and the depth image does not.

A flash lidar or time-of-flight camera returns from a target's dark side, which a visible
camera cannot see. Where the depth image registered to the image has returns at the
target's depth beyond the image's mask, attached to it, and the image's target lies within
the returns (else the depth image is not this image's: ``depth_agreement`` refuses it),
those returns join the silhouette (``depth_beyond``); their outline is the returns' edge,
placed to the pixel (``DEPTH_OUTLINE_SHIFT_PX``), and ``unseen.depth_outline`` states it.
"""

from __future__ import annotations

from functools import lru_cache

import numpy as np

#: share of the image's target pixels (read on every STEP-th pixel, DEPTH_GAP_PX clear of
#: its edges) that must have returns for the depth image to be taken as a second eye (a
#: shifted one has fewer)
DEPTH_COVER_MIN = 0.98
STEP = 2
#: returns count as the target's within this margin of its depth range (the depth's 1st to
#: 99th percentile on the image's target), as a share of the target's median depth, or the
#: range's own width if larger: a dark side lies behind or before the lit one by at most
#: the body's size
DEPTH_MARGIN_SHARE = 0.2
#: beyond the mask by this many pixels (mixed pixels and blur at the image's edges) ...
DEPTH_GAP_PX = 2
#: ... and at least this many pixels attached to it: the depth image sees more of the target
DEPTH_EXTRA_MIN_PX = 16
#: share of the frame with target returns beyond which the depth image has returns
#: everywhere (a constant field: not a target's)
DEPTH_FILLED_SHARE = 0.9
#: the returns' edge, px: the pixel (half of one) and its mixed pixels (another half)
DEPTH_OUTLINE_SHIFT_PX = 1.0


#: the image's mask is worked on in its bounding box grown by this many pixels: the
#: dilations' reach (DEPTH_GAP_PX, then one more for the returns attached to them) and a
#: ring of space all round (the mask's holes are the space that does not reach it)
CROP_PAD_PX = 2 * DEPTH_GAP_PX + 2


def depth_beyond(depth_m: np.ndarray, mask: np.ndarray) -> np.ndarray | None:
    """(h, w) uint8: the depth image's returns at the target's depth beyond the image's
    mask (h, w) uint8 and attached to it, and in its holes, or None (none, too few, or a
    depth image that does not hold the image's target). depth_m (h, w) z-depth, metres
    (0, negative and non-finite: no return).

    Read around the mask only (``CROP_PAD_PX``), along the returns attached to it, and
    over the frame (every STEP-th pixel) only as far as it takes to see that returns do
    not fill it; where no return lies next to the grown mask and the mask has no holes,
    none is read further (compiled: ``_depth_outline_kernels``)."""
    import cv2

    from ibs_force.estimator import _depth_outline_kernels as kern
    from ibs_force.estimator.offset import _kernel_depth

    _compile_kernels()
    crop = _crop(mask)
    if crop is None:
        return None
    y0, y1, x0, x1 = crop
    m = mask[y0:y1, x0:x1]
    k = np.ones((2 * DEPTH_GAP_PX + 1,) * 2, np.uint8)
    grown = cv2.dilate(m, k)
    ring = cv2.dilate(grown, np.ones((3, 3), np.uint8))  # attached: next to the grown mask
    dk = _kernel_depth(depth_m)
    hole_boxes = _hole_boxes(m)
    if not hole_boxes and not len(kern.attached_seeds(*dk, -np.inf, np.inf, grown, ring, y0, x0)):
        return None  # no return next to the grown mask, no holes: nothing, at whatever depth
    near = _target_depths(depth_m, cv2.erode(m, k) > 0, y0, y1, x0, x1)
    if near is None or kern.frame_filled(*dk, *near, STEP, DEPTH_FILLED_SHARE):
        return None
    seeds = kern.attached_seeds(*dk, *near, grown, ring, y0, x0)
    holes = _holes(dk, near, m, y0, x0, hole_boxes)  # the image's holes where the depth has the target: not gaps
    if not len(seeds) and holes is None:
        return None
    out = np.zeros(mask.shape, np.uint8)
    count, r0, r1, c0, c1 = kern.flood_attached(*dk, *near, grown, y0, x0, seeds, out)  # clear of the image's edges
    n_holes = 0 if holes is None else int(np.count_nonzero(holes[2]))
    if count + n_holes < DEPTH_EXTRA_MIN_PX:
        return None
    if count:  # the band between the mask and the parts beyond it: returns there are the target's too
        h, w, g = *mask.shape, DEPTH_GAP_PX
        r0, r1, c0, c1 = max(r0 - g, 0), min(r1 + g, h), max(c0 - g, 0), min(c1 + g, w)
        band = out[r0:r1, c0:c1]
        reach = cv2.dilate(band, k) > 0
        band |= kern.crop_near(*dk, *near, r0, r1, c0, c1) & (mask[r0:r1, c0:c1] == 0) & reach
    if holes is not None:
        hr, hc, in_hole = holes
        out[hr, hc] |= in_hole
    return out


@lru_cache(maxsize=1)
def _compile_kernels() -> None:
    """Every kernel of ``_depth_outline_kernels`` compiled (or loaded from numba's cache)
    on the process's first depth image, on one pixel of each depth type
    (``offset._kernel_depth``), whatever path the frames take: ``precompile.compile_kernels``
    then covers them all."""
    from ibs_force.estimator import _depth_outline_kernels as kern
    from ibs_force.estimator.offset import _kernel_depth

    one = np.ones((1, 1), np.uint8)
    for depth_m in (np.ones((1, 1), np.float32), np.ones((1, 1))):
        dk = _kernel_depth(depth_m)
        kern.frame_filled(*dk, 0.0, 2.0, STEP, DEPTH_FILLED_SHARE)
        seeds = kern.attached_seeds(*dk, 0.0, 2.0, one, one, 0, 0)
        kern.flood_attached(*dk, 0.0, 2.0, one, 0, 0, seeds, np.zeros((1, 1), np.uint8))
        kern.crop_near(*dk, 0.0, 2.0, 0, 1, 0, 1)


def _crop(mask: np.ndarray):
    """The mask's bounding box grown by CROP_PAD_PX within the frame, its first row and
    column on the STEP grid: (row0, row1, col0, col1), ends exclusive; None for an empty mask."""
    import cv2

    x, y, bw, bh = cv2.boundingRect(mask)
    if bw == 0 or bh == 0:
        return None
    h, w = mask.shape
    y0, x0 = max(y - CROP_PAD_PX, 0), max(x - CROP_PAD_PX, 0)
    return y0 - y0 % STEP, min(y + bh + CROP_PAD_PX, h), x0 - x0 % STEP, min(x + bw + CROP_PAD_PX, w)


def _target_depths(depth_m: np.ndarray, target: np.ndarray, y0: int, y1: int, x0: int, x1: int):
    """The depths (lo, hi), metres, within which a return is the target's (``DEPTH_MARGIN_SHARE``
    round the 1st to 99th percentile of the returns on ``target``, the eroded mask's crop at
    rows y0:y1, columns x0:x1), or None where fewer than DEPTH_COVER_MIN of its pixels (on
    the STEP grid) have a return, or it has none."""
    sub_t = target[::STEP, ::STEP]  # (y0, x0 on the frame's STEP grid)
    returns = depth_m[y0:y1, x0:x1] > 0  # (NaN compares False)
    if not sub_t.any() or float(returns[::STEP, ::STEP][sub_t].mean()) < DEPTH_COVER_MIN:
        return None
    lo, mid, hi = np.percentile(depth_m[y0:y1, x0:x1][target & returns], [1.0, 50.0, 99.0])
    margin = max(hi - lo, DEPTH_MARGIN_SHARE * mid)
    return float(lo - margin), float(hi + margin)


def _hole_boxes(m: np.ndarray) -> list:
    """The bounding boxes (x, y, w, h) of the borders of the holes of the mask's crop m
    (uint8): each hole (space, 4-connected, that does not reach the crop's edge: space there
    reaches the frame's edge round the mask, or is its edge) lies inside its border's box.
    From the contours' hierarchy (``cv2.RETR_CCOMP``: a hole's border has a parent), on
    the crop framed by a row and a column of space (the frame's edge is space, not a border)."""
    import cv2

    framed = cv2.copyMakeBorder(m, 1, 1, 1, 1, cv2.BORDER_CONSTANT, value=0)
    contours, hierarchy = cv2.findContours(framed, cv2.RETR_CCOMP, cv2.CHAIN_APPROX_SIMPLE)
    if hierarchy is None:
        return []
    boxes = [cv2.boundingRect(c) for c, (*_, parent) in zip(contours, hierarchy[0]) if parent >= 0]
    return [(x - 1, y - 1, w, h) for x, y, w, h in boxes]


def _holes(dk: tuple, near: tuple, m: np.ndarray, y0: int, x0: int, boxes: list):
    """The mask's holes (its crop m at (y0, x0); their borders' boxes ``_hole_boxes``) where
    the depth (``offset._kernel_depth``) has a return within near = (lo, hi): (rows,
    columns) slices of the frame and the pixels (bool) there, or None without a hole.
    Within the boxes' bounding box, the space that does not reach its edge is the holes."""
    import cv2

    from ibs_force.estimator._depth_outline_kernels import crop_near

    if not boxes:
        return None
    b = np.array(boxes)
    c0, r0 = b[:, 0].min(), b[:, 1].min()
    c1, r1 = (b[:, 0] + b[:, 2]).max(), (b[:, 1] + b[:, 3]).max()
    free = (m[r0:r1, c0:c1] == 0).astype(np.uint8)
    n, labels = cv2.connectedComponents(free, connectivity=4)
    hole = np.ones(n, bool)
    hole[np.concatenate([labels[0], labels[-1], labels[:, 0], labels[:, -1]])] = False
    hole[0] = False  # the mask itself
    pixels = hole[labels] & crop_near(*dk, *near, y0 + r0, y0 + r1, x0 + c0, x0 + c1)
    return slice(y0 + r0, y0 + r1), slice(x0 + c0, x0 + c1), pixels
