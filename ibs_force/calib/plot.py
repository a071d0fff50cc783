"""A calibration's figure: the reprojection residuals of every corner, and each view's RMS."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ibs_force.calib.calibrate import Calibration


def residuals_png(cal: Calibration) -> bytes:
    """Residual vectors (du, dv px) of every corner, and each view's RMS (px): a PNG's bytes."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from ibs_force.outputs import figure_png

    fig, (a, b) = plt.subplots(1, 2, figsize=(10, 4.2), dpi=110)
    for d in cal.residuals_px.values():
        a.scatter(d[:, 0], d[:, 1], s=4, alpha=0.6)
    lim = max(0.05, max(float(np.abs(d).max()) for d in cal.residuals_px.values()) * 1.1)
    a.set_xlim(-lim, lim)
    a.set_ylim(-lim, lim)
    a.set_aspect("equal")
    a.axhline(0, color="k", lw=0.5)
    a.axvline(0, color="k", lw=0.5)
    a.set_xlabel("du (px)")
    a.set_ylabel("dv (px)")
    a.set_title(f"reprojection residuals, RMS {cal.rms_px:.3f} px ({cal.model}, {cal.refinement})")
    names = list(cal.per_image_px)
    b.bar(range(len(names)), [cal.per_image_px[n] for n in names])
    b.set_xticks(range(len(names)), [Path(n).name for n in names], rotation=70, fontsize=6)
    b.set_ylabel("RMS (px)")
    b.set_title("per view")
    fig.tight_layout()
    return figure_png(fig)
