"""Edges wider than a step: a narrow face along the outline; a limb's shading.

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
root down to l = 0.1 (darker faces are hardly seen).

A curved body's limb under a sun: its shading rises from the limb as the root of the
distance (Lambert's law where the normal turns to the view), steepest at the edge, and the
area sums' line through the plateau misses that fall, putting the edge inside by
``limb_shift_factor`` times the line's relative slope. Where that slope stands out of its
block's noise (by WIDE_SIGMA) and goes on further in (LIMB_GOES_ON: a second edge's, a
corner's or the blur's tail does not; blocks holding the fallback's edges are left out),
that shift is added. Every such segment shifted by its own, coherently, is added to
``Quality.force_err_N``.
"""

from __future__ import annotations

from functools import lru_cache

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


#: a limb's shading: the level's slope goes on further in by at least this share of the
#: plateau's (a root's: about 0.9 of it; a second edge, a corner, the blur's tail: none)
LIMB_GOES_ON = 0.5


@lru_cache(maxsize=32)
def limb_shift_factor(half: int) -> float:
    """How far, px, the area sums (a window of 2 half + 1 pixels, the target's level a line
    through the PLATEAU_PX pixels beyond it: ``_contour_kernels._area_sum``) put an edge
    inside a curved body's limb, per unit of that line's relative slope: the limb's shading
    rises as the root of the distance from it (Lambert's law where the normal turns to the
    view: steepest at the edge, where the line is flattest), and the window's target pixels
    (each the mean over the pixel) fall short of the line by the sum computed here, the
    straddling pixel's covered half included."""
    from ibs_force.estimator._wide_kernels import PLATEAU_PX

    def mean_root(x0, x1):  # the mean of sqrt(x) over x0 .. x1
        return (x1**1.5 - x0**1.5) / (1.5 * (x1 - x0))

    x_p = half + 1.0 + np.arange(PLATEAU_PX)
    y_p = np.array([mean_root(x - 0.5, x + 0.5) for x in x_p])
    m, c = np.polyfit(x_p, y_p, 1)
    short = sum(m * x + c - mean_root(x - 0.5, x + 0.5) for x in np.arange(1.0, half + 1.0))
    short += 0.5 * (m * 0.25 + c - mean_root(0.0, 0.5))
    return float(short / m)


def _blocks(sil: Silhouette) -> tuple[np.ndarray, int]:
    """Each segment's block of 2**FINE_SHIFT pixels (its midpoint's), numbered 0 .. k - 1:
    (n,) int and k."""
    mid = 0.5 * (sil.P_px + sil.Q_px)
    b = 1 << FINE_SHIFT
    cols = sil.mask.shape[1] // b + 1
    cell = (np.floor(mid[:, 1] / b) * cols + np.floor(mid[:, 0] / b)).astype(np.int64)
    _, block = np.unique(cell, return_inverse=True)
    return block.reshape(-1), int(block.max()) + 1 if len(block) else 0


def _block_means(block: np.ndarray, k: int, use: np.ndarray, values: np.ndarray, variances: np.ndarray):
    """Per segment of ``use`` (n,) bool: the mean of ``values`` over its block (``block``
    (n,) of k, ``_blocks``) and that mean's standard deviation from ``variances``."""
    at = block[use]
    n_b = np.maximum(np.bincount(at, minlength=k), 1)
    mean = np.bincount(at, values[use], minlength=k) / n_b
    sd_mean = np.sqrt(np.bincount(at, variances[use], minlength=k)) / n_b
    return mean[at], sd_mean[at]


def shifts_px(gray: np.ndarray, sil: Silhouette, own: np.ndarray) -> np.ndarray:
    """(n,) px: each segment's possible shift from a transition wider than the PSF's and
    from a limb's shading (module docstring), 0 where neither stands out; ``own`` (n,)
    bool, the segments whose error is stated otherwise (the fallback's, the faint parts',
    the depth's), left at 0."""
    from ibs_force.estimator._wide_kernels import transition_excess

    lv = sil.levels
    noise = max(lv.noise, lv.quantum)
    excess_px2, var, slope, slope_var, further = transition_excess(
        gray, sil.mask, sil.P_px, sil.Q_px, sil.half, lv.plane, sil.psf_sigma_px**2, PIXEL_VAR, noise
    )
    out = np.zeros(len(excess_px2))
    block, k = _blocks(sil)
    use = np.isfinite(excess_px2) & ~own
    if use.any():
        mean, sd_mean = _block_means(block, k, use, excess_px2, var)
        out[use] = np.sqrt(np.where(mean - WIDE_SIGMA * sd_mean > WIDE_FLOOR_PX2, mean, 0.0))
    # a limb's shading, on blocks without the fallback's edges (a corner, a thin part: the
    # plateau there is another edge's blur)
    use = np.isfinite(slope) & ~own & (np.bincount(block[sil.fallback > 0], minlength=k) == 0)[block]
    if use.any():
        mean, sd_mean = _block_means(block, k, use, slope, slope_var)
        on, _ = _block_means(block, k, use, further, slope_var)
        limb = (np.abs(mean) > WIDE_SIGMA * sd_mean) & (on * np.sign(mean) >= LIMB_GOES_ON * np.abs(mean))
        out[use] += limb_shift_factor(sil.half) * np.where(limb, np.abs(mean), 0.0)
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
