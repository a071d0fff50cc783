"""Segmentation and sub-pixel silhouette edges of a camera image.

The silhouette's boundary comes out as oriented straight segments (target on their
left, in (u, v) taken as (x, y)), from marching squares over the cells of four pixel
centres (the loops are compiled: ``estimator._kernels``). Each crossing of the boundary
with a row or column of pixel centres is placed by the *area* of the target along that
line: for a straight edge the sum of the pixels' coverage across the edge is the edge's
position on the line through their centres, exactly, whatever the edge's slope; the
target's level is modelled as linear along the line (shading). Where the line runs nearly
parallel to the edge, that sum is ill-conditioned: the crossing is then put where the line
meets the edge through the two area sums across it, so that it lies on the edge (sliding
along an edge changes no area). The segments need not be chained: Green's theorem sums
them as they come, holes and several blobs included.
"""
from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from ibs_force.estimator._kernels import boundary_segments

SPACE_MAX = 0.06  # space (black level and noise) lies below this fraction of full scale
HALF = 2  # the area sums run over 2 HALF + 1 pixels, with one more at each end for levels
SLOPE_NOISE = 1.5  # shading slopes below this many noise deviations per pixel count as flat
SLIDE = 4.0  # pixels a crossing may slide along the edge, beyond its cell


@dataclass(frozen=True)
class Levels:
    """Grey levels, image units: ``background`` (space), ``threshold`` (what counts as
    target), ``noise`` (standard deviation of the background)."""

    background: float
    threshold: float
    noise: float


def as_gray(img: np.ndarray) -> np.ndarray:
    """(h, w) or (h, w, 3|4) uint8/uint16/float image -> (h, w) of the same dtype."""
    img = np.asarray(img)
    if img.ndim == 3:
        if img.shape[2] == 1:
            img = img[..., 0]
        else:
            import cv2

            img = cv2.cvtColor(img[..., :3], cv2.COLOR_BGR2GRAY)
    if img.ndim != 2 or img.shape[0] < 2 or img.shape[1] < 2:
        raise ValueError(f"image must be 2-D (grey) or colour with at least 2 x 2 pixels, got shape {img.shape}")
    return img


def estimate_levels(gray: np.ndarray, threshold: float | None = None) -> Levels:
    """Background, noise and threshold of a grey image of a target against space.

    Space is the histogram's dark mode, below SPACE_MAX of full scale; where the darkest
    pixels are brighter than that, the target fills the view. Noise: MAD of the pixels
    below the background (the target cannot reach them). The threshold sits 6 noise
    deviations above the background and at least 4 % of the way to the bright end (99.9th
    percentile): low enough to keep a target's dark side; the sub-pixel positions do not
    depend on it. The background: the median of the pixels below the threshold (twice
    over). Statistics come from every 8th pixel in each direction.
    """
    full = _full_scale(gray)
    scale = full / 255.0 if gray.dtype != np.uint8 else 1.0
    sub = gray[::8, ::8]
    nbins = 256 if gray.dtype == np.uint8 else 4096
    width = 1.0 if gray.dtype == np.uint8 else full / nbins
    if gray.dtype == np.uint8:
        hist = np.bincount(sub.ravel(), minlength=nbins).astype(float)
    else:
        hist = np.bincount(np.minimum((sub.ravel() / width).astype(np.int64), nbins - 1), minlength=nbins)
        hist = hist.astype(float)
    centres = np.arange(nbins) * width + (0.0 if gray.dtype == np.uint8 else 0.5 * width)
    cum = np.cumsum(hist)
    lo = centres[np.searchsorted(cum, 0.01 * cum[-1])]
    hi = float(centres[np.searchsorted(cum, 0.999 * cum[-1])])
    if threshold is not None:
        if not np.isfinite(threshold):
            raise ValueError("threshold must be a finite grey level")
        below = centres < threshold
        bg = _weighted_median(centres[below], hist[below]) if hist[below].sum() else 0.0
        return Levels(float(bg), float(threshold), 0.0)
    if lo > SPACE_MAX * full:  # no space in view: all target
        return Levels(0.0, float(0.5 * lo), 0.0)
    dark = centres <= SPACE_MAX * full
    bg = float(centres[np.argmax(np.where(dark, hist, -1.0))])  # first guess: the mode
    for _ in range(2):  # noise from the left of the background, then the background again
        noise = _left_sigma(centres, hist, bg, width)
        thr = bg + max(6.0 * noise, 0.04 * (hi - bg), 0.5 * scale)
        below = centres < thr
        bg = _weighted_median(centres[below], hist[below])
        if gray.dtype != np.uint8:  # finer than the bins: the values themselves
            v = sub[sub < thr]
            bg = float(np.median(v)) if v.size else bg
    thr = bg + max(6.0 * noise, 0.04 * (hi - bg), 0.5 * scale)
    return Levels(float(bg), float(thr), float(noise))


def _left_sigma(centres: np.ndarray, hist: np.ndarray, bg: float, width: float) -> float:
    """Standard deviation of the background from the pixels darker than it (the target
    never reaches them): second moment of the half-normal, the bin at bg split in half,
    less the quantisation's width^2 / 12."""
    left = centres < bg - 0.5 * width
    at = np.abs(centres - bg) <= 0.5 * width
    n = hist[left].sum() + 0.5 * hist[at].sum()
    if n <= 0:
        return 0.0
    var = float((hist[left] * (bg - centres[left]) ** 2).sum() / n) - width**2 / 12
    return float(np.sqrt(max(var, 0.0)))


def _weighted_median(x: np.ndarray, w: np.ndarray) -> float:
    """Median of values x (ascending, as histogram bins are) with weights w."""
    cw = np.cumsum(w)
    if len(cw) == 0 or cw[-1] <= 0:
        return 0.0
    return float(x[np.searchsorted(cw, 0.5 * cw[-1])])


def _full_scale(gray: np.ndarray) -> float:
    if gray.dtype == np.uint16:
        return 65535.0
    if np.issubdtype(gray.dtype, np.floating):
        return 1.0
    return float(np.iinfo(gray.dtype).max)


@lru_cache(maxsize=1)
def _case_table():
    """Marching-squares segments per case: (16, 2, 2) edge pairs (-1 where none), and the
    same table with the saddles' alternatives for a lit centre. Corners c0 (i, j), c1 (i, j+1),
    c2 (i+1, j+1), c3 (i+1, j); edge k joins c_k and c_{k+1}; code bit k = corner k lit."""
    table = -np.ones((16, 2, 2), int)
    for code in range(1, 15):
        lit = [(code >> k) & 1 for k in range(4)]
        if code in (5, 10):
            continue
        # the cyclic run of lit corners s..e: segment from edge e (leaving) to edge s-1
        s = next(k for k in range(4) if lit[k] and not lit[(k - 1) % 4])
        e = next(k for k in range(4) if lit[k] and not lit[(k + 1) % 4])
        table[code, 0] = (e, (s - 1) % 4)
    table[5] = [(0, 3), (2, 1)]    # c0, c2 lit, dark centre: two corners cut off
    table[10] = [(1, 0), (3, 2)]   # c1, c3 lit, dark centre
    saddle = table.copy()  # lit centre: the dark corners are cut off
    saddle[5] = [(0, 1), (2, 3)]
    saddle[10] = [(3, 0), (1, 2)]
    return table, saddle


@dataclass
class Silhouette:
    """Oriented boundary segments P_px -> Q_px (n, 2), (u, v) pixels, the target on their
    left; the mask (h, w) uint8; the number of contours (outlines and holes)."""

    P_px: np.ndarray
    Q_px: np.ndarray
    mask: np.ndarray
    n_contours: int
    levels: Levels

    def border_points_px(self) -> np.ndarray:
        """Segment ends that lie on the closure along the image border, (k, 2) pixels."""
        h, w = self.mask.shape
        uv = self.P_px
        out = (uv[:, 0] <= 0) | (uv[:, 1] <= 0) | (uv[:, 0] >= w - 1) | (uv[:, 1] >= h - 1)
        return uv[out]


_SCRATCH: dict = {}


def silhouette(gray: np.ndarray, levels: Levels) -> Silhouette:
    """Sub-pixel silhouette edges of a grey image (see module docstring).

    Outside the image counts as background, so a target cut by the border is closed
    along the border (``Silhouette.border_points_px`` says where).
    """
    import cv2

    h, w = gray.shape
    if gray.dtype == np.uint8 or gray.dtype == np.float32:
        _, mask = cv2.threshold(gray, levels.threshold, 1, cv2.THRESH_BINARY)
        mask = mask.astype(np.uint8, copy=False)
    else:
        mask = (gray > levels.threshold).astype(np.uint8)
    contours, _ = cv2.findContours(mask, cv2.RETR_LIST, cv2.CHAIN_APPROX_NONE)
    if not contours:
        return Silhouette(np.zeros((0, 2)), np.zeros((0, 2)), mask, 0, levels)
    bpix = np.concatenate(contours).reshape(-1, 2).astype(np.int64)
    scratch = _SCRATCH.get((h, w))
    if scratch is None:  # reused from call to call: the kernel leaves it as it found it
        _SCRATCH.clear()
        scratch = _SCRATCH[(h, w)] = (np.zeros((h + 1, w + 1), np.uint8),)
    table, saddle = _case_table()
    P, Q = boundary_segments(gray, mask, bpix, table, saddle, HALF, SLIDE, float(levels.background),
                             float(levels.threshold), SLOPE_NOISE * float(levels.noise), *scratch)
    return Silhouette(P, Q, mask, len(contours), levels)
