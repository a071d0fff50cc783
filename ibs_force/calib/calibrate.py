"""Board images (chessboard, circle grid, ChArUco) -> intrinsics, distortion and their covariance
(OpenCV) -> the camera file.

The choices a calibration needs are made by evidence, on the user's own views:

- the distortion model (radial, full or rational) and the corner refinement (a fitted
  blurred corner, or cornerSubPix on a smoothed copy or on the image) by held-out
  reprojection error: the views are split into folds, each
  fold's views are left out of the fit, their poses fitted alone through the intrinsics
  of the others, and their corners' residuals summed. A richer model is kept only if it
  lowers that error by more than ``SIGNIFICANCE`` standard errors (paired over the views);
  the tangential terms also where a full fit shows them beyond ``TANGENTIAL_CHI2``;
- views whose reprojection error stands out (``OUTLIER_FACTOR`` times the median, and
  above ``OUTLIER_FLOOR_PX``) are left out, each with its reason;
- the covariance of the intrinsics is the least-squares one: the Gauss-Newton normal
  matrix of every corner's residual in every parameter (intrinsics and each view's pose),
  the views' poses eliminated (Schur complement), scaled by the residual variance.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ibs_force.calib.board import Board
from ibs_force.estimator.camera import INTRINSIC_NAMES, Camera

#: cornerSubPix: half window (px) and stopping rule (11: measured corner RMS 0.047 px
#: on rendered boards against 0.055 with 5)
SUBPIX_WIN = 11
SUBPIX_CRITERIA = (3, 100, 1e-4)  # cv2.TERM_CRITERIA_EPS | MAX_ITER, 100 iterations, 1e-4 px
#: the "smoothed" refinement runs cornerSubPix on a copy smoothed by this Gaussian (px): a
#: chessboard's X-junction is point-symmetric, so smoothing leaves it in place while it
#: removes the pixel aliasing at the saddle (rendered boards, PSF 0.6 px, 0.5 % noise,
#: 8 bits: corner RMS against the truth 0.031 px plain, 0.0134 px smoothed). On real
#: photos, whose blur and print need not be symmetric, it may bias the corners: the
#: held-out error decides.
SUBPIX_BLUR_SIGMA = 1.5
#: the "plain" refinement: cornerSubPix on the image itself, OpenCV's usual half window
SUBPIX_WIN_PLAIN = 5
#: the "fitted" refinement: from the smoothed one, a blurred X-junction (two straight edges
#: through the corner with erf profiles of one blur, and a linear shading) fitted by least
#: squares to the image's pixels within FIT_RADIUS px of the corner (and HALF_WIN_SHARE of
#: the next corner). The model is exact for a Gaussian blur of square corners and
#: point-symmetric otherwise, so an edge angle or a blur it gets slightly wrong does not
#: move the centre (rendered boards, PSF 0.6 px, 0.5 % noise, 8 bits: corner RMS against
#: the truth 0.0139 px smoothed, 0.0104 px within 5 px, 0.0062 within 12, 0.0053 within
#: 16). A corner whose fit does not settle within FIT_MAX_SHIFT_PX of its start keeps it.
FIT_RADIUS = 16.0
FIT_ITERATIONS = 40
FIT_MAX_SHIFT_PX = 2.0
FIT_MIN_BLUR_PX = 0.2
REFINEMENTS = ("fitted", "smoothed", "plain")
#: a window must not reach the next corner: its half width is at most this share of the
#: view's smallest corner spacing (px), less a pixel, and at least MIN_HALF_WIN; the
#: smoothing at most SPACING_PER_SIGMA times smaller than that spacing (rendered 640 x 480
#: boards with 8.5 px squares: the fixed window merged corners, 2.6 px RMS)
HALF_WIN_SHARE = 0.5
MIN_HALF_WIN = 2
SPACING_PER_SIGMA = 8.0

#: distortion models, simplest first, and the parameters each fits (of INTRINSIC_NAMES)
MODELS = ("radial", "full", "rational")
MODEL_PARAMS = {"radial": ("fx", "fy", "cx", "cy", "k1", "k2", "k3"),
                "full": ("fx", "fy", "cx", "cy", "k1", "k2", "p1", "p2", "k3"),
                "rational": INTRINSIC_NAMES}
#: folds of the held-out error (at most one per view)
HELD_OUT_FOLDS = 5
#: the tangential terms are also kept when a full fit shows them beyond this chi-square
#: (2 degrees of freedom: 0.3 % of lenses without them pass): noisy corners (ChArUco)
#: hide them from the held-out error, yet leaving them out moved the principal point by
#: 4-5 sigma there, because the principal point trades with them at nearly no cost in
#: reprojection
TANGENTIAL_CHI2 = 11.8
#: a richer model must lower the held-out squared error by this many standard errors;
#: the rational one must also lower the full model's held-out RMS by RATIONAL_GAIN (its
#: k1 ... k6 trade with each other and extrapolate wildly beyond the views: a 1 % gain
#: picked it, k1 = 188, on a 40-degree lens seen through circle grids). No such share
#: for the tangential terms: a 1.2 % gain was a 5-sigma principal point (ChArUco views)
SIGNIFICANCE = 2.0
RATIONAL_GAIN = 0.03
#: a view is an outlier if its RMS exceeds this many times the median view's and the floor
OUTLIER_FACTOR = 3.0
OUTLIER_FLOOR_PX = 0.1
MIN_VIEWS = 3


@dataclass
class Calibration:
    """A calibration's result.

    camera : the camera file's content (K, dist, intrinsics_cov).
    rms_px : RMS reprojection error over all corners of the views used, px.
    per_image_px : view name -> its RMS reprojection error, px.
    rejected : view name -> why it was not used.
    residuals_px : view name -> (n, 2) observed - projected corners, px.
    model, refinement : what was used.
    evidence : (model, refinement) -> held-out RMS reprojection error, px (empty when
    both were forced).
    tangential_chi2 : where the held-out error chose the radial model, the full fit's
    chi-square of (p1, p2) (None otherwise).
    """

    camera: Camera
    rms_px: float
    per_image_px: dict
    rejected: dict
    residuals_px: dict = field(default_factory=dict)
    model: str = "full"
    refinement: str = "smoothed"
    evidence: dict = field(default_factory=dict)
    tangential_chi2: float | None = None

    def std(self) -> dict:
        """Parameter name -> 1-sigma, for the parameters the model fits."""
        s = self.camera.intrinsics_std
        return {n: float(v) for n, v in zip(INTRINSIC_NAMES, s) if n in MODEL_PARAMS[self.model]}

    def to_json(self) -> dict:
        return {"camera": self.camera.to_json(), "rms_px": self.rms_px, "per_image_px": self.per_image_px,
                "rejected": self.rejected, "model": self.model, "refinement": self.refinement,
                "std": self.std(),
                "held_out_rms_px": [{"model": m, "refinement": r, "rms_px": v}
                                    for (m, r), v in self.evidence.items()],
                "tangential_chi2": self.tangential_chi2}


#: a ChArUco view needs this many corners (pose and intrinsics from fewer are fragile)
CHARUCO_MIN_CORNERS = 8


def find_board(gray: np.ndarray, board: Board):
    """The board's points in one view: (obj_B (n, 3) float32 metres in the board's frame,
    uv_px (n, 2) float32 pixels, to about a pixel), or None. A chessboard's or circle
    grid's points all, in one order for every view (the first nearest the image's
    top-left); a ChArUco board's those it finds, by id."""
    import cv2

    gray = _detection_copy(gray)
    obj = board.corners_B().astype(np.float32)
    if board.pattern == "charuco":
        corners, ids, _, _ = cv2.aruco.CharucoDetector(board.charuco()).detectBoard(gray)
        if ids is None or len(ids) < CHARUCO_MIN_CORNERS:
            return None
        return obj[ids.ravel()], corners.reshape(-1, 2).astype(np.float32)
    if board.pattern == "acircles":
        params = cv2.SimpleBlobDetector_Params()
        params.maxArea = float(gray.shape[0] * gray.shape[1]) / 4  # near views have large circles
        detector = cv2.SimpleBlobDetector_create(params)
        for flags in (cv2.CALIB_CB_ASYMMETRIC_GRID, cv2.CALIB_CB_ASYMMETRIC_GRID | cv2.CALIB_CB_CLUSTERING):
            ok, corners = cv2.findCirclesGrid(gray, (board.cols, board.rows), flags=flags, blobDetector=detector)
            if ok:  # the grid's finder fails on some perspectives, the clustering one on others
                return obj, corners.reshape(-1, 2).astype(np.float32)
        return None
    flags = cv2.CALIB_CB_ADAPTIVE_THRESH + cv2.CALIB_CB_NORMALIZE_IMAGE
    ok, corners = cv2.findChessboardCorners(gray, (board.cols, board.rows), flags=flags)
    if not ok:
        return None
    corners = corners.reshape(-1, 2)
    # findChessboardCorners may start from either end of a symmetric pattern
    return obj, (corners[::-1].copy() if corners[-1].sum() < corners[0].sum() else corners)


def _detection_copy(gray: np.ndarray) -> np.ndarray:
    """An 8-bit copy of a grey view for OpenCV's board finders (which read only 8 bits):
    the view itself if 8-bit, else its range stretched to 0-255. The sub-pixel
    refinement reads the view at its own depth."""
    import cv2

    if gray.dtype == np.uint8:
        return gray
    return cv2.normalize(np.asarray(gray, np.float32), None, 0, 255, cv2.NORM_MINMAX, cv2.CV_8U)


def _nearest_corner_px(corners_px: np.ndarray) -> np.ndarray:
    """Each corner's distance (n,) px to the nearest other corner of its view."""
    from scipy.spatial import cKDTree

    d, _ = cKDTree(corners_px).query(corners_px, k=2)
    return d[:, 1]


def _corner_spacing_px(corners_px: np.ndarray) -> float:
    """The smallest distance (px) between a view's corners."""
    return float(np.min(_nearest_corner_px(corners_px)))


def refine_corners(gray: np.ndarray, corners_px: np.ndarray, refinement: str = "smoothed",
                   grid_shape: tuple | None = None) -> np.ndarray:
    """X-corners (n, 2) px refined to sub-pixel: by cornerSubPix, on a smoothed copy
    ("smoothed") or on the image itself ("plain"), in windows that stay clear of the
    next corner; or a blurred X-junction fitted from the smoothed one ("fitted", which
    needs the corners' ``grid_shape`` (rows, cols), row by row)."""
    import cv2

    if refinement == "fitted":
        if grid_shape is None:
            raise ValueError("the fitted refinement needs the corners' grid_shape (rows, cols)")
        return fit_x_corners(gray, refine_corners(gray, corners_px, "smoothed"), grid_shape)
    if gray.dtype != np.uint8:  # cornerSubPix reads 8 bits or float32
        gray = np.asarray(gray, np.float32)
    crit = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_MAX_ITER, SUBPIX_CRITERIA[1], SUBPIX_CRITERIA[2])
    spacing = _corner_spacing_px(corners_px)
    cap = max(MIN_HALF_WIN, int(HALF_WIN_SHARE * spacing) - 1)
    if refinement == "smoothed":
        sigma = min(SUBPIX_BLUR_SIGMA, spacing / SPACING_PER_SIGMA)
        img, win = cv2.GaussianBlur(gray, (0, 0), sigma), min(SUBPIX_WIN, cap)
    else:
        img, win = gray, min(SUBPIX_WIN_PLAIN, cap)
    c = corners_px.reshape(-1, 1, 2).astype(np.float32).copy()
    return cv2.cornerSubPix(img, c, (win, win), (-1, -1), crit).reshape(-1, 2)


def _x_junction(q: np.ndarray, dx: np.ndarray, dy: np.ndarray, jacobian: bool = False):
    """The blurred X-junction's grey levels (n, p) at offsets dx, dy (n, p) px from each
    corner's centre, for parameters q (n, 9): centre x, y (px), the two edges' normal
    angles (rad), blur sigma (px), mean level, half contrast, shading slopes in x and y;
    with ``jacobian``, also d level / d q (n, p, 9) (dx, dy taken from the centre)."""
    from scipy.special import erf

    a1, a2, sigma, mean, half, gx, gy = (q[:, k, None] for k in range(2, 9))
    k = 1.0 / (np.sqrt(2.0) * sigma)
    d1 = dx * np.cos(a1) + dy * np.sin(a1)
    d2 = dx * np.cos(a2) + dy * np.sin(a2)
    e1, e2 = erf(k * d1), erf(k * d2)
    level = mean + half * e1 * e2 + gx * dx + gy * dy
    if not jacobian:
        return level
    s1 = 2.0 / np.sqrt(np.pi) * k * np.exp(-(k * d1) ** 2) * half * e2  # d level / d d1
    s2 = 2.0 / np.sqrt(np.pi) * k * np.exp(-(k * d2) ** 2) * half * e1
    J = np.stack([-s1 * np.cos(a1) - s2 * np.cos(a2) - gx,
                  -s1 * np.sin(a1) - s2 * np.sin(a2) - gy,
                  s1 * (-dx * np.sin(a1) + dy * np.cos(a1)),
                  s2 * (-dx * np.sin(a2) + dy * np.cos(a2)),
                  -(s1 * d1 + s2 * d2) / sigma,
                  np.ones_like(dx), e1 * e2, dx, dy], axis=2)
    return level, J


def fit_x_corners(gray: np.ndarray, corners_px: np.ndarray, grid_shape: tuple) -> np.ndarray:
    """Chessboard corners (n, 2) px refined by fitting a blurred X-junction (``_x_junction``)
    to the image's pixels near each, all corners at once (Levenberg-Marquardt, one damping
    per corner). ``corners_px`` row by row of ``grid_shape`` (rows, cols), to a fraction
    of a pixel: the grid gives the edges' first directions. Pixel centres at integer
    coordinates (OpenCV's convention). A corner whose fit does not settle within
    FIT_MAX_SHIFT_PX of its start keeps the start."""
    g = np.asarray(gray, np.float64)
    h, w = g.shape
    c = np.asarray(corners_px, float).reshape(-1, 2)
    grid = c.reshape(*grid_shape, 2)
    along_row = np.gradient(grid, axis=1).reshape(-1, 2)  # the edges' directions
    along_col = np.gradient(grid, axis=0).reshape(-1, 2)
    radius = np.clip(HALF_WIN_SHARE * _nearest_corner_px(c) - 1, MIN_HALF_WIN, FIT_RADIUS)[:, None]
    half = int(np.ceil(radius.max()))
    oy, ox = np.mgrid[-half:half + 1, -half:half + 1]
    ix = np.rint(c[:, :1]).astype(int) + ox.ravel()
    iy = np.rint(c[:, 1:]).astype(int) + oy.ravel()
    weight = ((ix - c[:, :1]) ** 2 + (iy - c[:, 1:]) ** 2 <= radius ** 2) & (ix >= 0) & (ix < w) & (iy >= 0) & (iy < h)
    weight = weight.astype(float)
    z = g[np.clip(iy, 0, h - 1), np.clip(ix, 0, w - 1)]
    q = np.zeros((len(c), 9))
    q[:, :2] = c
    q[:, 2] = np.arctan2(along_row[:, 0], -along_row[:, 1])  # the normal of the edge along the row
    q[:, 3] = np.arctan2(along_col[:, 0], -along_col[:, 1])
    q[:, 4] = 1.0
    dx, dy = ix - c[:, :1], iy - c[:, 1:]
    side = np.sign((dx * np.cos(q[:, 2:3]) + dy * np.sin(q[:, 2:3])) * (dx * np.cos(q[:, 3:4]) + dy * np.sin(q[:, 3:4])))

    def mean_of(m):
        return (z * m).sum(axis=1) / np.maximum(m.sum(axis=1), 1)

    q[:, 5] = mean_of(weight)  # the mean level and the half contrast, on the first edges
    q[:, 6] = 0.5 * (mean_of(weight * (side > 0)) - mean_of(weight * (side < 0)))

    def cost_of(q):
        r = _x_junction(q, ix - q[:, :1], iy - q[:, 1:2]) - z
        return (weight * r * r).sum(axis=1)

    cost, damping = cost_of(q), np.full(len(c), 1e-3)
    done = np.zeros(len(c), bool)  # a corner is done when an accepted step moves it by < 1e-6 px
    for _ in range(FIT_ITERATIONS):
        level, J = _x_junction(q, ix - q[:, :1], iy - q[:, 1:2], jacobian=True)
        r = level - z
        JW = J * weight[..., None]
        JWt = JW.transpose(0, 2, 1)
        H = JWt @ J
        grad = (JWt @ r[..., None])[..., 0]
        diag = np.einsum("nii->ni", H) + 1e-12
        step = -np.linalg.solve(H + (damping[:, None] * diag)[:, :, None] * np.eye(9), grad[..., None])[..., 0]
        trial = q + step
        trial[:, 4] = np.maximum(trial[:, 4], FIT_MIN_BLUR_PX)
        new = cost_of(trial)
        better = np.isfinite(new) & (new < cost)
        q[better], cost[better] = trial[better], new[better]
        damping = np.where(better, damping / 3, damping * 4)
        done |= better & np.all(np.abs(step[:, :2]) < 1e-6, axis=1)
        if done.all():
            break
    settled = np.all(np.isfinite(q[:, :2]), axis=1) & (np.hypot(*(q[:, :2] - c).T) < FIT_MAX_SHIFT_PX) & \
        (q[:, 4] < radius[:, 0])
    return np.where(settled[:, None], q[:, :2], c)


def detect_corners(gray: np.ndarray, board: Board, refinement: str = "fitted"):
    """A view's points (obj_B (n, 3), uv_px (n, 2) float32), a chessboard's X-corners
    refined to sub-pixel (circle centres, and ChArUco corners refined by OpenCV, as
    found), or None."""
    found = find_board(gray, board)
    if found is None:
        return None
    obj, c = found
    return obj, (c if board.pattern != "chessboard" else
                 refine_corners(gray, c, refinement, (board.rows, board.cols)).astype(np.float32))


def _flags(model: str) -> int:
    import cv2

    return {"radial": cv2.CALIB_ZERO_TANGENT_DIST, "full": 0, "rational": cv2.CALIB_RATIONAL_MODEL}[model]


@dataclass
class _Fit:
    K: np.ndarray
    dist: np.ndarray  # (5,) or (8,)
    rvecs: list
    tvecs: list
    rms_px: float


def _fit(obj: list, pts: list, size: tuple, model: str) -> _Fit:
    import cv2

    rms, K, dist, rvecs, tvecs = cv2.calibrateCamera(obj, pts, size, None, None, flags=_flags(model))
    n = 8 if model == "rational" else 5
    return _Fit(K, np.asarray(dist, float).ravel()[:n], list(rvecs), list(tvecs), float(rms))


def _project(o: np.ndarray, rvec, tvec, K, dist, jacobian: bool = False):
    import cv2

    uv, J = cv2.projectPoints(o.astype(np.float64), rvec, tvec, K, dist)
    return (uv.reshape(-1, 2), J) if jacobian else uv.reshape(-1, 2)


def held_out_sq_px(obj: list, pts: list, size: tuple, model: str, folds: int = HELD_OUT_FOLDS) -> np.ndarray:
    """Per view (n_views,), the sum of squared reprojection residuals (px^2) of its corners
    when it is left out of the fit: the intrinsics from the other folds' views, its pose
    fitted to its own corners alone (solvePnP)."""
    import cv2

    n = len(obj)
    k = min(folds, n)
    out = np.zeros(n)
    for f in range(k):
        test = [i for i in range(n) if i % k == f]
        train = [i for i in range(n) if i % k != f]
        fit = _fit([obj[i] for i in train], [pts[i] for i in train], size, model)
        for i in test:
            ok, r, t = cv2.solvePnP(obj[i], pts[i], fit.K, fit.dist)
            d = pts[i] - _project(obj[i], r, t, fit.K, fit.dist) if ok else np.full(pts[i].shape, np.inf)
            out[i] = float(np.sum(d * d))
    return out


def choose_model(held_out: dict) -> str:
    """The simplest model whose held-out squared error (per view, ``held_out`` model ->
    (n_views,)) is not worse than the best's by more than SIGNIFICANCE standard errors
    (the rational model: and by RATIONAL_GAIN of the full model's RMS)."""
    held_out = dict(held_out)
    if "rational" in held_out and "full" in held_out and \
            np.sqrt(np.sum(held_out["full"]) / np.sum(held_out["rational"])) <= 1 + RATIONAL_GAIN:
        del held_out["rational"]
    best = min(held_out, key=lambda m: float(np.sum(held_out[m])))
    for m in MODELS:
        if m not in held_out:
            continue
        d = held_out[m] - held_out[best]
        if m == best or float(np.mean(d)) <= SIGNIFICANCE * float(np.std(d, ddof=1)) / np.sqrt(len(d)):
            return m
    return best


def tangential_chi2(obj: list, pts: list, fit: _Fit) -> float:
    """How strongly a full-model fit shows tangential distortion: p^T cov_p^-1 p for
    p = (p1, p2) and their 2 x 2 covariance (chi-square with 2 degrees of freedom where
    the lens has none)."""
    cov = intrinsics_covariance(obj, pts, fit, "full")
    i = [INTRINSIC_NAMES.index("p1"), INTRINSIC_NAMES.index("p2")]
    p = fit.dist[[2, 3]]
    return float(p @ np.linalg.solve(cov[np.ix_(i, i)], p))


def intrinsics_covariance(obj: list, pts: list, fit: _Fit, model: str) -> np.ndarray:
    """Covariance (4 + len(dist),) x (4 + len(dist)) of (fx, fy, cx, cy, *dist) from the
    least-squares fit: sigma^2 (J^T J)^-1 over every corner of every view, each view's pose
    eliminated by its Schur complement; sigma^2 the residual variance per coordinate.
    Rows and columns of parameters the model fixes are zero."""
    names = INTRINSIC_NAMES[: 4 + len(fit.dist)]
    free = np.array([n in MODEL_PARAMS[model] for n in names])
    m = int(free.sum())
    S = np.zeros((m, m))
    ss, n_res = 0.0, 0
    for o, p, r, t in zip(obj, pts, fit.rvecs, fit.tvecs):
        uv, J = _project(o, r, t, fit.K, fit.dist, jacobian=True)
        d = (p - uv).ravel()
        ss += float(d @ d)
        n_res += d.size
        Je = J[:, :6]  # rvec, tvec
        Ji = J[:, 6:6 + len(names)][:, free]  # fx, fy, cx, cy, dist
        C = Je.T @ Je
        B = Ji.T @ Je
        S += Ji.T @ Ji - B @ np.linalg.solve(C, B.T)
    dof = n_res - m - 6 * len(obj)
    sigma2 = ss / max(dof, 1)
    cov = np.zeros((len(names), len(names)))
    cov[np.ix_(free, free)] = sigma2 * np.linalg.inv(S)
    return 0.5 * (cov + cov.T)


#: polygon sides of a circle's outline when its image's centroid is predicted
CIRCLE_OUTLINE_SIDES = 64


def circle_centroid_bias_px(obj: list, fit: _Fit, radius: float) -> list:
    """Per view (n, 2) px: where the centroid of each circle's image lies from the image
    of its centre, through the fitted camera and pose. A tilted circle's image is not
    centred on its centre's image (perspective and distortion); a blob detector measures
    the centroid, so this is its bias."""
    t = np.linspace(0.0, 2 * np.pi, CIRCLE_OUTLINE_SIDES, endpoint=False)
    ring = np.c_[np.cos(t), np.sin(t), np.zeros_like(t)] * radius
    out = []
    for o, r, tv in zip(obj, fit.rvecs, fit.tvecs):
        P = (o[:, None, :].astype(float) + ring[None]).reshape(-1, 3)
        uv = _project(P, r, tv, fit.K, fit.dist).reshape(len(o), -1, 2)
        x, y = uv[..., 0], uv[..., 1]
        x1, y1 = np.roll(x, -1, axis=1), np.roll(y, -1, axis=1)
        cross = x * y1 - x1 * y
        area = 0.5 * cross.sum(axis=1)
        centroid = np.c_[((x + x1) * cross).sum(axis=1), ((y + y1) * cross).sum(axis=1)] / (6 * area[:, None])
        out.append(centroid - _project(o, r, tv, fit.K, fit.dist))
    return out


def _residuals(obj, pts, fit: _Fit):
    return [p - _project(o, r, t, fit.K, fit.dist) for o, p, r, t in zip(obj, pts, fit.rvecs, fit.tvecs)]


def _rms(d: np.ndarray) -> float:
    return float(np.sqrt(np.mean(np.sum(d * d, axis=1))))


def calibrate_images(images: dict, board: Board, model: str = "auto", refinement: str = "auto",
                     progress=None) -> Calibration:
    """Calibrate one camera from views of a board.

    Parameters
    ----------
    images : dict
        View name -> grey image (h, w), all of one size.
    board : Board
        The board: pattern, corners or circles, square (metres).
    model : str
        "auto" (chosen by held-out error), or one of MODELS.
    refinement : str
        "auto" (chosen by held-out error), or one of REFINEMENTS (chessboards; circle
        centres and ChArUco corners are taken as their detectors give them).
    progress : callable or None
        Called once per view searched.

    Returns
    -------
    Calibration
        Raises ValueError with a clear message for mixed sizes, fewer than 3 usable views
        or no board at all.
    """
    if model != "auto" and model not in MODELS:
        raise ValueError(f"distortion model must be auto or one of {MODELS}, got {model!r}")
    if refinement != "auto" and refinement not in REFINEMENTS:
        raise ValueError(f"corner refinement must be auto or one of {REFINEMENTS}, got {refinement!r}")
    sizes = {name: img.shape[:2] for name, img in images.items()}
    if len(set(sizes.values())) > 1:
        listing = ", ".join(f"{n}: {s[1]}x{s[0]}" for n, s in list(sizes.items())[:4])
        raise ValueError(f"images of mixed sizes ({listing}, ...): calibrate one camera at a time")
    h, w = next(iter(sizes.values()))
    if board.pattern != "chessboard":  # circle centres, and ChArUco corners refined by OpenCV
        refinement = {"acircles": "blob centres", "charuco": "OpenCV's"}[board.pattern]  # in windows clear
        refinements = (refinement,)                                                       # of the markers
    else:
        refinements = REFINEMENTS if refinement == "auto" else (refinement,)
    pts = {r: {} for r in refinements}
    objs, rejected = {}, {}
    for name, img in images.items():
        found = find_board(img, board)
        if progress:
            progress()
        if found is None:
            rejected[name] = f"no {board.what} found" + (
                f" (a view needs {CHARUCO_MIN_CORNERS} of its corners)" if board.pattern == "charuco" else "")
            continue
        objs[name], c = found
        for r in refinements:
            pts[r][name] = c if board.pattern != "chessboard" else \
                refine_corners(img, c, r, (board.rows, board.cols)).astype(np.float32)
    names = list(objs)
    if not names:
        raise ValueError(f"no {board.what} found in any of the {len(images)} images")
    _need_views(names)
    # views whose reprojection error stands out, from a first fit (the first refinement,
    # the full model)
    first = [pts[refinements[0]][n] for n in names]
    obj = [objs[n] for n in names]
    fit0 = _fit(obj, first, (w, h), "full" if model == "auto" else model)
    per0 = np.array([_rms(d) for d in _residuals(obj, first, fit0)])
    limit = max(OUTLIER_FACTOR * float(np.median(per0)), OUTLIER_FLOOR_PX)
    for n, e in zip(names, per0):
        if e > limit:
            rejected[n] = (f"reprojection error {e:.3f} px, over {OUTLIER_FACTOR:g} times the median view's "
                           f"({np.median(per0):.3f} px): a moved board, blur or a wrong detection")
    names = [n for n in names if n not in rejected]
    _need_views(names)
    obj = [objs[n] for n in names]
    if board.pattern == "acircles":  # circle centroids to centres, by the first fit
        fit0 = _fit(obj, [pts[refinement][n] for n in names], (w, h), "full" if model == "auto" else model)
        raw = {n: pts[refinement][n] for n in names}
        _uncentre(pts[refinement], raw, names, obj, fit0, board)
    evidence, chosen, chi2 = {}, {}, {}
    models = MODELS if model == "auto" else (model,)
    if len(models) > 1 or len(refinements) > 1:
        n_points = sum(len(o) for o in obj)
        for r in refinements:
            held = {m: held_out_sq_px(obj, [pts[r][n] for n in names], (w, h), m) for m in models}
            for m in models:
                evidence[(m, r)] = float(np.sqrt(np.sum(held[m]) / n_points))
            chosen[r] = choose_model(held)
            if chosen[r] == "radial" and "full" in models:
                view_pts = [pts[r][n] for n in names]
                chi2[r] = tangential_chi2(obj, view_pts, _fit(obj, view_pts, (w, h), "full"))
                if chi2[r] > TANGENTIAL_CHI2:
                    chosen[r] = "full"
        refinement_used = min(refinements, key=lambda r: evidence[(chosen[r], r)])
        model_used = chosen[refinement_used]
    else:
        refinement_used, model_used = refinements[0], models[0]
    used = [pts[refinement_used][n] for n in names]
    fit = _fit(obj, used, (w, h), model_used)
    if board.pattern == "acircles":  # once more, through the final fit
        _uncentre(pts[refinement_used], raw, names, obj, fit, board)
        used = [pts[refinement_used][n] for n in names]
        fit = _fit(obj, used, (w, h), model_used)
    cov = intrinsics_covariance(obj, used, fit, model_used)
    resid = dict(zip(names, _residuals(obj, used, fit)))
    per = {n: _rms(d) for n, d in resid.items()}
    cam = Camera((w, h), fit.K, fit.dist, intrinsics_cov=cov)
    return Calibration(cam, fit.rms_px, per, rejected, resid, model_used, refinement_used, evidence,
                       chi2.get(refinement_used))


def _uncentre(pts: dict, raw: dict, names: list, obj: list, fit: _Fit, board: Board) -> None:
    """pts[name] = raw[name] less the circles' centroid bias through ``fit``."""
    from ibs_force.calib.board import CIRCLE_RADIUS

    for n, b in zip(names, circle_centroid_bias_px(obj, fit, CIRCLE_RADIUS * board.square)):
        pts[n] = (raw[n] - b).astype(np.float32)


def _need_views(names: list) -> None:
    if len(names) < MIN_VIEWS:
        raise ValueError(f"only {len(names)} usable view(s) of the board; calibration needs at least {MIN_VIEWS}")


def residuals_png(cal: Calibration) -> bytes:
    """Residual vectors of every corner, and each view's RMS: a PNG's bytes."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from ibs_force.estimator.io import figure_png

    fig, (a, b) = plt.subplots(1, 2, figsize=(10, 4.2), dpi=110)
    for d in cal.residuals_px.values():
        a.scatter(d[:, 0], d[:, 1], s=4, alpha=0.6)
    lim = max(0.05, max(float(np.abs(d).max()) for d in cal.residuals_px.values()) * 1.1)
    a.set_xlim(-lim, lim)
    a.set_ylim(-lim, lim)
    a.set_aspect("equal")
    a.axhline(0, color="k", lw=0.5)
    a.axvline(0, color="k", lw=0.5)
    a.set_xlabel("du (px)")
    a.set_ylabel("dv (px)")
    a.set_title(f"reprojection residuals, RMS {cal.rms_px:.3f} px ({cal.model}, {cal.refinement})")
    names = list(cal.per_image_px)
    b.bar(range(len(names)), [cal.per_image_px[n] for n in names])
    b.set_xticks(range(len(names)), [Path(n).name for n in names], rotation=70, fontsize=6)
    b.set_ylabel("RMS (px)")
    b.set_title("per view")
    fig.tight_layout()
    return figure_png(fig)
