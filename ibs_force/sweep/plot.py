"""A sweep's figure: the error's distribution against each factor that varies.

matplotlib is imported inside the functions (it is the ``plot`` extra's).
"""

from __future__ import annotations

import re

import numpy as np

from ibs_force.sweep.store import abs_error_N, beam_misses

#: relative errors below this are drawn at it (a log axis has no 0)
ERR_FLOOR = 1e-9
#: a numeric factor with more distinct values than this is drawn as a scatter, not strips
STRIPS_MAX = 8


def _natural(label: str) -> list:
    """A sort key that puts "sphere:9" before "sphere:10"."""
    return [int(t) if t.isdigit() else t for t in re.split(r"(\d+)", label)]


def _strips(ax, vals: list, errs: np.ndarray) -> None:
    """One strip of points per value (jittered sideways), its median marked."""
    labels = sorted(set(map(str, vals)), key=_natural)
    for i, lab in enumerate(labels):
        e = errs[[str(v) == lab for v in vals]]
        ax.scatter(np.full(len(e), i) + np.random.default_rng(i).uniform(-0.15, 0.15, len(e)), e, s=6, alpha=0.6)
        if np.any(np.isfinite(e)):
            ax.plot([i - 0.3, i + 0.3], [np.nanmedian(e)] * 2, "k-", lw=1.5)
    n = len(labels)
    ax.set_xticks(range(n), labels, rotation=90 if n > 8 else 30 if n > 4 else 0, fontsize=6 if n > 8 else 7)


def _panel(ax, key: str, rows: list[dict]) -> None:
    """The errors of ``rows`` against factor ``key``; a log axis where there is an error to
    show on it (every error here is at least ``ERR_FLOOR`` or NaN), else linear."""
    vals = [r[key] for r in rows]
    errs = np.array([max(r["rel_error"], ERR_FLOOR) if r["rel_error"] == r["rel_error"] else np.nan for r in rows])
    if all(isinstance(v, (int, float)) for v in vals) and len(set(vals)) > STRIPS_MAX:  # a drawn factor
        ax.scatter(vals, errs, s=6, alpha=0.6)
    else:
        _strips(ax, vals, errs)
    ax.set_xlabel(key)
    if np.any(errs > 0):  # NaN compares False: only finite errors count
        ax.set_yscale("log")
    else:
        ax.text(0.5, 0.5, "no error to show", transform=ax.transAxes, ha="center", va="center")
    ax.set_ylabel("|F_image - F_truth|_max / |F|")
    ax.grid(True, which="both", alpha=0.3)


def factors_png(table, varied: list[str]) -> bytes:
    """The error's distribution against each factor that varies (a strip of points per
    value, the median marked), log scale: a PNG's bytes. Rows where the beam misses the
    target (``beam_misses``) are left out and counted in the title."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from ibs_force.outputs import figure_png

    rows = table.to_pylist()
    missed = beam_misses(rows)
    missed_note = ""
    if missed.any():
        worst = max(abs_error_N(r) for r, m in zip(rows, missed) if m)
        missed_note = f"; {int(missed.sum())} where the beam misses the target left out (worst |error| {worst:.1e} N)"
    n_all = len(rows)
    rows = [r for r, m in zip(rows, missed) if not m]
    keys = varied or ["case"]
    cols = min(3, len(keys))
    n_rows = (len(keys) + cols - 1) // cols
    fig, axes = plt.subplots(n_rows, cols, figsize=(4.5 * cols, 3.6 * n_rows), dpi=110, squeeze=False)
    for ax, key in zip(axes.ravel(), keys):
        _panel(ax, key, rows)
    for ax in axes.ravel()[len(keys) :]:
        ax.axis("off")
    fig.suptitle(
        f"Sweep: {n_all} tasks, error against each factor (median: black; below {ERR_FLOOR:g} drawn at it"
        f"{missed_note})",
        fontsize=10,
    )
    fig.tight_layout()
    return figure_png(fig)
