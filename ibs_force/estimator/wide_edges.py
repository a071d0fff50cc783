"""Edges wider than a step: a narrow face along the outline.

A box's or a panel's narrow side face seen along the outline, darker than the face
beyond it (or a limb's facets darkening towards it), makes the edge a two-level one:
space, the narrow face's level, then the target's. The area sums take the target's level
from beyond the window and put the edge inside the narrow face by its width times its
contrast's deficit: by up to a pixel and more, on every such edge alike, and no flag of
the image's says so. Such an edge's transition is wider than the PSF's: its fall of
coverage, measured across it (``_wide_kernels.transition_excess``), has a variance
beyond the blur's. Where that excess stands out (averaged over the segments of each
block of 2**FINE_SHIFT pixels, by WIDE_SIGMA of its noise deviations beyond
WIDE_FLOOR_PX2 of model slack), its root is taken as the edge's possible shift: a narrow
face of width w at a share l of the target's level widens the transition by l (1 - l)
w^2 and moves the edge by (1 - l) w, the two equal at l = 1/2, the shift within 3 of the
root down to l = 0.1 (darker faces are hardly seen). Every such segment shifted by its
own, coherently, is added to ``Quality.force_err_N``.
"""

from __future__ import annotations

import numpy as np

from ibs_force.estimator._contour_kernels import FINE_SHIFT
from ibs_force.estimator.contour import PIXEL_VAR, Silhouette
from ibs_force.estimator.method3 import edge_gains
from ibs_force.estimator.quality import Quality, force_scale
from ibs_force.estimator.thruster import Thruster

#: a block's mean excess counts beyond this many of its noise deviations ...
WIDE_SIGMA = 3.0
#: ... and beyond this slack, px^2 (the PSF's shape other than Gaussian, the pixels' own
#: sampling): a transition wider than the blur's by under about half a pixel is a step's
WIDE_FLOOR_PX2 = 0.25


def shifts_px(gray: np.ndarray, sil: Silhouette, own: np.ndarray) -> np.ndarray:
    """(n,) px: each segment's possible shift from a transition wider than the PSF's (module
    docstring), 0 where none stands out; ``own`` (n,) bool, the segments whose error is
    stated otherwise (the fallback's, the faint parts', the depth's), left at 0."""
    from ibs_force.estimator._wide_kernels import transition_excess

    lv = sil.levels
    noise = max(lv.noise, lv.quantum)
    excess_px2, var = transition_excess(
        gray, sil.mask, sil.P_px, sil.Q_px, sil.half, lv.plane, sil.psf_sigma_px**2, PIXEL_VAR, noise
    )
    use = np.isfinite(excess_px2) & ~own
    out = np.zeros(len(excess_px2))
    if not use.any():
        return out
    mid = 0.5 * (sil.P_px + sil.Q_px)
    b = 1 << FINE_SHIFT
    cols = sil.mask.shape[1] // b + 1
    block = (np.floor(mid[:, 1] / b) * cols + np.floor(mid[:, 0] / b)).astype(np.int64)
    _, inv = np.unique(block[use], return_inverse=True)
    n_b = np.bincount(inv)
    mean = np.bincount(inv, excess_px2[use]) / n_b
    sd_mean = np.sqrt(np.bincount(inv, var[use])) / n_b
    wide = np.where(mean - WIDE_SIGMA * sd_mean > WIDE_FLOOR_PX2, mean, 0.0)
    out[use] = np.sqrt(wide[inv])
    return out


def diagnose(gray, sil: Silhouette, xy_P, xy_Q, F, q: Quality, th: Thruster, cut: bool) -> None:
    """The wide edges' part of the error (module docstring), added to ``force_err_N``;
    ``Quality.wide_share``: its share of |F|."""
    own = sil.fallback > 0
    for extra in (sil.faint_segments, sil.depth_segments):
        if extra is not None:
            own = own | extra
    shift_px = shifts_px(gray, sil, own)
    if not shift_px.any():
        return
    d = sil.Q_px - sil.P_px
    g_N_px = edge_gains(th, xy_P, xy_Q, np.hypot(d[:, 0], d[:, 1]), cut)
    err_N = np.abs(g_N_px * shift_px[:, None]).sum(axis=0)
    q.force_err_N = float(q.force_err_N + np.max(err_N))
    q.wide_share = float(np.max(err_N) / force_scale(F, th, cut))
