"""Chessboard images -> intrinsics and distortion (OpenCV) -> the camera file."""
from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ibs_force.calib.board import Board
from ibs_force.estimator.camera import Camera

#: cornerSubPix: half window (px) and stopping rule (11: measured corner RMS 0.047 px
#: on rendered boards against 0.055 with 5)
SUBPIX_WIN = 11
SUBPIX_CRITERIA = (3, 100, 1e-4)  # cv2.TERM_CRITERIA_EPS | MAX_ITER, 100 iterations, 1e-4 px
#: cornerSubPix runs on a copy smoothed by this Gaussian (px): a chessboard's X-junction is
#: point-symmetric, so smoothing leaves it in place while it removes the pixel aliasing at
#: the saddle (measured on rendered boards: corner RMS 0.035 -> 0.015 px, principal point
#: errors over 6 board sets from up to 0.93 px down to 0.38 px)
SUBPIX_BLUR_SIGMA = 1.5


@dataclass
class Calibration:
    camera: Camera
    rms_px: float
    per_image_px: dict  # image name -> RMS reprojection error, px
    rejected: dict  # image name -> why it was not used
    residuals_px: dict = field(default_factory=dict)  # image name -> (n, 2) observed - projected

    def to_json(self) -> dict:
        return {"camera": self.camera.to_json(), "rms_px": self.rms_px, "per_image_px": self.per_image_px,
                "rejected": self.rejected}


def detect_corners(gray: np.ndarray, board: Board):
    """Inner corners (n, 2) float32 pixels, refined to sub-pixel, or None."""
    import cv2

    flags = cv2.CALIB_CB_ADAPTIVE_THRESH + cv2.CALIB_CB_NORMALIZE_IMAGE
    ok, corners = cv2.findChessboardCorners(gray, (board.cols, board.rows), flags=flags)
    if not ok:
        return None
    crit = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_MAX_ITER, SUBPIX_CRITERIA[1], SUBPIX_CRITERIA[2])
    smooth = cv2.GaussianBlur(gray, (0, 0), SUBPIX_BLUR_SIGMA)
    corners = cv2.cornerSubPix(smooth, corners, (SUBPIX_WIN, SUBPIX_WIN), (-1, -1), crit)
    return corners.reshape(-1, 2)


def _orient_like_board(corners: np.ndarray, board: Board) -> np.ndarray:
    """findChessboardCorners may start from either end of a symmetric pattern: keep the
    order whose first corner is nearest the image's top-left (one convention for all views)."""
    return corners[::-1].copy() if corners[-1].sum() < corners[0].sum() else corners


#: distortion models: "radial" (k1, k2, k3; p1 = p2 = 0, the default: tangential terms
#: trade with the principal point, measured 5 of 6 synthetic sessions within 0.5 px against
#: 3 of 6 with them) and "full" (k1, k2, p1, p2, k3)
MODELS = ("radial", "full")


def calibrate_images(images: dict, board: Board, model: str = "radial", progress=None) -> Calibration:
    """images : name -> grey array. Returns the calibration; raises ValueError with a clear
    message for mixed sizes, fewer than 3 usable views or no board at all."""
    import cv2

    if model not in MODELS:
        raise ValueError(f"distortion model must be one of {MODELS}, got {model!r}")

    sizes = {name: img.shape[:2] for name, img in images.items()}
    if len(set(sizes.values())) > 1:
        listing = ", ".join(f"{n}: {s[1]}x{s[0]}" for n, s in list(sizes.items())[:4])
        raise ValueError(f"images of mixed sizes ({listing}, ...): calibrate one camera at a time")
    obj, pts, names, rejected = [], [], [], {}
    objp = board.corners_B().astype(np.float32)
    for name, img in images.items():
        c = detect_corners(img, board)
        if progress:
            progress()
        if c is None:
            rejected[name] = f"no {board.cols} x {board.rows} chessboard found"
            continue
        obj.append(objp)
        pts.append(_orient_like_board(c, board).astype(np.float32))
        names.append(name)
    if not names:
        raise ValueError(f"no {board.cols} x {board.rows} chessboard found in any of the {len(images)} images")
    if len(names) < 3:
        raise ValueError(f"only {len(names)} usable view(s) of the board; calibration needs at least 3")
    h, w = next(iter(sizes.values()))
    flags = cv2.CALIB_ZERO_TANGENT_DIST if model == "radial" else 0
    rms, K, dist, rvecs, tvecs = cv2.calibrateCamera(obj, pts, (w, h), None, None, flags=flags)
    per, resid = {}, {}
    for name, o, p, r, t in zip(names, obj, pts, rvecs, tvecs):
        proj, _ = cv2.projectPoints(o, r, t, K, dist)
        d = p - proj.reshape(-1, 2)
        resid[name] = d
        per[name] = float(np.sqrt(np.mean(np.sum(d * d, axis=1))))
    cam = Camera((w, h), K, np.asarray(dist, float).ravel()[:5])
    return Calibration(cam, float(rms), per, rejected, resid)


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
    a.set_title(f"reprojection residuals, RMS {cal.rms_px:.3f} px")
    names = list(cal.per_image_px)
    b.bar(range(len(names)), [cal.per_image_px[n] for n in names])
    b.set_xticks(range(len(names)), [Path(n).name for n in names], rotation=70, fontsize=6)
    b.set_ylabel("RMS (px)")
    b.set_title("per view")
    fig.tight_layout()
    return figure_png(fig)
