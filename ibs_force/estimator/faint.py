"""Faint parts of the target: what the per-pixel threshold misses.

A dark side a few noise deviations above space, or a part darker than a bright
background (Earth, stray light), does not pass the mask's threshold pixel by pixel; its
mean over a block of FAINT_BLOCK_PX x FAINT_BLOCK_PX pixels, whose noise is that many times
smaller, does. Blocks whose mean stands FAINT_SIGMA of the block means' own noise from
space's plane, clear of the mask's edges (whose blurred tails are the area sums'
business), are a faint part's core; its pixels are those of the box-smoothed image beyond
half the core's contrast (FAINT_BOX_PX; where a straight edge lies, whatever the box) that connect to it.
Their outline is placed to the pixel (``contour.silhouette`` takes it at the pixels'
midpoints): ``Faint.shift_px`` is its error, which ``unseen.faint_parts`` states. Where no block
stands out, nothing is done (one pass over the image, compiled).
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from ibs_force.estimator._levels_kernels import block_means, blocks_stand_out

#: side of the blocks (px) the faint parts are found on: their means' noise is the pixels'
#: over FAINT_BLOCK_PX
FAINT_BLOCK_PX = 8
#: the block means read every FAINT_ROW_STEP-th row (half the memory read; their noise
#: the pixels' over sqrt(FAINT_BLOCK_PX^2 / FAINT_ROW_STEP))
FAINT_ROW_STEP = 2
#: side of the box (px) the faint parts' pixels are smoothed over: at least FAINT_BOX_PX,
#: wide enough for half the part's contrast to stand FAINT_PIXEL_SIGMA of the smoothed
#: noise, at most FAINT_BOX_MAX
FAINT_BOX_PX = 5
FAINT_PIXEL_SIGMA = 3.0
FAINT_BOX_MAX = 2 * FAINT_BLOCK_PX + 1
#: a block is a faint part's if its mean lies this many of the block means' noise
#: deviations from space's plane (false alarms: about 6e-7 of the blocks of pure noise)
FAINT_SIGMA = 5.0
#: a faint part's core covers at least this many blocks (one block alone is a speck)
FAINT_MIN_BLOCKS = 2
#: the block means' noise is measured on blocks within FAINT_CLIP of white noise's
#: deviations from space (a large faint part's own blocks left out), and taken at most
#: FAINT_NOISE_EXCESS times white noise's (what is left of a faint part inflates it)
FAINT_CLIP = 10.0
#: space's plane is refitted without the faint parts' blocks at most this many times
FAINT_REFITS = 3
FAINT_NOISE_EXCESS = 2.0
#: a faint part has an edge: its level falls across its outline by at least this share
#: (on bands this wide, px, and at least this many pixels outside: ``_with_edges``)
FAINT_EDGE_STEP = 0.5
FAINT_EDGE_BAND_PX = 3
FAINT_EDGE_MIN_PX = 32
#: faint parts are sought within this share of the target's size around it (at least
#: FAINT_REACH_MIN_PX): a dark side, a fragment beside the lit ones
FAINT_REACH = 2.0
FAINT_REACH_MIN_PX = 128
#: holes of a faint part smaller than this (px) are its noise (``_noise_holes``)
FAINT_HOLE_PX = FAINT_BLOCK_PX**2
#: the blocks of space the block means' noise is measured on: at least this many, else
#: the pixels' noise over FAINT_BOX_PX serves
FAINT_SPACE_BLOCKS = 16


@dataclass(frozen=True)
class Faint:
    """Faint parts found: ``pixels`` (h, w) uint8, 1 on the faint parts' pixels (none of
    the mask's); ``darker``: whether some are darker than space (a bright background);
    ``contrast_sigma``: their median contrast in pixel noise deviations; ``box_px``: the
    side of the box their pixels were smoothed over."""

    pixels: np.ndarray
    darker: bool
    contrast_sigma: float
    box_px: int = FAINT_BOX_PX

    @property
    def shift_px(self) -> float:
        """Their outline's error, px: the pixels' midpoints (half a pixel) and the half
        level of a contrast that changes across the part (a quarter of the box)."""
        return 0.5 + self.box_px / 4


def smoothing_box(contrast: float, noise: float) -> int:
    """The odd box side (px) over which half of ``contrast`` stands FAINT_PIXEL_SIGMA of
    pixel noise ``noise`` (same units), within FAINT_BOX_PX .. FAINT_BOX_MAX."""
    side = int(np.ceil(2 * FAINT_PIXEL_SIGMA * noise / max(contrast, 1e-300)))
    return int(min(max(side | 1, FAINT_BOX_PX), FAINT_BOX_MAX))


def _components(binary: np.ndarray, min_size: int) -> np.ndarray:
    """binary (h, w) uint8 without its 8-connected components smaller than min_size."""
    import cv2

    n, labels, stats, _ = cv2.connectedComponentsWithStats(binary, connectivity=8)
    keep = np.zeros(n, np.uint8)
    keep[1:] = stats[1:, cv2.CC_STAT_AREA] >= min_size
    return keep[labels]


def components_touching(binary: np.ndarray, seeds: np.ndarray) -> np.ndarray:
    """The 8-connected components of binary (h, w) uint8 that hold a pixel of seeds."""
    import cv2

    n, labels = cv2.connectedComponents(binary, connectivity=8)
    keep = np.zeros(n, np.uint8)
    keep[np.unique(labels[(seeds > 0) & (binary > 0)])] = 1
    keep[0] = 0
    return keep[labels]


def _with_edges(parts: np.ndarray, resid: np.ndarray, near_px: np.ndarray) -> np.ndarray:
    """parts (h, w) uint8 less its 8-connected components without an edge: where the
    residual from space resid (h, w) falls across their outline (beyond near_px, the
    mask's surroundings) by less than FAINT_EDGE_STEP of its level inside it, they are a
    glow that space's plane does not follow (a kink, a curve), not a body's faint side.
    Judged on bands of FAINT_EDGE_BAND_PX inside and outside; a component with fewer
    than FAINT_EDGE_MIN_PX outside (along the mask, the image's border) is kept."""
    import cv2

    n, labels = cv2.connectedComponents(parts, connectivity=8)
    if n < 2:
        return parts
    k = np.ones((2 * FAINT_EDGE_BAND_PX + 1,) * 2, np.uint8)
    inside = (parts > 0) & (cv2.erode(parts, k, borderValue=1) == 0)
    grown = cv2.dilate(labels.astype(np.float32), k)  # a label of a component next door
    outside = (parts == 0) & (near_px == 0) & (grown > 0)

    def mean(sel, lab):
        count = np.bincount(lab, minlength=n)
        return np.bincount(lab, resid[sel], minlength=n) / np.maximum(count, 1), count

    m_in, _ = mean(inside, labels[inside])
    m_out, n_out = mean(outside, grown[outside].astype(np.int64))
    keep = (np.abs(m_in - m_out) >= FAINT_EDGE_STEP * np.abs(m_in)) | (n_out < FAINT_EDGE_MIN_PX)
    keep[0] = False
    return keep[labels].astype(np.uint8)


def _noise_holes(pixels: np.ndarray, mask: np.ndarray) -> np.ndarray:
    """(h, w) uint8: the holes of the target (pixels or mask, (h, w) uint8) smaller than
    FAINT_HOLE_PX that meet a faint part's pixels: the smoothed image's noise about the
    part's half level, not gaps."""
    import cv2

    free = (1 - (pixels | mask)).astype(np.uint8)
    n, labels, stats, _ = cv2.connectedComponentsWithStats(free, connectivity=4)
    small = np.zeros(n, bool)
    small[1:] = stats[1:, cv2.CC_STAT_AREA] < FAINT_HOLE_PX
    touched = np.zeros(n, bool)
    touched[np.unique(labels[cv2.dilate(pixels, np.ones((3, 3), np.uint8)) > 0])] = True
    return (small & touched)[labels].astype(np.uint8)


def _core_levels(sigma_b: float) -> tuple[float, float]:
    """``_core``'s levels for block means of noise sigma_b: FAINT_SIGMA of it, and of the
    2 x 2 means' (half of it)."""
    return FAINT_SIGMA * sigma_b, FAINT_SIGMA * 0.5 * sigma_b


def _core(res: np.ndarray, near: np.ndarray, sigma_b: float) -> tuple[np.ndarray, np.ndarray]:
    """The blocks whose mean residual res (hb, wb) stands FAINT_SIGMA sigma_b from space,
    on FAINT_BLOCK_PX blocks or on twice that (their 2 x 2 means, half the noise), clear
    of the mask's near blocks (hb, wb) bool: (hb, wb) uint8, and the residual at the
    scale each was found on (hb, wb) (its sign: brighter or darker than space)."""
    thr, thr2 = _core_levels(sigma_b)
    core = (np.abs(res) > thr) & ~near
    h2, w2 = 2 * (res.shape[0] // 2), 2 * (res.shape[1] // 2)
    r, n = res[:h2, :w2], near[:h2, :w2]
    r2 = 0.25 * (r[0::2, 0::2] + r[1::2, 0::2] + r[0::2, 1::2] + r[1::2, 1::2])
    n2 = n[0::2, 0::2] | n[1::2, 0::2] | n[0::2, 1::2] | n[1::2, 1::2]
    big2 = (np.abs(r2) > thr2) & ~n2
    found = res
    if big2.any():
        up = lambda a: a.repeat(2, axis=0).repeat(2, axis=1)  # noqa: E731
        big = np.zeros_like(core)
        big[:h2, :w2] = up(big2) & ~core[:h2, :w2]
        found = res.copy()
        found[:h2, :w2][big[:h2, :w2]] = up(r2)[big[:h2, :w2]]
        core |= big
    return core.astype(np.uint8), found


def _one_sided_spread(r: np.ndarray) -> float:
    """The spread (a Gaussian's sigma, from the median absolute deviation) of residuals r
    (k,) on the cleaner side of their median: a faint part left among them pulls one side."""
    r = r - np.median(r)
    lo, hi = -r[r < 0], r[r > 0]
    sides = [1.4826 * float(np.median(x)) for x in (lo, hi) if x.size]
    return min(sides) if sides else 0.0


def faint_parts(gray: np.ndarray, levels, mask: np.ndarray, band_px: int, box_px=None) -> Faint | None:
    """The target's faint parts (module docstring) beyond ``band_px`` of the mask's
    pixels (the area sums' window and the blur's reach), or None where there are none.
    ``box_px``: (u0, v0, u1, v1) the mask's bounding box, pixels, inclusive: the parts are
    sought within FAINT_REACH of its size around it (at least FAINT_REACH_MIN_PX), on
    the blocks of that region alone; None: the whole image.

    gray : (h, w) image; levels : ``contour.Levels``; mask : (h, w) uint8, the
    per-pixel threshold's target. Pixels of a faint part within band_px of the mask are
    kept where they lie within band_px of the part beyond it (a dark side that meets the
    lit one), not along the rest of the mask (the lit edges' blurred tails)."""
    if box_px is not None:
        return _faint_near(gray, levels, mask, band_px, box_px)
    return _faint_parts(gray, levels, mask, band_px)


def _faint_near(gray, levels, mask, band_px: int, box_px) -> Faint | None:
    """``faint_parts`` on the region around ``box_px``, pasted into the image."""
    import dataclasses

    h, w = gray.shape
    u0, v0, u1, v1 = (int(x) for x in box_px)
    reach = max(FAINT_REACH_MIN_PX, int(FAINT_REACH * max(u1 - u0, v1 - v0)))
    b = FAINT_BLOCK_PX
    x0, y0 = max(0, (u0 - reach) // b * b), max(0, (v0 - reach) // b * b)
    x1, y1 = min(w, u1 + reach + 1), min(h, v1 + reach + 1)
    if x0 == 0 and y0 == 0 and x1 == w and y1 == h:
        return _faint_parts(gray, levels, mask, band_px)
    cu, cv = levels.centre
    local = dataclasses.replace(levels, centre=(cu - x0, cv - y0))  # the same plane, in the region's pixels
    found = _faint_parts(gray[y0:y1, x0:x1], local, mask[y0:y1, x0:x1], band_px)
    if found is None:
        return None
    p = found.pixels
    if (x0 > 0 and p[:, 0].any()) or (y0 > 0 and p[0].any()) or (x1 < w and p[:, -1].any()) or (y1 < h and p[-1].any()):
        return _faint_parts(gray, levels, mask, band_px)  # a part reaches beyond the region: the whole image
    pixels = np.zeros((h, w), np.uint8)
    pixels[y0:y1, x0:x1] = found.pixels
    return dataclasses.replace(found, pixels=pixels)


@lru_cache(maxsize=16)
def block_sums_type(dtype, count: int):
    """The type ``_levels_kernels.block_means`` sums ``count`` pixels of ``dtype`` in: for
    unsigned integer data the narrowest of uint16 and int32 that holds the sum exactly,
    else float64."""
    if np.issubdtype(dtype, np.unsignedinteger):
        top = int(np.iinfo(dtype).max) * count
        for t in (np.uint16, np.int32):
            if top <= np.iinfo(t).max:
                return t
    return np.float64


def _faint_parts(gray: np.ndarray, levels, mask: np.ndarray, band_px: int) -> Faint | None:
    """``faint_parts`` over the whole of gray."""
    import cv2

    b = FAINT_BLOCK_PX
    h, w = gray.shape
    if h < 4 * b or w < 4 * b:
        return None
    count = -(-b // FAINT_ROW_STEP) * b  # pixels a block mean reads
    means, hit = block_means(gray, mask, b, FAINT_ROW_STEP, np.empty(w, block_sums_type(gray.dtype, count)))
    reach = max(1, -(-(band_px - 1) // b))  # blocks clear of these hold no pixel within band_px of the mask
    near = cv2.dilate(hit, np.ones((2 * reach + 1, 2 * reach + 1), np.uint8)) > 0
    plane = np.asarray(levels.plane, np.float64)
    per_block = np.sqrt(b * b / FAINT_ROW_STEP)  # pixels' noise over the block means'
    white = max(levels.noise, levels.quantum) / per_block  # the block means' noise, white
    sigma_b = white
    if not blocks_stand_out(means, near, b, plane, *_core_levels(sigma_b)):
        return None  # no block stands out (compiled: ``_core``'s test on the first plane)
    hb, wb = means.shape
    U = np.broadcast_to(b * np.arange(wb) + 0.5 * (b - 1), (hb, wb))  # the blocks' centres, px
    V = np.broadcast_to((b * np.arange(hb) + 0.5 * (b - 1))[:, None], (hb, wb))
    for k in range(FAINT_REFITS + 1):
        res = means - (plane[0] + plane[1] * U + plane[2] * V)
        core, found = _core(res, near, sigma_b)
        if not core.any() or k == FAINT_REFITS:
            break
        if not _components(core, FAINT_MIN_BLOCKS).any():
            break  # lone blocks only (noise's tail on a big frame): too few to tilt the plane, and no part

        # space's plane again, without the faint part's blocks (a large one tilts it)
        free = ~near & ~(cv2.dilate(core, np.ones((3, 3), np.uint8)) > 0)
        free &= np.abs(res) < FAINT_CLIP * white
        if free.sum() < FAINT_SPACE_BLOCKS:
            break
        A = np.stack([np.ones(free.sum()), U[free], V[free]], axis=1)
        plane = np.linalg.lstsq(A, means[free], rcond=None)[0]
        sigma_b = max(white, min(_one_sided_spread(means[free] - A @ plane), FAINT_NOISE_EXCESS * white))
    if not core.any():
        return None
    core = _components(core, FAINT_MIN_BLOCKS)
    if not core.any():
        return None
    # the pixels: the box-smoothed image beyond half the core's contrast, sign by sign
    band = np.ones((2 * band_px + 1, 2 * band_px + 1), np.uint8)
    near_px = cv2.dilate(mask, band)
    core_px = cv2.resize(core, (wb * b, hb * b), interpolation=cv2.INTER_NEAREST)
    core_px = np.pad(core_px, ((0, h - hb * b), (0, w - wb * b)))
    pixels = np.zeros((h, w), np.uint8)
    contrasts = []
    darker = False
    box = FAINT_BOX_PX
    for sign in (1.0, -1.0):
        sel = (core > 0) & (sign * found > 0)
        if not sel.any():
            continue
        c = float(np.median(sign * found[sel]))
        contrasts.append((sign, c))
        darker |= sign < 0
        box = max(box, smoothing_box(c, sigma_b * per_block))
    u, v = np.arange(w, dtype=np.float32), np.arange(h, dtype=np.float32)
    resid = gray.astype(np.float32) - (plane[0] + plane[1] * u[None, :] + plane[2] * v[:, None])
    smooth = cv2.blur(resid, (box, box))
    for sign, c in contrasts:  # half the contrast, and clear of the smoothed noise
        pixels |= (sign * smooth > max(0.5 * c, FAINT_PIXEL_SIGMA * sigma_b * per_block / box)).astype(np.uint8)
    pixels &= 1 - mask
    outer = _with_edges(components_touching(pixels & (1 - near_px), core_px), resid, near_px)
    if not outer.any():
        return None
    pixels = outer | (pixels & near_px & cv2.dilate(outer, band))
    pixels |= _noise_holes(pixels, mask)
    noise = max(levels.noise, levels.quantum)
    return Faint(pixels, darker, float(np.median([c for _, c in contrasts])) / noise, box)
