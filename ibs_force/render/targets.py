"""Targets as meshes: the study's shapes or any file trimesh loads, placed in T.

Frame M of a mesh file: the file's axes (metres), origin moved to the CoM (given, or the
mesh's own centre of mass when it is watertight, else its area centroid).
"""
from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path
from typing import Optional

import numpy as np

from ibs_force.estimator.method1 import Method1Result, Quadrature, force_mesh
from ibs_force.study import CYLINDER, SPHERE, Pose
from ibs_force.estimator.thruster import Thruster

#: mesh resolution of the study's shapes that converges method 1 to well below 1e-4
#: (measured against exact method 3: cylinder case 9 at 1.3e-6, sphere case 11 at 2.4e-5
#: of |F|; one step coarser, the sphere is at 8.8e-5)
STUDY_MESH = {"cylinder": 512, "sphere": 7}


@dataclass
class Target:
    """A mesh in frame M: vertices (n, 3) m, faces (m, 3) int (outward normals)."""

    name: str
    V_M: np.ndarray
    faces: np.ndarray
    convex: bool
    _tm: object = None  # trimesh.Trimesh, built on demand (rays, rendering)

    @property
    def trimesh(self):
        if self._tm is None:
            import trimesh

            self._tm = trimesh.Trimesh(self.V_M, self.faces, process=False)
        return self._tm


@lru_cache(maxsize=8)
def study_target(name: str, resolution: Optional[int] = None) -> Target:
    """The study's cylinder or sphere as a mesh (resolution: sections or subdivisions).
    Cached: treat the arrays as read-only."""
    shape = {"cylinder": CYLINDER, "sphere": SPHERE}.get(name)
    if shape is None:
        raise ValueError(f"unknown study target {name!r} (cylinder or sphere)")
    V, F = shape.mesh_M(resolution or STUDY_MESH[name])
    return Target(name, V, F, convex=True)


#: metres per unit of a mesh file
UNITS_M = {"m": 1.0, "cm": 0.01, "mm": 0.001, "in": 0.0254, "ft": 0.3048}


def load_target(path: str | Path, com_M=None, scale: float = 1.0) -> Target:
    """A mesh file (STL, OBJ, GLB, PLY, ... whatever trimesh loads) whose coordinates
    times ``scale`` are metres (``UNITS_M``: 0.001 for a file in millimetres).

    com_M : (3,) the CoM in the file's coordinates; default the mesh's centre of mass.
    """
    if not (np.isfinite(scale) and scale > 0):
        raise ValueError(f"mesh scale must be a positive number of metres per unit, got {scale}")
    import trimesh

    from ibs_force.estimator.io import check_input_path

    path = check_input_path(path, "mesh file")
    try:
        tm = trimesh.load(path, force="mesh")
    except Exception as exc:  # trimesh raises many kinds on bad files, some naming its own internals
        why = "" if isinstance(exc, ImportError) else f": {' '.join(str(exc).split())[:120]}"
        raise ValueError(f"cannot load mesh {path}: not a mesh file trimesh reads (STL, OBJ, PLY, GLB, ...){why}") from None
    if not isinstance(tm, trimesh.Trimesh) or len(tm.faces) == 0:
        raise ValueError(f"cannot load mesh {path}: no triangles in it")
    if not np.all(np.isfinite(tm.vertices)):
        raise ValueError(f"mesh {path} has non-finite vertices")
    if tm.is_watertight:
        trimesh.repair.fix_normals(tm)
    if com_M is None:
        com_M = tm.center_mass if tm.is_watertight and tm.is_volume else tm.triangles_center.mean(axis=0)
    V = (np.asarray(tm.vertices, float) - np.asarray(com_M, float)) * scale
    return Target(path.stem, V, np.asarray(tm.faces, np.int64), convex=bool(tm.is_convex))


def combine(*targets: Target, name: str = "assembly") -> Target:
    """Several meshes as one target (frame M shared); never assumed convex."""
    V, F, off = [], [], 0
    for t in targets:
        V.append(t.V_M)
        F.append(t.faces + off)
        off += len(t.V_M)
    return Target(name, np.vstack(V), np.vstack(F), convex=False)


def first_hit_function(target: Target, pose: Pose):
    """Ray caster for method 1's visibility: directions (n, 3) from the apex -> index of
    the first face hit (-1 for none). Uses Embree through trimesh when it is installed."""
    import trimesh

    tm = trimesh.Trimesh(pose.to_T(target.V_M), target.faces, process=False)

    def first_hit(dirs_T: np.ndarray) -> np.ndarray:
        d = dirs_T / np.linalg.norm(dirs_T, axis=1, keepdims=True)
        return tm.ray.intersects_first(np.zeros_like(d), d)

    return first_hit


def method1(th: Thruster, target: Target, pose: Pose, cut: bool = True,
            quad: Quadrature = Quadrature()) -> Method1Result:
    """Mesh truth for a target at a pose, torque about its CoM (frame T)."""
    V_T = pose.to_T(target.V_M)
    hit = None if target.convex else first_hit_function(target, pose)
    return force_mesh(th, V_T, target.faces, com_T=np.asarray(pose.com_T, float), cut=cut,
                      first_hit=hit, quad=quad)


def mesh_silhouette_f(th: Thruster, target: Target, pose: Pose) -> list[np.ndarray]:
    """Central projection of a mesh on the f-plane as oriented contours (metres):
    counter-clockwise outlines, clockwise holes. A convex target's projection is the
    convex hull of its projected vertices (one outline); any other's, the shapely union
    of its projected faces."""
    import shapely
    from shapely.geometry import Polygon

    from ibs_force.estimator.frames import project_from_apex
    from ibs_force.estimator.method3 import orient

    if target.convex:
        from ibs_force.study import convex_silhouette_f

        return [convex_silhouette_f(pose.to_T(target.V_M), th.f)]
    xy = project_from_apex(pose.to_T(target.V_M), th.f)
    tri = xy[target.faces]
    area2 = np.abs((tri[:, 1, 0] - tri[:, 0, 0]) * (tri[:, 2, 1] - tri[:, 0, 1])
                   - (tri[:, 1, 1] - tri[:, 0, 1]) * (tri[:, 2, 0] - tri[:, 0, 0]))
    polys = shapely.polygons(tri[area2 > 1e-18 * max(1.0, np.abs(xy).max()) ** 2])
    union = shapely.unary_union(polys)
    # the union of many triangles leaves slivers of rounding size: drop rings below
    # 1e-9 of the silhouette's area
    tiny = 1e-9 * union.area
    out = []
    for g in getattr(union, "geoms", [union]):
        if isinstance(g, Polygon) and g.area > tiny:
            out.append(orient(np.asarray(g.exterior.coords)[:-1]))
            out.extend(orient(np.asarray(r.coords)[:-1], hole=True) for r in g.interiors
                       if Polygon(r).area > tiny)
    return out
