"""The figure of a track: each force component over time, measured and smoothed."""

from __future__ import annotations

import numpy as np


def track_figure_png(res) -> bytes:
    """PNG bytes of a ``TrackResult``'s force over time: per component (frame T), each
    frame's estimate with its stated 1 sigma, the smoothed force with its 1-sigma band,
    and the frames left out marked."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from ibs_force.outputs import figure_png

    t, tb = res.table["time_s"], res.table
    out = np.array([r["frame"] for r in res.rejected], int)
    fig, axes = plt.subplots(3, 1, figsize=(8, 7), sharex=True)
    for ax, a in zip(axes, "xyz"):
        z, s, sd = tb[f"force_{a}_N"], tb[f"force_s_{a}_N"], tb[f"force_s_sd_{a}_N"]
        ax.errorbar(t, z, yerr=tb["force_err_N"], fmt=".", ms=3, lw=0.8, label="per frame (1 sigma)")
        ax.plot(t, s, "-", lw=1.2, label="smoothed")
        ax.fill_between(t, s - sd, s + sd, alpha=0.3, lw=0)
        if len(out):
            ax.plot(t[out], z[out], "x", color="red", ms=7, label="left out")
        ax.set_ylabel(f"F{a} (N)")
    axes[0].legend(fontsize=8, loc="best")
    axes[-1].set_xlabel("time (s)")
    fig.suptitle("force on the target, frame T")
    return figure_png(fig)
