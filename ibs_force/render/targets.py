"""Targets as meshes: the study's shapes or any file trimesh loads, placed in T.

Frame M of a mesh file: the file's axes (metres), origin moved to the CoM (given, or the
mesh's own centre of mass when it is watertight, else its area centroid).
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path

import numpy as np

from ibs_force.estimator.method1 import Method1Result, Quadrature, force_mesh
from ibs_force.estimator.thruster import Thruster
from ibs_force.study import CYLINDER, SPHERE, Pose

#: mesh resolution of the study's shapes that converges method 1 to well below 1e-4
#: (measured against exact method 3: cylinder case 9 at 1.3e-6, sphere case 11 at 2.4e-5
#: of |F|; one step coarser, the sphere is at 8.8e-5)
STUDY_MESH = {"cylinder": 512, "sphere": 7}


@dataclass
class Target:
    """A mesh in frame M: vertices (n, 3) m, faces (m, 3) int. convex: a convex closed
    surface with outward normals. outward: closed, every face's normal outward (then no
    face seen from its inner side is ever the first surface along a ray)."""

    name: str
    V_M: np.ndarray
    faces: np.ndarray
    convex: bool
    outward: bool = False
    _tm: object = None  # trimesh.Trimesh, built on demand (rays, rendering)

    @property
    def trimesh(self):
        if self._tm is None:
            import trimesh

            self._tm = trimesh.Trimesh(self.V_M, self.faces, process=False)
        return self._tm

    @property
    def closed(self) -> bool:
        """Whether the mesh is closed (every edge of two faces): then only its faces'
        outer sides can be seen, else both sides of a face (a plate, a fin) can."""
        return bool(self.outward or self.trimesh.is_watertight)


@lru_cache(maxsize=8)
def study_target(name: str, resolution: int | None = None) -> Target:
    """The study's cylinder or sphere as a mesh (resolution: sections or subdivisions).
    Cached: treat the arrays as read-only."""
    shape = {"cylinder": CYLINDER, "sphere": SPHERE}.get(name)
    if shape is None:
        raise ValueError(f"unknown study target {name!r} (cylinder or sphere)")
    V, F = shape.mesh_M(resolution or STUDY_MESH[name])
    return Target(name, V, F, convex=True, outward=True)


#: metres per unit of a mesh file
UNITS_M = {"m": 1.0, "cm": 0.01, "mm": 0.001, "in": 0.0254, "ft": 0.3048}


#: the sizes a target may have, metres across (its bounding box's largest side): smaller,
#: its outline is lost in the projection's rounding (``projected_union`` drops triangles of
#: 1e-18 of the f-plane's square metre); larger, it is no debris a shepherd moves (a file
#: in millimetres read as metres?)
TARGET_SIZE_M = (1e-6, 1e4)
#: a mesh is flat (its triangles have no area: their vertices collinear or coinciding) when
#: their total area is below this share of its size squared
FLAT_AREA_REL = 1e-12


def load_target(path: str | Path, com_M=None, scale: float = 1.0, scale_name: str = "scale") -> Target:
    """A mesh file (STL, OBJ, GLB, PLY, ... whatever trimesh loads) whose coordinates
    times ``scale`` are metres (``UNITS_M``: 0.001 for a file in millimetres).

    com_M : (3,) the CoM in the file's coordinates; default the mesh's centre of mass.
    scale_name : how the caller calls the scale, for messages ("--scale 0.001").
    Raises ValueError naming the file for one that is not a mesh, holds vertices that
    are not numbers, triangles without area, or a target outside ``TARGET_SIZE_M``.
    """
    if not (np.isfinite(scale) and scale > 0):
        raise ValueError(f"mesh scale must be a positive number of metres per unit, got {scale}")
    import trimesh

    from ibs_force.estimator.io import check_input_path

    path = check_input_path(path, "mesh file")
    try:
        tm = trimesh.load(path, force="mesh", process=False)  # processed below, once its numbers are checked
    except Exception as exc:  # trimesh raises many kinds on bad files, some naming its own internals
        why = "" if isinstance(exc, ImportError) else f": {' '.join(str(exc).split())[:120]}"
        raise ValueError(
            f"cannot load mesh {path}: not a mesh file trimesh reads (STL, OBJ, PLY, GLB, ...){why}"
        ) from None
    if not isinstance(tm, trimesh.Trimesh) or len(tm.faces) == 0:
        raise ValueError(f"cannot load mesh {path}: no triangles in it")
    bad = ~np.all(np.isfinite(tm.vertices), axis=1)
    if bad.any():  # (processing would drop them and their triangles without a word)
        raise ValueError(f"mesh {path} has {int(bad.sum())} vertices that are not finite numbers (NaN or infinity)")
    check_target_shape(tm, scale, f"mesh {path}", scale_name)  # before merging vertices within trimesh's tolerance
    tm.process()
    if tm.is_watertight:
        trimesh.repair.fix_normals(tm, multibody=True)
    if com_M is None:
        com_M = tm.center_mass if tm.is_watertight and tm.is_volume else tm.triangles_center.mean(axis=0)
    V = (np.asarray(tm.vertices, float) - np.asarray(com_M, float)) * scale
    outward = bool(tm.is_volume)  # watertight, consistently wound, outward
    return Target(
        path.stem, V, np.asarray(tm.faces, np.int64), convex=outward and is_convex_closed(tm), outward=outward
    )


def check_target_shape(tm, scale: float, what: str, scale_name: str = "scale") -> None:
    """ValueError naming ``what`` unless the trimesh's triangles have area (not all
    collinear or coinciding, ``FLAT_AREA_REL``) and it is ``TARGET_SIZE_M`` across at
    ``scale`` metres per unit."""
    size = float(np.ptp(tm.vertices[tm.faces].reshape(-1, 3), axis=0).max())
    if not float(tm.area) > FLAT_AREA_REL * size * size or size == 0:
        how = "its vertices coincide" if size == 0 else "their vertices are collinear or coincide"
        raise ValueError(f"{what}: its {len(tm.faces)} triangles have no area ({how}): no surface for the beam")
    lo, hi = TARGET_SIZE_M
    if not lo <= size * scale <= hi:
        raise ValueError(
            f"{what} is {size * scale:.3g} m across at {scale_name}: a target must be between {lo:g} and {hi:g} m "
            "across (smaller, the projection's rounding loses it; larger, is the unit right?)"
        )


#: a closed mesh is convex if its volume is its convex hull's to this share (trimesh's own
#: test passes a 1 M-face torus: its dihedral angles are all within its tolerance)
CONVEX_VOLUME_REL = 1e-9


def is_convex_closed(tm) -> bool:
    """Whether a watertight trimesh (normals fixed) is convex: its volume that of its hull."""
    hull = tm.convex_hull.volume
    return bool(hull > 0 and abs(hull - abs(tm.volume)) <= CONVEX_VOLUME_REL * hull)


def combine(*targets: Target, name: str = "assembly") -> Target:
    """Several meshes as one target (frame M shared); never assumed convex."""
    V, F, off = [], [], 0
    for t in targets:
        V.append(t.V_M)
        F.append(t.faces + off)
        off += len(t.V_M)
    return Target(name, np.vstack(V), np.vstack(F), convex=False)


def first_hit_function(target: Target, pose: Pose, faces: np.ndarray | None = None):
    """Ray caster for method 1's visibility: directions (n, 3) from the apex -> index of
    the first face hit (-1 for none), among ``faces`` (default the target's). Uses Embree
    through trimesh when it is installed."""
    import trimesh

    tm = trimesh.Trimesh(pose.to_T(target.V_M), target.faces if faces is None else faces, process=False)

    def first_hit(dirs_T: np.ndarray) -> np.ndarray:
        d = dirs_T / np.linalg.norm(dirs_T, axis=1, keepdims=True)
        return tm.ray.intersects_first(np.zeros_like(d), d)

    return first_hit


#: a face is seen edge-on from the apex when its plane passes within this share of its
#: distance from the apex: it casts no shadow and takes no ions, and its projection (a
#: segment) has no inside to integrate over
EDGE_ON_REL = 1e-12


def edge_on_faces(V_T: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Which faces (m,) bool of a mesh placed in T (V_T (n, 3) m) lie in planes through
    the beam's apex (``EDGE_ON_REL``), or have no area."""
    tri = V_T[faces]
    nu = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    nn = np.linalg.norm(nu, axis=1)
    d = np.abs(np.einsum("ij,ij->i", nu, tri[:, 0]))  # |nu . p| nn: the plane's distance from the apex, times nn
    return ~(d > EDGE_ON_REL * nn * np.linalg.norm(tri[:, 0], axis=1))


def method1(
    th: Thruster, target: Target, pose: Pose, cut: bool = True, quad: Quadrature = Quadrature()
) -> Method1Result:
    """Mesh truth for a target at a pose, torque about its CoM (frame T). A mesh that is
    not closed and outward (every face counts where a ray hits it first, whatever its
    winding) is integrated without its faces seen edge-on from the apex
    (``edge_on_faces``): they take no ions, and would divide zero by zero."""
    V_T = pose.to_T(target.V_M)
    faces, hit = target.faces, None
    if not target.convex:
        if not target.outward:
            faces = faces[~edge_on_faces(V_T, faces)]
            if not len(faces):  # every face edge-on: nothing takes the beam
                return Method1Result(np.zeros(3), np.zeros(3), 0, 0)
        hit = first_hit_function(target, pose, faces)
    return force_mesh(
        th,
        V_T,
        faces,
        com_T=np.asarray(pose.com_T, float),
        cut=cut,
        first_hit=hit,
        quad=quad,
        outward=target.outward,
    )


def mesh_silhouette_f(th: Thruster, target: Target, pose: Pose) -> list[np.ndarray]:
    """Central projection of a mesh on the f-plane as oriented contours (metres):
    counter-clockwise outlines, clockwise holes. A convex target's projection is the
    convex hull of its projected vertices (one outline); any other's, the union of its
    projected faces (``projected_union``)."""
    from shapely.geometry import Polygon

    from ibs_force.estimator.frames import project_from_apex
    from ibs_force.estimator.method3 import orient

    if target.convex:
        from ibs_force.study import convex_silhouette_f

        return [convex_silhouette_f(pose.to_T(target.V_M), th.f)]
    xy = project_from_apex(pose.to_T(target.V_M), th.f)
    union = projected_union(xy, target.faces)
    # the union of many triangles leaves slivers of rounding size: drop rings below
    # 1e-9 of the silhouette's area
    tiny = 1e-9 * union.area
    out = []
    for g in getattr(union, "geoms", [union]):
        if isinstance(g, Polygon) and g.area > tiny:
            out.append(orient(np.asarray(g.exterior.coords)[:-1]))
            out.extend(orient(np.asarray(r.coords)[:-1], hole=True) for r in g.interiors if Polygon(r).area > tiny)
    return out


def _edge_faces(xy: np.ndarray, faces: np.ndarray):
    """The mesh's edges as seen from the apex. Returns, over its edges e (k, 2) vertex
    indices: the faces' count on each (k,), and for edges of exactly two faces, the
    two faces (k, 2) (-1 elsewhere) and whether their third vertices project on the same
    side of the edge (k,) (a fold; False elsewhere)."""
    e = np.sort(np.stack([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]], axis=1), axis=2).reshape(-1, 2)
    opp = faces[:, [2, 0, 1]].reshape(-1)  # each edge's opposite vertex
    face = np.repeat(np.arange(len(faces)), 3)
    key = e[:, 0].astype(np.int64) * (int(faces.max()) + 1) + e[:, 1]
    order = np.argsort(key, kind="stable")
    k = key[order]
    start = np.flatnonzero(np.r_[True, k[1:] != k[:-1]])
    count = np.diff(np.r_[start, len(k)])
    a, b, c = xy[e[order, 0]], xy[e[order, 1]], xy[opp[order]]
    side = np.sign((b[:, 0] - a[:, 0]) * (c[:, 1] - a[:, 1]) - (b[:, 1] - a[:, 1]) * (c[:, 0] - a[:, 0]))
    two = count == 2
    pair_faces = np.full((len(start), 2), -1)
    pair_faces[two] = np.c_[face[order][start[two]], face[order][start[two] + 1]]
    fold = np.zeros(len(start), bool)
    fold[two] = side[start[two]] * side[start[two] + 1] >= 0  # both on one side (or one on the line)
    return e[order][start], count, pair_faces, fold, order, start


def fold_faces(xy: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Which faces (m,) bool touch an edge that may bound the union of the projected
    triangles xy[faces]: an edge of one face only, of three or more, or of two faces on
    the same side of it (a fold). An edge between two faces on opposite sides has their
    union on both sides: it cannot bound it. Winding and normals play no part."""
    _, count, _, fold, order, start = _edge_faces(xy, faces)
    bounding = (count != 2) | fold  # per edge
    per_slot = np.repeat(bounding, count)  # per (face, edge) slot, in sorted order
    touch = np.zeros(3 * len(faces), bool)
    touch[order] = per_slot
    return touch.reshape(-1, 3).any(axis=1)


#: an outline edge whose two faces turn by less than this is taken as a facet of a curved
#: surface (sharper ones as the body's own edges)
FACET_MAX_TURN_DEG = 30.0


def facet_error_N(th: Thruster, target: Target, pose: Pose, contours: list, cut: bool = True):
    """How far the force may be from a curved body's that the mesh stands for: along the
    outline, where two faces meet at a turn theta below FACET_MAX_TURN_DEG, the surface
    between their vertices may bulge out by the sagitta w theta / 8 (w the faces' width
    across the edge); where the outline itself turns by phi below it from one edge to the
    next (a rim that is a polygon), the edge of length L by L phi / 8. Moving each such
    outline edge out by its sagitta, projected onto the f-plane, changes the force by at
    most sum |pressure| L s (``method3.boundary_pressure``).

    contours : the mesh's silhouette (``mesh_silhouette_f``), f-plane metres.
    Returns (the bound (3,) N, frame T, the largest such turn at the outline in degrees).
    """
    import shapely

    from ibs_force.estimator.frames import project_from_apex
    from ibs_force.estimator.method3 import boundary_pressure

    V_T = pose.to_T(target.V_M)
    xy = project_from_apex(V_T, th.f)
    edges, count, pair, fold, _, _ = _edge_faces(xy, target.faces)
    keep = fold | (count != 2)  # the edges that may lie on the outline
    edges, pair, fold = edges[keep], pair[keep], fold[keep]
    tri = V_T[target.faces[np.where(pair >= 0, pair, 0)]]  # (k, 2, 3, 3); the turn only where two faces fold
    n = np.cross(tri[:, :, 1] - tri[:, :, 0], tri[:, :, 2] - tri[:, :, 0])
    area2 = np.linalg.norm(n, axis=2)
    n = n / np.maximum(area2, 1e-300)[..., None]
    turn = np.where(
        fold, np.arccos(np.clip(np.abs(np.einsum("ki,ki->k", n[:, 0], n[:, 1])), 0.0, 1.0)), np.pi
    )  # winding-blind; an edge of one face (or of three) has no turn across it
    L = np.linalg.norm(V_T[edges[:, 1]] - V_T[edges[:, 0]], axis=1)
    mid_f = 0.5 * (xy[edges[:, 0]] + xy[edges[:, 1]])
    ring = shapely.MultiLineString([np.vstack([c, c[:1]]) for c in contours]) if contours else None
    if ring is None or not len(edges):
        return np.zeros(3), 0.0
    scale = th.f * th.tan_a0
    on_outline = shapely.distance(shapely.points(mid_f), ring) <= 1e-9 * max(scale, float(np.abs(mid_f).max()))
    # the outline's own turn at each end of an edge, between it and the next outline edge
    # (3-D directions, either sense): a sharp rim that is itself a polygon standing for a curve
    on = np.flatnonzero(on_outline & (L > 0))
    d = V_T[edges[on, 1]] - V_T[edges[on, 0]]
    d /= np.linalg.norm(d, axis=1)[:, None]
    ends = np.r_[edges[on, 0], edges[on, 1]]
    which = np.r_[np.arange(len(on)), np.arange(len(on))]  # the outline edge (of ``on``) at each end
    by_end = np.argsort(ends, kind="stable")
    e_sorted, w_sorted = ends[by_end], which[by_end]
    same = np.flatnonzero(e_sorted[1:] == e_sorted[:-1])  # two outline edges meeting at a vertex
    a, b = w_sorted[same], w_sorted[same + 1]
    ang = np.arccos(np.clip(np.abs(np.einsum("ki,ki->k", d[a], d[b])), 0.0, 1.0))
    turn_on = np.full(len(on), np.pi)
    np.minimum.at(turn_on, a, ang)
    np.minimum.at(turn_on, b, ang)
    rim_turn = np.full(len(edges), np.pi)
    rim_turn[on] = turn_on
    limit = np.radians(FACET_MAX_TURN_DEG)
    across = on_outline & (turn < limit) & (L > 0)
    along = on_outline & (rim_turn < limit) & (L > 0)
    facet = across | along
    if not facet.any():
        return np.zeros(3), 0.0
    w = area2 / np.maximum(L, 1e-300)[:, None]  # the faces' widths across the edge, metres
    sag = np.where(across, w.mean(axis=1) * turn / 8.0, 0.0) + np.where(along, L * rim_turn / 8.0, 0.0)
    sag = sag[facet]
    z = 0.5 * (V_T[edges[facet, 0], 2] + V_T[edges[facet, 1], 2])
    s_n = sag * th.f / z / scale  # the sagitta on the normalised plane
    L_n = np.linalg.norm(xy[edges[facet, 1]] - xy[edges[facet, 0]], axis=1) / scale
    dF = np.abs(boundary_pressure(th, mid_f[facet] / scale, cut)).T @ (L_n * s_n)
    turns = np.r_[turn[across], rim_turn[along]]
    return dF, float(np.degrees(turns.max()))


def projected_union(xy: np.ndarray, faces: np.ndarray):
    """The union (shapely geometry) of the projected triangles xy[faces] (xy (n, 2),
    faces (m, 3)). Only the faces at fold edges (``fold_faces``) can bound it: their union
    is taken, and each region it encloses filled where a face inside covers it (the other
    faces only tell which enclosed regions are holes). Scales with the silhouette's edges,
    not the mesh's faces."""
    import shapely

    tri = xy[faces]
    area2 = np.abs(
        (tri[:, 1, 0] - tri[:, 0, 0]) * (tri[:, 2, 1] - tri[:, 0, 1])
        - (tri[:, 1, 1] - tri[:, 0, 1]) * (tri[:, 2, 0] - tri[:, 0, 0])
    )
    faces = faces[area2 > 1e-18 * max(1.0, float(np.abs(xy).max())) ** 2]
    rim = fold_faces(xy, faces)
    part = shapely.unary_union(shapely.polygons(xy[faces[rim]]))
    # the regions the fold faces enclose (holes of the union of them all, or between its
    # pieces, which may touch at a vertex only): each lies wholly inside the silhouette
    # or wholly outside it, for the silhouette's boundary is in ``part``
    x0, y0, x1, y1 = part.bounds
    box = shapely.box(x0 - 1.0, y0 - 1.0, x1 + 1.0, y1 + 1.0)
    rest = box.difference(part)
    enclosed = [
        g
        for g in getattr(rest, "geoms", [rest])
        if isinstance(g, shapely.Polygon) and not g.exterior.intersects(box.exterior)
    ]
    if not enclosed or not np.any(~rim):
        return part
    tree = shapely.STRtree(shapely.polygons(xy[faces[~rim]]))
    hit, _ = tree.query([g.representative_point() for g in enclosed], predicate="intersects")
    return shapely.unary_union([part, *(enclosed[i] for i in np.unique(hit))])
