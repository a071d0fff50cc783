"""The study's targets, validation cases (physics notes §1 and §5) and validation cameras.

A target is described in its own frame M (origin at the CoM, metres); a pose places it
in T: ``p_T = com_T + R_T_from_M @ p_M``. The validation cameras (``validation_camera``
at the apex, ``offset_camera`` beside it) are the study's fixtures, not the onboard side's.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from ibs_force.estimator.camera import FOV_MAX_DEG, Camera, camera_from_fov
from ibs_force.estimator.frames import R_T_from_M_krylov, look_at, project_from_apex
from ibs_force.estimator.thruster import Thruster
from ibs_force.tolerances import FORCE_FLOOR_REL_THRUST


@dataclass(frozen=True)
class Pose:
    """Target pose in T: CoM position (m) and Krylov angles (deg, physics notes §1)."""

    com_T: tuple = (0.0, 0.0, 7.0)
    angles_deg: tuple = (0.0, 0.0, 0.0)

    @property
    def R_T_from_M(self) -> np.ndarray:
        return R_T_from_M_krylov(*self.angles_deg)

    def to_T(self, p_M: np.ndarray) -> np.ndarray:
        """Points p_M (n, 3) in M -> (n, 3) in T, metres."""
        return np.asarray(self.com_T, float) + np.asarray(p_M, float) @ self.R_T_from_M.T


@dataclass(frozen=True)
class Cylinder:
    """The study's cylinder: symmetry axis z_M, CoM at its geometric centre."""

    height: float = 2.6
    diameter: float = 2.2
    name: str = field(default="cylinder", compare=False)

    def rim_points_M(self, n: int = 8192) -> np.ndarray:
        """(2n, 3) points on both rim circles, frame M, metres."""
        t = 2 * np.pi * np.arange(n) / n
        r = self.diameter / 2
        ring = np.c_[r * np.cos(t), r * np.sin(t)]
        h2 = self.height / 2
        return np.vstack([np.c_[ring, np.full(n, -h2)], np.c_[ring, np.full(n, h2)]])

    def mesh_M(self, n_around: int = 512, cell: float = 0.04):
        """Triangle mesh (vertices (nv, 3) m, faces (nf, 3) int), outward normals.

        Rims are regular n-gons of the circle's own area (radius scaled by
        sqrt(2 pi / (n sin(2 pi / n)))), which cancels the chord error to first order.
        ``cell`` is the target edge length along the height and across the caps.
        """
        r = self.diameter / 2 * np.sqrt(2 * np.pi / (n_around * np.sin(2 * np.pi / n_around)))
        nz = max(1, int(np.ceil(self.height / cell)))
        nr = max(1, int(np.ceil(r / cell)))
        t = 2 * np.pi * np.arange(n_around) / n_around
        ring = np.c_[np.cos(t), np.sin(t)]
        verts, faces = [], []

        def grid(rows):  # rows: list of (n_around, 3) rings -> quads between successive rings
            base = sum(len(v) for v in verts)
            verts.extend(rows)
            for i in range(len(rows) - 1):
                a = base + i * n_around + np.arange(n_around)
                b = base + i * n_around + (np.arange(n_around) + 1) % n_around
                c, d = a + n_around, b + n_around
                faces.append(np.c_[a, b, d])
                faces.append(np.c_[a, d, c])

        zs = np.linspace(-self.height / 2, self.height / 2, nz + 1)
        grid([np.c_[r * ring, np.full(n_around, z)] for z in zs])
        for z, sgn in ((self.height / 2, 1.0), (-self.height / 2, -1.0)):
            radii = r * np.arange(nr, 0, -1) / nr  # rim inwards; centre added as a fan
            base = sum(len(v) for v in verts)
            grid([np.c_[rr * ring, np.full(n_around, z)] for rr in radii])
            centre = base + nr * n_around
            verts.append(np.array([[0.0, 0.0, z]]))
            last = base + (nr - 1) * n_around + np.arange(n_around)
            nxt = base + (nr - 1) * n_around + (np.arange(n_around) + 1) % n_around
            faces.append(np.c_[last, nxt, np.full(n_around, centre)])
            if sgn < 0:  # bottom cap: flip the faces just added so normals point to -z
                k = 1 + (nr - 1) * 2
                for j in range(1, k + 1):
                    faces[-j] = faces[-j][:, ::-1]
        V = np.vstack(verts)
        F = np.vstack(faces).astype(np.int64)
        return V, F


@dataclass(frozen=True)
class Sphere:
    """The study's sphere; its geometric centre sits 0.355 m ahead of the CoM along z_M."""

    radius: float = 1.345
    centre_M: tuple = (0.0, 0.0, -0.355)
    name: str = field(default="sphere", compare=False)

    def limb_points_T(self, pose: Pose, n: int = 8192) -> np.ndarray:
        """(n, 3) points of the circle where the cone from the apex touches the sphere."""
        c = pose.to_T(np.array([self.centre_M]))[0]
        D = np.linalg.norm(c)
        if D <= self.radius:
            raise ValueError("the beam's apex lies inside the sphere")
        e = c / D
        centre = c - self.radius**2 / D * e
        rad = self.radius * np.sqrt(1 - self.radius**2 / D**2)
        a = np.cross(e, [0.0, 1.0, 0.0] if abs(e[1]) < 0.9 else [1.0, 0.0, 0.0])
        a /= np.linalg.norm(a)
        b = np.cross(e, a)
        t = 2 * np.pi * np.arange(n) / n
        return centre + rad * (np.cos(t)[:, None] * a + np.sin(t)[:, None] * b)

    def mesh_M(self, subdivisions: int = 6):
        """Icosphere (vertices (nv, 3) m, faces (nf, 3) int) about centre_M, scaled to the
        sphere's exact volume (cancels the chord error to first order)."""
        V, F = icosphere(subdivisions)
        tri = V[F]
        vol = np.einsum("ij,ij->i", tri[:, 0], np.cross(tri[:, 1], tri[:, 2])).sum() / 6
        V = V * (4 / 3 * np.pi / vol) ** (1 / 3)
        return self.radius * V + np.asarray(self.centre_M), F


def icosphere(subdivisions: int):
    """Unit icosphere: vertices (nv, 3), faces (nf, 3), counter-clockwise from outside."""
    p = (1 + 5**0.5) / 2
    V = np.array(
        [
            [-1, p, 0],
            [1, p, 0],
            [-1, -p, 0],
            [1, -p, 0],
            [0, -1, p],
            [0, 1, p],
            [0, -1, -p],
            [0, 1, -p],
            [p, 0, -1],
            [p, 0, 1],
            [-p, 0, -1],
            [-p, 0, 1],
        ],
        float,
    )
    F = np.array(
        [
            [0, 11, 5],
            [0, 5, 1],
            [0, 1, 7],
            [0, 7, 10],
            [0, 10, 11],
            [1, 5, 9],
            [5, 11, 4],
            [11, 10, 2],
            [10, 7, 6],
            [7, 1, 8],
            [3, 9, 4],
            [3, 4, 2],
            [3, 2, 6],
            [3, 6, 8],
            [3, 8, 9],
            [4, 9, 5],
            [2, 4, 11],
            [6, 2, 10],
            [8, 6, 7],
            [9, 8, 1],
        ]
    )
    V /= np.linalg.norm(V, axis=1, keepdims=True)
    for _ in range(subdivisions):
        edges = np.sort(np.vstack([F[:, [0, 1]], F[:, [1, 2]], F[:, [2, 0]]]), axis=1)
        uniq, inv = np.unique(edges, axis=0, return_inverse=True)
        mid = V[uniq].mean(axis=1)
        mid /= np.linalg.norm(mid, axis=1, keepdims=True)
        m = len(V) + inv.reshape(3, -1)
        V = np.vstack([V, mid])
        a, b, c = F.T
        F = np.vstack([np.c_[a, m[0], m[2]], np.c_[b, m[1], m[0]], np.c_[c, m[2], m[1]], np.c_[m[0], m[1], m[2]]])
    return V, F


@dataclass(frozen=True)
class StudyCase:
    target: str  # "cylinder" | "sphere"
    case: int
    pose: Pose

    @property
    def shape(self):
        return CYLINDER if self.target == "cylinder" else SPHERE


CYLINDER = Cylinder()
SPHERE = Sphere()


def _cases() -> list[StudyCase]:
    out = []
    angles = [(0, 0, 0), (45, 0, 0), (45, 45, 0), (45, 45, 45), (90, 45, 45)]
    for g, ang in enumerate(angles):
        for j, by in enumerate((0.0, 0.5, 1.0)):
            out.append(StudyCase("cylinder", 3 * g + j + 1, Pose((0.0, by, 7.0), tuple(map(float, ang)))))
    for g, bx in enumerate((0.0, 0.5, 1.0, 1.7)):
        for j, bz in enumerate((7.0, 5.0, 3.0)):
            out.append(StudyCase("sphere", 3 * g + j + 1, Pose((bx, 0.0, bz))))
    return out


CASES: list[StudyCase] = _cases()


def get_case(target: str, case: int) -> StudyCase:
    for c in CASES:
        if c.target == target and c.case == case:
            return c
    n = sum(c.target == target for c in CASES)
    raise ValueError(
        f"no {target} case {case}: the study has {target} cases 1-{n}"
        if n
        else f"unknown study target {target!r} (cylinder or sphere)"
    )


def convex_silhouette_f(points_T: np.ndarray, f: float) -> np.ndarray:
    """Counter-clockwise silhouette (n, 2), f-plane metres, of a convex body whose surface
    points points_T (n, 3) are given: the convex hull of their central projections."""
    from scipy.spatial import ConvexHull

    xy = project_from_apex(points_T, f)
    return xy[ConvexHull(xy).vertices]  # scipy gives 2-D hulls counter-clockwise


def study_silhouette_f(case: StudyCase, f: float, n: int = 8192) -> np.ndarray:
    """Analytic silhouette of a study case on the f-plane, (m, 2) metres, counter-clockwise."""
    if case.target == "cylinder":
        pts = case.pose.to_T(CYLINDER.rim_points_M(n))
    else:
        pts = SPHERE.limb_points_T(case.pose, n)
    return convex_silhouette_f(pts, f)


def abs_error(F: np.ndarray, F_ref: np.ndarray) -> float:
    """Largest component error of F (3,) against F_ref (3,), in their unit (N)."""
    return float(np.max(np.abs(np.asarray(F) - np.asarray(F_ref))))


def force_floor_N(th: Thruster) -> float:
    """N: a millionth of the beam's thrust, below which a reference force counts as none
    (the beam misses the target) and errors compare in absolute terms."""
    return FORCE_FLOOR_REL_THRUST * th.total_thrust()


def rel_error(F: np.ndarray, F_ref: np.ndarray, th: Thruster) -> float:
    """Largest component error over the reference's norm (floored at ``force_floor_N``,
    so that a target the beam misses compares in absolute terms)."""
    return abs_error(F, F_ref) / max(float(np.linalg.norm(F_ref)), force_floor_N(th))


# --- the study's cameras ---------------------------------------------------------------
def validation_camera(size: int, alpha0_deg: float = 7.0, margin: float = 1.15) -> Camera:
    """The default validation camera: at the apex, aligned with T, its field of view
    holding the beam's cut cone (half-angle alpha0) with ``margin``."""
    fov = 2 * math.degrees(math.atan(margin * math.tan(math.radians(alpha0_deg))))
    return camera_from_fov(size, size, fov)


def offset_camera(
    size: int, alpha0_deg: float, c_T, target_T, depth_span_m: float = 2.0, margin: float = 1.1
) -> Camera:
    """A validation camera away from the apex: at c_T (3,) metres in T, looking at the beam
    axis where the target is (``(0, 0, target_T z)``); its field of view holds the cut
    cone from ``depth_span_m`` nearer (at most to 0.4 of the depth: the study's sphere at
    3 m reaches 1.3 m) to as much farther, with ``margin``. Square, ``size`` px."""
    c_T = np.asarray(c_T, float)
    zc = float(np.asarray(target_T, float)[2])
    if c_T[2] >= 0.4 * zc:
        raise ValueError(
            f"the camera (z_T = {c_T[2]:g} m) sits at or beyond the target (its CoM at z_T = {zc:g} m): "
            "place it behind the target, near the shepherd"
        )
    R = look_at(c_T, np.array([0.0, 0.0, zc]))
    t = np.linspace(0.0, 2 * np.pi, 64)
    tan_a0 = math.tan(math.radians(alpha0_deg))
    half = 0.0
    for z in (max(0.4 * zc, zc - depth_span_m), zc + depth_span_m):
        ring_T = np.c_[z * tan_a0 * np.cos(t), z * tan_a0 * np.sin(t), np.full(len(t), z)]
        p_cam = (ring_T - c_T) @ R
        if np.any(p_cam[:, 2] <= 0):
            raise ValueError("the beam's cut cone passes behind the camera: place it behind the target")
        half = max(half, float(np.max(np.abs(np.arctan2(p_cam[:, :2], p_cam[:, 2:3])))))
    return camera_from_fov(size, size, min(2 * math.degrees(half) * margin, FOV_MAX_DEG), R_T_from_cam=R, t_T_cam=c_T)
