"""The honesty run's truths for a scene's force: method 1 on the exactly visible pieces of
the mesh's faces, at a quadrature refined until two rules agree, and exact method 3 on the
mesh's exact central projection as a second, independent truth.

Method 1's own visibility (``render.targets.method1``) samples rays at its quadrature's
nodes: a shadow edge that falls between the nodes of a piece goes unseen, and refining the
rule moves which nodes see it, so its error neither shrinks steadily with the rule nor
shows in the difference between two rules. Here visibility is exact instead: each face
turned to the apex keeps the part of its central projection that no nearer face covers
(where two faces' projections overlap, which one is nearer is a half-plane of the
normalised plane: their planes' depths along a ray compare linearly in it), cut into
triangles and lifted back onto the face's plane. Method 1's integrand over those pieces
is smooth between the cut's breakpoints, so its quadrature converges, and two rules
agreeing is evidence of it.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ibs_force.estimator.method1 import Quadrature

#: method 1's rules on the visible pieces, coarse to fine: the smooth rule's cell halves
#: twice, and the polar rule on faces the cut crosses gains angular nodes fastest (its
#: error there is the angular one: a piece whose edge passes near the beam's axis)
RULES = (
    Quadrature(),
    Quadrature(cell=0.025, n_theta=12, n_r=16, n_split=6),
    Quadrature(cell=0.025, n_theta=24, n_r=16, n_split=12),
    Quadrature(cell=0.0125, n_theta=48, n_r=32, n_split=24),
)
#: two successive rules agreeing within this share of |F| (largest component) end the
#: refinement: far below any stated error the estimator gives
SELF_TOL_REL = 1e-8

#: triangles of the visible parts smaller than this (normalised plane; the beam's cut is the
#: unit disc) are dropped: the triangulation's slivers, whose corners may coincide once
#: lifted and projected again, and which carry no force that shows
SLIVER_AREA = 1e-18

#: the grid (normalised plane) the union and difference of the covers snap to: GEOS's
#: floating overlay can drop a cover that shares a corner with the face it is taken
#: from; snap rounding on a grid far below any force's resolution cannot
GRID = 1e-13


@dataclass(frozen=True)
class Truth:
    """A scene's truths: force_N (3,) N, frame T, method 1 on the visible pieces at the
    finest rule used; self_gap_N, its largest component's change from the rule before
    (N); rules, how many rules were used; silhouette_N (3,) N, exact method 3 on the
    mesh's projection; gap_N, the two truths' largest component difference (N)."""

    force_N: np.ndarray
    self_gap_N: float
    rules: int
    silhouette_N: np.ndarray
    gap_N: float

    @property
    def uncertainty_N(self) -> float:
        """How far the truth may be off (N): the larger of the two truths' gap and the
        refinement's last step."""
        return max(self.gap_N, self.self_gap_N)


def _front_faces(th, V_T: np.ndarray, faces: np.ndarray):
    """A closed outward mesh's faces turned to the apex: their indices (k,), corners on the
    normalised plane (k, 3, 2) counter-clockwise, unit normals (k, 3) and planes
    nu . p = d (k,), frame T. A face edge-on to the apex (``render.targets.EDGE_ON_REL``)
    covers nothing."""
    from ibs_force.render.targets import EDGE_ON_REL

    tri3 = V_T[faces]
    nu = np.cross(tri3[:, 1] - tri3[:, 0], tri3[:, 2] - tri3[:, 0])
    nn = np.linalg.norm(nu, axis=1)
    d = np.einsum("ij,ij->i", nu, tri3[:, 0])
    front = np.flatnonzero((nn > 0) & (d < -EDGE_ON_REL * nn * np.linalg.norm(tri3[:, 0], axis=1)))
    xi = tri3[front, :, :2] / tri3[front, :, 2:3] / th.tan_a0
    e1, e2 = xi[:, 1] - xi[:, 0], xi[:, 2] - xi[:, 0]
    xi = np.where((e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0] < 0)[:, None, None], xi[:, ::-1], xi)
    return front, xi, nu[front] / nn[front, None], d[front] / nn[front]


def _clip(poly: np.ndarray, a: np.ndarray) -> np.ndarray:
    """The part of a convex polygon poly (n, 2) where a[0] x + a[1] y + a[2] < 0
    (Sutherland-Hodgman on one half-plane): (m, 2), m = 0 where nothing is left."""
    if not len(poly):
        return poly
    s = poly @ a[:2] + a[2]
    out = []
    for i in range(len(poly)):
        j = (i + 1) % len(poly)
        if s[i] < 0:
            out.append(poly[i])
        if (s[i] < 0) != (s[j] < 0):
            out.append(poly[i] + s[i] / (s[i] - s[j]) * (poly[j] - poly[i]))
    return np.array(out) if len(out) >= 3 else np.zeros((0, 2))


def _cover(tri_f: np.ndarray, tri_g: np.ndarray, a: np.ndarray) -> np.ndarray:
    """Where face g hides face f: f's projection (3, 2) within g's (3, 2), both
    counter-clockwise, on the side a (3,) of the normalised plane where g is nearer
    (``_clip``'s half-plane). A convex polygon (m, 2), m = 0 for none."""
    poly = _clip(tri_f, a)
    for k in range(3):  # inside g: left of each of its edges
        p, q = tri_g[k], tri_g[(k + 1) % 3]
        e = q - p
        poly = _clip(poly, np.array([e[1], -e[0], e[0] * p[1] - e[1] * p[0]]))
    return poly


def convex_parts(target) -> np.ndarray:
    """Per face (m,), the label of the convex part it belongs to, -1 where its connected
    part is not convex: two faces of one convex closed part never hide each other."""
    import trimesh
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    faces = target.faces
    nv = len(target.V_M)
    rows = np.repeat(np.arange(len(faces)), 3)
    adj = coo_matrix((np.ones(len(rows)), (rows, faces.reshape(-1))), shape=(len(faces), nv)).tocsr()
    n, label = connected_components(adj @ adj.T, directed=False)
    for k in range(n):
        sel = label == k
        used, own = np.unique(faces[sel], return_inverse=True)
        if not trimesh.Trimesh(target.V_M[used], own.reshape(-1, 3), process=False).is_convex:
            label[sel] = -1
    return label


def visible_pieces(th, target, pose) -> tuple[np.ndarray, np.ndarray]:
    """The visible parts of a closed outward mesh's faces, seen from the apex, as
    triangles on the faces' planes: vertices (3k, 3) m in T and faces (k, 3), each
    counter-clockwise seen from outside (the face's own normal).

    A face's visible part is its projection less, for every face of another part (or of
    its own part where that is not convex: ``convex_parts``) whose projection overlaps
    it, the overlap where that face is nearer: with planes nu . p = d and a ray
    p = lambda (t xi, 1), face g is nearer than f where (d_g nu_f - d_f nu_g) . (t xi, 1)
    < 0 (both faces turned to the apex, so nu . (t xi, 1) < 0 on each). Only faces turned
    to the apex can cover: any ray into a closed part passes one of them first. The
    covers are clipped here (``_cover``, convex); shapely takes their union away (on ``GRID``)."""
    import shapely

    t = th.tan_a0
    idx, xi, nu, d = _front_faces(th, pose.to_T(target.V_M), target.faces)
    part = convex_parts(target)[idx]
    polys = shapely.polygons(xi)
    f_idx, g_idx = shapely.STRtree(polys).query(polys, predicate="intersects")
    keep = (f_idx != g_idx) & ((part[f_idx] != part[g_idx]) | (part[f_idx] < 0))
    covers = [[] for _ in range(len(xi))]
    for f, g in zip(f_idx[keep], g_idx[keep]):
        a = d[g] * nu[f] - d[f] * nu[g]
        c = _cover(xi[f], xi[g], np.array([a[0] * t, a[1] * t, a[2]]))
        if len(c) and shapely.area(cover := shapely.Polygon(c)) > SLIVER_AREA:  # no degenerate ring to the union
            covers[f].append(cover)
    V = []
    for f in range(len(xi)):
        vis = shapely.difference(polys[f], shapely.union_all(covers[f], grid_size=GRID), grid_size=GRID)
        areas = [g for g in shapely.get_parts(vis) if isinstance(g, shapely.Polygon) and g.area > 0]
        if not areas:
            continue
        for tri in shapely.get_parts(shapely.constrained_delaunay_triangles(shapely.MultiPolygon(areas))):
            ray = np.c_[t * np.asarray(tri.exterior.coords)[:3], np.ones(3)]
            p = ray * (d[f] / (ray @ nu[f]))[:, None]  # on f's plane
            V.append(p if np.dot(np.cross(p[1] - p[0], p[2] - p[0]), nu[f]) > 0 else p[::-1])
    tri = np.array(V).reshape(-1, 3, 3)
    xy = tri[:, :, :2] / tri[:, :, 2:3] / t  # as method 1 will see them
    e1, e2 = xy[:, 1] - xy[:, 0], xy[:, 2] - xy[:, 0]
    tri = tri[0.5 * np.abs(e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0]) > SLIVER_AREA]
    return tri.reshape(-1, 3), np.arange(3 * len(tri)).reshape(-1, 3)


def method1_visible(th, V_T: np.ndarray, faces: np.ndarray, quad: Quadrature = Quadrature()) -> np.ndarray:
    """Method 1's force (3,), N, frame T, on pieces that are wholly lit (``visible_pieces``:
    vertices (n, 3) m in T, faces (k, 3)), no rays."""
    from ibs_force.estimator.method1 import force_mesh

    if not len(faces):
        return np.zeros(3)
    return force_mesh(th, V_T, faces, cut=True, first_hit=None, quad=quad).force_N


def silhouette_truth(th, target, pose) -> np.ndarray:
    """The second truth for the force (3,), N, frame T: exact method 3 on the mesh's exact
    central projection (``render.targets.mesh_silhouette_f``), no rays and no faces."""
    from ibs_force.estimator.method3 import force_exact
    from ibs_force.render.targets import mesh_silhouette_f

    return force_exact(th, mesh_silhouette_f(th, target, pose))


def scene_truth(th, target, pose) -> Truth:
    """Both truths of a closed outward mesh at a pose: method 1 on ``visible_pieces``
    through ``RULES`` until two successive rules agree within ``SELF_TOL_REL`` of |F|
    (or the rules run out), and ``silhouette_truth``."""
    from ibs_force.study import abs_error, force_floor_N

    V_T, faces = visible_pieces(th, target, pose)
    F = method1_visible(th, V_T, faces, RULES[0])
    step, used = np.inf, 1
    for quad in RULES[1:]:
        F_next = method1_visible(th, V_T, faces, quad)
        step, F, used = abs_error(F_next, F), F_next, used + 1
        if step <= SELF_TOL_REL * max(float(np.linalg.norm(F)), force_floor_N(th)):
            break
    F3 = silhouette_truth(th, target, pose)
    return Truth(F, float(step), used, F3, abs_error(F, F3))
