"""Board images (chessboard, circle grid, ChArUco) -> intrinsics, distortion and their covariance
(OpenCV) -> the camera file.

The stages: each view's points (``corners``), the views whose error stands out left out, the
distortion model and corner refinement chosen by held-out error (``selection``), the final
fit and the intrinsics' covariance (``fit``): the Gauss-Newton normal matrix of every corner's
residual in every parameter (intrinsics and each view's pose), the views' poses eliminated
(Schur complement), scaled by the residual variance. Where "auto" chose the radial model, that
covariance also covers the choice (``selection.model_choice_covariance``): the estimate stays
the radial model's, its stated uncertainty grows by the full model's answer weighted by its
evidence. A model forced by the caller is taken as right: its own covariance alone.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field

import numpy as np

from ibs_force.calib.board import CIRCLE_RADIUS, Board
from ibs_force.calib.corners import CHARUCO_MIN_CORNERS, REFINEMENTS, board_points_px, find_board
from ibs_force.calib.fit import (
    MODEL_PARAMS,
    MODELS,
    _fit,
    _residuals,
    _rms,
    circle_centroid_bias_px,
    intrinsics_covariance,
)
from ibs_force.calib.selection import (
    DUPLICATE_PX,
    choose_model_and_refinement,
    duplicate_views,
    full_model_weight,
    model_choice_covariance,
    outlier_views,
    tangential_chi2,
)
from ibs_force.estimator.camera import INTRINSIC_NAMES, Camera, camera_bytes

#: the fewest usable views a calibration takes
MIN_VIEWS = 3
#: what a non-chessboard pattern's points are, in place of a refinement: circle centres, and
#: ChArUco corners refined by OpenCV in windows clear of the markers
AS_FOUND = {"acircles": "blob centres", "charuco": "OpenCV's"}
#: the calibration says in one line that the model choice widened the sigmas when it adds
#: more than this share to any parameter's own sigma
MODEL_CHOICE_NOTE_SHARE = 0.2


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
    duplicates : view name -> why it was not used: a copy of another view
    (``selection.duplicate_views``).
    model_choice_std : where "auto" chose the radial model, parameter name -> the share of
    its stated sigma the choice adds (in quadrature: sqrt(stated^2 - own^2), px or
    dimensionless); empty otherwise.
    own_std : name -> the chosen model's own sigma (the covariance conditional on the
    model), where model_choice_std is given.
    full_model_weight : the full model's evidence weight in that covariance, or None.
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
    duplicates: dict = field(default_factory=dict)
    model_choice_std: dict = field(default_factory=dict)
    own_std: dict = field(default_factory=dict)
    full_model_weight: float | None = None

    def std(self) -> dict:
        """Parameter name -> 1-sigma, for the parameters the model fits."""
        s = self.camera.intrinsics_std
        return {n: float(v) for n, v in zip(INTRINSIC_NAMES, s) if n in MODEL_PARAMS[self.model]}

    def model_choice_note(self) -> str | None:
        """One line where the model choice adds more than MODEL_CHOICE_NOTE_SHARE to any
        parameter's sigma, else None."""
        grown = {
            n: self.std()[n] / s - 1
            for n, s in self.own_std.items()
            if s > 0 and self.std()[n] > (1 + MODEL_CHOICE_NOTE_SHARE) * s
        }
        if not grown:
            return None
        worst = max(grown, key=grown.get)
        return (
            f"the sigmas include the model choice's uncertainty (full model's evidence weight "
            f"{self.full_model_weight:.2f}): it widens {', '.join(grown)} by over {MODEL_CHOICE_NOTE_SHARE:.0%}, "
            f"{worst} by {grown[worst]:.0%}"
        )

    def camera_file_bytes(self) -> bytes:
        """The camera file's text: the camera's (``camera_bytes``), with ``model_choice_std``
        (name -> sigma share) where the model choice widened the covariance."""
        if not self.model_choice_std:
            return camera_bytes(self.camera)
        d = self.camera.to_json()
        d["model_choice_std"] = self.model_choice_std
        return (json.dumps(d, indent=2) + "\n").encode()

    def to_json(self) -> dict:
        return {
            "camera": self.camera.to_json(),
            "rms_px": self.rms_px,
            "per_image_px": self.per_image_px,
            "rejected": self.rejected,
            "model": self.model,
            "refinement": self.refinement,
            "std": self.std(),
            "held_out_rms_px": [{"model": m, "refinement": r, "rms_px": v} for (m, r), v in self.evidence.items()],
            "tangential_chi2": self.tangential_chi2,
            "duplicates": self.duplicates,
            "model_choice_std": self.model_choice_std,
            "own_std": self.own_std,
            "full_model_weight": self.full_model_weight,
            "model_choice_note": self.model_choice_note(),
        }


def calibrate_images(
    images: dict, board: Board, model: str = "auto", refinement: str = "auto", progress=None
) -> Calibration:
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
        (or distinct ones: copies of a view are left out, ``Calibration.duplicates``) or
        no board at all.
    """
    _check_choices(model, refinement)
    size = _image_size(images)
    refinements = (AS_FOUND[board.pattern],) if board.pattern in AS_FOUND else _refinements(refinement)
    objs, pts, rejected = _find_views(images, board, refinements, progress)
    _need_views(objs)
    duplicates = duplicate_views({n: pts[refinements[0]][n] for n in objs})
    objs = {n: o for n, o in objs.items() if n not in duplicates}
    _need_distinct(objs, duplicates)
    # views whose reprojection error stands out, from a first fit (the first refinement,
    # the full model)
    first_model = "full" if model == "auto" else model
    rejected.update(_outliers(objs, pts[refinements[0]], size, first_model))
    names = [n for n in objs if n not in rejected]
    _need_views(names)
    obj = [objs[n] for n in names]
    views = {r: [pts[r][n] for n in names] for r in refinements}
    raw = views[refinements[0]]
    if board.pattern == "acircles":  # circle centroids to centres, by the first fit
        views[refinements[0]] = _recentred(obj, raw, raw, size, first_model, board)
    models = MODELS if model == "auto" else (model,)
    if len(models) > 1 or len(refinements) > 1:
        model_used, refinement_used, evidence, chi2 = choose_model_and_refinement(obj, views, size, models)
    else:
        model_used, refinement_used, evidence, chi2 = models[0], refinements[0], {}, None
    used = views[refinement_used]
    if board.pattern == "acircles":  # once more, through a fit of the chosen model
        used = _recentred(obj, raw, used, size, model_used, board)
    fit = _fit(obj, used, size, model_used)
    cov = intrinsics_covariance(obj, used, fit, model_used)
    resid = dict(zip(names, _residuals(obj, used, fit)))
    per = {n: _rms(d) for n, d in resid.items()}
    cam = Camera(size, fit.K, fit.dist, intrinsics_cov=cov)
    cal = Calibration(cam, fit.rms_px, per, rejected, resid, model_used, refinement_used, evidence, chi2, duplicates)
    return _with_model_choice(cal, obj, used, fit) if model == "auto" and model_used == "radial" else cal


def _with_model_choice(cal: Calibration, obj: list, pts: list, fit) -> Calibration:
    """``cal`` (the radial model chosen by "auto") with its covariance grown by the model
    choice (``model_choice_covariance``, against a full fit of the same points ``pts``), and
    the choice's share of each sigma; its K and dist as they are."""
    full = _fit(obj, pts, cal.camera.image_size, "full")
    cov_full = intrinsics_covariance(obj, pts, full, "full")
    chi2 = tangential_chi2(obj, pts, full, cov_full)
    own_cov = cal.camera.intrinsics_cov
    cov = model_choice_covariance(fit.intrinsics, own_cov, full.intrinsics, cov_full, chi2)
    cal.camera = Camera(cal.camera.image_size, cal.camera.K, cal.camera.dist, intrinsics_cov=cov)
    own, stated = np.sqrt(np.clip(np.diag(own_cov), 0.0, None)), cal.camera.intrinsics_std
    shared = [(i, n) for i, n in enumerate(INTRINSIC_NAMES[: len(own)]) if n in MODEL_PARAMS["radial"]]
    cal.own_std = {n: float(own[i]) for i, n in shared}
    cal.model_choice_std = {n: float(np.sqrt(max(stated[i] ** 2 - own[i] ** 2, 0.0))) for i, n in shared}
    cal.full_model_weight = full_model_weight(chi2)
    return cal


def _check_choices(model: str, refinement: str) -> None:
    if model != "auto" and model not in MODELS:
        raise ValueError(f"distortion model must be auto or one of {MODELS}, got {model!r}")
    if refinement != "auto" and refinement not in REFINEMENTS:
        raise ValueError(f"corner refinement must be auto or one of {REFINEMENTS}, got {refinement!r}")


def _image_size(images: dict) -> tuple:
    """The views' one size (w, h) px; ValueError for mixed sizes."""
    sizes = {name: img.shape[:2] for name, img in images.items()}
    if len(set(sizes.values())) > 1:
        listing = ", ".join(f"{n}: {s[1]}x{s[0]}" for n, s in list(sizes.items())[:4])
        raise ValueError(f"images of mixed sizes ({listing}, ...): calibrate one camera at a time")
    h, w = next(iter(sizes.values()))
    return (w, h)


def _refinements(refinement: str) -> tuple:
    """A chessboard's refinements to compare: all for "auto", else the one asked for."""
    return REFINEMENTS if refinement == "auto" else (refinement,)


def _find_views(images: dict, board: Board, refinements: tuple, progress):
    """Each view's points: (objs: name -> obj_B (n, 3) metres, pts: refinement -> name ->
    uv_px (n, 2) float32 px, rejected: name -> why), for the views where the board is
    found; ValueError where it is found in none."""
    pts = {r: {} for r in refinements}
    objs, rejected = {}, {}
    for name, img in images.items():
        found = find_board(img, board)
        if progress:
            progress()
        if found is None:
            rejected[name] = f"no {board.what} found" + (
                f" (a view needs {CHARUCO_MIN_CORNERS} of its corners)" if board.pattern == "charuco" else ""
            )
            continue
        objs[name], c = found
        for r in refinements:
            pts[r][name] = board_points_px(img, board, c, r)
    if not objs:
        raise ValueError(f"no {board.what} found in any of the {len(images)} images")
    return objs, pts, rejected


def _outliers(objs: dict, pts: dict, size: tuple, model: str) -> dict:
    """``outlier_views`` of a fit of all the views (name -> points (n, 2) px) in ``model``."""
    names = list(objs)
    obj = [objs[n] for n in names]
    view_pts = [pts[n] for n in names]
    fit = _fit(obj, view_pts, size, model)
    return outlier_views({n: _rms(d) for n, d in zip(names, _residuals(obj, view_pts, fit))})


def _recentred(obj: list, raw: list, current: list, size: tuple, model: str, board: Board) -> list:
    """Circle centres (per view (n, 2) float32 px): the blob centroids ``raw`` less their
    centroid bias through a fit of the ``current`` centres in ``model``."""
    fit = _fit(obj, current, size, model)
    bias = circle_centroid_bias_px(obj, fit, CIRCLE_RADIUS * board.square)
    return [(c - b).astype(np.float32) for c, b in zip(raw, bias)]


def _need_distinct(objs: dict, duplicates: dict) -> None:
    """ValueError unless MIN_VIEWS views remain once the copies ``duplicates`` are out."""
    if duplicates and len(objs) < MIN_VIEWS:
        raise ValueError(
            f"only {len(objs)} distinct view(s) of the board among {len(objs) + len(duplicates)} "
            f"({len(duplicates)} are copies of another view: every corner within {DUPLICATE_PX:g} px of it); "
            f"calibration needs at least {MIN_VIEWS} distinct views"
        )


def _need_views(names) -> None:
    if len(names) < MIN_VIEWS:
        raise ValueError(f"only {len(names)} usable view(s) of the board; calibration needs at least {MIN_VIEWS}")
