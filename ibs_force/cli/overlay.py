"""Overlay for a person to check an estimate by eye: the contour and the beam's rings."""

from __future__ import annotations

import numpy as np


def overlay_png(img: np.ndarray, est, cam, th) -> bytes:
    """The image with the sub-pixel contour (green), the beam's rings at 1/4 ... 1 of the
    cut cone (orange, red; for a camera away from the apex, where the cone meets the
    target's nearest depth), the axis, the force and the warnings: a PNG's bytes."""
    import cv2

    from ibs_force.estimator.estimate import cut_circle_px
    from ibs_force.outputs import png_bytes

    g = img.astype(np.float32)
    if g.ndim == 3:
        g = cv2.cvtColor(g[..., :3], cv2.COLOR_BGR2GRAY)
    top = float(np.percentile(g, 99.9)) or 1.0
    base = np.clip(g * (200.0 / top), 0, 255).astype(np.uint8)
    out = cv2.cvtColor(base, cv2.COLOR_GRAY2BGR)
    shift = 4
    s = float(1 << shift)
    for r, colour in ((0.25, (0, 160, 255)), (0.5, (0, 160, 255)), (0.75, (0, 160, 255)), (1.0, (0, 0, 255))):
        ring = np.rint(cut_circle_px(cam, th, r, z_T=est.cut_depth_m) * s).astype(np.int32)
        cv2.polylines(out, [ring.reshape(-1, 1, 2)], True, colour, 1, cv2.LINE_AA, shift)
    if est.sil is not None and len(est.sil.P_px):
        segs = np.rint(np.stack([est.sil.P_px, est.sil.Q_px], axis=1) * s).astype(np.int32)
        cv2.polylines(out, list(segs.reshape(-1, 2, 1, 2)), False, (0, 255, 0), 1, cv2.LINE_AA, shift)
    axis = np.rint(cut_circle_px(cam, th, 1e-9, 1, z_T=est.cut_depth_m)[0]).astype(int)
    cv2.drawMarker(out, tuple(int(v) for v in axis), (0, 0, 255), cv2.MARKER_CROSS, 15, 1)
    F = est.force_N
    cv2.putText(
        out,
        f"F = [{F[0]:.3e}, {F[1]:.3e}, {F[2]:.3e}] N",
        (8, 20),
        cv2.FONT_HERSHEY_SIMPLEX,
        0.5,
        (255, 255, 255),
        1,
        cv2.LINE_AA,
    )
    for k, w in enumerate(est.warnings):
        cv2.putText(
            out, "warning: " + w[:90], (8, 40 + 18 * k), cv2.FONT_HERSHEY_SIMPLEX, 0.4, (0, 255, 255), 1, cv2.LINE_AA
        )
    return png_bytes(out, "overlay")
