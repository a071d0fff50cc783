"""Segmentation and sub-pixel silhouette edges of a camera image.

The silhouette's boundary comes out as oriented straight segments (target on their
left, in (u, v) taken as (x, y)), from marching squares over the cells of four pixel
centres. Each crossing of the boundary with a row or column of pixel centres is placed by
the *area* of the target along that row or column: for a straight edge the sum of the
pixels' coverage across the edge is the edge's position on the line through their centres,
exactly, whatever the edge's slope. The crossings on lines nearly parallel to the edge,
where that sum is ill-conditioned (and where the position barely changes the area), are
interpolated linearly. The segments need not be chained: Green's theorem sums them as they
come, holes and several blobs included.
"""
from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numpy as np

HALF = 2  # the area sums run over 2 HALF + 1 pixels, with one more at each end for levels
SLIDE = 4.0  # pixels a crossing may slide along the edge, beyond its cell
PAD = HALF + 1  # pixels of background around the image: closes contours cut by the border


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

    Background: median of the pixels below Otsu's threshold; noise: their MAD. The
    threshold sits 6 noise deviations above the background, and at least 4 % of the way to
    the bright end (99.9th percentile), low enough to keep a target's dark side. Sub-pixel
    positions do not depend on it (see module docstring).
    """
    import cv2

    g8 = gray if gray.dtype == np.uint8 else _to8(gray)
    scale = 1.0 if gray.dtype == np.uint8 else float(_full_scale(gray)) / 255.0
    sub = g8[::4, ::4]
    t_otsu, _ = cv2.threshold(sub, 0, 255, cv2.THRESH_BINARY + cv2.THRESH_OTSU)
    low = sub[sub <= t_otsu]
    bg8 = float(np.median(low)) if low.size else 0.0
    noise8 = 1.4826 * float(np.median(np.abs(low - bg8))) if low.size else 0.0
    if gray.dtype != np.uint8:  # the 8-bit view quantises: measure noise on the real values
        lo = gray[::4, ::4][sub <= t_otsu].astype(np.float64)
        bg, noise = (float(np.median(lo)), 1.4826 * float(np.median(np.abs(lo - np.median(lo))))) if lo.size \
            else (bg8 * scale, noise8 * scale)
    else:
        bg, noise = bg8, noise8
    hi = float(np.percentile(sub, 99.9)) * scale
    if threshold is None:
        threshold = bg + max(6.0 * noise, 0.04 * (hi - bg), 0.5 * scale)
    elif not np.isfinite(threshold):
        raise ValueError("threshold must be a finite grey level")
    return Levels(bg, float(threshold), noise)


def _full_scale(gray: np.ndarray) -> float:
    if gray.dtype == np.uint16:
        return 65535.0
    if np.issubdtype(gray.dtype, np.floating):
        return 1.0
    return float(np.iinfo(gray.dtype).max)


def _to8(gray: np.ndarray) -> np.ndarray:
    return np.clip(gray.astype(np.float32) * (255.0 / _full_scale(gray)), 0, 255).astype(np.uint8)


@lru_cache(maxsize=1)
def _case_table():
    """Marching-squares segments per case: (16, 2, 2) edge pairs (-1 where none), and the
    saddles' alternatives for a foreground centre. Corners c0 (i, j), c1 (i, j+1),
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
    saddle_lit = {5: [(0, 1), (2, 3)], 10: [(3, 0), (1, 2)]}  # lit centre: dark corners cut off
    return table, saddle_lit


def _area_edge(imgf: np.ndarray, r: np.ndarray, c: np.ndarray, along_row: bool, lv: Levels):
    """Edge position on the line of pixel centres through pixel (r, c) (padded indices):
    along its row (a column coordinate) or along its column (a row coordinate).

    The target's side is the brighter end of the 7-pixel window; its end pixel gives the
    local target level, the five middle pixels' normalised sum the edge position (exact for
    a straight edge that crosses the window). Returns (position, ok) (n,) arrays; ok is
    False where the window holds no clean step (thin parts, other edges).
    """
    H, W = imgf.shape
    offs = np.arange(-HALF - 1, HALF + 2)
    if along_row:
        vals = imgf[r[:, None], np.clip(c[:, None] + offs, 0, W - 1)]
        centre = c
    else:
        vals = imgf[np.clip(r[:, None] + offs, 0, H - 1), c[:, None]]
        centre = r
    lo_fg = vals[:, 0] >= vals[:, -1]
    fg = np.where(lo_fg, vals[:, 0], vals[:, -1])
    far = np.where(lo_fg, vals[:, -1], vals[:, 0])
    contrast = fg - lv.background
    step = lv.threshold - lv.background
    ok = (contrast > 2.0 * step) & (far - lv.background < 0.5 * contrast)
    e = (vals[:, 1:-1].sum(axis=1) - (2 * HALF + 1) * lv.background) / np.where(ok, contrast, 1.0) - (HALF + 0.5)
    return centre + np.where(lo_fg, e, -e), ok


def _crossings(imgf: np.ndarray, r: np.ndarray, c: np.ndarray, horizontal: bool,
               lv: Levels) -> np.ndarray:
    """Sub-pixel crossing on grid edges between pixel (r, c) and its right (horizontal) or
    lower neighbour (padded indices). Returns the crossing's coordinate along that axis
    (a column for horizontal edges, a row for vertical ones), (n,) float.

    Where the edge runs within 45 degrees of the line's normal the area sum along the line
    places it; otherwise the crossing is where the line meets the edge through the two
    area sums across it (at pixels (r, c) and its neighbour), so that it lies on the edge.
    """
    d = (0, 1) if horizontal else (1, 0)
    r2, c2 = r + d[0], c + d[1]
    I1, I2 = imgf[r, c], imgf[r2, c2]
    a_is_1 = I1 > lv.threshold
    pos1 = (c if horizontal else r).astype(float)
    rA, cA = np.where(a_is_1, r, r2), np.where(a_is_1, c, c2)
    direct, ok_d = _area_edge(imgf, rA, cA, horizontal, lv)
    # the two area sums across the line: edge positions at pixel 1 and pixel 2
    x1, ok1 = _area_edge(imgf, r, c, not horizontal, lv)
    x2, ok2 = _area_edge(imgf, r2, c2, not horizontal, lv)
    line = (r if horizontal else c).astype(float)  # where the line sits across the axis
    dx = x2 - x1
    steep = np.abs(dx) > 1.0  # edge nearer the line's normal than 45 degrees
    # the crossing may leave its cell: with a low threshold the mask's crossing of a line
    # nearly parallel to the edge lies far along it from the edge's; sliding the vertex
    # along the edge's own line changes no area (bounded against a flat edge's 1/0)
    with np.errstate(divide="ignore", invalid="ignore"):
        t = np.clip((line - x1) / dx, -SLIDE, 1.0 + SLIDE)
    indirect = pos1 + np.where(np.isfinite(t), t, 0.5)
    lin = np.where(a_is_1, pos1, pos1 + 1) + np.where(a_is_1, 1, -1) * (np.where(a_is_1, I1, I2) - lv.threshold) \
        / np.abs(I1 - I2)
    use_direct = ok_d & (steep | ~(ok1 & ok2))
    use_indirect = ~use_direct & ok1 & ok2
    return np.where(use_direct, direct, np.where(use_indirect, indirect, lin))


@dataclass
class Silhouette:
    """Oriented boundary segments P_px -> Q_px (n, 2), (u, v) pixels of the unpadded image,
    the target on their left; the mask (h, w) uint8; the number of contours (outlines and
    holes)."""

    P_px: np.ndarray
    Q_px: np.ndarray
    mask: np.ndarray
    n_contours: int
    levels: Levels


def silhouette(gray: np.ndarray, levels: Levels) -> Silhouette:
    """Sub-pixel silhouette edges of a grey image (see module docstring)."""
    import cv2

    h, w = gray.shape
    imgf = cv2.copyMakeBorder(gray.astype(np.float32), PAD, PAD, PAD, PAD, cv2.BORDER_CONSTANT,
                              value=float(levels.background))
    mask = (imgf > levels.threshold).astype(np.uint8)
    kernel = np.array([[1, 2], [8, 4]], np.float32)
    code = cv2.filter2D(mask, cv2.CV_8U, kernel, anchor=(0, 0), borderType=cv2.BORDER_CONSTANT)
    straddle = cv2.findNonZero(cv2.inRange(code, 1, 14))
    m_core = mask[PAD:PAD + h, PAD:PAD + w]
    if straddle is None:
        return Silhouette(np.zeros((0, 2)), np.zeros((0, 2)), m_core, 0, levels)
    straddle = straddle.reshape(-1, 2)  # (n, 2) as (x, y); OpenCV 4 adds a middle axis
    j, i = straddle[:, 0], straddle[:, 1]
    cc = code[i, j]
    table, saddle_lit = _case_table()
    seg = table[cc].copy()  # (n, 2, 2)
    sad = np.nonzero((cc == 5) | (cc == 10))[0]
    if len(sad):
        centre = 0.25 * (imgf[i[sad], j[sad]] + imgf[i[sad], j[sad] + 1] + imgf[i[sad] + 1, j[sad]]
                         + imgf[i[sad] + 1, j[sad] + 1])
        lit = centre > levels.threshold
        for code_v, alt in saddle_lit.items():
            k = sad[lit & (cc[sad] == code_v)]
            seg[k] = alt
    # crossing points on the four edges of each cell, where they exist
    pts = np.full((len(i), 4, 2), np.nan)
    e0 = ((cc & 1) > 0) != ((cc & 2) > 0)
    e1 = ((cc & 2) > 0) != ((cc & 4) > 0)
    e2 = ((cc & 4) > 0) != ((cc & 8) > 0)
    e3 = ((cc & 8) > 0) != ((cc & 1) > 0)
    for k, sel, rr, cc0, horiz in ((0, e0, i, j, True), (1, e1, i, j + 1, False),
                                   (2, e2, i + 1, j, True), (3, e3, i, j, False)):
        idx = np.nonzero(sel)[0]
        x = _crossings(imgf, rr[idx], cc0[idx], horiz, levels)
        if horiz:
            pts[idx, k] = np.c_[x, rr[idx].astype(float)]
        else:
            pts[idx, k] = np.c_[cc0[idx].astype(float), x]
    segs = seg.reshape(-1, 2)
    owner = np.repeat(np.arange(len(i)), 2)
    valid = segs[:, 0] >= 0
    segs, owner = segs[valid], owner[valid]
    P = pts[owner, segs[:, 0]] - PAD
    Q = pts[owner, segs[:, 1]] - PAD
    contours, _ = cv2.findContours(mask, cv2.RETR_CCOMP, cv2.CHAIN_APPROX_SIMPLE)
    return Silhouette(P, Q, m_core, len(contours), levels)
