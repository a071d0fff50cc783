"""A depth image of the body as a surface to register: points, normals and the outline.

**Cells.** The image is first binned into square cells of b x b pixels, b chosen so that
the body covers at most about ``CELLS_MAX`` of them: the work that follows is then the
same for a 256 px frame as for a 1024 px one, and a cell's mean inverse depth has the
noise of one pixel over b. A cell holds a depth where all its pixels return one; its
coverage (the share that do) is the body's mask, anti-aliased.

**Planes.** Over each (2 ``SMOOTH_CELLS`` + 1)^2 window of cells a plane is fitted to the
inverse depth (a plane's 1 / z is linear in the pixel's place), from box sums: the fit's
value at the window's centre gives the point, its slopes the normal. A window whose
residuals exceed ``PLANE_CHI2`` times the noise's variance is not one plane (a crease, an
occlusion's edge) and gives no point. The noise is the image's own: the robust spread of
the cells' second differences.

**Outline.** The half level of the coverage averaged over 3 x 3 cells (``EDGE_CELLS``),
reached from each edge cell by a Newton step along its gradient: a sub-pixel outline
whose staircase of pixels has averaged out, with the silhouette plane there (through the
camera's centre along the outline: its unit normal). Each cell near the outline names its
nearest outline point (a distance transform), for ICP's pairs.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

#: the body is binned into cells so that it covers at most about this many
CELLS_MAX = 8000
#: the half-width of the windows (cells) planes are fitted over, and the largest ratio of
#: a fit's residual variance to the noise's for it to stand for one plane (about the
#: 0.1 % point of chi^2 over its 6 degrees of freedom, over 6)
SMOOTH_CELLS = 1
PLANE_CHI2 = 3.7
#: a cell's inverse depth's noise taken at least this share of it: the float32 rounding;
#: its robust spread is taken over at most about this many second differences
FLOAT32_REL = 1e-6
NOISE_SAMPLES = 4000
#: a point's noise taken at least this (m): a noise-free surface's is the rendering's
#: and the float32's rounding, which would weigh it without end
POINT_SIGMA_MIN_M = 1e-6
#: the outline's sampling error, pixels (a pixel's centre stands for an edge anywhere
#: across it: 1 / sqrt(12))
OUTLINE_SIGMA_PX = 0.29
#: the coverage is averaged over (2 EDGE_CELLS + 1)^2 cells for the outline's half level
EDGE_CELLS = 1
#: how far from the outline (cells) a cell still names its nearest outline point
NEAR_CELLS = 4
#: the last frame's box of the body, grown by this share of its size, is searched first
HINT_GROW = 0.15
#: at most this many of a frame's surface points and outline points take part in a fit
#: as its moving side (a regular grid of cells; every n-th): the fit's cost
MAX_POINTS = 3000
MAX_OUTLINE = 600


@dataclass
class Sample:
    """A frame's points for ICP, camera frame: ``points`` (n, 3) m, ``normals`` (n, 3),
    ``outline`` (k, 3) m, and ``point_sigma_m``, a point's noise along its normal."""

    points: np.ndarray
    normals: np.ndarray
    outline: np.ndarray
    point_sigma_m: float


@dataclass
class DepthFrame:
    """A depth image as a surface, camera frame, on cells of ``b`` x ``b`` pixels, the
    first cell's corner pixel at (``u0``, ``v0``): points ``P`` (h, w, 3) m and unit
    normals ``N`` (h, w, 3) towards the camera, NaN where ``ok`` (h, w) is False; the
    outline's points ``outline`` (k, 3) m, pixels ``outline_uv`` (k, 2) and silhouette
    planes' unit normals ``outline_n`` (k, 3), and ``outline_cell`` (h, w) int, the index
    of the outline point nearest each cell (-1: none within ``NEAR_CELLS``); a point's
    noise ``point_sigma_m`` and an outline point's ``outline_sigma_m``, metres; ``box``,
    the rows and columns (v0, v1, u0, u1) of the image holding the body's returns."""

    b: int
    u0: int
    v0: int
    P: np.ndarray
    N: np.ndarray
    ok: np.ndarray
    outline: np.ndarray
    outline_uv: np.ndarray
    outline_n: np.ndarray
    outline_cell: np.ndarray
    point_sigma_m: float
    outline_sigma_m: float
    box: tuple = None

    def cells_of(self, uv_px: np.ndarray) -> np.ndarray:
        """The cells (n, 2) int (column, row) holding pixel positions uv_px (n, 2)."""
        return np.floor((uv_px - (self.u0, self.v0) + 0.5) / self.b).astype(np.int64)

    def sample(self) -> Sample:
        """The points on a regular grid of cells, at most ``MAX_POINTS``, and the
        outline's, at most ``MAX_OUTLINE``."""
        n = int(self.ok.sum())
        step = max(1, int(np.ceil(np.sqrt(n / MAX_POINTS))))
        sub = self.ok[::step, ::step]
        e = self.outline[:: max(1, int(np.ceil(len(self.outline) / MAX_OUTLINE)))]
        return Sample(self.P[::step, ::step][sub], self.N[::step, ::step][sub], e, self.point_sigma_m)


def box_sum(a: np.ndarray, r: int) -> np.ndarray:
    """The sum of ``a`` (h, w) over (2r + 1)^2 windows, NaN where the window leaves it:
    along the rows, then the columns, by shifted sums."""
    h, w = a.shape
    k = 2 * r + 1
    rows = a[:, : w - k + 1].copy()
    for j in range(1, k):
        rows += a[:, j : w - k + 1 + j]
    out = np.full(a.shape, np.nan)
    inner = rows[: h - k + 1].copy()
    for i in range(1, k):
        inner += rows[i : h - k + 1 + i]
    out[r : h - r, r : w - r] = inner
    return out


def _noise(w: np.ndarray) -> float:
    """The robust sigma of one cell's inverse depth (1/m) from w (h, w) (NaN: none): its
    second differences' along the rows and the columns, over sqrt(6); at least the
    float32 rounding's."""
    s = max(1, int(np.sqrt(w.size / NOISE_SAMPLES)))  # every s-th row and column
    d2u = w[::s, 2:] - 2 * w[::s, 1:-1] + w[::s, :-2]
    d2v = w[2:, ::s] - 2 * w[1:-1, ::s] + w[:-2, ::s]
    both = np.abs(np.concatenate([d2u[np.isfinite(d2u)], d2v[np.isfinite(d2v)]]))
    spread = 1.4826 * float(np.median(both)) / np.sqrt(6.0) if len(both) else 0.0
    return max(spread, FLOAT32_REL * float(np.nanmedian(w)))


def _plane_fits(w: np.ndarray, sigma_w: float, b: int):
    """Planes fitted to the inverse depth of the cells w (h, w) 1/m over each window of
    (2 ``SMOOTH_CELLS`` + 1)^2 cells all of which hold one: the fit's value at the
    window's centre (h, w) 1/m and its slopes along u and v in 1/m per pixel (cells of b
    pixels), NaN where the window does not hold or is not one plane (``PLANE_CHI2``)."""
    r = SMOOTH_CELLS
    n = (2 * r + 1) ** 2
    seen = np.isfinite(w)
    w0 = np.where(seen, w, 0.0)
    h, wd = w.shape
    v, u = np.mgrid[:h, :wd].astype(float)
    S, Sw, Sww = box_sum(seen.astype(float), r), box_sum(w0, r), box_sum(w0 * w0, r)
    Suw, Svw = box_sum(u * w0, r) - u * Sw, box_sum(v * w0, r) - v * Sw  # about the centre
    Suu = n * r * (r + 1) / 3.0  # the sum of u'^2 over a full window (and of v'^2)
    mean, bu, bv = Sw / n, Suw / Suu, Svw / Suu
    chi2 = (Sww - n * mean**2 - (bu * bu + bv * bv) * Suu) / (n - 3) / sigma_w**2
    ok = (S > n - 0.5) & (chi2 <= PLANE_CHI2)
    return np.where(ok, mean, np.nan), np.where(ok, bu / b, np.nan), np.where(ok, bv / b, np.nan)


def _cells(z: np.ndarray, b: int):
    """The cells of b x b pixels of z (h, w) m (NaN: none), h and w multiples of b: each
    one's mean inverse depth where all its pixels return (else NaN), its mean inverse
    depth over those that do (NaN for none), and its coverage (the share that do)."""
    h, w = z.shape
    seen = np.isfinite(z)
    if b == 1:
        return 1.0 / z, 1.0 / z, seen.astype(float)

    def bin_(a):  # sums of b strided slices along each axis (a reduction over so short an axis is slow)
        rows = a[:, 0::b].copy()
        for j in range(1, b):
            rows += a[:, j::b]
        out = rows[0::b].copy()
        for i in range(1, b):
            out += rows[i::b]
        return out

    cnt = bin_(seen.astype(float))
    with np.errstate(invalid="ignore", divide="ignore"):
        w_any = bin_(np.where(seen, 1.0 / z, 0.0)) / cnt
    return np.where(cnt == b * b, w_any, np.nan), np.where(cnt > 0, w_any, np.nan), cnt / (b * b)


def _cell_uv(b: int, u0: int, v0: int, cols, rows):
    """The pixel positions (u, v) of cells' centres (cells of b pixels from (u0, v0))."""
    return u0 + np.asarray(cols) * b + (b - 1) / 2.0, v0 + np.asarray(rows) * b + (b - 1) / 2.0


def _outline(cover: np.ndarray, w_any: np.ndarray, camera, b: int, u0: int, v0: int, shape: tuple):
    """The outline (see the module docstring) of cells' coverage ``cover`` (h, w), inside
    the view (``shape`` (H, W) pixels): points (k, 3) m camera frame (the edge cell's
    depth along the outline point's ray), their pixels (k, 2), the silhouette planes'
    unit normals (k, 3) and the index of the point nearest each cell (h, w)
    (``_nearest_index``)."""
    from ibs_force.estimator.camera import pixels_to_normalised

    inside = cover >= 0.5
    inner = inside.copy()
    inner[1:-1, 1:-1] &= inside[:-2, 1:-1] & inside[2:, 1:-1] & inside[1:-1, :-2] & inside[1:-1, 2:]
    rows, cols = np.nonzero(inside & ~inner)
    h, w = cover.shape
    uc, vc = _cell_uv(b, u0, v0, cols, rows)
    H, W = shape
    m = 2 * b  # the view's own border is not the body's
    keep = (rows >= 1) & (rows < h - 1) & (cols >= 1) & (cols < w - 1)
    keep &= (uc >= m) & (uc < W - 1 - m) & (vc >= m) & (vc < H - 1 - m)
    rows, cols = rows[keep], cols[keep]
    g = np.nan_to_num(box_sum(cover, EDGE_CELLS)) / (2 * EDGE_CELLS + 1) ** 2
    gu = 0.5 * (g[rows, cols + 1] - g[rows, cols - 1])
    gv = 0.5 * (g[rows + 1, cols] - g[rows - 1, cols])
    g2 = gu * gu + gv * gv
    k = (g2 > 1e-12) & np.isfinite(w_any[rows, cols])
    rows, cols, gu, gv, g2 = rows[k], cols[k], gu[k], gv[k], g2[k]
    step = (0.5 - g[rows, cols]) / g2  # along the gradient (cells), to the half level
    uc, vc = _cell_uv(b, u0, v0, cols + step * gu, rows + step * gv)
    uv = np.c_[uc, vc]
    xy = pixels_to_normalised(camera, uv)
    K = camera.K
    n2 = np.c_[gu * K[0, 0], gv * K[1, 1]]  # the outline's normal in normalised coordinates
    n_e = np.c_[n2, -np.sum(n2 * xy, axis=1)]
    n_e /= np.linalg.norm(n_e, axis=1, keepdims=True)
    return np.c_[xy, np.ones(len(xy))] / w_any[rows, cols, None], uv, n_e, _nearest_index(rows, cols, (h, w))


def _nearest_index(rows: np.ndarray, cols: np.ndarray, shape: tuple) -> np.ndarray:
    """(h, w) int: for every cell, the index of the nearest of the cells (rows, cols)
    (their order), or -1 farther than ``NEAR_CELLS``."""
    from scipy.ndimage import distance_transform_edt

    if not len(rows):
        return np.full(shape, -1, np.int64)
    index = np.full(shape, -1, np.int64)
    index[rows, cols] = np.arange(len(rows))
    dist, (ri, ci) = distance_transform_edt(index < 0, return_indices=True)
    return np.where(dist <= NEAR_CELLS, index[ri, ci], -1)


def _body_box(zf: np.ndarray, hint) -> tuple:
    """The rows and columns (v0, v1, u0, u1) holding every return of zf (h, w) (NaN or 0:
    none): searched within ``hint`` (a box, e.g. the last frame's, grown by ``HINT_GROW``)
    when no return lies on its rim, else over the whole image."""
    H, W = zf.shape
    if hint is not None:
        v0, v1, u0, u1 = hint
        g = int(HINT_GROW * max(v1 - v0, u1 - u0)) + 2
        v0, v1, u0, u1 = max(v0 - g, 0), min(v1 + g, H), max(u0 - g, 0), min(u1 + g, W)
        sub = zf[v0:v1, u0:u1] > 0
        rim = sub[0].any() or sub[-1].any() or sub[:, 0].any() or sub[:, -1].any()
        if not rim or (v0, v1, u0, u1) == (0, H, 0, W):
            rows, cols = np.flatnonzero(sub.any(axis=1)), np.flatnonzero(sub.any(axis=0))
            if len(rows):
                return v0 + rows[0], v0 + rows[-1] + 1, u0 + cols[0], u0 + cols[-1] + 1
    seen = zf > 0
    rows, cols = np.flatnonzero(seen.any(axis=1)), np.flatnonzero(seen.any(axis=0))
    if len(rows) == 0:
        raise ValueError("a depth image without the target (no return)")
    return rows[0], rows[-1] + 1, cols[0], cols[-1] + 1


def depth_frame(depth_m: np.ndarray, camera, hint=None) -> DepthFrame:
    """The surface of a depth image (h, w) z-depth metres (NaN or 0: no return), camera
    frame: see the module docstring and ``DepthFrame``. ``hint``: where the body was
    (``DepthFrame.box``), to look there first."""
    from ibs_force.estimator.camera import pixels_to_normalised

    zf = np.asarray(depth_m)
    bv0, bv1, bu0, bu1 = _body_box(zf, hint)
    body = zf[bv0:bv1, bu0:bu1]
    n_px = int(np.count_nonzero(body > 0))
    b = max(1, int(np.ceil(np.sqrt(n_px / CELLS_MAX))))
    m = (SMOOTH_CELLS + 2) * b  # cells of space around the body
    H, W = zf.shape
    v0, u0 = max(bv0 - m, 0), max(bu0 - m, 0)
    v1, u1 = min(bv1 + m, H), min(bu1 + m, W)
    v1, u1 = v0 + (v1 - v0) // b * b, u0 + (u1 - u0) // b * b
    crop = zf[v0:v1, u0:u1].astype(float)
    w_full, w_any, cover = _cells(np.where(crop > 0, crop, np.nan), b)
    sigma_w = _noise(w_full)
    w_fit, bu, bv = _plane_fits(w_full, sigma_w, b)
    h, w = w_fit.shape
    r_c, c_c = np.mgrid[:h, :w]
    uc, vc = _cell_uv(b, u0, v0, c_c, r_c)
    xy = pixels_to_normalised(camera, np.c_[uc.ravel(), vc.ravel()]).reshape(h, w, 2)
    with np.errstate(invalid="ignore", divide="ignore"):
        P = np.dstack([xy, np.ones((h, w))]) / w_fit[..., None]
        # the plane w = a x + b y + c in normalised coordinates: its normal is -(a, b, c)
        a_x, b_y = bu * camera.K[0, 0], bv * camera.K[1, 1]
        c_z = w_fit - a_x * xy[..., 0] - b_y * xy[..., 1]
        N = -np.dstack([a_x, b_y, c_z]) / np.sqrt(a_x * a_x + b_y * b_y + c_z * c_z)[..., None]
    ok = np.isfinite(w_fit) & np.isfinite(bu) & np.isfinite(bv) & (w_fit > 0)
    z_med = 1.0 / float(np.median(w_fit[ok])) if ok.any() else 1.0 / float(np.nanmedian(w_any))
    n_win = (2 * SMOOTH_CELLS + 1) ** 2
    point_sigma = max(sigma_w * z_med**2 / np.sqrt(n_win), POINT_SIGMA_MIN_M)  # a window's fit at its centre
    outline = _outline(cover, w_any, camera, b, u0, v0, (H, W))
    outline_sigma = OUTLINE_SIGMA_PX * z_med / float(np.sqrt(camera.K[0, 0] * camera.K[1, 1]))
    return DepthFrame(b, int(u0), int(v0), P, N, ok, *outline, point_sigma, outline_sigma, (bv0, bv1, bu0, bu1))
