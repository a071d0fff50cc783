"""Method 1, mesh truth: the force law of physics notes §3 integrated over the faces of a
triangle mesh that the beam reaches first.

Each front face is integrated through its central projection: a point xi of the
normalised f-plane (xi = (x/z, y/z) / tan a0) is the ray from the apex that hits the
face's plane at p = lambda (tan a0 xi, 1); there the 3-D beam (density and velocity of
either beam model) and the face's normal give dF = m n U max(0, -nu . U) ds, with
ds = tan^2 a0 lambda^2 / |nu . omega| dA_xi. Under the conical beam this reduces, point by
point, to method 3's integrand, which is the identity physics notes §3 states.

Quadrature: faces wholly inside the cut (or all faces without cut) take a degree-5
7-point rule on 4^k sub-triangles, k chosen from the projected size; faces that the cut
circle crosses take a polar product rule whose breakpoints are the vertices' angles and
the circle's crossings, so that the kink of the cut is integrated exactly.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from ibs_force.estimator.frames import check_ahead_of_apex
from ibs_force.estimator.thruster import Thruster, beam_at

# Dunavant's degree-5 rule: barycentric points and weights (sum 1).
_A1, _B1, _W1 = 0.059715871789770, 0.470142064105115, 0.132394152788506
_A2, _B2, _W2 = 0.797426985353087, 0.101286507323456, 0.125939180544827
_DUNAVANT = (
    np.array(
        [
            [1 / 3, 1 / 3, 1 / 3],
            [_A1, _B1, _B1],
            [_B1, _A1, _B1],
            [_B1, _B1, _A1],
            [_A2, _B2, _B2],
            [_B2, _A2, _B2],
            [_B2, _B2, _A2],
        ]
    ),
    np.array([0.225, _W1, _W1, _W1, _W2, _W2, _W2]),
)
MAX_LEVEL = 7


@dataclass(frozen=True)
class Quadrature:
    """Resolution of method 1. cell: largest sub-triangle edge, normalised plane units
    (the beam's Gaussian has width 1/sqrt(C) = 0.41 there). n_theta, n_r, n_split: polar
    rule on faces that the cut crosses (nodes per angular piece, radial nodes, pieces per
    interval between breakpoints); small_*: the same for such faces no larger than cell
    (a fine mesh's faces, or a shadow's pieces: the integrand is smooth on them between
    the breakpoints, so 3 x 3 Gauss nodes per interval hold about (cell / 0.41)^6).
    max_shadow_depth: how often a face that a shadow
    edge crosses is split in four (non-convex meshes only), down to pieces of edge
    cell / 2^max_shadow_depth at the finest (a fine mesh's faces are split fewer times)."""

    cell: float = 0.05
    n_theta: int = 6
    n_r: int = 8
    n_split: int = 3
    max_shadow_depth: int = 8
    small_n_theta: int = 3
    small_n_r: int = 3
    small_n_split: int = 1


@lru_cache(maxsize=MAX_LEVEL + 1)
def _subdivided_rule(level: int):
    """Barycentric nodes (n, 3) and weights (n,) of the 7-point rule on 4^level pieces."""
    tris = np.eye(3)[None]  # (1, 3, 3): corners in barycentric coordinates
    for _ in range(level):
        tris = _split4(tris)
    pts, w = _DUNAVANT
    nodes = np.einsum("qk,tkj->tqj", pts, tris).reshape(-1, 3)
    return nodes, np.tile(w, len(tris)) / len(tris)


def _cross2(a, b):
    return a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0]


def _half_planes(tri: np.ndarray):
    """Edges e (n, 3, 2), inward normals nrm and offsets c of counter-clockwise triangles
    (n, 3, 2): a point x is inside where nrm . x >= c for all three edges."""
    e = np.roll(tri, -1, axis=1) - tri
    nrm = np.stack([-e[..., 1], e[..., 0]], axis=-1)
    return e, nrm, np.einsum("ski,ski->sk", nrm, tri)


def _polar_rule(tri: np.ndarray, n_theta: int, n_r: int, n_split: int):
    """Nodes and weights on tri (S, 3, 2) (counter-clockwise) intersected with the unit disc:
    n_split angular pieces per interval between breakpoints (the vertices' angles and the
    circle's crossings), n_theta Gauss nodes on each, n_r along each ray.

    Returns points (S, n, 2) and weights (S, n) (area element r dr dtheta included).
    """
    S = len(tri)
    e, nrm, c = _half_planes(tri)
    origin_in = np.all(c <= 0, axis=1)
    # where the edges cross the unit circle
    a = np.einsum("ski,ski->sk", e, e)
    b = np.einsum("ski,ski->sk", tri, e)
    cc = np.einsum("ski,ski->sk", tri, tri) - 1
    disc = b * b - a * cc
    sq = np.sqrt(np.clip(disc, 0, None))
    roots = np.stack([(-b - sq) / a, (-b + sq) / a], axis=-1)  # (S, 3, 2)
    ok = (disc[..., None] > 0) & (roots > 0) & (roots < 1)
    cross_pts = tri[:, :, None, :] + roots[..., None] * e[:, :, None, :]
    ang_cross = np.where(ok, np.arctan2(cross_pts[..., 1], cross_pts[..., 0]), np.nan).reshape(S, 6)
    ang_vert = np.arctan2(tri[..., 1], tri[..., 0])
    cen = tri.mean(axis=1)
    base = np.where(origin_in, 0.0, np.arctan2(cen[:, 1], cen[:, 0]))

    def rel(ang):
        r = np.mod(ang - base[:, None] + np.pi, 2 * np.pi) - np.pi
        return np.where(origin_in[:, None], np.mod(ang, 2 * np.pi), r)

    rv = rel(ang_vert)
    lo = np.where(origin_in, 0.0, rv.min(axis=1))
    hi = np.where(origin_in, 2 * np.pi, rv.max(axis=1))
    bps = np.concatenate([lo[:, None], hi[:, None], rv, rel(ang_cross)], axis=1)
    bps = np.where(np.isnan(bps), hi[:, None], bps)
    bps = np.sort(np.clip(bps, lo[:, None], hi[:, None]), axis=1)  # (S, 11)
    t0, t1 = bps[:, :-1], bps[:, 1:]
    frac = np.arange(n_split + 1) / n_split
    edges = t0[..., None] + (t1 - t0)[..., None] * frac  # (S, 10, n_split + 1)
    s0, s1 = edges[..., :-1].reshape(S, -1), edges[..., 1:].reshape(S, -1)
    xt, wt = np.polynomial.legendre.leggauss(n_theta)
    th = (s0[..., None] + s1[..., None]) / 2 + (s1 - s0)[..., None] / 2 * xt  # (S, I, nt)
    wth = (s1 - s0)[..., None] / 2 * wt
    ang = th + base[:, None, None]
    u = np.stack([np.cos(ang), np.sin(ang)], axis=-1)  # (S, I, nt, 2)
    den = np.einsum("sitj,skj->sitk", u, nrm)
    with np.errstate(divide="ignore", invalid="ignore"):
        bound = c[:, None, None, :] / den
    lower = np.maximum(np.where(den > 0, bound, -np.inf).max(axis=-1), 0.0)
    upper = np.minimum(np.where(den < 0, bound, np.inf).min(axis=-1), 1.0)
    length = np.clip(upper - lower, 0.0, None)
    xr, wr = np.polynomial.legendre.leggauss(n_r)
    r = lower[..., None] + length[..., None] * (xr + 1) / 2  # (S, I, nt, nr)
    w = wth[..., None] * wr * length[..., None] / 2 * r
    pts = r[..., None] * u[..., None, :]
    return pts.reshape(S, -1, 2), w.reshape(S, -1)


@dataclass(frozen=True)
class Method1Result:
    force_N: np.ndarray  # (3,), frame T
    torque_Nm: np.ndarray | None  # (3,), about the CoM, frame T; None without a CoM
    n_front_faces: int
    n_nodes: int


FirstHit = Callable[[np.ndarray], np.ndarray]


def force_mesh(
    th: Thruster,
    V_T: np.ndarray,
    faces: np.ndarray,
    com_T=None,
    cut: bool = True,
    first_hit: FirstHit | None = None,
    quad: Quadrature = Quadrature(),
    outward: bool = False,
) -> Method1Result:
    """Method 1 on a triangle mesh placed in T.

    V_T : (nv, 3) float, vertices in T, metres. faces : (nf, 3) int; counter-clockwise
    seen from outside (outward normals) where first_hit is None. com_T : (3,) CoM in T for
    the torque, or None. first_hit : for a non-convex mesh, a function of ray directions
    (n, 3) from the apex that returns the index of the first face hit (-1 for none): every
    face then counts where it is hit first, whatever its winding (non-watertight and
    multi-body meshes included); None means the mesh is convex with outward normals, so
    that every face towards the apex is wholly lit. outward : the mesh is closed with
    outward normals, so that faces turned away from the apex are never hit first (rays
    are cast for the others only).
    """
    V_T = np.asarray(V_T, float)
    faces = np.asarray(faces)
    if V_T.ndim != 2 or V_T.shape[1] != 3 or faces.ndim != 2 or faces.shape[1] != 3 or len(faces) == 0:
        raise ValueError("mesh must have vertices (n, 3) and at least one triangle face (m, 3)")
    if not np.all(np.isfinite(V_T)):
        raise ValueError("mesh vertices must be finite")
    check_ahead_of_apex(V_T)
    tri3 = V_T[faces]
    nu = np.cross(tri3[:, 1] - tri3[:, 0], tri3[:, 2] - tri3[:, 0])
    nn = np.linalg.norm(nu, axis=1)
    keep = nn > 0
    nu = nu / np.where(keep, nn, 1.0)[:, None]
    d = np.einsum("ij,ij->i", nu, tri3[:, 0])  # the face's plane: nu . p = d for its every point
    facing = d < 0
    if first_hit is None:  # convex, outward normals: the faces towards the apex are lit
        front = keep & facing
    elif outward:  # closed, outward: the faces towards the apex; the rays tell which are lit
        front = keep & facing
    else:  # whatever the winding: every face, its normal towards the apex; the rays tell the first surface
        front = keep
        nu = np.where(facing[:, None], nu, -nu)
        d = -np.abs(d)
    idx_all = np.nonzero(front)[0]
    com = None if com_T is None else np.asarray(com_T, float)
    F, T, n_nodes = np.zeros(3), np.zeros(3), 0
    seen_lit = np.zeros(len(faces), bool)  # faces that some ray hits first (non-convex meshes)
    for start in range(0, len(idx_all), FACES_PER_CHUNK):  # bounded memory on large meshes
        idx = idx_all[start : start + FACES_PER_CHUNK]
        dF_sum, dT_sum, n = _force_faces(th, tri3, nu, d, idx, com, cut, first_hit, quad, seen_lit)
        F, T, n_nodes = F + dF_sum, T + dT_sum, n_nodes + n
    n_front = len(idx_all) if first_hit is None else int(seen_lit.sum())
    return Method1Result(F, None if com is None else T, n_front, n_nodes)


#: method 1 takes a large mesh's faces this many at a time (its rays and nodes in memory)
FACES_PER_CHUNK = 50_000


def _force_faces(
    th: Thruster,
    tri3: np.ndarray,
    nu: np.ndarray,
    d: np.ndarray,
    idx: np.ndarray,
    com,
    cut: bool,
    first_hit,
    quad: Quadrature,
    seen_lit: np.ndarray,
):
    """Method 1's force (3,), torque (3,) and node count over the faces idx of the mesh
    tri3 (m, 3, 3) with normals nu (m, 3), planes nu . p = d (m,); marks seen_lit (m,)
    where a ray hits first."""
    tri = tri3[idx, :, :2] / tri3[idx, :, 2:3] / th.tan_a0  # (n, 3, 2) normalised plane
    # front faces project counter-clockwise only if seen from their outer side: make sure
    area2 = _cross2(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    tri = np.where((area2 < 0)[:, None, None], tri[:, ::-1], tri)
    F, T, n_nodes = np.zeros(3), np.zeros(3), 0
    parent = idx  # mesh face of each piece
    for depth in range(quad.max_shadow_depth + 1):
        xi, w, piece = _nodes(tri, cut, quad)
        if len(xi) == 0:
            break
        n_nodes += len(xi)
        f = parent[piece]
        last = first_hit is None or depth == quad.max_shadow_depth
        if first_hit is not None:
            lit = first_hit(np.c_[th.tan_a0 * xi, np.ones(len(xi))]) == f  # rays (x/z, y/z, 1)
            seen_lit[f[lit]] = True
            n_lit = np.bincount(piece, lit, minlength=len(tri))
            n_all = np.bincount(piece, minlength=len(tri))
            mixed = (n_lit > 0) & (n_lit < n_all)
            # a mixed piece is split until its edges reach the finest shadow cell
            size = np.linalg.norm(np.roll(tri, -1, axis=1) - tri, axis=2).max(axis=1)
            mixed &= size > quad.cell * 2.0**-quad.max_shadow_depth
            w = w * lit
            if not last:  # pieces wholly lit or dark (or as small as the finest cell) are done; mixed ones split
                done = ~mixed[piece]
                xi, w, f = xi[done], w[done], f[done]
        dF, dT = _force_at_nodes(th, nu[f], d[f], xi, w, com)
        F += dF
        if com is not None:
            T += dT
        if last or not mixed.any():
            break
        tri, parent = _split4(tri[mixed]), np.repeat(parent[mixed], 4)
    return F, T, n_nodes


def _split4(tri: np.ndarray) -> np.ndarray:
    """Each triangle (n, 3, d) into its 4 midpoint children, (4n, 3, d), same orientation."""
    a, b, c = tri[:, 0], tri[:, 1], tri[:, 2]
    ab, bc, ca = (a + b) / 2, (b + c) / 2, (c + a) / 2
    children = [np.stack(t, 1) for t in ((a, ab, ca), (ab, b, bc), (ca, bc, c), (ab, bc, ca))]
    return np.stack(children, 1).reshape(-1, 3, tri.shape[2])


def _nodes(tri: np.ndarray, cut: bool, quad: Quadrature):
    """Quadrature nodes on projected triangles tri (n, 3, 2), counter-clockwise.

    Returns points (N, 2), weights (N,) (normalised plane area) and the triangle of each.
    """
    area = 0.5 * _cross2(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    pts_list, w_list, i_list = [], [], []
    smooth = np.ones(len(tri), bool)
    if cut:
        r2 = np.einsum("nki,nki->nk", tri, tri)
        smooth = np.all(r2 <= 1.0, axis=1)
        e, _, c = _half_planes(tri)
        t = np.clip(-np.einsum("nki,nki->nk", tri, e) / np.maximum(np.einsum("nki,nki->nk", e, e), 1e-300), 0, 1)
        near = tri + t[..., None] * e
        dist2 = np.einsum("nki,nki->nk", near, near).min(axis=1)
        origin_in = np.all(c <= 0, axis=1)
        straddle = ~smooth & ((dist2 < 1.0) | origin_in)
    edge = np.linalg.norm(np.roll(tri, -1, axis=1) - tri, axis=2).max(axis=1)
    if cut and straddle.any():
        small = edge <= quad.cell
        for sel, rule in (
            (straddle & ~small, (quad.n_theta, quad.n_r, quad.n_split)),
            (straddle & small, (quad.small_n_theta, quad.small_n_r, quad.small_n_split)),
        ):
            if sel.any():
                p, w = _polar_rule(tri[sel], *rule)
                pts_list.append(p.reshape(-1, 2))
                w_list.append(w.reshape(-1))
                i_list.append(np.repeat(np.nonzero(sel)[0], p.shape[1]))
    level = np.clip(np.ceil(np.log2(np.maximum(edge, 1e-300) / quad.cell)), 0, MAX_LEVEL).astype(int)
    for k in np.unique(level[smooth]):
        sel = np.nonzero(smooth & (level == k))[0]
        bary, wq = _subdivided_rule(int(k))
        pts_list.append(np.einsum("qk,nkj->nqj", bary, tri[sel]).reshape(-1, 2))
        w_list.append((area[sel][:, None] * wq).reshape(-1))
        i_list.append(np.repeat(sel, len(wq)))
    if not pts_list:
        return np.zeros((0, 2)), np.zeros(0), np.zeros(0, int)
    return np.concatenate(pts_list), np.concatenate(w_list), np.concatenate(i_list)


def _force_at_nodes(th: Thruster, nu: np.ndarray, d: np.ndarray, xi: np.ndarray, w: np.ndarray, com):
    """The force (3,) on nodes xi (N, 2) of the normalised plane, weights w (N,) (its
    area), each on the face of normal nu (N, 3) and plane nu . p = d (N,) (frame T), and
    their torque (3,) about com (3,) (None: no torque).

    The ray (tan a0 xi, 1) meets the face at p = lambda (tan a0 xi, 1), where the beam
    (``thruster.beam_at``: U = u0 (x s, y s, 1)) gives dF = m n max(0, -nu . U) ds U,
    ds = tan^2 a0 lambda^2 / |nu . omega| dA_xi: dF = q (x s, y s, 1) with q the scalar
    below, so that the sums are dot products over the nodes.
    """
    wx, wy = th.tan_a0 * xi[:, 0], th.tan_a0 * xi[:, 1]
    nd = nu[:, 0] * wx + nu[:, 1] * wy + nu[:, 2]  # nu . omega
    z = d / nd  # lambda: the hit point's z
    x, y = z * wx, z * wy
    n, s = beam_at(th, x, y, z)
    a, b = x * s, y * s  # U / u0 = (a, b, 1)
    q = (
        (th.m_ion * th.u0**2 * th.tan_a0**2)
        * n
        * np.maximum(0.0, -(nu[:, 0] * a + nu[:, 1] * b + nu[:, 2]))
        * (z * z / np.abs(nd) * w)
    )
    F = np.array([_dot(q, a), _dot(q, b), q.sum()])
    if com is None:
        return F, None
    qa, qb = q * a, q * b  # sum of p x dF, less com x F
    return F, np.array([_dot(y, q) - _dot(z, qb), _dot(z, qa) - _dot(x, q), _dot(x, qb) - _dot(y, qa)]) - np.cross(
        com, F
    )


def _dot(u: np.ndarray, v: np.ndarray) -> float:
    """sum(u v) over (N,) arrays, summed in the same order whatever the machine's threads
    (a threaded BLAS would make a sweep's rows depend on its workers' thread counts)."""
    return float(np.einsum("i,i->", u, v))
