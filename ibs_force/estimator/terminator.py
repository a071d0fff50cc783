"""Where the outline may not be the body's edge: the terminator.

Under a sun the target's shading falls towards space's level on its way to the limb
(a cylinder's lit side, a face at grazing light); where it reaches the level of space,
the body goes on unseen, in the dark. An edge whose target side, just beyond the area
sums' window, stands less than TERMINATOR_SHARE of the target's bright level above space
is such a weak edge (the faint parts' and the depth's returns' own outlines excepted: they
were found, and placed, in ``estimator.faint`` and ``estimator.depth_outline``). Beyond the
weak edges the hidden part is taken as no wider than the visible silhouette's mean width
(twice its area over its outline's length): the force it could add is the weak edges'
sensitivity (``method3.edge_sensitivity_sums``) times that width, and the estimate states
the interval from the visible force to the visible force plus that
(``Quality.force_interval_N``).
"""

from __future__ import annotations

import numpy as np

from ibs_force.estimator._shared_kernels import masked_percentiles

#: an edge is weak where its target side stands less than this share of the target's
#: bright level (TERMINATOR_BRIGHT percentile of its pixels) above space
TERMINATOR_SHARE = 0.2
TERMINATOR_BRIGHT = 90.0
#: the target's levels are read on about SAMPLES of its pixels; where even its
#: TERMINATOR_DIM-th percentile stands above the weak level, no edge is looked at
SAMPLES = 4096
TERMINATOR_DIM = 1.0
_LEVELS_Q = np.array([TERMINATOR_DIM, TERMINATOR_BRIGHT])
#: weak edges matter where they hold at least this share of the outline's length
TERMINATOR_MIN_SHARE = 0.02


def target_side_levels(gray: np.ndarray, sil, step_px: float) -> np.ndarray:
    """(n,) the image less space's plane at ``step_px`` inside each segment's midpoint
    (along its normal, on the mask's side), nearest pixel; NaN where that point is not
    the mask's (outside the image, past a corner, across a thin part)."""
    h, w = gray.shape
    P, Q = sil.P_px, sil.Q_px
    d = Q - P
    L = np.maximum(np.hypot(d[:, 0], d[:, 1]), 1e-12)
    n_in = np.stack([-d[:, 1], d[:, 0]], axis=1) / L[:, None]  # target on the left of P -> Q ...
    mid = 0.5 * (P + Q)

    def pixel(uv):
        u, v = np.rint(uv[:, 0]).astype(np.int64), np.rint(uv[:, 1]).astype(np.int64)
        return u, v, (u >= 0) & (v >= 0) & (u < w) & (v < h)

    def in_mask(uv):
        u, v, ok = pixel(uv)
        out = np.zeros(len(uv), bool)
        out[ok] = sil.mask[v[ok], u[ok]] > 0
        return out

    # ... but a crossing may slide along its edge: the mask tells the target's side
    flip = in_mask(mid - step_px * n_in) & ~in_mask(mid + step_px * n_in)
    n_in[flip] *= -1.0
    u, v, inside = pixel(mid + step_px * n_in)
    inside &= in_mask(mid + step_px * n_in)  # (a corner, a thin part: the target's side not seen there)
    b0, bu, bv = sil.levels.plane
    level = np.full(len(P), np.nan)
    level[inside] = gray[v[inside], u[inside]].astype(np.float64) - (b0 + bu * u[inside] + bv * v[inside])
    return level


def weak_edges(gray: np.ndarray, sil) -> tuple[np.ndarray, float]:
    """(n,) bool, the weak edges (module docstring), and the target's bright level above
    space (image units)."""
    lv = sil.levels
    none = np.zeros(len(sil.P_px), bool)
    step = max(1, int(np.sqrt(gray.size / SAMPLES)))
    if np.issubdtype(gray.dtype, np.integer):  # compiled (float data: numpy's own float32 arithmetic)
        levels, n = masked_percentiles(gray, sil.mask, step, _LEVELS_Q, gray.dtype == np.uint8)
    else:
        sample = gray[::step, ::step][sil.mask[::step, ::step] > 0]
        n = sample.size
        levels = np.percentile(sample, _LEVELS_Q) if n else None
    if n == 0:
        return none, 0.0
    dim, bright = levels - lv.background
    if dim >= TERMINATOR_SHARE * bright:  # evenly lit: no edge can be weak
        return none, float(bright)
    level = target_side_levels(gray, sil, sil.half + 1.0)
    weak = level < TERMINATOR_SHARE * bright  # (NaN: not weak)
    for seen in (sil.faint_segments, sil.depth_segments):  # found otherwise, and placed
        if seen is not None:
            weak &= ~seen
    return weak, bright


def mean_width_px(sil) -> float:
    """The visible silhouette's mean width, px: twice its area over its outline's length."""
    d = sil.Q_px - sil.P_px
    length = float(np.hypot(d[:, 0], d[:, 1]).sum())
    area = 0.5 * abs(float(np.sum(sil.P_px[:, 0] * sil.Q_px[:, 1] - sil.Q_px[:, 0] * sil.P_px[:, 1])))
    return 2.0 * area / length if length > 0 else 0.0
