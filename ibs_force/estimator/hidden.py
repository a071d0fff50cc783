"""What the apex sees that a camera away from it cannot.

*Occlusion junctions.* Where one part of the target passes in front of another in the
camera's view, the outline runs from the front part's edge onto the back part's at a
junction, and its depth jumps there (``offset.JUMP_SHARE``). From the apex the front part
is displaced against the back one by the parallax between the two depths: the lifted
outline (``offset.Outline``) bridges that displacement with a straight gap segment, while
the apex sees the back part's edge go on behind the front part until it meets the front
part's edge, or sees the front part cover some of it. The area between is a triangle on
the gap; with the two edges meeting it at the right angle and half of it, its area is half
the gap's square, the error each junction adds, taken with its sign unknown. Its force is
``method3.boundary_pressure`` at the gap's midpoint times that area.

*Faces behind a crease.* At a sharp edge of the camera's outline (a crease, the depth
profile's fit no rim), the surface beyond it turns away from the camera, by an angle beta
the depth cannot tell. Where the apex lies off the camera by delta (the angle, its offset
along the edge's outward normal over the distance) towards that side, it sees round the
crease: a face back-facing from the camera by beta < delta is front-facing from the apex,
and a point of it a depth span s behind the crease stands (delta - beta) s out of the
camera's outline, as the apex sees it. With beta spread evenly over 0 .. delta, the mean
of that is CREASE_SHARE = 1/2 of delta s, taken as the 1-sigma outward shift, s the depth
the profile's own samples go on behind the vertex (a cylinder's, a bar's radius; a face
seen face-on, none), coherent along the outline (``quality.diagnose_lift``).
"""

from __future__ import annotations

import numpy as np

from ibs_force.estimator.method3 import boundary_pressure

#: the mean share of delta s a face behind a crease stands out (module docstring)
CREASE_SHARE = 0.5
#: the area between the gap segment of length g and the apex's outline, in units of g^2
#: (a right isosceles triangle on the gap as hypotenuse: g^2 / 4; on the gap as a leg: g^2 / 2)
JUNCTION_AREA_PER_GAP2 = 0.5


def _seen_from(outline, cam) -> tuple[np.ndarray, np.ndarray]:
    """Per vertex of a lifted outline: its distance from the camera (``Camera``), m, and
    whether it lies on the image border (the frame's closure, no edge: ``contour.on_border``)."""
    from ibs_force.estimator.contour import on_border

    dist = np.linalg.norm(outline.lifted.p_T - cam.t_T_cam, axis=1)
    return dist, on_border(outline.uv_px, (cam.height, cam.width))


def jump_segments(outline, cam) -> np.ndarray:
    """(n,) bool: the outline's segments whose two vertices' distances from the camera
    (``Camera``, away from the apex) differ by more than ``offset.JUMP_SHARE`` of the
    nearer: one part's edge ends in front of another's. The closure along the image
    border is the frame's, not a junction."""
    from ibs_force.estimator.offset import JUMP_SHARE

    r, border = _seen_from(outline, cam)
    rP, rQ = r[outline.iP], r[outline.iQ]
    return (np.abs(rP - rQ) > JUMP_SHARE * np.minimum(rP, rQ)) & ~border[outline.iP] & ~border[outline.iQ]


def junction_gaps(outline, jump: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The junctions: runs of consecutive jump segments (``jump`` (n,) bool) along the
    outline, each bridged from its first segment's start to its last one's end. Returns
    their gaps' midpoints (j, 2) and lengths (j,), f-plane metres."""
    P, Q = outline.xy_P, outline.xy_Q
    idx = np.nonzero(jump)[0]
    k_max = int(max(outline.iP.max(), outline.iQ.max())) + 1 if len(P) else 0
    starting = np.full(k_max, -1)  # the segment starting at each vertex, the one ending there
    starting[outline.iP] = np.arange(len(P))
    ending = np.full(k_max, -1)
    ending[outline.iQ] = np.arange(len(P))
    prev = ending[outline.iP[idx]]
    mids, gaps = [], []
    for k in idx[(prev < 0) | ~jump[np.maximum(prev, 0)]]:  # each run's first segment
        end = k
        for _ in range(len(idx)):
            j = starting[outline.iQ[end]]
            if j < 0 or not jump[j]:
                break
            end = j
        a, b = P[k], Q[end]
        mids.append(0.5 * (a + b))
        gaps.append(float(np.hypot(*(b - a))))
    return np.asarray(mids).reshape(-1, 2), np.asarray(gaps)


def junction_error(outline, cam, th, cut: bool) -> tuple[np.ndarray, int]:
    """The junctions' part of the force error (3,), N, frame T, of an outline lifted with
    depth (``offset.Outline``) from ``cam``: the sum over the junctions of the pressure at
    the gap's midpoint (zero outside the cut circle if ``cut``) times
    ``JUNCTION_AREA_PER_GAP2`` times the gap's square (module docstring); and the
    junctions' count."""
    jump = jump_segments(outline, cam)
    if not jump.any():
        return np.zeros(3), 0
    mid_f, gap_f = junction_gaps(outline, jump)
    scale = th.f * th.tan_a0
    area_n = JUNCTION_AREA_PER_GAP2 * (gap_f / scale) ** 2
    err_N = np.abs(boundary_pressure(th, mid_f / scale, cut)) * area_n[:, None]
    return err_N.sum(axis=0), len(gap_f)


def crease_shifts(outline, cam) -> tuple[np.ndarray, np.ndarray]:
    """Per segment (n,) each, metres on the unit plane z_T = 1, at the sharp edges of an
    outline lifted with depth (``offset.Outline``; ``Lifted.rho_m`` 0, fitted, off the
    image border) where the apex lies off ``cam`` towards the edge's outside (delta > 0;
    elsewhere 0):

    - the 1-sigma outward shift of the apex's outline from a face behind the crease
      (module docstring): CREASE_SHARE delta s over the vertex's z_T;
    - where the face inside the edge is seen within delta of face-on (its tilt, the depth
      span over the width span the profile saw), a side behind it at right angles (a
      box's) is front-facing from the apex and stands out by up to (delta - tilt) times
      its depth, which no depth sample holds: CREASE_SHARE of that with the depth taken as
      the face's own width span. A bound for the ``hidden_parts`` flag, not part of the
      1-sigma (a panel's side is its thickness, a box's its depth)."""
    L = outline.lifted
    none = np.zeros(len(outline.iP))
    if L.depth_span_m is None or L.frames is None:
        return none, none
    n_T = L.frames[1] @ cam.R_T_from_cam.T  # the edge's outward normals, frame T
    dist, border = _seen_from(outline, cam)
    delta = -(n_T @ cam.t_T_cam) / dist  # the apex (T's origin) off the camera along n, over the distance
    round_it = (L.rho_m == 0) & L.fitted & (delta > 0) & ~border
    per_z = np.where(round_it, CREASE_SHARE / L.p_T[:, 2], 0.0)
    v = per_z * delta * L.depth_span_m
    tilt = np.arctan2(L.depth_span_m, np.maximum(L.width_span_m, 1e-12))
    u = np.where(tilt < delta, per_z * (delta - tilt) * L.width_span_m, 0.0)
    return 0.5 * (v[outline.iP] + v[outline.iQ]), 0.5 * (u[outline.iP] + u[outline.iQ])
