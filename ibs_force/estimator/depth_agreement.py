"""Does the depth image agree with the image? Its returns' edges against the image's outline.

A depth image registered to the image has returns on the target and none, or farther ones,
on the space beside it: its returns' edge is the image's outline. At each vertex of the
image's sub-pixel outline (not its closure along the image border) the depth is read along
the vertex's normal on both sides (``outline_agreement``):

* inside, at ``AGREE_INSIDE_PX`` (within 2 px of the edge): a return must be there;
* outside, at ``AGREE_OUTSIDE_PX``: no return at the target's depth may be there (no
  return, or one farther than the vertex by more than ``offset.JUMP_SHARE``: another
  surface behind).

A vertex where either fails is a mismatch; how far the depth's edge lies from the image's
there (``mismatch_px``) is read on along the normal. Where more than ``DISAGREE_REFUSE``
of the outline's vertices are mismatches, the depth image is not this image's (shifted,
another frame, a constant field): refused, one ``ValueError`` (``check_agreement``).
Where fewer are, the force is flagged with the error those vertices may carry
(``quality``, ``mismatch_shifts``).

The depth's unit is not read here: a pinhole's image is the same for a scene scaled by
any factor (the target's depth spread over its extent is unit-free), so only an absolute
bound tells metres from millimetres (``validators.WORKING_DEPTH_MAX_M``).
"""

from __future__ import annotations

import numpy as np

from ibs_force.estimator.camera import Camera
from ibs_force.estimator.contour import on_border

#: px inside the outline where the depth is read for a return (any of them will do): a
#: registered depth image has one at each, whatever share of a pixel its sensor needs
#: covered to return (the nearest pixel's centre lies within 0.71 px of the point, so at
#: least 0.29 px inside a straight edge at 1 px, 0.79 px at 1.5: half and fully covered)
AGREE_INSIDE_PX = (1.0, 1.5, 2.0)
#: px outside the outline where no return at the target's depth may be: the nearest
#: pixel's centre lies at least 1.29 px outside a straight edge, no part of it covered;
#: a depth image shifted by 2-3 px or more has the target's returns there
AGREE_OUTSIDE_PX = 2.0
#: px inside the outline where the image's own mask is read (``outline_agreement`` with
#: ``mask``): where it holds no target there, the image itself says the part is thinner
#: than the inside samples reach and a half pixel more, and a sensor needing a share of a
#: pixel covered may return nothing across it (a plate's sliver seen edge-on)
THIN_IN_PX = 3.0
#: px along the normal over which the depth's edge is looked for beyond a mismatch (the
#: mismatch's size for its error, ``mismatch_px``): as far as the depth is read inside
#: (``offset.REACH_SPAN_PX``)
MISMATCH_SPAN_PX = 96
#: share of the outline's vertices beyond which the depth image is refused: more than a
#: sensor's gaps on part of a rim, a shadowed part or a fringe of returns on one side; a
#: depth image shifted by a few pixels or more (all along the side it moves away from or
#: towards), from another view or constant over the frame (all round) is beyond it
DISAGREE_REFUSE = 0.25
#: share of the frame (read on every FRAME_STEP-th pixel) with returns beyond which the
#: depth image has returns "everywhere": on the space around the target too
FILLED_SHARE = 0.99
FRAME_STEP = 4


def outline_agreement(
    cam: Camera,
    uv_px: np.ndarray,
    n_out_px: np.ndarray,
    depth_m: np.ndarray,
    z_m: np.ndarray,
    seen: np.ndarray,
    s0_px: float,
    jump_share: float,
    mask: np.ndarray | None = None,
):
    """The depth image against the outline (module docstring).

    Parameters
    ----------
    cam : Camera
        The camera the image and the depth image share.
    uv_px, n_out_px : ndarray, shape (k, 2)
        The outline's vertices, pixels, and their outward unit normals.
    depth_m : ndarray, shape (h, w)
        z-depth, metres (0, negative, NaN: no return).
    z_m : ndarray, shape (k,)
        Each vertex's z-depth from the fits, metres.
    seen : ndarray, shape (k, m) bool
        Where the depth has a return at the samples s0_px + j (j = 0 .. m - 1) px inside.
    s0_px : float
        The first inside sample's distance, px (``offset.DEPTH_S0_PX``).
    jump_share : float
        A return outside farther than the vertex by more than this share of its depth is
        another surface (``offset.JUMP_SHARE``).
    mask : ndarray, shape (h, w) uint8, optional
        The image's own silhouette mask (1: target). Given, the depth is held against what
        the image says at the same pixels: no return inside is no mismatch where the mask
        holds no target THIN_IN_PX inside (a part too thin for the depth sensor), nor a
        return outside where the mask holds target there too (another part beyond a gap).

    Returns
    -------
    edge : ndarray, shape (k,) bool
        The vertices that are the target's edges (not on the image border).
    no_return_in, target_out : ndarray, shape (k,) bool
        Mismatches: no return at AGREE_INSIDE_PX inside; a return at the target's depth
        AGREE_OUTSIDE_PX outside.
    mismatch_px : ndarray, shape (k,)
        How far the depth's edge lies from the outline at a mismatch, px (0 elsewhere):
        in to the first return, or out to the first sample without one at the target's
        depth (MISMATCH_SPAN_PX where none is found).
    """
    from ibs_force.estimator.offset import _depth_samples

    edge = ~on_border(uv_px, depth_m.shape)
    s_in = np.asarray(AGREE_INSIDE_PX, np.float64)
    _, ok_in = _depth_samples(cam, uv_px, n_out_px, depth_m, s_in)
    no_return_in = edge & ~ok_in.any(axis=1)
    beyond = seen & (s0_px + np.arange(seen.shape[1]) > s_in[-1])[None, :]  # the first return farther in
    first_in_px = np.where(beyond.any(axis=1), s0_px + np.argmax(beyond, axis=1), float(MISMATCH_SPAN_PX))
    far = z_m * (1.0 + jump_share)
    X, ok = _depth_samples(cam, uv_px, n_out_px, depth_m, np.array([-AGREE_OUTSIDE_PX]))
    target_out = edge & ok[:, 0] & (X[:, 0, 2] <= far) & ~no_return_in
    if mask is not None:
        no_return_in &= _in_mask(mask, uv_px, n_out_px, THIN_IN_PX)
        target_out &= ~_in_mask(mask, uv_px, n_out_px, -AGREE_OUTSIDE_PX)
    mismatch_px = np.where(no_return_in, first_in_px, 0.0)
    if np.any(no_return_in):  # the depth's edge may lie off the normal (a corner's tip): the nearest return
        rows = np.flatnonzero(no_return_in)
        mismatch_px[rows] = np.minimum(mismatch_px[rows], nearest_return_px(depth_m, uv_px[rows]))
    if np.any(target_out):
        rows = np.flatnonzero(target_out)
        s_out = AGREE_OUTSIDE_PX + np.arange(MISMATCH_SPAN_PX, dtype=np.float64)
        Xo, oko = _depth_samples(cam, uv_px[rows], n_out_px[rows], depth_m, -s_out)
        on_target = oko & (Xo[..., 2] <= far[rows, None])
        ends = ~on_target
        mismatch_px[rows] = np.where(ends.any(axis=1), s_out[np.argmax(ends, axis=1)], float(MISMATCH_SPAN_PX))
    return edge, no_return_in, target_out, mismatch_px


#: px: the nearest return to a point is looked for within this many pixels first, then
#: within MISMATCH_SPAN_PX
NEAR_RETURN_PX = 8


def nearest_return_px(depth_m: np.ndarray, uv_px: np.ndarray) -> np.ndarray:
    """(k,) px: the distance from each point uv_px (k, 2) to the nearest pixel centre of
    depth_m (h, w) with a return (> 0), MISMATCH_SPAN_PX where none lies within it."""
    h, w = depth_m.shape
    out = np.full(len(uv_px), float(MISMATCH_SPAN_PX))
    for i, (u, v) in enumerate(uv_px):
        for span in (NEAR_RETURN_PX, MISMATCH_SPAN_PX):
            c0, c1 = max(int(u) - span, 0), min(int(u) + span + 2, w)
            r0, r1 = max(int(v) - span, 0), min(int(v) + span + 2, h)
            rr, cc = np.nonzero(depth_m[r0:r1, c0:c1] > 0)  # (NaN compares False)
            if len(rr):
                d = float(np.sqrt(np.min((cc + c0 - u) ** 2 + (rr + r0 - v) ** 2)))
                if d <= span:  # within the window's inscribed circle: no nearer one outside it
                    out[i] = min(d, out[i])
                    break
    return out


def _in_mask(mask: np.ndarray, uv_px: np.ndarray, n_out_px: np.ndarray, s_px: float) -> np.ndarray:
    """(k,) bool: the mask (h, w) at the pixel nearest each point uv_px - s_px n_out_px
    (k, 2) (s_px inside; negative: outside), False beyond the image."""
    h, w = mask.shape
    ij = np.rint(uv_px - s_px * n_out_px).astype(np.int64)
    inside = (ij[:, 0] >= 0) & (ij[:, 0] < w) & (ij[:, 1] >= 0) & (ij[:, 1] < h)
    out = np.zeros(len(uv_px), bool)
    out[inside] = mask[ij[inside, 1], ij[inside, 0]] > 0
    return out


def check_agreement(edge: np.ndarray, no_return_in: np.ndarray, target_out: np.ndarray, depth_m: np.ndarray) -> None:
    """ValueError, one line naming the depth image and what disagrees, where more than
    DISAGREE_REFUSE of the outline's vertices ``edge`` (k,) bool are mismatches
    (``outline_agreement``'s ``no_return_in``, ``target_out``); nothing otherwise."""
    n = int(np.count_nonzero(edge))
    if not n:
        return
    share_in = np.count_nonzero(no_return_in) / n
    share_out = np.count_nonzero(target_out) / n
    if share_in + share_out <= DISAGREE_REFUSE:
        return
    sub = depth_m[::FRAME_STEP, ::FRAME_STEP]
    filled = float(np.mean(sub > 0))  # (NaN compares False)
    if filled >= FILLED_SHARE:
        raise ValueError(
            f"depth image disagrees with the image: it has returns over {100 * filled:.0f} % of the frame, on the "
            f"space around the target too, and at the target's depth {AGREE_OUTSIDE_PX:g} px outside "
            f"{100 * share_out:.0f} % of the image's outline (a constant or filled depth field?): give the depth "
            "sensor's image of this view, with no return (0 or NaN) where it sees space"
        )
    raise ValueError(
        f"depth image disagrees with the image: along {100 * (share_in + share_out):.0f} % of the image's outline "
        f"its returns' edge is not the image's ({100 * share_in:.0f} % have no return within "
        f"{AGREE_INSIDE_PX[-1]:g} px inside, {100 * share_out:.0f} % a return at the target's depth "
        f"{AGREE_OUTSIDE_PX:g} px outside): is it registered to this image (the same view, not shifted)?"
    )


def mismatch_shifts(outline, cam: Camera, f: float):
    """Per segment of ``outline`` (``offset.Outline`` from a depth image), the f-plane
    shift, metres (n,), by which the outline may be misplaced where the depth disagrees
    with the image, and which segments (n,) bool: at each mismatched vertex the depth's
    edge ``mismatch_px`` away, the image's place by as much (pixels at the vertex's depth,
    seen from the apex), and its depth anywhere within the outline's range of depths
    (the farther of its ends, times the parallax between the camera's and the apex's
    rays)."""
    from ibs_force.estimator.offset import _parallax_over_depth

    L = outline.lifted
    mis = L.mismatch_px > 0
    z_cam = (L.p_T - cam.t_T_cam) @ cam.R_T_from_cam[:, 2]  # depth along the camera's axis, m
    px_f = f * z_cam / (cam.K[0, 0] * L.p_T[:, 2])  # f-plane metres per pixel at the vertex
    good = ~mis & ~on_border(outline.uv_px, (cam.height, cam.width))
    ref = z_cam[good] if np.any(good) else z_cam
    dz = np.maximum(np.abs(z_cam - ref.min()), np.abs(ref.max() - z_cam))
    shift_v = np.where(mis, L.mismatch_px * px_f + f * dz * _parallax_over_depth(L, cam), 0.0)
    seg = mis[outline.iP] | mis[outline.iQ]
    return np.maximum(shift_v[outline.iP], shift_v[outline.iQ]), seg
