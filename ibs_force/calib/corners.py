"""A board's points in one view: found by OpenCV's detectors (chessboard, circle grid, ChArUco),
and a chessboard's X-corners refined to sub-pixel (cornerSubPix on a smoothed copy or on the
image, or a blurred X-junction fitted to the pixels).

Pixel coordinates ``uv_px`` have pixel centres at integers (OpenCV's convention); board
points ``obj_B`` are metres in the board's frame B (z = 0).
"""

from __future__ import annotations

import numpy as np

from ibs_force.calib.board import Board

#: cornerSubPix on the smoothed copy: its half window (px), wider than the plain one's so
#: that more pixels average the noise away (capped by HALF_WIN_SHARE below)
SUBPIX_WIN = 11
SUBPIX_CRITERIA = (3, 100, 1e-4)  # cv2.TERM_CRITERIA_EPS | MAX_ITER, 100 iterations, 1e-4 px
#: the "smoothed" refinement runs cornerSubPix on a copy smoothed by this Gaussian (px): a
#: chessboard's X-junction is point-symmetric, so smoothing leaves it in place while it
#: removes the pixel aliasing at the saddle. On real photos, whose blur and print need not
#: be symmetric, it may bias the corners: the held-out error decides.
SUBPIX_BLUR_SIGMA = 1.5
#: the "plain" refinement: cornerSubPix on the image itself, OpenCV's usual half window
SUBPIX_WIN_PLAIN = 5
#: the "fitted" refinement: from the smoothed one, a blurred X-junction (two straight edges
#: through the corner with erf profiles of one blur, and a linear shading) fitted by least
#: squares to the image's pixels within FIT_RADIUS px of the corner (and HALF_WIN_SHARE of
#: the distance to the next corner). The model is exact for a Gaussian blur of square
#: corners and point-symmetric otherwise, so an edge angle or a blur it gets slightly wrong
#: does not move the centre; the more pixels it reads, the less their noise moves it, and
#: FIT_RADIUS bounds the pixels (and the work) per corner. A corner whose fit does not settle within
#: FIT_MAX_SHIFT_PX of its start (the smoothed corner, good to a fraction of a pixel) keeps it.
FIT_RADIUS = 16.0
FIT_ITERATIONS = 40
FIT_MAX_SHIFT_PX = 2.0
#: the smallest blur sigma (px) a step may reach: the model divides by it
FIT_MIN_BLUR_PX = 0.2
REFINEMENTS = ("fitted", "smoothed", "plain")
#: a window must not reach the next corner, or windows merge and corners move to their
#: neighbours: its half width is at most this share of the view's smallest corner spacing
#: (px), less a pixel, and at least MIN_HALF_WIN; the smoothing at most SPACING_PER_SIGMA
#: times smaller than that spacing, so that it does not blur neighbouring corners together
HALF_WIN_SHARE = 0.5
MIN_HALF_WIN = 2
SPACING_PER_SIGMA = 8.0
#: a ChArUco view needs this many corners (pose and intrinsics from fewer are fragile)
CHARUCO_MIN_CORNERS = 8


def find_board(gray: np.ndarray, board: Board):
    """The board's points in one view, to about a pixel.

    Parameters
    ----------
    gray : np.ndarray
        Grey view (h, w), any depth.
    board : Board
        The board searched for.

    Returns
    -------
    tuple or None
        (obj_B (n, 3) float32 metres in the board's frame B, uv_px (n, 2) float32 pixels),
        or None where the board is not found. A chessboard's or circle grid's points all,
        in one order for every view (the first nearest the image's top-left); a ChArUco
        board's those it finds, by id (None below CHARUCO_MIN_CORNERS).
    """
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


def refine_corners(
    gray: np.ndarray, corners_px: np.ndarray, refinement: str = "smoothed", grid_shape: tuple | None = None
) -> np.ndarray:
    """X-corners refined to sub-pixel.

    Parameters
    ----------
    gray : np.ndarray
        Grey view (h, w), any depth.
    corners_px : np.ndarray
        (n, 2) px: the corners to about a pixel.
    refinement : str
        One of REFINEMENTS: cornerSubPix on a smoothed copy ("smoothed") or on the image
        itself ("plain"), in windows that stay clear of the next corner; or a blurred
        X-junction fitted from the smoothed corners ("fitted", see ``fit_x_corners``).
    grid_shape : tuple or None
        (rows, cols) of the corners, row by row: needed by "fitted".

    Returns
    -------
    np.ndarray
        (n, 2) px, float32 ("smoothed", "plain") or float64 ("fitted").
    """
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
    s1 = 2.0 / np.sqrt(np.pi) * k * np.exp(-((k * d1) ** 2)) * half * e2  # d level / d d1
    s2 = 2.0 / np.sqrt(np.pi) * k * np.exp(-((k * d2) ** 2)) * half * e1
    J = np.stack(
        [
            -s1 * np.cos(a1) - s2 * np.cos(a2) - gx,
            -s1 * np.sin(a1) - s2 * np.sin(a2) - gy,
            s1 * (-dx * np.sin(a1) + dy * np.cos(a1)),
            s2 * (-dx * np.sin(a2) + dy * np.cos(a2)),
            -(s1 * d1 + s2 * d2) / sigma,
            np.ones_like(dx),
            e1 * e2,
            dx,
            dy,
        ],
        axis=2,
    )
    return level, J


def fit_x_corners(gray: np.ndarray, corners_px: np.ndarray, grid_shape: tuple) -> np.ndarray:
    """Chessboard corners refined by fitting a blurred X-junction (``_x_junction``) to the
    image's pixels near each, all corners at once (Levenberg-Marquardt, one damping per
    corner).

    Parameters
    ----------
    gray : np.ndarray
        Grey view (h, w), any depth.
    corners_px : np.ndarray
        (n, 2) px, row by row of ``grid_shape``, to a fraction of a pixel: the grid gives
        the edges' first directions.
    grid_shape : tuple
        (rows, cols) of the corners.

    Returns
    -------
    np.ndarray
        (n, 2) px float64. A corner whose fit does not settle within FIT_MAX_SHIFT_PX of
        its start keeps the start.
    """
    g = np.asarray(gray, np.float64)
    h, w = g.shape
    c = np.asarray(corners_px, float).reshape(-1, 2)
    grid = c.reshape(*grid_shape, 2)
    along_row = np.gradient(grid, axis=1).reshape(-1, 2)  # the edges' directions
    along_col = np.gradient(grid, axis=0).reshape(-1, 2)
    radius = np.clip(HALF_WIN_SHARE * _nearest_corner_px(c) - 1, MIN_HALF_WIN, FIT_RADIUS)[:, None]
    half = int(np.ceil(radius.max()))
    oy, ox = np.mgrid[-half : half + 1, -half : half + 1]
    ix = np.rint(c[:, :1]).astype(int) + ox.ravel()
    iy = np.rint(c[:, 1:]).astype(int) + oy.ravel()
    weight = ((ix - c[:, :1]) ** 2 + (iy - c[:, 1:]) ** 2 <= radius**2) & (ix >= 0) & (ix < w) & (iy >= 0) & (iy < h)
    weight = weight.astype(float)
    z = g[np.clip(iy, 0, h - 1), np.clip(ix, 0, w - 1)]
    q = np.zeros((len(c), 9))
    q[:, :2] = c
    q[:, 2] = np.arctan2(along_row[:, 0], -along_row[:, 1])  # the normal of the edge along the row
    q[:, 3] = np.arctan2(along_col[:, 0], -along_col[:, 1])
    q[:, 4] = 1.0
    dx, dy = ix - c[:, :1], iy - c[:, 1:]
    side = np.sign(
        (dx * np.cos(q[:, 2:3]) + dy * np.sin(q[:, 2:3])) * (dx * np.cos(q[:, 3:4]) + dy * np.sin(q[:, 3:4]))
    )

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
    settled = (
        np.all(np.isfinite(q[:, :2]), axis=1)
        & (np.hypot(*(q[:, :2] - c).T) < FIT_MAX_SHIFT_PX)
        & (q[:, 4] < radius[:, 0])
    )
    return np.where(settled[:, None], q[:, :2], c)


def board_points_px(gray: np.ndarray, board: Board, found_px: np.ndarray, refinement: str) -> np.ndarray:
    """The points ``find_board`` found in a view, as a calibration uses them.

    Parameters
    ----------
    gray : np.ndarray
        The grey view (h, w) they were found in, any depth.
    board : Board
        The board.
    found_px : np.ndarray
        (n, 2) float32 px, from ``find_board``.
    refinement : str
        One of REFINEMENTS (chessboards only).

    Returns
    -------
    np.ndarray
        (n, 2) float32 px: a chessboard's X-corners refined by ``refine_corners``; circle
        centres, and ChArUco corners (refined by OpenCV in windows clear of the markers),
        as found.
    """
    if board.pattern != "chessboard":
        return found_px
    return refine_corners(gray, found_px, refinement, (board.rows, board.cols)).astype(np.float32)


def detect_corners(gray: np.ndarray, board: Board, refinement: str = "fitted"):
    """A view's points: ``find_board``, then ``board_points_px``.

    Parameters
    ----------
    gray : np.ndarray
        Grey view (h, w), any depth.
    board : Board
        The board searched for.
    refinement : str
        One of REFINEMENTS (chessboards only).

    Returns
    -------
    tuple or None
        (obj_B (n, 3) float32 metres in B, uv_px (n, 2) float32 px), or None where the board
        is not found.
    """
    found = find_board(gray, board)
    if found is None:
        return None
    obj, c = found
    return obj, board_points_px(gray, board, c, refinement)
