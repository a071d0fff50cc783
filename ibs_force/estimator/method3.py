"""Method 3: force from the target's central projection (physics notes §4).

Contours live on the projection plane z_T = f: ``xy_f`` is (n, 2) float, metres, in
T's x and y. A contour's orientation says what it is: counter-clockwise (positive
signed area) bounds material, clockwise bounds a hole. Several contours add up.

Under the conical beam the force on the projected element ds at (x, y, f) is
dF = m n U u0 ds with n the conical density at the plane and U = u0 [x/f, y/f, 1].
In normalised plane coordinates xi = xy_f / (f tan a0) this is
F = K * Int exp(-(C/2) r^2) [tan a0 xi, tan a0 eta, 1] dA,  K = m n0 u0^2 R0^2,
and the cut at alpha0 is the unit disc r <= 1.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence

import numpy as np

from ibs_force.estimator.thruster import Thruster

Contours = Sequence[np.ndarray]


def signed_area(xy: np.ndarray) -> float:
    """Signed area (shoelace) of a closed polygon xy (n, 2); > 0 if counter-clockwise."""
    x, y = xy[:, 0], xy[:, 1]
    return 0.5 * float(np.dot(x, np.roll(y, -1)) - np.dot(y, np.roll(x, -1)))


def orient(xy: np.ndarray, hole: bool = False) -> np.ndarray:
    """Return xy (n, 2) counter-clockwise (material) or clockwise (``hole=True``)."""
    xy = np.asarray(xy, float)
    return xy[::-1].copy() if (signed_area(xy) > 0) == hole else xy


def normalise(th: Thruster, xy_f: np.ndarray) -> np.ndarray:
    """f-plane metres (n, 2) -> normalised plane coordinates xi = xy_f / (f tan a0)."""
    return np.asarray(xy_f, float) / (th.f * th.tan_a0)


def _split_at_unit_circle(P: np.ndarray, Q: np.ndarray):
    """Split segments P->Q (n, 2) where they cross the unit circle.

    Returns the pieces' start and end points (m, 2) and whether each lies outside the
    circle; only the segments that cross it are split (each piece then lies wholly inside
    or wholly outside).
    """
    d = Q - P
    a = np.einsum("ij,ij->i", d, d)
    b = np.einsum("ij,ij->i", P, d)
    c = np.einsum("ij,ij->i", P, P) - 1.0
    disc = b * b - a * c
    sq = np.sqrt(np.where(disc > 0, disc, 0.0))
    a_safe = np.where(a > 0, a, 1.0)
    s1, s2 = (-b - sq) / a_safe, (-b + sq) / a_safe
    crosses = (disc > 0) & (a > 0) & (((s1 > 0) & (s1 < 1)) | ((s2 > 0) & (s2 < 1)))
    whole_out = ~crosses & (np.einsum("ij,ij->i", P + 0.5 * d, P + 0.5 * d) > 1.0)
    if not crosses.any():
        return P, Q, whole_out
    k = np.nonzero(crosses)[0]
    s = np.stack([np.zeros(len(k)), np.clip(s1[k], 0, 1), np.clip(s2[k], 0, 1), np.ones(len(k))], axis=1)
    pts = P[k, None, :] + s[:, :, None] * d[k, None, :]
    P2, Q2 = pts[:, :-1].reshape(-1, 2), pts[:, 1:].reshape(-1, 2)
    mid = 0.5 * (P2 + Q2)
    out2 = np.einsum("ij,ij->i", mid, mid) > 1.0
    keep = ~crosses
    return (np.concatenate([P[keep], P2]), np.concatenate([Q[keep], Q2]), np.concatenate([whole_out[keep], out2]))


def _erf_diff(x0: np.ndarray, x1: np.ndarray) -> np.ndarray:
    """erf(x1) - erf(x0) without cancellation far out in the tails."""
    from scipy.special import erf, erfc  # deferred: most frames never reach it (start-up)

    out = erf(x1) - erf(x0)
    pos, neg = x0 > 0, x1 < 0
    if pos.any():
        out[pos] = erfc(x0[pos]) - erfc(x1[pos])
    if neg.any():
        out[neg] = erfc(-x1[neg]) - erfc(-x0[neg])
    return out


def _inside_integrals(P: np.ndarray, Q: np.ndarray, a: float) -> np.ndarray:
    """Line integrals of straight pieces P->Q (n, 2) (normalised coordinates) for the
    whole Gaussian g = exp(-a r^2): each piece's share (n, 3) of
    [Int xi g dA, Int eta g dA, Int g dA] over the region the closed contour bounds.

    Int g dA = Oint G(r) dtheta with G = (1 - e^{-a r^2}) / (2a): along a line at signed
    distance h from the origin, Int e^{-a r^2} dtheta = sign(h) 2 pi [T(sqrt(2a)|h|, u/|h|)]
    (Owen's T, u the abscissa along the line). Int xi g dA = Oint Gt dy and
    Int eta g dA = -Oint Gt dx with Gt = -e^{-a r^2} / (2a): erf along the line.
    """
    from scipy.special import owens_t  # deferred: most frames never reach it (start-up)

    d = Q - P
    L = np.hypot(d[:, 0], d[:, 1])
    nz = L > 0
    dh = d / np.where(nz, L, 1.0)[:, None]
    u0 = np.einsum("ij,ij->i", P, dh)
    u1 = np.einsum("ij,ij->i", Q, dh)
    h = P[:, 0] * dh[:, 1] - P[:, 1] * dh[:, 0]
    dtheta = _dtheta(P, Q)
    ah = np.abs(h)
    hs = np.where(ah > 0, ah, 1.0)
    H = np.sqrt(2.0 * a) * ah
    dT = owens_t(H, u1 / hs) - owens_t(H, u0 / hs)
    Iz = np.where(ah > 0, (dtheta - np.sign(h) * 2.0 * np.pi * dT) / (2.0 * a), 0.0)
    sa = np.sqrt(a)
    S = np.exp(-a * h * h) * (np.sqrt(np.pi) / (4.0 * a * sa)) * _erf_diff(sa * u0, sa * u1)
    S = np.where(nz, S, 0.0)
    return np.stack([-dh[:, 1] * S, dh[:, 0] * S, Iz], axis=1)


def _dtheta(P: np.ndarray, Q: np.ndarray) -> np.ndarray:
    """Angle (n,) that each piece P->Q subtends at the origin, in (-pi, pi]."""
    return np.arctan2(P[:, 0] * Q[:, 1] - P[:, 1] * Q[:, 0], np.einsum("ij,ij->i", P, Q))


def _outside_integrals(P: np.ndarray, Q: np.ndarray, a: float) -> np.ndarray:
    """As _inside_integrals, for pieces outside the cut circle: G and Gt frozen at r = 1."""
    ea = np.exp(-a)
    d = Q - P
    return np.stack([-ea / (2 * a) * d[:, 1], ea / (2 * a) * d[:, 0], (1.0 - ea) / (2 * a) * _dtheta(P, Q)], axis=1)


def gaussian_moments(xi_contours: Iterable[np.ndarray], a: float, cut: bool) -> np.ndarray:
    """[Int xi g, Int eta g, Int g] over the oriented contours, g = exp(-a r^2).

    xi_contours : oriented closed polygons (n_k, 2) in normalised plane coordinates
    (closing edge implied). ``cut`` restricts the integral to the unit disc: the cut
    integrand's G is continuous with a kink at r = 1, so Green's theorem holds piecewise
    once every edge is split there. Exact up to floating point (exp, erf, Owen's T).
    """
    polys = [np.asarray(c, float) for c in xi_contours if len(c) >= 3]
    if not polys:
        return np.zeros(3)
    P = np.concatenate(polys)
    Q = np.concatenate([np.roll(c, -1, axis=0) for c in polys])
    return segment_moments(P, Q, a, cut)


#: with ``fast``, pieces shorter than this times their distance to the beam axis are
#: integrated by 3-point Gauss-Legendre: relative error about FAST_RATIO^6 = 1.6e-8 each
FAST_RATIO = 0.05


def segment_moments(P: np.ndarray, Q: np.ndarray, a: float, cut: bool, fast: bool = False) -> np.ndarray:
    """As gaussian_moments, for oriented segments P->Q (n, 2) that together bound the
    region (material on their left); they need not be chained into polygons.

    ``fast`` (for the many pixel-size segments of an image): pieces short against their
    distance to the axis take 3-point Gauss-Legendre in a compiled loop, the others the
    closed forms.
    """
    if len(P) == 0:
        return np.zeros(3)
    if fast:
        from ibs_force.estimator._method3_kernels import segment_moments_fast

        P = np.ascontiguousarray(P, dtype=np.float64)
        Q = np.ascontiguousarray(Q, dtype=np.float64)
        total, near = segment_moments_fast(P, Q, a, cut, FAST_RATIO)
        if len(near):
            total = total + segment_moments(P[near], Q[near], a, cut)
        return total
    if not cut:
        return _inside_integrals(P, Q, a).sum(axis=0)
    P, Q, outside = _split_at_unit_circle(P, Q)
    total = _inside_integrals(P[~outside], Q[~outside], a).sum(axis=0)
    if outside.any():
        total += _outside_integrals(P[outside], Q[outside], a).sum(axis=0)
    return total


def force_exact(th: Thruster, contours_xy_f: Contours, cut: bool = True) -> np.ndarray:
    """Exact method 3: force (3,) in N, frame T, from oriented f-plane contours (metres).

    Conical beam (physics notes §4, boundary-integral variant): O(number of vertices),
    no grid. ``cut`` counts only ions inside the cone of half-angle alpha0.
    """
    return force_from_moments(th, gaussian_moments([normalise(th, c) for c in contours_xy_f], th.C / 2.0, cut))


def force_from_moments(th: Thruster, moments: np.ndarray) -> np.ndarray:
    """Force (3,), N, from [Int xi g, Int eta g, Int g] on the normalised plane."""
    Mx, My, M0 = moments
    return th.K * np.array([th.tan_a0 * Mx, th.tan_a0 * My, M0])


def force_from_segments(
    th: Thruster, P_f: np.ndarray, Q_f: np.ndarray, cut: bool = True, fast: bool = False
) -> np.ndarray:
    """Exact method 3 on oriented f-plane segments P_f->Q_f (n, 2), metres: force (3,), N.
    ``fast``: see segment_moments."""
    return force_from_moments(th, segment_moments(normalise(th, P_f), normalise(th, Q_f), th.C / 2.0, cut, fast))


def edge_sensitivity_sums(
    th: Thruster, P_n: np.ndarray, Q_n: np.ndarray, L_px: np.ndarray, fallback: np.ndarray, cut: bool = True
):
    """How the force moves when the boundary moves. For each oriented segment P_n->Q_n
    (n, 2) of the normalised plane, L_px (n,) its length in pixels, the force change g
    (3,), N, per pixel of outward shift: the pressure at its midpoint times its length
    (K (tan a0 m, 1) exp(-C |m|^2 / 2) L_n), times L_n / L_px normalised units per pixel.
    A uniform dilation by d px changes the force by d sum g. Returns (sum g, sum g^2, sum
    |g| over the segments where ``fallback``), each (3,) (compiled: ``_method3_kernels.edge_sums``)."""
    from ibs_force.estimator._method3_kernels import edge_sums

    sg, sg2, sfb = edge_sums(
        np.ascontiguousarray(P_n, float),
        np.ascontiguousarray(Q_n, float),
        np.ascontiguousarray(L_px, float),
        np.ascontiguousarray(fallback, np.bool_),
        float(th.C),
        float(th.tan_a0),
        bool(cut),
    )
    return th.K * sg, th.K**2 * sg2, th.K * sfb


def edge_gains(th: Thruster, xy_P: np.ndarray, xy_Q: np.ndarray, L_px: np.ndarray, cut: bool = True) -> np.ndarray:
    """(n, 3) N per px, frame T: each segment's force change per pixel of outward shift,
    segments xy_P -> xy_Q (n, 2) on the f-plane, metres, L_px (n,) their lengths in pixels:
    the terms ``edge_sensitivity_sums`` sums, segment by segment."""
    scale = th.f * th.tan_a0
    P_n, Q_n = xy_P / scale, xy_Q / scale
    d = Q_n - P_n
    L_n = np.hypot(d[:, 0], d[:, 1])
    return boundary_pressure(th, 0.5 * (P_n + Q_n), cut) * (L_n * L_n / np.maximum(L_px, 1e-12))[:, None]


def boundary_pressure(th: Thruster, m_n: np.ndarray, cut: bool = True) -> np.ndarray:
    """The force per unit area of the normalised plane, N, frame T, at points m_n (n, 2):
    K (tan a0 m, 1) exp(-C |m|^2 / 2) (the integrand of method 3), zero outside the cut
    circle if cut. Moving a boundary element of length L outward by s changes the force
    by this times L s."""
    r2 = np.einsum("ij,ij->i", m_n, m_n)
    e = th.K * np.exp(-0.5 * th.C * r2)
    if cut:
        e = np.where(r2 <= 1.0, e, 0.0)
    return np.c_[th.tan_a0 * m_n * e[:, None], e]


def grid_elements(th: Thruster, rings: int = 20, sectors: int | None = None, cut: bool = True):
    """The study's grid: I rings of equal angle step alpha0/I, J = 2I sectors.

    Returns element centres (N, 2) in normalised plane coordinates and their areas (N,).
    Without the cut the same angle step continues out to where the Gaussian is below
    e^-27 (r = 3).
    """
    if rings < 1 or (sectors is not None and sectors < 1):
        raise ValueError(f"rings and sectors must be positive, got I={rings}, J={sectors}")
    J = 2 * rings if sectors is None else sectors
    a0 = np.radians(th.alpha0_deg)
    step = a0 / rings
    n_rings = rings if cut else int(np.ceil(np.arctan(3.0 * th.tan_a0) / step))
    gam = step * np.arange(n_rings + 1)
    r_edge = np.tan(gam) / th.tan_a0
    r_c = np.tan(0.5 * (gam[1:] + gam[:-1])) / th.tan_a0
    phi = 2.0 * np.pi * (np.arange(J) + 0.5) / J
    area = (np.pi / J) * (r_edge[1:] ** 2 - r_edge[:-1] ** 2)
    R, PHI = np.meshgrid(r_c, phi, indexing="ij")
    centres = np.stack([R * np.cos(PHI), R * np.sin(PHI)], axis=-1).reshape(-1, 2)
    return centres, np.repeat(area, J)


#: the point-in-polygon test takes a contour's edges in blocks of about this many
#: (edge, point) pairs to test (the arrays it holds at once)
INSIDE_BLOCK = 1 << 20


def winding_inside(points: np.ndarray, contours: Contours) -> np.ndarray:
    """True where points (N, 2) lie in the region bounded by the oriented contours (each
    (n, 2), closed from its last point back to its first): a counter-clockwise contour
    counts +1 where it holds a point, a clockwise one (a hole) -1, and the point is inside
    where they sum to 1 or more. A contour holds a point if a ray from it towards +x
    crosses its edges an odd number of times; an edge is crossed if its ends lie on either
    side of the ray (one at or above it, y >= y_point, the other below) and the ray meets
    it at or beyond the point (the test without division, as in matplotlib's
    ``Path.contains_points``). Only the points within an edge's span in y are tested
    against it (the points sorted by y). A point that is not finite lies in none."""
    pts = np.asarray(points, float).reshape(-1, 2)
    finite = np.all(np.isfinite(pts), axis=1)
    pts = np.where(finite[:, None], pts, 0.0)
    order = np.argsort(pts[:, 1], kind="stable")
    y_sorted = pts[order, 1]
    count = np.zeros(len(pts))
    for c in contours:
        c = np.asarray(c, float)
        if len(c) < 3:
            continue
        crossings = _ray_crossings(pts, order, y_sorted, c)
        count += (1.0 if signed_area(c) > 0 else -1.0) * (crossings & 1).astype(bool)
    return (count > 0.5) & finite


def _ray_crossings(pts: np.ndarray, order: np.ndarray, y_sorted: np.ndarray, c: np.ndarray) -> np.ndarray:
    """How many edges of the closed polygon c (n, 2) the ray from each point of pts (N, 2)
    towards +x crosses, (N,) int (``winding_inside``; ``order`` sorts pts by y, giving
    ``y_sorted``)."""
    x0, y0 = c[:, 0], c[:, 1]
    x1, y1 = np.roll(x0, -1), np.roll(y0, -1)  # edge k: vertex k to vertex k + 1
    lo = np.searchsorted(y_sorted, np.minimum(y0, y1), side="right")  # the points min < y <= max
    n = np.searchsorted(y_sorted, np.maximum(y0, y1), side="right") - lo
    ends = np.cumsum(n)
    crossings = np.zeros(len(pts), np.int64)
    first = 0
    while first < len(c):
        last = max(int(np.searchsorted(ends, ends[first] - n[first] + INSIDE_BLOCK, side="right")), first + 1)
        e = np.arange(first, last)
        k = np.repeat(e, n[e])  # the edge of each pair
        j = order[np.repeat(lo[e] - (np.cumsum(n[e]) - n[e]), n[e]) + np.arange(len(k))]  # its point
        tx, ty = pts[j, 0], pts[j, 1]
        meets = ((y1[k] - ty) * (x0[k] - x1[k]) >= (x1[k] - tx) * (y0[k] - y1[k])) == (y1[k] >= ty)
        crossings += np.bincount(j[meets], minlength=len(pts))
        first = last
    return crossings


def force_grid(
    th: Thruster, contours_xy_f: Contours, rings: int = 20, sectors: int | None = None, cut: bool = True
) -> np.ndarray:
    """The study's method 3 on the I x J grid: force (3,) in N, frame T.

    Elements whose centre lies inside the contours count, each with the density and
    velocity at its centre (physics notes §4).
    """
    centres, area = grid_elements(th, rings, sectors, cut)
    xi = [normalise(th, c) for c in contours_xy_f]
    w = area * np.exp(-th.C / 2.0 * np.einsum("ij,ij->i", centres, centres))
    w = w * winding_inside(centres, xi)
    return th.K * np.array([th.tan_a0 * w @ centres[:, 0], th.tan_a0 * w @ centres[:, 1], w.sum()])


def torque_from_force(com_T: np.ndarray, force_T: np.ndarray) -> np.ndarray:
    """Torque about the CoM, N m, frame T: -B x F (every dF acts through the apex)."""
    return -np.cross(np.asarray(com_T, float), np.asarray(force_T, float))
