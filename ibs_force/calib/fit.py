"""OpenCV's camera fit of board views: intrinsics, distortion and each view's pose; the
projection through a fit, its residuals, the intrinsics' least-squares covariance, and the bias
of a circle's centroid.

Board points ``obj`` are (n, 3) metres in the board's frame B, image points ``pts`` (n, 2) px
(pixel centres at integers); lists hold one array per view.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ibs_force.estimator.camera import INTRINSIC_NAMES

#: distortion models, simplest first, and the parameters each fits (of INTRINSIC_NAMES)
MODELS = ("radial", "full", "rational")
MODEL_PARAMS = {
    "radial": ("fx", "fy", "cx", "cy", "k1", "k2", "k3"),
    "full": ("fx", "fy", "cx", "cy", "k1", "k2", "p1", "p2", "k3"),
    "rational": INTRINSIC_NAMES,
}
#: polygon sides of a circle's outline when its image's centroid is predicted
CIRCLE_OUTLINE_SIDES = 64


def _flags(model: str) -> int:
    """cv2.calibrateCamera's flags for a distortion model (MODELS)."""
    import cv2

    return {"radial": cv2.CALIB_ZERO_TANGENT_DIST, "full": 0, "rational": cv2.CALIB_RATIONAL_MODEL}[model]


@dataclass
class _Fit:
    """A camera fit: K (3, 3) px, dist (5,) or (8,) (OpenCV's order), each view's pose
    (rvecs, tvecs: OpenCV's board-to-camera rotation vector and translation, metres) and the
    RMS reprojection error, px."""

    K: np.ndarray
    dist: np.ndarray  # (5,) or (8,)
    rvecs: list
    tvecs: list
    rms_px: float

    @property
    def intrinsics(self) -> np.ndarray:
        """(4 + len(dist),) fx, fy, cx, cy (px), *dist: in the order of INTRINSIC_NAMES."""
        return np.r_[self.K[0, 0], self.K[1, 1], self.K[0, 2], self.K[1, 2], self.dist]


def _fit(obj: list, pts: list, size: tuple, model: str) -> _Fit:
    """cv2.calibrateCamera on views ``obj``, ``pts`` of an image ``size`` (w, h) px, with a
    distortion ``model`` (MODELS)."""
    import cv2

    rms, K, dist, rvecs, tvecs = cv2.calibrateCamera(obj, pts, size, None, None, flags=_flags(model))
    n = 8 if model == "rational" else 5
    return _Fit(K, np.asarray(dist, float).ravel()[:n], list(rvecs), list(tvecs), float(rms))


def _project(o: np.ndarray, rvec, tvec, K, dist, jacobian: bool = False):
    """Board points o (n, 3) metres in B -> image points (n, 2) px; with ``jacobian``, also
    cv2.projectPoints' Jacobian (2 n, 6 + 4 + len(dist)): rvec, tvec, fx, fy, cx, cy, dist."""
    import cv2

    uv, J = cv2.projectPoints(o.astype(np.float64), rvec, tvec, K, dist)
    return (uv.reshape(-1, 2), J) if jacobian else uv.reshape(-1, 2)


def _residuals(obj: list, pts: list, fit: _Fit) -> list:
    """Per view, observed - projected points (n, 2) px."""
    return [p - _project(o, r, t, fit.K, fit.dist) for o, p, r, t in zip(obj, pts, fit.rvecs, fit.tvecs)]


def _rms(d: np.ndarray) -> float:
    """The RMS length (px) of residuals d (n, 2) px."""
    return float(np.sqrt(np.mean(np.sum(d * d, axis=1))))


def intrinsics_covariance(obj: list, pts: list, fit: _Fit, model: str) -> np.ndarray:
    """The intrinsics' covariance from the least-squares fit.

    sigma^2 (J^T J)^-1 over every corner of every view, each view's pose eliminated by its
    Schur complement; sigma^2 the residual variance per coordinate.

    Parameters
    ----------
    obj, pts : list
        Per view, board points (n, 3) metres in B and image points (n, 2) px.
    fit : _Fit
        The fit of those views.
    model : str
        The distortion model fitted (MODELS): which parameters are free.

    Returns
    -------
    np.ndarray
        (4 + len(dist), 4 + len(dist)) covariance of (fx, fy, cx, cy, *dist), px and
        dimensionless. Rows and columns of parameters the model fixes are zero.
    """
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
        Ji = J[:, 6 : 6 + len(names)][:, free]  # fx, fy, cx, cy, dist
        C = Je.T @ Je
        B = Ji.T @ Je
        S += Ji.T @ Ji - B @ np.linalg.solve(C, B.T)
    dof = n_res - m - 6 * len(obj)
    sigma2 = ss / max(dof, 1)
    cov = np.zeros((len(names), len(names)))
    cov[np.ix_(free, free)] = sigma2 * np.linalg.inv(S)
    return 0.5 * (cov + cov.T)


def circle_centroid_bias_px(obj: list, fit: _Fit, radius: float) -> list:
    """Where the centroid of each circle's image lies from the image of its centre.

    A tilted circle's image is not centred on its centre's image (perspective and
    distortion); a blob detector measures the centroid, so this is its bias.

    Parameters
    ----------
    obj : list
        Per view, the circles' centres (n, 3) metres in B.
    fit : _Fit
        The camera and the views' poses.
    radius : float
        The circles' radius, metres.

    Returns
    -------
    list
        Per view, (n, 2) px: centroid - centre's image.
    """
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
