"""Camera model and camera file (physics notes §6).

OpenCV pinhole: pixel (u, v) with integer values at pixel centres, K = [[fx, 0, cx],
[0, fy, cy], [0, 0, 1]], distortion (k1, k2, p1, p2, k3). Camera frame "cam": x right,
y down, z forward. ``R_T_from_cam`` and ``t_T_cam`` place it in T.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from functools import cached_property
from pathlib import Path

import numpy as np

from ibs_force.estimator.frames import check_ahead_of_apex, project_from_apex
from ibs_force.estimator.io import check_input_path

#: what a camera file may hold: fields of view (degrees), distortion coefficients. The widest
#: field is the one the pipeline is validated at (the study's cases rendered and estimated
#: through it, tests/test_hostile_cli.py): wider, the pinhole's obliquity and the cut cone's
#: shrinking image (fx tan alpha0 px across) put the estimate beyond its stated error
FOV_MIN_DEG = 0.01
FOV_MAX_DEG = 150.0
DIST_MAX = 1e4
#: a distortion is invertible across the image if undistorting and distorting again
#: returns every pixel to within this many pixels
DIST_ROUND_TRIP_PX = 0.01
CAMERA_FILE_MAX_BYTES = 1 << 20
#: distortion models a camera file may hold: (k1, k2, p1, p2, k3), or the rational model's
#: (k1, k2, p1, p2, k3, k4, k5, k6)
DIST_LENGTHS = (5, 8)
#: the intrinsic parameters, in the order of the covariance ``intrinsics_cov``
INTRINSIC_NAMES = ("fx", "fy", "cx", "cy", "k1", "k2", "p1", "p2", "k3", "k4", "k5", "k6")
#: a covariance's eigenvalues may dip below zero by this share of the largest (rounding)
COV_NEGATIVE_REL = 1e-9


@dataclass(frozen=True, eq=False)  # arrays inside: identity is the only equality that holds
class Camera:
    """image_size: (w, h) pixels. K: (3, 3). dist: (5,) k1, k2, p1, p2, k3, or (8,) with
    the rational model's k4, k5, k6. R_T_from_cam: (3, 3). t_T_cam: (3,) camera centre in
    T, metres. intrinsics_cov: None, or the calibration's covariance (4 + len(dist),) x
    (4 + len(dist)) of (fx, fy, cx, cy, *dist), px and unitless (rows of fixed parameters
    zero)."""

    image_size: tuple
    K: np.ndarray
    dist: np.ndarray = field(default_factory=lambda: np.zeros(5))
    R_T_from_cam: np.ndarray = field(default_factory=lambda: np.eye(3))
    t_T_cam: np.ndarray = field(default_factory=lambda: np.zeros(3))
    intrinsics_cov: np.ndarray | None = None

    def __post_init__(self) -> None:
        w, h = self.image_size
        object.__setattr__(self, "image_size", (int(w), int(h)))
        for name in ("K", "dist", "R_T_from_cam", "t_T_cam"):
            object.__setattr__(self, name, np.asarray(getattr(self, name), float))
        if self.intrinsics_cov is not None:
            object.__setattr__(self, "intrinsics_cov", np.asarray(self.intrinsics_cov, float))
        _check_camera(self)

    @property
    def width(self) -> int:
        return self.image_size[0]

    @property
    def height(self) -> int:
        return self.image_size[1]

    @cached_property  # the camera is frozen: its arrays are not to be changed in place
    def at_apex(self) -> bool:
        """True if the camera's centre is the beam's apex (within 1e-12 m)."""
        return bool(np.all(np.abs(self.t_T_cam) <= 1e-12))

    @cached_property
    def distorted(self) -> bool:
        """True if any distortion coefficient is non-zero."""
        return bool(np.any(self.dist != 0))

    @property
    def intrinsics_std(self) -> np.ndarray | None:
        """(4 + len(dist),) standard deviations of fx, fy, cx, cy, *dist, or None without a
        covariance."""
        if self.intrinsics_cov is None:
            return None
        return np.sqrt(np.clip(np.diag(self.intrinsics_cov), 0.0, None))

    @property
    def K_std(self) -> np.ndarray | None:
        """(3, 3) standard deviations of K's entries (px), or None without a covariance."""
        s = self.intrinsics_std
        return None if s is None else np.array([[s[0], 0.0, s[2]], [0.0, s[1], s[3]], [0.0, 0.0, 0.0]])

    @property
    def dist_std(self) -> np.ndarray | None:
        """Standard deviations of the distortion coefficients (like dist), or None."""
        s = self.intrinsics_std
        return None if s is None else s[4:]

    def with_intrinsics(self, p: np.ndarray) -> Camera:
        """The same camera with intrinsics p = (fx, fy, cx, cy, *dist) (its pose kept)."""
        K = np.array([[p[0], 0.0, p[2]], [0.0, p[1], p[3]], [0.0, 0.0, 1.0]])
        return Camera(self.image_size, K, np.asarray(p[4:], float), self.R_T_from_cam, self.t_T_cam)

    @property
    def intrinsics(self) -> np.ndarray:
        """(4 + len(dist),) fx, fy, cx, cy, *dist."""
        return np.r_[self.K[0, 0], self.K[1, 1], self.K[0, 2], self.K[1, 2], self.dist]

    def to_json(self) -> dict:
        d = {
            "image_size": list(self.image_size),
            "K": self.K.tolist(),
            "dist": self.dist.tolist(),
            "R_T_from_cam": self.R_T_from_cam.tolist(),
            "t_T_cam": self.t_T_cam.tolist(),
        }
        if self.intrinsics_cov is not None:
            d.update(
                K_std=self.K_std.tolist(), dist_std=self.dist_std.tolist(), intrinsics_cov=self.intrinsics_cov.tolist()
            )
        return d


def _check_camera(cam: Camera) -> None:
    w, h = cam.image_size
    if w < 2 or h < 2:
        raise ValueError(f"camera image_size must be at least 2 x 2 pixels, got {w} x {h}")
    if cam.K.shape != (3, 3) or not np.all(np.isfinite(cam.K)):
        raise ValueError("camera K must be a finite 3 x 3 matrix")
    fx, fy = cam.K[0, 0], cam.K[1, 1]
    if fx <= 0 or fy <= 0 or cam.K[0, 1] != 0 or cam.K[1, 0] != 0 or not np.allclose(cam.K[2], [0, 0, 1]):
        raise ValueError("camera K must be [[fx, 0, cx], [0, fy, cy], [0, 0, 1]] with fx, fy > 0")
    for name, f, n in (("fx", fx, w), ("fy", fy, h)):  # a field of view between FOV_MIN and FOV_MAX
        fov = 2 * math.degrees(math.atan(n / (2 * f)))
        if not FOV_MIN_DEG <= fov <= FOV_MAX_DEG:
            raise ValueError(
                f"camera {name} = {f:g} px gives a field of view of {fov:.3g} degrees over "
                f"{n} pixels; it must lie between {FOV_MIN_DEG:g} and {FOV_MAX_DEG:g} (the widest the pipeline "
                "is validated at)"
            )
    cx, cy = cam.K[0, 2], cam.K[1, 2]
    if not (-w <= cx <= 2 * w and -h <= cy <= 2 * h):
        raise ValueError(
            f"camera principal point ({cx:g}, {cy:g}) lies more than an image width or height "
            f"outside the {w} x {h} image"
        )
    if cam.dist.ndim != 1 or len(cam.dist) not in DIST_LENGTHS or not np.all(np.isfinite(cam.dist)):
        raise ValueError("camera dist must hold 5 finite numbers (k1, k2, p1, p2, k3) or 8 (with k4, k5, k6)")
    if np.any(np.abs(cam.dist) > DIST_MAX):
        raise ValueError(f"camera dist coefficients must lie within +-{DIST_MAX:g}, got {cam.dist.tolist()}")
    R = cam.R_T_from_cam
    if (
        R.shape != (3, 3)
        or not np.all(np.isfinite(R))
        or not np.allclose(R @ R.T, np.eye(3), atol=1e-6)
        or np.linalg.det(R) < 0
    ):
        raise ValueError("camera R_T_from_cam must be a 3 x 3 rotation matrix")
    if cam.t_T_cam.shape != (3,) or not np.all(np.isfinite(cam.t_T_cam)):
        raise ValueError("camera t_T_cam must hold 3 finite numbers (metres)")
    if cam.intrinsics_cov is not None:
        check_intrinsics_cov(cam.intrinsics_cov, len(cam.dist))


def check_intrinsics_cov(cov: np.ndarray, n_dist: int) -> None:
    """A covariance of (fx, fy, cx, cy, *dist): square of side 4 + n_dist, finite,
    symmetric, positive semi-definite. Raises ValueError."""
    m = 4 + n_dist
    if cov.shape != (m, m) or not np.all(np.isfinite(cov)):
        raise ValueError(
            f"camera intrinsics_cov must be a finite {m} x {m} matrix (fx, fy, cx, cy and the "
            f"{n_dist} distortion coefficients)"
        )
    scale = float(np.max(np.abs(cov))) or 1.0
    if not np.allclose(cov, cov.T, rtol=1e-9, atol=1e-12 * scale):
        raise ValueError("camera intrinsics_cov must be symmetric")
    if float(np.min(np.linalg.eigvalsh(cov))) < -COV_NEGATIVE_REL * scale:
        raise ValueError("camera intrinsics_cov must be positive semi-definite (a covariance)")


def intrinsics_sigma_deltas(cam: Camera) -> np.ndarray:
    """Steps (k, 4 + len(dist)) of the intrinsics p = (fx, fy, cx, cy, *dist) to one
    standard deviation along each principal axis of ``cam.intrinsics_cov``:
    sqrt(lambda_i) v_i for cov = V diag(lambda) V^T. For any smooth function g of the
    intrinsics, sum_i (g(p + delta_i) - g(p))^2 is its variance to first order. No rows
    without a covariance."""
    if cam.intrinsics_cov is None:
        return np.zeros((0, len(cam.intrinsics)))
    lam, V = np.linalg.eigh(cam.intrinsics_cov)
    keep = lam > COV_NEGATIVE_REL * max(float(lam.max()), 0.0)
    return (V[:, keep] * np.sqrt(lam[keep])).T


def distortion_warning(cam: Camera, n: int = 33) -> str | None:
    """A sentence if the camera's distortion cannot be inverted across its image (undistort
    then distort again misses an n x n grid of pixels, border included, by more than
    DIST_ROUND_TRIP_PX), else None."""
    if not cam.distorted:
        return None
    import cv2

    w, h = cam.image_size
    u, v = np.meshgrid(np.linspace(-0.5, w - 0.5, n), np.linspace(-0.5, h - 0.5, n))
    uv = np.c_[u.ravel(), v.ravel()]
    xy = cv2.undistortPoints(
        uv.reshape(-1, 1, 2), cam.K, cam.dist, criteria=(cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 40, 1e-12)
    ).reshape(-1, 2)
    back, _ = cv2.projectPoints(
        np.c_[xy, np.ones(len(xy))].reshape(-1, 1, 3), np.zeros(3), np.zeros(3), cam.K, cam.dist
    )
    miss = np.linalg.norm(back.reshape(-1, 2) - uv, axis=1)
    miss = np.where(np.isfinite(miss), miss, np.inf)
    k = int(np.argmax(miss))
    if miss[k] <= DIST_ROUND_TRIP_PX:
        return None
    return (
        f"the camera's distortion cannot be inverted across the image: at pixel ({uv[k, 0]:.0f}, {uv[k, 1]:.0f}) "
        f"undistorting and distorting again misses by {miss[k]:.3g} px; edges there are placed wrongly"
    )


def camera_from_fov(
    width: int,
    height: int,
    fov_deg: float,
    R_T_from_cam=None,
    t_T_cam=None,
    aspect: float = 1.0,
    principal_offset_px=(0.0, 0.0),
    dist=None,
) -> Camera:
    """Pinhole camera whose horizontal field of view is ``fov_deg`` (full angle).

    aspect: fy / fx (non-square pixels). principal_offset_px: (cx, cy) offset from the
    image centre, pixels.
    """
    if not (0 < fov_deg <= FOV_MAX_DEG and math.isfinite(fov_deg)):
        raise ValueError(
            f"field of view must lie in (0, {FOV_MAX_DEG:g}] degrees (the widest the pipeline is validated at), "
            f"got {fov_deg}"
        )
    fx = (width / 2) / math.tan(math.radians(fov_deg) / 2)
    cx = (width - 1) / 2 + principal_offset_px[0]
    cy = (height - 1) / 2 + principal_offset_px[1]
    K = np.array([[fx, 0.0, cx], [0.0, fx * aspect, cy], [0.0, 0.0, 1.0]])
    return Camera(
        (width, height),
        K,
        np.zeros(5) if dist is None else dist,
        np.eye(3) if R_T_from_cam is None else R_T_from_cam,
        np.zeros(3) if t_T_cam is None else t_T_cam,
    )


def load_camera(path: str | Path) -> Camera:
    """Read a camera file (JSON, physics notes §6). Raises ValueError with a clear message."""
    path = check_input_path(path, "camera file")
    if path.stat().st_size > CAMERA_FILE_MAX_BYTES:
        raise ValueError(f"camera file {path}: {path.stat().st_size} bytes, too large for a camera file")
    try:
        d = json.loads(path.read_text())
    except UnicodeDecodeError:
        raise ValueError(f"camera file {path} is not text (JSON)") from None
    except RecursionError:
        raise ValueError(f"camera file {path}: nested too deeply to be a camera file") from None
    except (OSError, json.JSONDecodeError) as exc:
        raise ValueError(f"camera file {path} is not valid JSON: {exc}") from None
    if not isinstance(d, dict):
        raise ValueError(f"camera file {path}: expected a JSON object")
    missing = [k for k in ("image_size", "K") if k not in d]
    if missing:
        raise ValueError(f"camera file {path}: missing {', '.join(missing)}")
    try:
        size = d["image_size"]
        if len(size) != 2 or any(float(s) != int(s) for s in size):
            raise ValueError
        arrays = {}
        n_dist = len(d["dist"]) if isinstance(d.get("dist"), list) and len(d["dist"]) in DIST_LENGTHS else 5
        for k, shape in (
            ("K", (3, 3)),
            ("dist", (n_dist,)),
            ("R_T_from_cam", (3, 3)),
            ("t_T_cam", (3,)),
            ("K_std", (3, 3)),
            ("dist_std", (n_dist,)),
            ("intrinsics_cov", (4 + n_dist,) * 2),
        ):
            if k in d:
                try:
                    a = np.asarray(d[k], dtype=float)
                except (ValueError, TypeError):
                    raise ValueError(f"{k} must be {' x '.join(map(str, shape))} numbers") from None
                if a.shape != shape:
                    raise ValueError(f"{k} must have shape {shape}, got {a.shape}")
                arrays[k] = a
        _covariance_from_file(arrays, n_dist)
    except ValueError as exc:
        msg = str(exc) or "image_size must be [width, height] in whole pixels"
        raise ValueError(f"camera file {path}: {msg}") from None
    except TypeError:
        raise ValueError(f"camera file {path}: entries must be numbers") from None
    try:
        return Camera((int(size[0]), int(size[1])), **arrays)
    except ValueError as exc:
        raise ValueError(f"camera file {path}: {exc}") from None


def _covariance_from_file(arrays: dict, n_dist: int) -> None:
    """A camera file's uncertainty: ``intrinsics_cov`` as it is, else the diagonal of
    ``K_std`` (fx, fy, cx, cy) and ``dist_std`` (zeros if absent); K_std and dist_std
    given with a covariance must be its diagonal's roots. Pops K_std and dist_std."""
    K_std, dist_std = arrays.pop("K_std", None), arrays.pop("dist_std", None)
    for name, a in (("K_std", K_std), ("dist_std", dist_std)):
        if a is not None and not (np.all(np.isfinite(a)) and np.all(a >= 0)):
            raise ValueError(f"{name} must hold finite standard deviations >= 0")
    if K_std is None and dist_std is None:
        return
    if K_std is None:
        raise ValueError("dist_std without K_std: give both (the calibration's standard deviations)")
    s = np.r_[K_std[0, 0], K_std[1, 1], K_std[0, 2], K_std[1, 2], np.zeros(n_dist) if dist_std is None else dist_std]
    if "intrinsics_cov" not in arrays:
        arrays["intrinsics_cov"] = np.diag(s**2)
        return
    s_cov = np.sqrt(np.clip(np.diag(arrays["intrinsics_cov"]), 0.0, None))
    if not np.allclose(s, s_cov, rtol=1e-6, atol=1e-12):
        raise ValueError("K_std and dist_std disagree with the diagonal of intrinsics_cov")


def camera_bytes(cam: Camera) -> bytes:
    """The camera file's text (JSON), encoded."""
    return (json.dumps(cam.to_json(), indent=2) + "\n").encode()


def save_camera(cam: Camera, path: str | Path) -> None:
    """Write a camera file whole or not at all."""
    from ibs_force.outputs import atomic_write

    atomic_write(path, camera_bytes(cam))


#: the inverse lens model's Newton steps at most, and the step (normalised units) that ends them
UNDISTORT_ITERATIONS = 20
UNDISTORT_TOL = 1e-13


def pixels_to_normalised(cam: Camera, uv_px: np.ndarray) -> np.ndarray:
    """Undistorted normalised image coordinates (x_n, y_n) (n, 2) of pixels uv_px (n, 2):
    the ray (x_n, y_n, 1) in the camera frame, z-depth 1."""
    uv = np.asarray(uv_px, float).reshape(-1, 2)
    K = cam.K
    if cam.distorted:  # Newton on OpenCV's model (UNDISTORT_TOL), faster than cv2.undistortPoints
        from ibs_force.estimator._camera_kernels import undistort_points

        return undistort_points(uv, K[0, 0], K[1, 1], K[0, 2], K[1, 2], cam.dist, UNDISTORT_ITERATIONS, UNDISTORT_TOL)
    return (uv - K[:2, 2]) * (1.0 / np.diag(K)[:2])


def pixels_to_f_plane(cam: Camera, uv_px: np.ndarray, f: float) -> np.ndarray:
    """Back-project pixels onto the thruster's plane z_T = f.

    uv_px : (n, 2) float, (u, v) pixels (OpenCV: integers at pixel centres).
    Returns xy_f (n, 2), metres on the f-plane of T. The camera must sit at the apex
    (its rotation is used exactly); distortion is undone point by point. A camera
    elsewhere needs the points' depths (``estimator.offset``).
    """
    if not cam.at_apex:
        raise ValueError(
            "a camera away from the beam's apex (t_T_cam != 0) needs the target's depth: "
            "give a depth image (--depth) or a range (--range)"
        )
    return normalised_to_f_plane(cam, pixels_to_normalised(cam, uv_px), f)


def normalised_to_f_plane(cam: Camera, xy_n: np.ndarray, f: float) -> np.ndarray:
    """Rays (x_n, y_n, 1) (n, 2) of a camera at the apex onto the plane z_T = f: xy_f
    (n, 2), metres."""
    R = cam.R_T_from_cam
    if np.array_equal(R, np.eye(3)):
        return f * xy_n
    ray_T = xy_n @ R[:, :2].T + R[:, 2]
    check_ahead_of_apex(ray_T, "the camera looks away from the beam: part of its image")
    return project_from_apex(ray_T, f)


def f_plane_to_normalised(cam: Camera, xy_f: np.ndarray, f: float) -> np.ndarray:
    """The inverse of ``normalised_to_f_plane``: rays (x_n, y_n) (n, 2) of a camera at the
    apex through f-plane points xy_f (n, 2), metres."""
    ray_cam = np.c_[xy_f, np.full(len(xy_f), f)] @ cam.R_T_from_cam  # R^T p, row-wise
    return ray_cam[:, :2] / ray_cam[:, 2:3]


def f_plane_jacobian(cam: Camera, xy_n: np.ndarray, f: float) -> np.ndarray:
    """d xy_f / d xy_n (n, 2, 2) of ``normalised_to_f_plane`` at rays xy_n (n, 2): for the
    ray r_T = R (x_n, y_n, 1), xy_f = f (r_x, r_y) / r_z."""
    R = cam.R_T_from_cam
    r = np.c_[xy_n, np.ones(len(xy_n))] @ R.T
    J = np.empty((len(xy_n), 2, 2))
    for i in range(2):  # d(r_i / r_z)/d x_n_j = (R[i, j] r_z - r_i R[2, j]) / r_z^2
        for j in range(2):
            J[:, i, j] = f * (R[i, j] * r[:, 2] - r[:, i] * R[2, j]) / r[:, 2] ** 2
    return J


def normalised_sensitivity(cam: Camera, xy_n: np.ndarray) -> np.ndarray:
    """How the undistorted rays of fixed pixels move with the intrinsics: d xy_n / d p
    (n, 2, 4 + len(dist)) for p = (fx, fy, cx, cy, *dist), at rays xy_n (n, 2). From the
    projection's Jacobian (OpenCV's projectPoints): with u(x_n, p) fixed,
    d x_n = -(du/dx_n)^-1 (du/dp) dp."""
    import cv2

    X = np.c_[xy_n, np.ones(len(xy_n))].reshape(-1, 1, 3)
    _, J = cv2.projectPoints(X, np.zeros(3), np.zeros(3), cam.K, cam.dist)
    J = J.reshape(len(xy_n), 2, -1)
    a, b, c, d = J[:, 0, 3], J[:, 0, 4], J[:, 1, 3], J[:, 1, 4]  # du/dx_n: a translation moves
    det = a * d - b * c  # a point at z = 1 as x_n does
    du_dp = J[:, :, 6:]
    return (
        -np.stack(
            [d[:, None] * du_dp[:, 0] - b[:, None] * du_dp[:, 1], a[:, None] * du_dp[:, 1] - c[:, None] * du_dp[:, 0]],
            axis=1,
        )
        / det[:, None, None]
    )


def f_plane_to_pixels(cam: Camera, xy_f: np.ndarray, f: float) -> np.ndarray:
    """Project f-plane points (n, 2), metres, into pixels (n, 2) (with distortion)."""
    return T_to_pixels(cam, np.c_[np.asarray(xy_f, float), np.full(len(xy_f), f)])


def camera_to_pixels(cam: Camera, p_cam: np.ndarray, *, distort: bool = True) -> np.ndarray:
    """Project points into pixels.

    p_cam : (..., 3) float, metres, camera frame, ahead of the camera (z > 0).
    distort : bool
        True: through the lens model (OpenCV's ``cv2.projectPoints``: K and ``cam.dist``);
        False: the pinhole's part only (K: u = fx x / z + cx, v = fy y / z + cy).
    Returns uv_px (..., 2) float, (u, v) pixels (OpenCV: integers at pixel centres).
    """
    p_cam = np.asarray(p_cam, float)
    if distort:
        import cv2

        uv, _ = cv2.projectPoints(p_cam.reshape(-1, 1, 3), np.zeros(3), np.zeros(3), cam.K, cam.dist)
        return uv.reshape(*p_cam.shape[:-1], 2)
    K = cam.K
    return p_cam[..., :2] / p_cam[..., 2:3] * np.diag(K)[:2] + K[:2, 2]


def T_to_pixels(cam: Camera, p_T: np.ndarray, *, distort: bool = True) -> np.ndarray:
    """Project points of frame T into pixels: p_T (..., 3) float, metres, frame T, moved
    into the camera frame (R^T (p_T - t_T_cam)) and projected there
    (``camera_to_pixels``, same ``distort``). Returns uv_px (..., 2) float, pixels."""
    p_cam = (np.asarray(p_T, float) - cam.t_T_cam) @ cam.R_T_from_cam  # R^T (p - t), row-wise
    return camera_to_pixels(cam, p_cam, distort=distort)
