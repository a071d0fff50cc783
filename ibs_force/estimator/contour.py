"""Segmentation and sub-pixel silhouette edges of a camera image.

The silhouette's boundary comes out as oriented straight segments (target on their
left, in (u, v) taken as (x, y)), from marching squares over the cells of four pixel
centres (the loops are compiled: ``estimator._contour_kernels``,
``estimator._levels_kernels``). Each crossing of the boundary with a row or column of
pixel centres is placed by the *area* of the target along that line: for a straight
edge the sum of the pixels' coverage across the edge is the edge's position on the line
through their centres, exactly, whatever the edge's slope; the
target's level is modelled as linear along the line (shading). Where the line runs nearly
parallel to the edge, that sum is ill-conditioned: the crossing is then put where the line
meets the edge through the two area sums across it, so that it lies on the edge (sliding
along an edge changes no area). The segments need not be chained: Green's theorem sums
them as they come, holes and several blobs included.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from ibs_force.estimator._contour_kernels import ACROSS_BLURRED, FINE_SHIFT, boundary_segments, threshold_plane
from ibs_force.estimator._levels_kernels import block_samples, envelope_best, fit_plane, refine_space
from ibs_force.estimator.faint import faint_parts

HALF_MIN = 2  # the area sums run over at least 2 HALF_MIN + 1 pixels (sharp images)
SHARP_SIGMA_PX = 1.0 / 3.0  # edges blurred by less than this (sigma, px) are sharp: HALF_MIN serves
HALF_PER_SIGMA = 3.0  # blurred ones: +-(HALF_PER_SIGMA sigma + ACROSS_BLURRED) pixels (half_window)
HALF_MAX = 8
SPECK_PX = 8  # an outline of fewer pixels is a speck of noise, not a part (``_without_specks``)
FAINT_BAND_PX = 2  # faint parts are sought beyond the area sums' window plus this (the blur's tails)
THRESHOLD_NOISE = 6.0  # the mask's threshold: this many noise deviations above space ...
THRESHOLD_RANGE = 0.04  # ... and at least this fraction of the way to the bright end
SPACE_BLOCKS = 4  # space's level is fitted as a plane to blocks of a 4 x 4 grid
GLOW_MAX = 0.5  # a glow changes space's level by at most this share of the data's range
SAMPLES = 64  # the statistics use about this many samples per image side
#: space found again below the envelope's plane (a small part of the frame the samples
#: missed) must hold at least this many of the finer samples: a few dead pixels do not
DARK_MIN_SAMPLES = 16
EDGE_WINDOW_MAX = 10  # px, the PSF's profiles reach at most this far from the edge
EDGE_DIR_MIN = 30  # edges a direction's median needs (and an eighth of all)
#: the outline's own step across an edge profile: the derivative's peak nearest space of
#: at least this share of its largest (a dark face along the outline, at a sixth of the
#: brighter face's contrast or more, steps up to it by at least this share of the step
#: from it to the brighter face) ...
EDGE_PEAK_SHARE = 0.2
#: ... and this many of the derivative's noise deviations (sqrt 2 times the image's)
EDGE_PEAK_NOISE = 5.0
MAD_QUANTA = 5  # below this many grey steps the MAD is quantised (2.97 for a deviation of 2.56): the RMS serves
#: px^2: the variance a sharp (unblurred) edge's derivative shows on the pixel grid, taken
#: off the measured spread so that a sharp edge reads as PSF sigma 0
PIXEL_VAR = 0.11


@dataclass(frozen=True)
class Levels:
    """Grey levels, image units. Space's level is the plane ``background + b_u (u - u0) +
    b_v (v - v0)`` about the image centre (u0, v0); ``threshold`` is the mask's level at
    the centre (target: brighter than the plane by ``threshold - background``); ``noise``
    the standard deviation of space; ``top`` the bright end (99.9th percentile);
    ``quantum`` one grey step of the data."""

    background: float
    threshold: float
    noise: float
    slope_u: float = 0.0
    slope_v: float = 0.0
    centre: tuple = (0.0, 0.0)
    top: float = 0.0
    quantum: float = 1.0

    @property
    def offset(self) -> float:
        """The threshold above space's plane."""
        return self.threshold - self.background

    @property
    def plane(self) -> np.ndarray:
        """(b0, b_u, b_v) with space's level b0 + b_u u + b_v v at pixel (u, v)."""
        u0, v0 = self.centre
        return np.array([self.background - self.slope_u * u0 - self.slope_v * v0, self.slope_u, self.slope_v])

    def flat(self, width: int, height: int) -> bool:
        """True if space's plane changes by less than a tenth of the threshold's offset
        over the frame (one threshold serves)."""
        return abs(self.slope_u) * width + abs(self.slope_v) * height < 0.1 * max(self.offset, self.quantum)


#: the image types the compiled kernels read (``as_gray``): each one they meet costs a compilation
KERNEL_IMAGE_TYPES = (np.uint8, np.uint16, np.float32)


def as_gray(img: np.ndarray) -> np.ndarray:
    """(h, w) or (h, w, 3|4) image -> (h, w) grey, uint8, uint16 or float32
    (``KERNEL_IMAGE_TYPES``): those stay as they are; other integer types whose values
    lie in 0-65535 become uint16 (exactly, still integer data), and everything else
    float32 (24 significant bits: finer than any sensor's data); C-ordered."""
    img = np.asarray(img)
    if img.dtype not in KERNEL_IMAGE_TYPES:
        ints = np.issubdtype(img.dtype, np.integer) and img.size and img.min() >= 0 and img.max() <= 65535
        img = img.astype(np.uint16 if ints else np.float32)
    if img.ndim == 3:
        if img.shape[2] == 1:
            img = img[..., 0]
        else:
            import cv2

            img = cv2.cvtColor(img[..., :3], cv2.COLOR_BGR2GRAY)
    if img.ndim != 2 or img.shape[0] < 2 or img.shape[1] < 2:
        raise ValueError(f"image must be 2-D (grey) or colour with at least 2 x 2 pixels, got shape {img.shape}")
    return np.ascontiguousarray(img)  # (a strided view would cost the kernels a compilation of its own)


def _fit_plane(u: np.ndarray, v: np.ndarray, z: np.ndarray) -> np.ndarray:
    """Least-squares plane z = a + b u + c v, (3,); a constant (the median) where the
    points do not span a plane (compiled: ``_levels_kernels.fit_plane``)."""
    z = np.asarray(z, np.float64)
    return fit_plane(np.asarray(u, np.float64), np.asarray(v, np.float64), z, np.ones(len(z), np.bool_))


@lru_cache(maxsize=4)
def _triplets(k: int) -> np.ndarray:
    """All (i, j, m), i < j < m < k: (C(k, 3), 3) int."""
    import itertools

    return np.array(list(itertools.combinations(range(k), 3)), dtype=np.int64).reshape(-1, 3)


def _lower_envelope_plane(pts: np.ndarray, tol: float, tilt_max: float, size: tuple) -> np.ndarray:
    """Space's plane (3,) under the blocks' dark levels ``pts`` (k, 4) (u, v, 10th and
    1st percentile): of the constants through one block's level and the planes through
    three (either percentile), those that no block's 1st percentile lies below by more
    than ``tol`` (space is the darkest thing in view: a sliver of it in a block is enough)
    and that change by at most ``tilt_max`` over the frame (a glow, not an edge), the one
    that holds the most block levels within ``tol``, then the one nearest them. The planes
    are tried only where the blocks the best constant holds show a glow (a plane fitted to
    them changes by more than ``tol`` over the frame)."""
    k = len(pts)
    w, h = size

    def best(C):  # compiled: ``_levels_kernels.envelope_best``
        i, held = envelope_best(C, pts, float(tol), float(tilt_max), float(w), float(h))
        return (None, None) if i < 0 else (C[i], held)  # the blocks whose 1st percentile it holds

    # the constants first: if the blocks they hold show no glow, space is flat
    consts = np.zeros((2 * k, 3))
    consts[:k, 0], consts[k:, 0] = pts[:, 2], pts[:, 3]
    plane, held = best(consts)
    if plane is not None and held.sum() >= 3:
        fit = _fit_plane(pts[held, 0], pts[held, 1], pts[held, 3])
        if abs(fit[1]) * w + abs(fit[2]) * h <= tol:
            return plane
    tri = _triplets(k)  # (t, 3) block indices
    A = np.stack([np.ones(tri.shape), pts[tri, 0], pts[tri, 1]], axis=-1)  # (t, 3, 3)
    ok = np.abs(np.linalg.det(A)) > 1e-9 * max(size) ** 2
    planes = [np.linalg.solve(A[ok], pts[tri[ok], col][..., None])[..., 0] for col in (2, 3)]
    C = np.concatenate([consts, *planes])
    plane, _ = best(C)
    return np.array([float(pts[:, 3].min()), 0.0, 0.0]) if plane is None else plane


def _refine_space(u, v, z, plane, noise, quantum, tilt_max, size):
    """Refit space's plane (3,) to the samples (u, v, z) (k,) within a band of it, up to
    three times, until the band holds the same samples (a constant where the plane would
    change by more than ``tilt_max`` over the frame of ``size`` (w, h): a few samples in a
    corner span no glow); the noise is their spread (MAD; within a few grey steps, where
    the MAD moves in whole steps, the RMS, less the grey step's own below one step).
    Returns (plane, noise). Compiled: ``_levels_kernels.refine_space``."""
    return refine_space(
        np.asarray(u, np.float64),
        np.asarray(v, np.float64),
        np.asarray(z, np.float64),
        np.asarray(plane, np.float64),
        float(noise),
        float(quantum),
        float(tilt_max),
        float(size[0]),
        float(size[1]),
        float(MAD_QUANTA),
    )


def estimate_levels(gray: np.ndarray, threshold: float | None = None) -> Levels:
    """Space's level (a plane: a uniform level, or a glow across the frame), its noise,
    and the mask's threshold, from the data alone (not the container: 8-bit, 12 bits in
    16, 16-bit, float of any scale).

    Space is the lower envelope of the image: on a 4 x 4 grid of blocks, the 10th and
    1st percentiles of each block, and the plane of ``_lower_envelope_plane`` under them.
    Then the pixels near that plane are space: the plane is refitted to them until the
    band holds the same samples (``_refine_space``), and their spread is the noise. The threshold sits 6 noise
    deviations above space and at least 4 % of the way to the bright end (99.9th
    percentile): low enough to keep a target's dark side; the sub-pixel positions do not
    depend on it. Statistics come from about 64 x 64 samples.
    """
    h, w = gray.shape
    step = max(1, min(h, w) // SAMPLES)
    nb = SPACE_BLOCKS
    z, lo, top, pts, q50 = block_samples(gray, step, nb, gray.dtype == np.uint8)  # every step-th pixel
    lo, top = float(lo), float(top)
    uu, vv = _sample_grid(h, w, step)
    quantum = _quantum(gray, lo, top)
    centre = ((w - 1) / 2.0, (h - 1) / 2.0)
    if threshold is not None:  # (checked by ``validators.check_threshold``)
        below = z[z < threshold]
        bg = float(np.median(below)) if below.size else float(lo)
        return Levels(bg, float(threshold), 0.0, 0.0, 0.0, centre, top, quantum)
    # 1. the lower envelope of the blocks (pts: u, v, 10th and 1st percentiles)
    spread = (q50 - pts[:, 2]) / 1.2816  # a Gaussian's sigma if the block is space
    tol = max(THRESHOLD_RANGE * (top - lo), 4 * quantum)
    tilt_max = GLOW_MAX * (top - lo)
    plane = _lower_envelope_plane(pts, tol, tilt_max, (w, h))
    noise0 = max(float(spread.min()), quantum)
    # 2. the pixels near the plane are space: refit, noise from their spread
    plane, noise = _refine_space(uu, vv, z, plane, noise0, quantum, tilt_max, (w, h))
    # 3. space is the darkest thing in view: where pixels lie far below that plane, space
    #    is a small part of the frame that the samples missed; it is found again among them
    darkest = float(gray.min() if gray.dtype != np.float64 else np.float32(gray.min()))  # (float64: as float32)
    level_c = plane[0] + plane[1] * centre[0] + plane[2] * centre[1]
    if darkest < level_c - max(THRESHOLD_NOISE * noise, tol) - 0.5 * (abs(plane[1]) * w + abs(plane[2]) * h):
        st = max(1, step // 4)
        sub2 = gray[::st, ::st].astype(np.float32)
        dark = sub2 < 0.5 * (darkest + level_c)
        if np.count_nonzero(dark) >= DARK_MIN_SAMPLES:  # a region of space, not a few dead pixels
            v2, u2 = np.mgrid[0:h:st, 0:w:st].astype(np.float32)
            plane, noise = _refine_space(
                u2[dark],
                v2[dark],
                sub2[dark],
                np.array([float(np.median(sub2[dark])), 0.0, 0.0]),
                noise0,
                quantum,
                tilt_max,
                (w, h),
            )
    return _levels_of_plane(plane, noise, top, quantum, centre)


def _quantum(gray: np.ndarray, lo: float, top: float) -> float:
    """One grey step of the data: 1 for integers, a 4096th of the range (lo .. top) for floats."""
    return 1.0 if np.issubdtype(gray.dtype, np.integer) else max((top - lo) / 4096.0, 1e-12)


def _levels_of_plane(plane, noise: float, top: float, quantum: float, centre: tuple) -> Levels:
    """``Levels`` of space's plane (3,) and noise: the threshold THRESHOLD_NOISE noise
    deviations above it and at least THRESHOLD_RANGE of the way to the bright end top."""
    bg = float(plane[0] + plane[1] * centre[0] + plane[2] * centre[1])
    offset = max(THRESHOLD_NOISE * noise, THRESHOLD_RANGE * (top - bg), 0.5 * quantum)
    return Levels(bg, bg + offset, noise, float(plane[1]), float(plane[2]), centre, top, quantum)


def levels_of_space(gray: np.ndarray, space: np.ndarray) -> Levels:
    """``estimate_levels`` with space given: the pixels where ``space`` (h, w) uint8 is 1
    (a bright background, Earth or stray light, behind a target darker than it: space is
    then not the darkest thing in view). Its plane and noise from about 64 x 64 samples
    of them (``_refine_space``), the threshold as ``estimate_levels``'."""
    h, w = gray.shape
    step = max(1, min(h, w) // SAMPLES)
    uu, vv = _sample_grid(h, w, step)
    z = gray[::step, ::step].astype(np.float64).ravel()
    sel = space[::step, ::step].ravel() > 0
    lo, top = (float(x) for x in np.percentile(z, [0.1, 99.9]))
    quantum = _quantum(gray, lo, top)
    zs = z[sel]
    med = float(np.median(zs))
    noise0 = max(1.4826 * float(np.median(np.abs(zs - med))), quantum)
    plane, noise = _refine_space(
        uu[sel], vv[sel], zs, np.array([med, 0.0, 0.0]), noise0, quantum, GLOW_MAX * (top - lo), (w, h)
    )
    return _levels_of_plane(plane, noise, top, quantum, ((w - 1) / 2.0, (h - 1) / 2.0))


@lru_cache(maxsize=4)
def _sample_grid(h: int, w: int, step: int) -> tuple:
    """(u, v) (k,) float64 of ``estimate_levels``' samples, every step-th pixel of an h x w
    image in raster order."""
    vv, uu = np.mgrid[0:h:step, 0:w:step].astype(np.float64)
    return uu.ravel(), vv.ravel()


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
    table[5] = [(0, 3), (2, 1)]  # c0, c2 lit, dark centre: two corners cut off
    table[10] = [(1, 0), (3, 2)]  # c1, c3 lit, dark centre
    saddle = table.copy()  # lit centre: the dark corners are cut off
    saddle[5] = [(0, 1), (2, 3)]
    saddle[10] = [(3, 0), (1, 2)]
    return table, saddle


@dataclass
class Silhouette:
    """Oriented boundary segments P_px -> Q_px (n, 2), (u, v) pixels, the target on their
    left; ``fallback`` (n,) how many of each segment's ends came from the fallback (thin
    parts, corners); the mask (h, w) uint8; the number of contours (outlines and holes);
    the levels; the edges' PSF sigma (pixels) and the area sums' half-window; the
    segments' ends once each, ``vertices_px`` (k, 2), and the indices of each segment's
    two in them, ``ends`` (n, 2) int (P_px = vertices_px[ends[:, 0]])."""

    P_px: np.ndarray
    Q_px: np.ndarray
    mask: np.ndarray
    n_contours: int
    levels: Levels
    fallback: np.ndarray = None
    psf_sigma_px: float = 0.0
    half: int = HALF_MIN
    vertices_px: np.ndarray = None
    ends: np.ndarray = None
    faint: object = None
    faint_segments: np.ndarray = None
    depth_segments: np.ndarray = None


def on_border(uv_px: np.ndarray, shape: tuple) -> np.ndarray:
    """(n,) bool: points (n, 2) (u, v) pixels on the closure of a silhouette along the
    border of an image of ``shape`` (h, w): no edge of the target, the frame's."""
    h, w = shape[:2]
    return (uv_px[:, 0] <= 0) | (uv_px[:, 1] <= 0) | (uv_px[:, 0] >= w - 1) | (uv_px[:, 1] >= h - 1)


def edge_psf_sigma(gray: np.ndarray, bpix: np.ndarray, n: int = 256, noise: float = 0.0) -> tuple[float, float]:
    """The blur of the image's own edges, pixels, over up to ``n`` boundary pixels
    ``bpix`` (k, 2) (x, y): (median over all edges, the largest of the medians over four
    ranges of the edges' direction: a motion smear blurs some directions only).

    At each, the profile across the edge along the row or the column nearer the edge's
    normal (the local gradient) is differenced; the spread (second moment about its peak,
    signed weights: noise adds no bias) of that derivative on the space side of the
    outline's own step (the peak nearest space standing out by ``EDGE_PEAK_SHARE`` and
    ``EDGE_PEAK_NOISE`` over ``noise``, the image's noise deviation, grey levels; a dark
    face along the outline makes a second step further in) (a symmetric PSF's half is
    enough, and the target's shading lies on the other side), times cos^2 of the angle
    between the line and the normal, is the edge's variance across it, less the pixel's
    own (``PIXEL_VAR``)."""
    from ibs_force.estimator._levels_kernels import edge_psf

    peak_min = EDGE_PEAK_NOISE * math.sqrt(2.0) * noise
    med, hi = edge_psf(gray, bpix, n, EDGE_WINDOW_MAX, PIXEL_VAR, EDGE_DIR_MIN, EDGE_PEAK_SHARE, peak_min)
    return float(med), float(hi)


def half_window(psf_sigma_px: float) -> int:
    """Half-width of the area sums for edges blurred by ``psf_sigma_px``: HALF_MIN on
    sharp images; on blurred ones the window must hold the whole transition and keep the
    plateau's pixels, averaged across the line (``_contour_kernels.ACROSS_BLURRED``), clear of it:
    on a 45-degree edge the outermost of them lies ACROSS_BLURRED pixels nearer the edge,
    plus half a pixel of its own and half a pixel of the edge's offset."""
    if psf_sigma_px <= SHARP_SIGMA_PX:
        return HALF_MIN
    return max(math.ceil(min(HALF_PER_SIGMA * psf_sigma_px + ACROSS_BLURRED, HALF_MAX)), HALF_MIN + 1)


_SCRATCH: dict = {}


def fine_blocks_shape(width: int, height: int) -> tuple:
    """(rows, columns) of the blocks of ``silhouette``'s ``fine`` for an image of width x height."""
    b = 1 << FINE_SHIFT
    return (height + b - 1) // b, (width + b - 1) // b


@lru_cache(maxsize=8)
def _all_fine(shape: tuple) -> np.ndarray:
    """``silhouette``'s fine blocks where every block is fine (cached per shape; not to be changed)."""
    return np.ones(shape, np.uint8)


def silhouette(
    gray: np.ndarray,
    levels: Levels,
    psf_sigma_px: float | None = None,
    fine: np.ndarray | None = None,
    faint: bool | str = True,
    extra_px: np.ndarray | None = None,
) -> Silhouette:
    """Sub-pixel silhouette edges of a grey image (see module docstring).

    Outside the image counts as space, so a target cut by the border is closed along the
    border (``on_border`` says where). ``psf_sigma_px``: the optics'
    blur if known; by default measured on the image's own edges (``edge_psf_sigma``).
    ``fine``: (``fine_blocks_shape``) uint8, 1 for the blocks of 2**FINE_SHIFT pixels
    whose edges are placed to sub-pixel accuracy; in the others each crossing is the
    midpoint of its two pixels (to half a pixel: where the force does not depend on the
    outline's position). None: everywhere. ``faint``: look for the target's faint parts
    (``faint.faint_parts``: a dark side, parts darker than space) and join them to the
    mask, their edges placed to the pixel (``Silhouette.faint_segments``); "anywhere":
    also where the threshold finds nothing (a target all darker than a bright space).
    ``extra_px``: (h, w) uint8 pixels of the target seen otherwise (a depth image's returns
    where the image loses it: ``depth_outline``), joined alike (``Silhouette.depth_segments``).
    """
    import cv2

    h, w = gray.shape
    flat = levels.flat(w, h)  # one threshold serves
    if flat and gray.dtype in (np.uint8, np.float32):
        mask = cv2.threshold(gray, levels.threshold, 1, cv2.THRESH_BINARY)[1].astype(np.uint8, copy=False)
    else:  # other types, or space glowing across the frame: the threshold follows its plane
        b0, bu, bv = levels.plane
        t0, tu, tv = (levels.threshold, 0.0, 0.0) if flat else (b0 + levels.offset, bu, bv)
        mask = np.empty((h, w), np.uint8)
        threshold_plane(gray, float(t0), float(tu), float(tv), mask)
    contours, _ = cv2.findContours(mask, cv2.RETR_LIST, cv2.CHAIN_APPROX_NONE)
    found = None
    if not contours and faint == "anywhere":  # the target may be all faint: sought everywhere
        found = faint_parts(gray, levels, mask, HALF_MIN + FAINT_BAND_PX)
        if found is not None:
            mask, contours = _joined(mask, found.pixels)
    if not contours:
        return Silhouette(np.zeros((0, 2)), np.zeros((0, 2)), mask, 0, levels, np.zeros(0, np.uint8))
    bpix = _boundary_pixels(contours)
    if psf_sigma_px is None:
        sigma_med, sigma_hi = edge_psf_sigma(gray, bpix, noise=levels.noise)
    else:
        sigma_med = sigma_hi = psf_sigma_px
    half = half_window(sigma_hi)
    if fine is None:
        fine = _all_fine(fine_blocks_shape(w, h))
    elif fine.shape != fine_blocks_shape(w, h) or fine.dtype != np.uint8:
        raise ValueError(f"fine must be {fine_blocks_shape(w, h)} uint8 for a {w} x {h} image")
    if faint and found is None:
        solid = _without_specks(mask, contours)
        u_px, v_px = bpix[:, 0], bpix[:, 1]  # (column by column: an axis-0 reduction of (k, 2) is slow)
        box_px = (u_px.min(), v_px.min(), u_px.max(), v_px.max())  # (u0, v0, u1, v1)
        found = faint_parts(gray, levels, solid, half + FAINT_BAND_PX, box_px)
        if found is not None:  # the faint parts join the mask
            mask, contours = _joined(mask, found.pixels)
            bpix = _boundary_pixels(contours)
    if extra_px is not None:  # parts a depth image sees (``depth_outline``)
        mask, contours = _joined(mask, extra_px)
        bpix = _boundary_pixels(contours)
        extra_blocks = _faint_blocks(extra_px, fine.shape)
        fine = fine & (1 - extra_blocks)
    if found is not None:  # their edges are placed to the pixel
        faint_blocks = _faint_blocks(found.pixels, fine.shape)
        fine = fine & (1 - faint_blocks)
    scratch = _SCRATCH.get((h, w))
    if scratch is None:  # reused from call to call: the kernel leaves it as it found it
        _SCRATCH.clear()
        scratch = _SCRATCH[(h, w)] = (np.zeros((h + 1, w + 1), np.uint8), np.full((h + 2, w + 2, 2), -1, np.int32))
    table, saddle = _case_table()
    j0 = -1 if half == HALF_MIN else 0  # sharp: the plateau starts at the window's last pixel
    P, Q, fb, X, ends = boundary_segments(
        gray, mask, bpix, table, saddle, half, j0, levels.plane, float(levels.offset), fine, *scratch
    )
    sil = Silhouette(P, Q, mask, len(contours), levels, fb, sigma_med, half, X, ends)
    if found is not None:
        sil.faint = found
        sil.faint_segments = _in_blocks(P, faint_blocks) | _in_blocks(Q, faint_blocks)
    if extra_px is not None:
        sil.depth_segments = _in_blocks(P, extra_blocks) | _in_blocks(Q, extra_blocks)
    return sil


def _joined(mask: np.ndarray, pixels: np.ndarray) -> tuple:
    """The mask (h, w) uint8 with ``pixels`` (h, w) uint8 joined, and its contours."""
    import cv2

    mask = mask | pixels
    return mask, cv2.findContours(mask, cv2.RETR_LIST, cv2.CHAIN_APPROX_NONE)[0]


def _boundary_pixels(contours) -> np.ndarray:
    """The contours' pixels (k, 2) int64 (x, y), one array."""
    return np.concatenate(contours).reshape(-1, 2).astype(np.int64)


def _without_specks(mask: np.ndarray, contours) -> np.ndarray:
    """mask (h, w) uint8 less its specks (outlines of fewer than SPECK_PX pixels: noise
    beyond the threshold, as on a faint part); mask itself where it has none."""
    import cv2

    specks = [c for c in contours if len(c) < SPECK_PX]
    if not specks:
        return mask
    solid = mask.copy()
    cv2.drawContours(solid, specks, -1, 0, thickness=cv2.FILLED)
    cv2.drawContours(solid, specks, -1, 0, thickness=1)
    return solid


def _faint_blocks(faint_px: np.ndarray, shape: tuple) -> np.ndarray:
    """(rows, columns) uint8 of ``silhouette``'s fine blocks (``shape``): 1 for those within
    a pixel of a faint part's pixels faint_px (h, w) uint8 (there the crossings are the
    pixels' midpoints)."""
    import cv2

    b = 1 << FINE_SHIFT
    h, w = faint_px.shape
    rows, cols = shape
    padded = np.zeros((rows * b, cols * b), np.uint8)
    padded[:h, :w] = cv2.dilate(faint_px, np.ones((3, 3), np.uint8))
    return padded.reshape(rows, b, cols, b).max(axis=(1, 3))


def _in_blocks(uv_px: np.ndarray, blocks: np.ndarray) -> np.ndarray:
    """(n,) bool: points uv_px (n, 2) (u, v) pixels in a block that is 1 in blocks
    (rows, columns) of 2**FINE_SHIFT pixels."""
    rows, cols = blocks.shape
    r = np.clip(np.floor(uv_px[:, 1]).astype(np.int64) >> FINE_SHIFT, 0, rows - 1)
    c = np.clip(np.floor(uv_px[:, 0]).astype(np.int64) >> FINE_SHIFT, 0, cols - 1)
    return blocks[r, c] > 0
