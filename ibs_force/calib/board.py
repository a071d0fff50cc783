"""Calibration boards (chessboard, asymmetric circle grid, ChArUco): geometry, and synthetic views
through a camera file (with its distortion)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ibs_force.estimator.camera import Camera
from ibs_force.estimator.frames import R_T_from_M_krylov

TILT = 50.0  # degrees: the largest tilt of a synthetic board view about x and y
#: share of the image width a synthetic board view (margin included) fills, and the span of
#: its centre as a share of the image: views near the corners, and boards that fill the
#: view, are what separate the tangential terms from the principal point (the wider the
#: spread, the smaller the principal point's sigma)
FILL = (0.6, 0.95)
CENTRE_SPAN = (0.1, 0.9)
#: views are rendered at this many times the resolution: a real sensor integrates the
#: light over each pixel's area, and N x N samples per pixel quantise an edge's coverage
#: in steps of 1 / N^2, which biases the corners; more samples cost render time
BOARD_SUPERSAMPLE = 4


#: board patterns: a chessboard (``cols`` x ``rows`` inner corners), OpenCV's asymmetric
#: circle grid (``cols`` x ``rows`` circles, rows offset by half a step), a ChArUco board
#: (a chessboard of ``cols`` x ``rows`` inner corners with ArUco markers in its white
#: squares: each corner known by its id, so views that show part of it count)
PATTERNS = ("chessboard", "acircles", "charuco")
#: asymmetric circles: a circle's radius as a share of ``square`` (the row spacing; along
#: a row the circles are 2 ``square`` apart)
CIRCLE_RADIUS = 0.4
CIRCLE_SIDES = 48  # polygon sides of a rendered circle
WHITE_BEHIND = 1e-3  # the circles' white sheet lies this share of a square behind them
#: ChArUco: the marker's side as a share of the square, its dictionary, and the modules
#: (marker bits and border) per square of a rendered board: 6 of 8 at 0.75
CHARUCO_MARKER = 0.75
CHARUCO_DICT = "DICT_4X4_250"
CHARUCO_MODULES = 8
#: inner corners (or circles) each way a board may have: OpenCV's chessboard finder needs
#: more than 2 (fewer is its assertion, not a search), and a board of more than 100 is no
#: printed target (the finder's search grows with it)
BOARD_MIN_CORNERS = 3
BOARD_MAX_CORNERS = 100


@dataclass(frozen=True)
class Board:
    """A calibration board: ``pattern`` (PATTERNS), ``cols`` x ``rows`` (OpenCV's pattern
    size: inner corners, or circles), the square side (the circles' row spacing) in
    metres, and a white margin of ``margin`` squares around the pattern."""

    cols: int = 9
    rows: int = 6
    square: float = 0.03
    margin: float = 1.0
    pattern: str = "chessboard"

    def __post_init__(self):
        if not all(BOARD_MIN_CORNERS <= n <= BOARD_MAX_CORNERS for n in (self.cols, self.rows)):
            raise ValueError(
                f"a board has {BOARD_MIN_CORNERS} to {BOARD_MAX_CORNERS} inner corners (or circles) each way "
                f"(OpenCV's corner finder needs more than 2), got {self.cols} x {self.rows}"
            )
        if not (self.square > 0 and np.isfinite(self.square)):
            raise ValueError(f"a board's square must be a positive number of metres, got {self.square}")
        if self.pattern not in PATTERNS:
            raise ValueError(f"board pattern must be one of {PATTERNS}, got {self.pattern!r}")

    @property
    def what(self) -> str:
        """The pattern in words, for messages."""
        kind = {"chessboard": "chessboard", "acircles": "asymmetric circle grid", "charuco": "ChArUco board"}
        return f"{self.cols} x {self.rows} {kind[self.pattern]}"

    def corners_B(self) -> np.ndarray:
        """The points a view finds (cols * rows, 3), board frame B (metres, z = 0), in
        OpenCV's order: inner corners row by row (chessboard, ChArUco ids), or circle
        centres (asymmetric grid: row i at y = i square, x = (2 j + i mod 2) square)."""
        j, i = np.mgrid[: self.rows, : self.cols]
        if self.pattern == "acircles":
            return np.c_[(2 * i.ravel() + j.ravel() % 2) * self.square, j.ravel() * self.square, np.zeros(i.size)]
        return np.c_[i.ravel() * self.square, j.ravel() * self.square, np.zeros(i.size)]

    def extent_B(self) -> tuple:
        """(x0, y0, x1, y1) metres in B: the printed pattern, without the margin."""
        s = self.square
        if self.pattern == "acircles":
            return (-s, -s, 2 * self.cols * s, self.rows * s)
        return (-s, -s, self.cols * s, self.rows * s)

    def charuco(self):
        """The OpenCV CharucoBoard of a "charuco" pattern."""
        import cv2

        d = cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, CHARUCO_DICT))
        return cv2.aruco.CharucoBoard((self.cols + 1, self.rows + 1), self.square, CHARUCO_MARKER * self.square, d)

    def mesh_B(self):
        """Triangles of the pattern and margin, with grey levels (1 white, 0 black):
        vertices (n, 3), faces (m, 3), face levels (m,). Normals towards -z (the camera)."""
        s = self.square
        V, F, L = [], [], []

        def quad(x0, y0, x1, y1, level):
            k = len(V)
            V.extend([[x0, y0, 0.0], [x1, y0, 0.0], [x1, y1, 0.0], [x0, y1, 0.0]])
            F.extend([[k, k + 2, k + 1], [k, k + 3, k + 2]])
            L.extend([level, level])

        x0, y0, x1, y1 = self.extent_B()
        if self.pattern == "chessboard":
            for a in range(self.cols + 1):
                for b in range(self.rows + 1):
                    quad((a - 1) * s, (b - 1) * s, a * s, b * s, 0.0 if (a + b) % 2 == 0 else 1.0)
        elif self.pattern == "charuco":  # the board's own image: a quad per run of modules in a row
            n = CHARUCO_MODULES
            img = self.charuco().generateImage(((self.cols + 1) * n, (self.rows + 1) * n), marginSize=0, borderBits=1)
            px = s / n
            for r, row in enumerate(img >= 128):
                edges = np.flatnonzero(np.diff(np.r_[-1, row.astype(int), -1]) != 0)
                for c0, c1 in zip(edges[:-1], edges[1:]):
                    quad(x0 + c0 * px, y0 + r * px, x0 + c1 * px, y0 + (r + 1) * px, float(row[c0]))
        else:  # black discs on a white sheet (margin included) just behind them
            m = self.margin * s
            quad(x0 - m, y0 - m, x1 + m, y1 + m, 1.0)
            V[-4:] = [[x, y, WHITE_BEHIND * s] for x, y, _ in V[-4:]]
            t = np.linspace(0.0, 2 * np.pi, CIRCLE_SIDES, endpoint=False)
            ring = np.c_[np.cos(t), np.sin(t)] * CIRCLE_RADIUS * s
            for cx, cy, _ in self.corners_B():
                k = len(V)
                V.append([cx, cy, 0.0])
                V.extend([[cx + x, cy + y, 0.0] for x, y in ring])
                for e in range(CIRCLE_SIDES):
                    F.append([k, k + 1 + (e + 1) % CIRCLE_SIDES, k + 1 + e])
                    L.append(0.0)
            return np.array(V), np.array(F), np.array(L)
        m = self.margin * s
        quad(x0 - m, y0 - m, x1 + m, y0, 1.0)
        quad(x0 - m, y1, x1 + m, y1 + m, 1.0)
        quad(x0 - m, y0, x0, y1, 1.0)
        quad(x1, y0, x1 + m, y1, 1.0)
        return np.array(V), np.array(F), np.array(L)


def random_board_poses(board: Board, cam: Camera, n: int, seed: int = 0):
    """n poses (R_cam_from_B (3, 3), t_cam_B (3,) metres) that show the whole board inside
    the image: tilted up to TILT degrees, filling a share FILL of the width, centred anywhere
    in the span CENTRE_SPAN of the image (what a careful calibration session does)."""
    import cv2

    rng = np.random.default_rng(seed)
    w, h = cam.image_size
    fx = cam.K[0, 0]
    x0, y0, x1, y1 = board.extent_B()
    m = board.margin * board.square
    size = np.array([x1 - x0 + 2 * m, y1 - y0 + 2 * m])
    centre_B = np.array([(x0 + x1) / 2, (y0 + y1) / 2, 0.0])
    outline_B = np.array([[-1, -1], [1, -1], [1, 1], [-1, 1]]) * (size / 2) + centre_B[:2]
    outline_B = np.c_[outline_B, np.zeros(4)]
    poses = []
    tries = 0
    while len(poses) < n:
        tries += 1
        if tries > 1000 * n:
            raise ValueError("cannot place the board inside this camera's view: check the camera file")
        fill = rng.uniform(*FILL)
        dist = fx * size[0] / (fill * w)
        R = R_T_from_M_krylov(*rng.uniform(-TILT, TILT, 2), rng.uniform(-30, 30))
        uv_c = np.array([rng.uniform(*CENTRE_SPAN) * w, rng.uniform(*CENTRE_SPAN) * h])
        ray = np.linalg.solve(cam.K, np.r_[uv_c, 1.0])
        t = ray / np.linalg.norm(ray) * dist - R @ centre_B
        pts = outline_B @ R.T + t
        if np.any(pts[:, 2] <= 0.05):
            continue
        uv, _ = cv2.projectPoints(pts.reshape(-1, 1, 3), np.zeros(3), np.zeros(3), cam.K, cam.dist)
        uv = uv.reshape(-1, 2)
        if np.all((uv[:, 0] > 5) & (uv[:, 0] < w - 6) & (uv[:, 1] > 5) & (uv[:, 1] < h - 6)):
            poses.append((R, t))
    return poses


def render_board_views(
    board: Board, cam: Camera, n: int, seed: int = 0, supersample: int = BOARD_SUPERSAMPLE, sensor=None
):
    """n grey views (h, w) of the board through ``cam`` (distortion included) and a
    sensor (``ibs_force.render.sensor.Sensor``; default sharp, 8 bits, black level 8 %),
    and their poses. Each view's noise has its own seed drawn from ``seed``."""
    from dataclasses import replace

    from ibs_force.render.images import Lighting, render_image
    from ibs_force.render.sensor import Sensor

    sensor = Sensor(black_level=0.08) if sensor is None else sensor
    V_B, F, L = board.mesh_B()
    poses = random_board_poses(board, cam, n, seed)
    # render in the camera's own frame: place the camera at the origin, aligned
    cam0 = Camera(cam.image_size, cam.K, cam.dist)
    views = []
    rng = np.random.default_rng(seed + 1)
    for R, t in poses:
        V = V_B @ R.T + t
        img = render_image(
            V,
            F,
            cam0,
            supersample=supersample,
            lighting=Lighting(level=0.85),
            sensor=replace(sensor, seed=int(rng.integers(1 << 30))),
            face_levels=L,
        )
        views.append(img)
    return views, poses
