"""The error of an outline the per-pixel edges did not give: parts found on block means
(``estimator.faint``), parts a depth image saw where the image lost them
(``estimator.depth_outline``), and edges beyond which the body may go on unseen
(``estimator.terminator``). Each adds its part to ``Quality.force_err_N`` and a flag
stating the share of |F| it may move the force by (``quality.Quality``)."""

from __future__ import annotations

import numpy as np

from ibs_force.estimator.contour import Silhouette
from ibs_force.estimator.quality import Quality, edge_sums_of, force_scale
from ibs_force.estimator.thruster import Thruster


def _shifted_alike(sil, which, shift_px: float, xy_P, xy_Q, F, q: Quality, th: Thruster, cut: bool) -> float:
    """The segments ``which`` (n,) bool all shifted by ``shift_px``: that error added to
    ``force_err_N``; returns its share of |F|."""
    err_N = shift_px * np.abs(edge_sums_of(sil, xy_P, xy_Q, th, cut, which)[2])
    q.force_err_N = float(q.force_err_N + np.max(err_N))
    return float(np.max(err_N) / force_scale(F, th, cut))


def faint_parts(sil: Silhouette, xy_P, xy_Q, F, q: Quality, th: Thruster, cut: bool) -> None:
    """The faint parts' part of the error (``estimator.faint``): their outline
    (``Silhouette.faint_segments``; xy_P, xy_Q (n, 2) on the f-plane, metres) placed to
    ``Faint.shift_px``, every segment of it shifted alike, added to ``force_err_N``; and the flag."""
    found = sil.faint
    share = _shifted_alike(sil, sil.faint_segments, found.shift_px, xy_P, xy_Q, F, q, th, cut)
    what = "darker than space (a bright background)" if found.darker else "faint (a dark side)"
    q.flag(
        "faint_parts",
        f"parts of the target {what}, {found.contrast_sigma:.1f} noise deviations from space, were found "
        f"on {found.box_px} px boxes: their outline is placed to {found.shift_px:.1f} px and may move the "
        f"force by {100 * share:.2f} % of |F|",
        share,
    )


def depth_outline(sil: Silhouette, xy_P, xy_Q, F, q: Quality, th: Thruster, cut: bool) -> None:
    """The part of the outline the depth image saw where the image lost the target
    (``estimator.depth_outline``, ``Silhouette.depth_segments``; xy_P, xy_Q (n, 2) on the
    f-plane, metres): its edges placed to ``DEPTH_OUTLINE_SHIFT_PX``, every segment
    shifted alike, added to ``force_err_N``; and the flag."""
    from ibs_force.estimator.depth_outline import DEPTH_OUTLINE_SHIFT_PX

    share = _shifted_alike(sil, sil.depth_segments, DEPTH_OUTLINE_SHIFT_PX, xy_P, xy_Q, F, q, th, cut)
    q.flag(
        "depth_outline",
        f"the depth image sees the target where the image does not (a dark side): the outline follows "
        f"its returns there, placed to {DEPTH_OUTLINE_SHIFT_PX:g} px, which may move the force by "
        f"{100 * share:.2f} % of |F|",
        share,
    )


def dark_side(gray, sil: Silhouette, xy_P, xy_Q, F, q: Quality, th: Thruster, cut: bool, outline=None) -> None:
    """Weak edges (``estimator.terminator``): where the outline may not be the body's
    edge, the force interval a hidden part beyond them could span
    (``Quality.force_interval_N``), half its width added to ``force_err_N``, and the flag.
    xy_P, xy_Q (n, 2): the segments on the f-plane, metres. ``outline``: the
    ``offset.Outline`` lifted with a depth image, whose returns see the dark side: a weak
    edge both of whose vertices agree with the depth (``depth_agreement``: its returns end
    there too, no mismatch) is the body's edge."""
    from ibs_force.estimator import terminator

    weak, _ = terminator.weak_edges(gray, sil)
    if weak.any() and outline is not None and outline.lifted.mismatch_px is not None:
        agrees = outline.lifted.mismatch_px == 0
        weak = weak & ~(agrees[outline.iP] & agrees[outline.iQ])
    d = sil.Q_px - sil.P_px
    L_px = np.hypot(d[:, 0], d[:, 1])
    if not weak.any() or L_px[weak].sum() < terminator.TERMINATOR_MIN_SHARE * L_px.sum():
        return
    width = terminator.mean_width_px(sil)
    dF = width * edge_sums_of(sil, xy_P, xy_Q, th, cut, weak)[0]  # the weak edges moved out by the width
    q.force_interval_N = np.stack([np.minimum(F, F + dF), np.maximum(F, F + dF)])
    q.force_err_N = float(q.force_err_N + 0.5 * np.max(np.abs(dF)))
    share = float(np.max(np.abs(dF)) / force_scale(F, th, cut))
    q.flag(
        "dark_side",
        f"the target's shading falls to space's level along {100 * L_px[weak].sum() / L_px.sum():.0f} % of its "
        f"outline (a terminator): the body may go on in the dark; a hidden part as wide as the visible one "
        f"({width:.1f} px) would move the force by up to {100 * share:.2f} % of |F| (force_interval_N)",
        share,
    )


def clipped_edges(gray, sil: Silhouette, xy_P, xy_Q, F, q: Quality, th: Thruster, cut: bool) -> None:
    """Edges next to saturated pixels: the area sums read clipped light there (a glint's
    bloom over the outline, an over-exposed face), and may place the edge too far out by
    as much as the saturated patch reaches across the outline. The segments (xy_P, xy_Q
    (n, 2) on the f-plane, metres) whose midpoints lie within the area sums' reach of a
    pixel at full scale are shifted alike by the saturated pixels' count within that
    reach over their outline's length (at least half a pixel); that error is added to
    ``force_err_N``, with the ``saturated`` flag."""
    import cv2

    if not len(sil.P_px):
        return
    top = q.full_scale - 0.5 * sil.levels.quantum
    if cv2.minMaxLoc(gray)[1] < top:  # nothing saturated in view (one vectorised pass)
        return
    reach = sil.half + 1
    # only pixels within reach of the outline matter: its box, the reach and a pixel around
    h, w = gray.shape
    P, Q = sil.P_px, sil.Q_px
    x0, y0 = (max(int(np.floor(min(P[:, k].min(), Q[:, k].min()))) - reach - 2, 0) for k in (0, 1))
    x1, y1 = (int(np.ceil(max(P[:, k].max(), Q[:, k].max()))) + reach + 3 for k in (0, 1))
    box = gray[y0 : min(y1, h), x0 : min(x1, w)]
    if box.max() < top:
        return
    sat = (box >= top).astype(np.uint8)
    near = cv2.dilate(sat, np.ones((2 * reach + 1, 2 * reach + 1), np.uint8))
    mid = np.rint(0.5 * (P + Q)).astype(np.int64)
    u, v = np.clip(mid[:, 0], 0, w - 1) - x0, np.clip(mid[:, 1], 0, h - 1) - y0
    which = near[v, u] > 0
    if not which.any():
        return
    d = Q[which] - P[which]
    length_px = float(np.hypot(d[:, 0], d[:, 1]).sum())
    band = np.zeros_like(sat)
    lines = np.stack([P[which], Q[which]], axis=1)
    lines_box = np.rint(lines).astype(np.int32) - np.array([x0, y0], np.int32)
    cv2.polylines(band, lines_box, False, 1, thickness=2 * reach + 1)
    shift_px = max(float(np.count_nonzero(band & sat)) / max(length_px, 1.0), 0.5)
    share = _shifted_alike(sil, which, shift_px, xy_P, xy_Q, F, q, th, cut)
    q.flag(
        "saturated",
        f"{length_px:.0f} px of the outline lie next to saturated pixels (a glint, clipped light): their "
        f"edges may be placed up to {shift_px:.1f} px too far out, which may move the force by "
        f"{100 * share:.2f} % of |F|",
        share,
    )
