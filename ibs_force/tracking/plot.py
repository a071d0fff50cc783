"""The figure of a track: force and torque over time, measured and smoothed, with the truth."""

from __future__ import annotations

import numpy as np


def track_figure_png(res, truth: dict | None = None) -> bytes:
    """PNG bytes of a ``TrackResult`` over time: per force component (frame T), each
    frame's estimate with its stated 1 sigma, the smoothed force with its 1-sigma band
    and the frames left out marked; with a CoM, per torque component the smoothed torque
    about it with its band; with ``truth`` (a sequence's truth table), method 1's force
    and torque drawn over them."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from ibs_force.outputs import figure_png

    tb = res.table
    t = tb["time_s"]
    torque = "torque_s_x_Nm" in tb
    out = np.array([r["frame"] for r in res.rejected], int)
    fig, axes = plt.subplots(3, 2 if torque else 1, figsize=(13 if torque else 8, 7), sharex=True, squeeze=False)
    for i, a in enumerate("xyz"):
        ax = axes[i, 0]
        z, s, sd = tb[f"force_{a}_N"], tb[f"force_s_{a}_N"], tb[f"force_s_sd_{a}_N"]
        ax.errorbar(t, z, yerr=tb["force_err_N"], fmt=".", ms=3, lw=0.8, label="per frame (1 sigma)")
        ax.plot(t, s, "-", lw=1.2, label="smoothed")
        ax.fill_between(t, s - sd, s + sd, alpha=0.3, lw=0)
        if truth is not None:
            ax.plot(t, np.asarray(truth[f"force_{a}_N"])[: len(t)], "k--", lw=0.8, label="method 1 (truth)")
        if len(out):
            ax.plot(t[out], z[out], "x", color="red", ms=7, label="left out")
        ax.set_ylabel(f"F{a} (N)")
        if torque:
            ax = axes[i, 1]
            s, sd = tb[f"torque_s_{a}_Nm"], tb[f"torque_s_sd_{a}_Nm"]
            ax.plot(t, s, "-", lw=1.2, label="about the CoM, smoothed")
            ax.fill_between(t, s - sd, s + sd, alpha=0.3, lw=0)
            if truth is not None:
                ax.plot(t, np.asarray(truth[f"torque_{a}_Nm"])[: len(t)], "k--", lw=0.8, label="method 1 (truth)")
            ax.set_ylabel(f"T{a} (N m)")
    for ax in axes[0]:
        ax.legend(fontsize=8, loc="best")
    for ax in axes[-1]:
        ax.set_xlabel("time (s)")
    fig.suptitle("force" + (" and torque" if torque else "") + " on the target, frame T")
    return figure_png(fig)
