"""The choices a calibration makes by evidence, on the user's own views: which views to use,
the distortion model and the corner refinement.

- views that are copies of another (every point within ``DUPLICATE_PX`` of it) are left
  out, the first of each kept, each with its reason;
- views whose reprojection error stands out (``OUTLIER_FACTOR`` times the median, and above
  ``OUTLIER_FLOOR_PX``) are left out, each with its reason;
- the model and the refinement by held-out reprojection error: the views are split into
  folds, each fold's views are left out of the fit, their poses fitted alone through the
  intrinsics of the others, and their corners' residuals summed. A richer model is kept
  only if it lowers that error by more than ``SIGNIFICANCE`` standard errors (paired over
  the views); the tangential terms also where a full fit shows them beyond ``TANGENTIAL_CHI2``;
- the uncertainty of that choice (``model_choice_covariance``): where the radial model is
  chosen, the stated covariance of its parameters also covers the full model's answer.

Board points ``obj`` are (n, 3) metres in the board's frame B, image points ``pts`` (n, 2) px;
lists hold one array per view.
"""

from __future__ import annotations

import numpy as np

from ibs_force.calib.fit import MODEL_PARAMS, MODELS, _Fit, _fit, _project, intrinsics_covariance
from ibs_force.estimator.camera import INTRINSIC_NAMES

#: folds of the held-out error (at most one per view)
HELD_OUT_FOLDS = 5
#: the tangential terms are also kept when a full fit shows them beyond this chi-square
#: (2 degrees of freedom: a lens without them exceeds it with probability exp(-TANGENTIAL_CHI2 / 2)):
#: noisy corners (ChArUco) hide them from the held-out error, yet leaving them out moves
#: the principal point by several sigma, because the principal point trades with them at
#: nearly no cost in reprojection
TANGENTIAL_CHI2 = 11.8
#: Akaike's charge per fitted parameter (in -2 log-likelihood) when the radial and the full
#: model are weighted by their evidence (``full_model_weight``), and the tangential terms' count
AKAIKE_PENALTY = 2.0
TANGENTIAL_DOF = 2
#: a richer model must lower the held-out squared error by this many standard errors;
#: the rational one must also lower the full model's held-out RMS by RATIONAL_GAIN (its
#: k1 ... k6 trade with each other and extrapolate wildly beyond the views, so a small
#: gain in the views does not pay for them). No such share for the tangential terms: a
#: small gain there can be a principal point off by several sigma (see TANGENTIAL_CHI2)
SIGNIFICANCE = 2.0
RATIONAL_GAIN = 0.03
#: a view is an outlier if its RMS exceeds this many times the median view's and the floor
OUTLIER_FACTOR = 3.0
OUTLIER_FLOOR_PX = 0.1
#: px: two views are copies of one when every point of each lies within this of one of
#: the other's (their Hausdorff distance): the corner finder's own scatter is a few tenths
#: of a pixel at most on a blurred, noisy view, while a board moved or turned between two
#: shots moves its corners by tens of pixels. Copies (one file twice, frames of a still
#: board) show one pose, whose noise the fit would count as independent evidence of it
DUPLICATE_PX = 1.0


def outlier_views(per_view_px: dict) -> dict:
    """The views whose reprojection error stands out, and why.

    Parameters
    ----------
    per_view_px : dict
        View name -> its RMS reprojection error (px) in a fit of all the views.

    Returns
    -------
    dict
        View name -> the reason it is left out, for views over OUTLIER_FACTOR times the
        median and over OUTLIER_FLOOR_PX; in the order of ``per_view_px``.
    """
    per = np.array(list(per_view_px.values()))
    median = np.median(per)
    limit = max(OUTLIER_FACTOR * float(median), OUTLIER_FLOOR_PX)
    return {
        n: (
            f"reprojection error {e:.3f} px, over {OUTLIER_FACTOR:g} times the median view's "
            f"({median:.3f} px): a moved board, blur or a wrong detection"
        )
        for n, e in zip(per_view_px, per)
        if e > limit
    }


def duplicate_views(pts: dict) -> dict:
    """The views that are copies of an earlier one (``DUPLICATE_PX``), and why.

    Parameters
    ----------
    pts : dict
        View name -> its points (n, 2) px, in the order the views were given.

    Returns
    -------
    dict
        View name -> the reason it is left out, for each view whose points lie within
        DUPLICATE_PX of an earlier kept view's (both ways); the first of each group is kept.
    """
    from scipy.spatial import cKDTree

    kept, out = [], {}
    for name, uv in pts.items():
        uv = np.asarray(uv, float).reshape(-1, 2)
        box = np.r_[uv.min(axis=0), uv.max(axis=0)]
        for other, uv_o, box_o, tree_o in kept:
            # a Hausdorff distance within DUPLICATE_PX moves no corner of the boxes by more
            if np.max(np.abs(box - box_o)) > DUPLICATE_PX:
                continue
            d = max(float(np.max(tree_o.query(uv)[0])), float(np.max(cKDTree(uv).query(uv_o)[0])))
            if d <= DUPLICATE_PX:
                out[name] = (
                    f"a copy of {other}: every point lies within {d:.2g} px of that view's (under "
                    f"{DUPLICATE_PX:g} px): the same view adds no information"
                )
                break
        else:
            kept.append((name, uv, box, cKDTree(uv)))
    return out


def held_out_sq_px(obj: list, pts: list, size: tuple, model: str, folds: int = HELD_OUT_FOLDS) -> np.ndarray:
    """Each view's squared reprojection error when it is left out of the fit.

    The intrinsics from the other folds' views, the view's pose fitted to its own corners
    alone (solvePnP).

    Parameters
    ----------
    obj, pts : list
        Per view, board points (n, 3) metres in B and image points (n, 2) px.
    size : tuple
        (w, h) px.
    model : str
        The distortion model (MODELS).
    folds : int
        Folds (at most one per view): view i is in fold i mod folds.

    Returns
    -------
    np.ndarray
        (n_views,) px^2: the sum of squared residuals of each view's points (inf where its
        pose could not be fitted).
    """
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
    """The simplest model whose held-out squared error is not worse than the best's by more
    than SIGNIFICANCE standard errors (the rational model: and that lowers the full model's
    held-out RMS by more than RATIONAL_GAIN).

    Parameters
    ----------
    held_out : dict
        Model (MODELS) -> (n_views,) px^2, from ``held_out_sq_px``.

    Returns
    -------
    str
        The model chosen.
    """
    held_out = dict(held_out)
    if (
        "rational" in held_out
        and "full" in held_out
        and np.sqrt(np.sum(held_out["full"]) / np.sum(held_out["rational"])) <= 1 + RATIONAL_GAIN
    ):
        del held_out["rational"]
    best = min(held_out, key=lambda m: float(np.sum(held_out[m])))
    for m in MODELS:
        if m not in held_out:
            continue
        d = held_out[m] - held_out[best]
        if m == best or float(np.mean(d)) <= SIGNIFICANCE * float(np.std(d, ddof=1)) / np.sqrt(len(d)):
            return m
    return best


def tangential_chi2(obj: list, pts: list, fit: _Fit, cov: np.ndarray | None = None) -> float:
    """How strongly a full-model fit shows tangential distortion: p^T cov_p^-1 p for
    p = (p1, p2) and their 2 x 2 covariance (chi-square with 2 degrees of freedom where
    the lens has none).

    Parameters
    ----------
    obj, pts : list
        Per view, board points (n, 3) metres in B and image points (n, 2) px.
    fit : _Fit
        A full-model fit of those views.
    cov : np.ndarray or None
        Its ``intrinsics_covariance`` (computed here when None).

    Returns
    -------
    float
        The chi-square (dimensionless).
    """
    cov = intrinsics_covariance(obj, pts, fit, "full") if cov is None else cov
    i = [INTRINSIC_NAMES.index("p1"), INTRINSIC_NAMES.index("p2")]
    p = fit.dist[[2, 3]]
    return float(p @ np.linalg.solve(cov[np.ix_(i, i)], p))


def choose_model_and_refinement(obj: list, pts_by_refinement: dict, size: tuple, models: tuple):
    """The distortion model and corner refinement of least held-out error.

    For each refinement, ``choose_model`` on its held-out errors (the radial model turned
    to the full one where a full fit's ``tangential_chi2`` exceeds TANGENTIAL_CHI2); then
    the refinement whose chosen model's held-out RMS is lowest.

    Parameters
    ----------
    obj : list
        Per view, board points (n, 3) metres in B.
    pts_by_refinement : dict
        Refinement -> per view, image points (n, 2) px; the first refinement wins ties.
    size : tuple
        (w, h) px.
    models : tuple
        The models to choose among (of MODELS).

    Returns
    -------
    tuple
        (model, refinement, evidence: (model, refinement) -> held-out RMS reprojection
        error px, the chosen refinement's tangential chi-square or None where it was not
        computed).
    """
    n_points = sum(len(o) for o in obj)
    evidence, chosen, chi2 = {}, {}, {}
    for r, view_pts in pts_by_refinement.items():
        held = {m: held_out_sq_px(obj, view_pts, size, m) for m in models}
        for m in models:
            evidence[(m, r)] = float(np.sqrt(np.sum(held[m]) / n_points))
        chosen[r] = choose_model(held)
        if chosen[r] == "radial" and "full" in models:
            chi2[r] = tangential_chi2(obj, view_pts, _fit(obj, view_pts, size, "full"))
            if chi2[r] > TANGENTIAL_CHI2:
                chosen[r] = "full"
    refinement = min(pts_by_refinement, key=lambda r: evidence[(chosen[r], r)])
    return chosen[refinement], refinement, evidence, chi2.get(refinement)


def full_model_weight(chi2: float) -> float:
    """The full model's Akaike weight against the radial one's, from the tangential chi-square.

    The chi-square of (p1, p2) is (to first order) the drop in -2 log-likelihood the two
    tangential terms buy; Akaike's criterion charges AKAIKE_PENALTY per parameter, so the
    full model's weight is 1 / (1 + exp((AKAIKE_PENALTY * TANGENTIAL_DOF - chi2) / 2)).

    Parameters
    ----------
    chi2 : float
        ``tangential_chi2`` of a full fit (dimensionless).

    Returns
    -------
    float
        The weight, 0 to 1 (dimensionless).
    """
    return float(1.0 / (1.0 + np.exp(0.5 * (AKAIKE_PENALTY * TANGENTIAL_DOF - chi2))))


def model_choice_covariance(
    radial: np.ndarray, cov_radial: np.ndarray, full: np.ndarray, cov_full: np.ndarray, chi2: float
) -> np.ndarray:
    """The radial model's covariance grown by the uncertainty of choosing it over the full one.

    The radial model is kept (its estimate is the camera's), but the views may hold
    tangential distortion the chi-square test did not keep: the principal point trades with
    p1, p2 at nearly no cost in reprojection, so leaving them out can move cx, cy by many of
    the radial model's own sigmas while its covariance, conditional on the model being
    right, does not know it. The stated covariance is therefore the expected squared error
    of the radial estimate over both models weighted by their evidence (Akaike weights,
    ``full_model_weight``; the model-averaged, "unconditional" variance of Buckland et al.
    1997 and Burnham & Anderson 2002, taken about the estimate kept rather than the
    average):

        C = (1 - w) C_radial + w (C_full + d d^T),  d = full - radial,

    on the radial model's parameters (fx, fy, cx, cy, k1, k2, k3). Where the lens has no
    tangential terms, w is small (0.12 at chi2 = 0, 0.27 at its mean, 2) and d is the full model's own scatter
    about the radial one, so C grows by a share of C_full - C_radial; where the chi-square
    is near TANGENTIAL_CHI2, w is near 1 and C covers the full model's answer with its own
    sigma. A convex sum of covariances, C is positive semi-definite. Against a full fit of
    the same views every shared parameter lies within 2 combined sigmas (sqrt(C_ii +
    C_full_ii)): C_ii >= w (C_full_ii + d_i^2) settles it for w >= 1/4, and below that
    (chi2 < 4 - 2 ln 3) d_i^2 <= chi2 (C_full - C_radial)_ii (nested least squares, to first
    order) does. What C does not cover in full is tangential distortion the views hide
    below their noise: a small chi-square gives a small w, as it should where the views
    cannot tell the models apart. p1, p2 stay fixed at zero with zero variance (the camera
    file's distortion is the radial model's); their effect on the image is what moves the
    shared parameters, which C now covers. The rational model is not averaged in: its
    k4 ... k6 trade with k1 ... k3 and extrapolate beyond the views (RATIONAL_GAIN), so its
    spread would state the trade, not the lens.

    Parameters
    ----------
    radial, full : np.ndarray
        (9,) fx, fy, cx, cy (px), k1, k2, p1, p2, k3 of a radial and a full fit of the same
        views (INTRINSIC_NAMES' order).
    cov_radial, cov_full : np.ndarray
        (9, 9) their ``intrinsics_covariance``.
    chi2 : float
        The full fit's ``tangential_chi2``.

    Returns
    -------
    np.ndarray
        (9, 9) the stated covariance, px and dimensionless; the rows and columns of p1, p2
        as in ``cov_radial`` (zero).
    """
    names = INTRINSIC_NAMES[: len(radial)]
    s = np.array([n in MODEL_PARAMS["radial"] for n in names])
    w = full_model_weight(chi2)
    d = (np.asarray(full, float) - np.asarray(radial, float))[s]
    out = np.array(cov_radial, float)
    out[np.ix_(s, s)] = (1.0 - w) * out[np.ix_(s, s)] + w * (np.asarray(cov_full, float)[np.ix_(s, s)] + np.outer(d, d))
    return 0.5 * (out + out.T)
