"""Depth as a second eye: the target where the image loses it and the depth image does not.

A flash lidar or time-of-flight camera returns from a target's dark side, which a visible
camera cannot see. Where the depth image registered to the image has returns at the
target's depth beyond the image's mask, attached to it, and the image's target lies within
the returns (else the depth image is not this image's: ``depth_agreement`` refuses it),
those returns join the silhouette (``depth_beyond``); their outline is the returns' edge,
placed to the pixel (``DEPTH_OUTLINE_SHIFT_PX``), and ``unseen.depth_outline`` states it.
"""

from __future__ import annotations

import numpy as np

from ibs_force.estimator.faint import components_touching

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


def depth_beyond(depth_m: np.ndarray, mask: np.ndarray) -> np.ndarray | None:
    """(h, w) uint8: the depth image's returns at the target's depth beyond the image's
    mask (h, w) uint8 and attached to it, and in its holes, or None (none, too few, or a
    depth image that does not hold the image's target). depth_m (h, w) z-depth, metres
    (0, negative and non-finite: no return)."""
    import cv2

    returns = depth_m > 0  # (NaN compares False)
    k = np.ones((2 * DEPTH_GAP_PX + 1,) * 2, np.uint8)
    target = cv2.erode(mask, k) > 0  # clear of the blur beyond the image's edges
    sub_t = target[::STEP, ::STEP]
    if not sub_t.any() or float(returns[::STEP, ::STEP][sub_t].mean()) < DEPTH_COVER_MIN:
        return None
    d = depth_m[target & returns]
    lo, mid, hi = np.percentile(d, [1.0, 50.0, 99.0])
    margin = max(hi - lo, DEPTH_MARGIN_SHARE * mid)
    near = returns & (depth_m >= lo - margin) & (depth_m <= hi + margin)
    if float(near[::STEP, ::STEP].mean()) > DEPTH_FILLED_SHARE:
        return None
    grown = cv2.dilate(mask, k)
    free = (mask == 0).astype(np.uint8)
    n, labels = cv2.connectedComponents(free, connectivity=4)
    outer = np.unique(np.concatenate([labels[0], labels[-1], labels[:, 0], labels[:, -1]]))
    hole = np.ones(n, bool)
    hole[outer] = False
    hole[0] = False
    holes = near & hole[labels]  # the image's holes where the depth has the target: not gaps
    beyond = (near & (grown == 0)).astype(np.uint8)  # clear of the image's edges ...
    beyond = components_touching(beyond, cv2.dilate(grown, np.ones((3, 3), np.uint8))) > 0  # ... and attached
    if int(beyond.sum()) + int(holes.sum()) < DEPTH_EXTRA_MIN_PX:
        return None
    # the band between the mask and the parts beyond it: returns there are the target's too
    reach = cv2.dilate(beyond.astype(np.uint8), k) > 0
    return (holes | beyond | (near & (mask == 0) & reach)).astype(np.uint8)
