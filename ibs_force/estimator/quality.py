"""How far an estimate's force can be trusted: the error model and the diagnostics.

The error model states a 1-sigma error for each force component from the segments'
sensitivities to an edge shift (``method3.edge_sensitivity_sums``): a systematic shift
common to all edges, the noise of each crossing, the fallback's edges; for a camera away
from the apex, the depth's or the range model's part; and the camera file's calibration
uncertainty. The diagnostics record what was found wrong, one ``Flag`` each: a short
name (``Quality.flags``) and a sentence (``Estimate.warnings``).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import lru_cache

import numpy as np

from ibs_force.estimator._contour_kernels import ACROSS_BLURRED, PLATEAU_BLURRED, PLATEAU_SHARP
from ibs_force.estimator.camera import Camera
from ibs_force.estimator.contour import HALF_MIN, Silhouette, on_border
from ibs_force.estimator.method3 import edge_sensitivity_sums, force_from_segments
from ibs_force.estimator.thruster import Thruster

#: the error model's systematic edge shift, px: a floor, and a share of the PSF's variance
#: (residual blur bias: curvature, tails beyond the window), set on the study's cases
EDGE_BIAS_PX = 0.003
EDGE_BIAS_PER_SIGMA2 = 0.004
#: the error's floor, share of |F| (the integration's own accuracy on pixel-size segments),
#: |F| taken at least as this share of the beam's thrust (a target the beam misses)
ERR_FLOOR_REL = 1e-6
ERR_FLOOR_THRUST = 1e-3
#: neighbouring crossings share pixels: their noise is correlated, as if fewer were summed
NOISE_CORRELATION = 1.5
#: edges placed by the fallback (thin parts, corners): their shift, px, at least
FALLBACK_SHIFT_PX = 0.3
#: the target's level and saturation are read on every TARGET_STEP-th pixel of its mask
TARGET_STEP = 8
#: a run of fallback segments (``_contour_kernels.fallback_runs``) is a thin part's, not a
#: corner's, where it is longer than THIN_RUN_WINDOWS area-sum windows: at a corner the
#: window reaches the other edge from crossings within about a window of the vertex, on
#: both edges
THIN_RUN_WINDOWS = 2.0
#: thresholds of the warnings
THIN_SHARE_WARN = 1e-3  # share of |F|
CONTRAST_WARN = 10.0  # noise deviations
SATURATED_WARN = 0.01  # share of the target's pixels at full scale
INVERTED_BORDER = 0.5  # the target covers more than this share of the border ...
INVERTED_SPACE = 0.1  # ... and space is brighter than this share of full scale, and what is
# taken as space is the more convex of the two (its largest blob's solidity): inverted?
INVERTED_SOLIDITY = 0.05  # ... by more than this
#: what is taken as target covers more than this share of the image's border: space is
#: brighter than parts of the target (``looks_inverted``), segmented again
INVERTED_SURROUND = 0.9
INVERTED_SPECK_PX = 16  # ... and what is taken as space reaches it in specks of fewer pixels only
#: a camera away from the apex: the outline's vertices without depth fit, share beyond
#: which a warning says so; share of |F| beyond which depth-dependent corrections get one
UNFITTED_WARN = 0.05
LIFT_SHARE_WARN = 1e-3
#: share of |F| beyond which the calibration's uncertainty gets a warning
CALIB_SHARE_WARN = 1e-3


@dataclass(frozen=True)
class Flag:
    """One thing found wrong with an estimate.

    Attributes
    ----------
    name : str or None
        Its short name (``Quality.flags``: ``no_space_visible``, ``inverted``, ...);
        None for a warning that raises no flag (the calibration's uncertainty).
    message : str
        What it means for the force, one sentence (``Estimate.warnings``).
    share : float or None
        The share of |F| its cause may carry or move, where the message states one
        (thin parts, surface behind the camera's outline, the range model, the
        calibration); None otherwise.
    """

    name: str | None
    message: str
    share: float | None = None

    def to_dict(self) -> dict:
        return {"name": self.name, "message": self.message, "share": None if self.share is None else float(self.share)}


@dataclass
class Quality:
    """How far the force can be trusted.

    Attributes
    ----------
    contrast_sigma : float
        Target against space at the edges, in noise deviations (inf without noise).
    psf_sigma_px : float
        Blur of the image's edges (Gaussian sigma, pixels), measured on them.
    background : float
        Space's level at the image centre, fraction of full scale (``full_scale``).
    gradient : float
        Change of space's level across the frame, fraction of full scale.
    noise : float
        Noise of space, fraction of full scale.
    full_scale : float
        The data's full scale (255; 1023, 4095, 16383 or 65535 for 16-bit files by their
        largest value; 1, 255 or 65535 for floats).
    saturated : float
        Share of the target's pixels at full scale.
    thin_share : float
        Share of |F| within the area-sum window of edges placed by the fallback: parts
        thinner than the edge model needs, or corners.
    thin_run_share : float
        The same for the thin parts' edges alone (``thin_segments``), a corner's few
        fallback edges being no thin part: ``thin_parts`` fires on it (and states
        ``thin_share``); the error holds the fallback's shift on all of them alike.
    wide_share : float
        Share of |F| the edges whose transition is wider than the PSF's may move the force
        by (``estimator.wide_edges``: a narrow face along the outline).
    dilation_N : ndarray, shape (3,)
        Force change, N, frame T, for a 0.01 px dilation of the silhouette.
    force_err_N : float
        Estimated 1-sigma error of each force component, N.
    depth_err_N : float
        Its part from a camera away from the apex: the depth's, or the range model's, N.
    force_err_calib_N : float or None
        Its part from the camera file's calibration uncertainty (``intrinsics_cov``, or
        ``K_std`` and ``dist_std``), propagated through the estimator, N; None when the
        camera file states no uncertainty (then the error does not include it).
    force_interval_N : ndarray, shape (2, 3), or None
        Where the outline may not be the body's edge (``unseen.dark_side``): the lowest and the
        highest value of each force component, N, frame T, a hidden part beyond it could
        give (``estimator.terminator``); None where the whole outline is seen.
    flag_details : list of Flag
        What was found wrong, one record each, in the order found.
    flags : list of str
        (Read only, from ``flag_details``.) The records' short names, each once
        (``no_space_visible``, ``inverted``, ``noise_only``, ``saturated``,
        ``thin_parts``, ``faint_parts``, ``bright_space``, ``dark_side``, ``depth_outline``,
        ``low_contrast``, ``border``, ``cut_out_of_view``, ``distortion``,
        ``no_target``; a camera away from the apex: ``hidden_parts``,
        ``depth_gaps``, ``depth_mismatch``, ``range_only``).
    warnings : list of str
        (Read only, from ``flag_details``.) The records' sentences, one each.
    """

    contrast_sigma: float = float("inf")
    psf_sigma_px: float = 0.0
    background: float = 0.0
    gradient: float = 0.0
    noise: float = 0.0
    full_scale: float = 255.0
    saturated: float = 0.0
    thin_share: float = 0.0
    thin_run_share: float = 0.0
    wide_share: float = 0.0
    dilation_N: np.ndarray = field(default_factory=lambda: np.zeros(3))
    force_err_N: float = 0.0
    depth_err_N: float = 0.0
    force_err_calib_N: float | None = None
    force_interval_N: np.ndarray | None = None
    flag_details: list = field(default_factory=list)

    @property
    def flags(self) -> list:
        return list(dict.fromkeys(f.name for f in self.flag_details if f.name is not None))

    @property
    def warnings(self) -> list:
        return [f.message for f in self.flag_details]

    def flag(self, name: str | None, message: str, share: float | None = None) -> None:
        """Record what was found wrong (``Flag``)."""
        self.flag_details.append(Flag(name, message, share))

    def to_dict(self) -> dict:
        d = {
            k: getattr(self, k)
            for k in (
                "psf_sigma_px",
                "background",
                "gradient",
                "noise",
                "full_scale",
                "saturated",
                "thin_share",
                "thin_run_share",
                "wide_share",
                "force_err_N",
                "depth_err_N",
                "force_err_calib_N",
            )
        }
        d["contrast_sigma"] = None if not np.isfinite(self.contrast_sigma) else float(self.contrast_sigma)
        d["dilation_0.01px_N"] = self.dilation_N.tolist()
        d["force_interval_N"] = None if self.force_interval_N is None else self.force_interval_N.tolist()
        d["flags"] = self.flags
        d["flag_details"] = [f.to_dict() for f in self.flag_details]
        return {k: (float(v) if isinstance(v, (float, np.floating)) else v) for k, v in d.items()}


def force_scale(F: np.ndarray, th: Thruster, cut: bool) -> float:
    """|F|, N, or ERR_FLOOR_THRUST of the thrust if that is larger: what shares of the
    force are taken of (a target the beam hardly reaches has a tiny |F|)."""
    return max(float(np.linalg.norm(F)), ERR_FLOOR_THRUST * th.total_thrust(cut))


# --- images without edges, the border, the view --------------------------------------------
def no_space(q: Quality, level_share: float, F: np.ndarray) -> None:
    """Flag an image without space, uniform at ``level_share`` of full scale: the target
    taken as filling the view, its force F (3,), N, in doubt (the error: its largest
    component)."""
    q.flag(
        "no_space_visible",
        f"no space visible: the image is uniform at {100 * level_share:.0f} % of full scale; taken as "
        "the target filling the whole view (if it does not, the force is wrong)",
    )
    q.force_err_N = float(np.max(np.abs(F)))


def noise_only(q: Quality) -> None:
    """Flag an image without edges that is noisy: noise, not a view of space."""
    q.flag(
        "noise_only",
        f"no target found, and the image is noisy (noise {100 * q.noise:.1f} % "
        "of full scale): it may be noise, not a view of space; force zero",
    )


def no_target(q: Quality) -> None:
    """Flag an image of space alone."""
    q.flag("no_target", "no target found in the image: force is zero")


def border_inside_cut(q: Quality) -> None:
    """Flag a silhouette whose closure along the image border enters the cut cone."""
    q.flag("border", "the silhouette touches the image border inside the beam's cut cone: the force is a lower bound")


def view(q: Quality, distortion_warning: str | None, cone_in_view: bool) -> None:
    """Flag the camera's view: a lens model that does not invert cleanly
    (``camera.distortion_warning``, its sentence), a cut cone beyond the image."""
    if distortion_warning:
        q.flag("distortion", distortion_warning)
    if not cone_in_view:
        q.flag("cut_out_of_view", "the beam's cut cone leaves the camera's field of view: the force is a lower bound")


# --- the image: contrast, saturation, inversion, thin parts; the edges' error -------------
def crossing_noise_px(half: int, noise: float, contrast: float) -> float:
    """1-sigma noise of one crossing's position, pixels, for the area sum over 2 half + 1
    pixels of noise ``noise`` against ``contrast`` (image units): the window's pixels, and
    the target's level (a line fitted to the plateau's pixels, extrapolated over the
    window's target side), by linear propagation (``_contour_kernels._area_sum``);
    neighbouring crossings share pixels (``NOISE_CORRELATION``)."""
    if contrast <= 0:
        return 1.0
    return float(NOISE_CORRELATION * noise / contrast * _crossing_noise_factor(half))


@lru_cache(maxsize=16)
def _crossing_noise_factor(half: int) -> float:
    """sqrt of the summed variances per noise^2 over contrast^2 (``crossing_noise_px``)."""
    sharp = half == HALF_MIN
    n = PLATEAU_SHARP if sharp else PLATEAU_BLURRED
    navg = 1 if sharp else 2 * ACROSS_BLURRED + 1
    j = np.arange(n) + (-1 if sharp else 0)  # the plateau's pixels, j = 0 just beyond the window
    m = np.arange(1, half + 2)  # the window's target side: level(j = -m) weighs in with its coverage
    w_m = np.where(m <= half, 1.0, 0.5)
    dj = j - j.mean()
    coef = (w_m[:, None] * (1.0 / n + np.outer(-m - j.mean(), dj) / (dj @ dj))).sum(axis=0)
    lvl_var = float(coef @ coef) / navg  # the target side's summed level error, per noise^2
    return float(np.sqrt(2 * half + 1 + lvl_var))


def edge_sums_of(sil: Silhouette, xy_P, xy_Q, th: Thruster, cut: bool, which: np.ndarray) -> tuple:
    """``method3.edge_sensitivity_sums`` over the segments ``which`` (n,) bool, xy_P, xy_Q
    (n, 2) on the f-plane, metres: (sum g, sum g^2, sum |g|), each (3,), N per px."""
    d = sil.Q_px[which] - sil.P_px[which]
    scale = th.f * th.tan_a0
    k = int(np.count_nonzero(which))
    return edge_sensitivity_sums(
        th, xy_P[which] / scale, xy_Q[which] / scale, np.hypot(d[:, 0], d[:, 1]), np.ones(k, bool), cut
    )


def thin_segments(sil: Silhouette, lifted: bool = False) -> np.ndarray:
    """(n,) bool: the fallback's segments along parts thinner than the area sums' window,
    their runs longer than THIN_RUN_WINDOWS windows (``_contour_kernels.fallback_runs``);
    the rest of the fallback's are corners'. ``lifted``: the outline is lifted with depth (a
    camera away from the apex), where a corner's depth profiles cross both its edges and
    its fallback edges count as a thin part's: every fallback segment."""
    from ibs_force.estimator._contour_kernels import fallback_runs

    d = sil.Q_px - sil.P_px  # (run on every frame, fallback or not: the kernel is compiled ahead, ``precompile``)
    runs = fallback_runs(sil.ends, sil.fallback, np.hypot(d[:, 0], d[:, 1]), len(sil.vertices_px))
    return (runs > THIN_RUN_WINDOWS * (2 * sil.half + 1)) | (lifted & (sil.fallback > 0))


def diagnose_image(gray, sil: Silhouette, sums, F, q: Quality, th: Thruster, cut: bool, xy_P, xy_Q, lifted) -> None:
    """Fill in the quality of an estimate: contrast, saturation, inversion, thin parts,
    and the error model from the segments' sensitivities to an edge shift, ``sums``
    (``method3.edge_sensitivity_sums``: sum g, sum g^2, sum |g| of the fallback's; the
    segments xy_P, xy_Q (n, 2) on the f-plane, metres, for those of the thin parts; ``lifted``:
    the outline lifted with depth, ``thin_segments``)."""
    contrast, border_share = _target_levels(gray, sil, q)
    lv = sil.levels
    # sensitivities: the force's change per pixel of outward shift, summed over the segments
    sum_g, sum_g2, sum_fb = sums
    q.dilation_N = 0.01 * sum_g
    normF = float(np.linalg.norm(F)) or 1.0
    q.thin_share = float(np.linalg.norm(sum_fb) * sil.half / normF)
    thin = thin_segments(sil, lifted)
    sum_thin = edge_sums_of(sil, xy_P, xy_Q, th, cut, thin)[2] if thin.any() else np.zeros(3)
    q.thin_run_share = float(np.linalg.norm(sum_thin) * sil.half / normF)
    # the error model: a systematic shift common to all edges, noise per crossing, the fallback's
    bias = EDGE_BIAS_PX + EDGE_BIAS_PER_SIGMA2 * sil.psf_sigma_px**2
    if lv.noise < lv.quantum and contrast > 0:  # no dither: quantisation biases the area sums
        bias += (sil.half + 0.5) * 0.25 * lv.quantum / contrast
    sys_N = bias * np.abs(sum_g)
    sigma_pos = crossing_noise_px(sil.half, lv.noise, contrast)
    rand_N = sigma_pos * np.sqrt(sum_g2)
    fb_N = max(FALLBACK_SHIFT_PX, sil.psf_sigma_px) * sum_fb
    floor = ERR_FLOOR_REL * force_scale(F, th, cut)
    q.force_err_N = float(max(np.max(np.sqrt(sys_N**2 + rand_N**2) + fb_N), floor))
    _flag_image(q, sil, border_share)


def _target_levels(gray, sil: Silhouette, q: Quality):
    """The target's level on every TARGET_STEP-th pixel of its mask: fills in
    ``contrast_sigma`` and ``saturated``; returns the contrast (image units) and the
    share of the image border the mask covers."""
    from ibs_force.estimator._shared_kernels import target_samples

    lv = sil.levels
    full = q.full_scale
    med, n_tgt, saturated, border_share = target_samples(
        gray, sil.mask, TARGET_STEP, full - 0.5 * lv.quantum, gray.dtype == np.uint8
    )
    contrast = float(med) - lv.background if n_tgt else 0.0
    q.contrast_sigma = contrast / lv.noise if lv.noise > 0 else float("inf")
    if n_tgt:
        q.saturated = float(saturated)
    return contrast, border_share


def _flag_image(q: Quality, sil: Silhouette, border_share: float) -> None:
    """The image's flags: low contrast, saturation, thin parts, an inverted image."""
    if q.contrast_sigma < CONTRAST_WARN:
        q.flag("low_contrast", f"low contrast: the target stands {q.contrast_sigma:.1f} noise deviations above space")
    if q.saturated > SATURATED_WARN:
        q.flag(
            "saturated",
            f"{100 * q.saturated:.1f} % of the target's pixels are saturated: edges next to them "
            "may be placed too far out",
        )
    if q.thin_run_share > THIN_SHARE_WARN:
        q.flag(
            "thin_parts",
            f"parts thinner than the edge model needs ({2 * sil.half + 1} px at PSF sigma "
            f"{sil.psf_sigma_px:.2f} px) carry up to {100 * q.thin_run_share:.2f} % of the force inside "
            f"the cut, {100 * q.thin_share:.2f} % with the corners' edges: their edges are less accurate",
            q.thin_share,
        )
    m = sil.mask
    if (
        border_share > INVERTED_BORDER
        and q.background > INVERTED_SPACE
        and _solidity(1 - m) > _solidity(m) + INVERTED_SOLIDITY
    ):
        q.flag(
            "inverted",
            f"the image may be inverted: what is taken as target covers {100 * border_share:.0f} % "
            f"of the image border and what is taken as space is at {100 * q.background:.0f} % of "
            "full scale (space brighter than the target?); if so, the force is wrong",
        )


def looks_inverted(mask: np.ndarray) -> bool:
    """True if what the mask (h, w) uint8 takes as target covers more than
    INVERTED_SURROUND of the image's border and what it takes as space lies within it,
    reaching the border in specks of noise at most: space behind the target is brighter
    than parts of it, and those were taken as space (or the target fills the view around
    a dark hole: ``bright_space`` says so)."""
    border = np.concatenate([mask[0], mask[-1], mask[1:-1, 0], mask[1:-1, -1]])
    if float(border.mean()) <= INVERTED_SURROUND:
        return False
    import cv2

    # what is taken as space reaches the border in specks of noise at most (a target that
    # fills the view leaves space in its corners), and lies within
    n, labels, stats, _ = cv2.connectedComponentsWithStats((1 - mask).astype(np.uint8), connectivity=8)
    edge = np.unique(np.concatenate([labels[0], labels[-1], labels[:, 0], labels[:, -1]]))
    edge = edge[(edge > 0)]
    if np.any(stats[edge, cv2.CC_STAT_AREA] >= INVERTED_SPECK_PX):
        return False
    return bool(n > 1 and stats[1:, cv2.CC_STAT_AREA].max() >= INVERTED_SPECK_PX)


def bright_space(q: Quality, level_share: float) -> None:
    """The flag of a segmentation redone with space at the image border's level
    (``looks_inverted`` held for the first)."""
    q.flag(
        "bright_space",
        f"space is brighter than parts of the target ({100 * level_share:.1f} % of full scale at the image's "
        "border): those parts are taken as darker than space; if the target instead fills the view around a "
        "dark hole, the force is wrong",
    )


def _solidity(mask: np.ndarray) -> float:
    """Pixels over convex-hull area of the largest blob of a 0/1 mask, holes counted out
    (1 for none): a target is mostly convex, space around it is not."""
    import cv2

    n, labels, stats, _ = cv2.connectedComponentsWithStats(np.ascontiguousarray(mask, np.uint8), connectivity=8)
    if n < 2:
        return 1.0
    k = 1 + int(np.argmax(stats[1:, cv2.CC_STAT_AREA]))
    pts = cv2.findNonZero((labels == k).astype(np.uint8))
    hull = cv2.contourArea(cv2.convexHull(pts)) + 0.5 * cv2.arcLength(cv2.convexHull(pts), True) + 1.0
    return float(stats[k, cv2.CC_STAT_AREA] / hull)


# --- a camera away from the apex: the depth's or the range model's error -------------------
def diagnose_lift(outline, F, q: Quality, cam: Camera, th: Thruster, cut: bool) -> None:
    """The error of a camera away from the apex (``outline``: the ``offset.Outline``):
    the depth's (its fit's noise, the rim correction's error, surface reached behind the
    outline) or the range model's, added to ``force_err_N``; flags where they matter."""
    normF = force_scale(F, th, cut)
    scale = th.f * th.tan_a0
    P_n, Q_n = outline.xy_P / scale, outline.xy_Q / scale
    L_n = np.linalg.norm(Q_n - P_n, axis=1)
    fb = np.zeros(len(P_n), bool)

    def per_shift(shift_f):  # each segment's length in units of its shift (n,), f-plane metres
        shift_n = shift_f / scale
        return np.where(shift_n > 0, L_n / np.where(shift_n > 0, shift_n, 1.0), np.inf)

    def sums(shift_f):  # sum g shift and sum (g shift)^2 over the segments, shift (n,) f-plane metres
        sg, sg2, _ = edge_sensitivity_sums(th, P_n, Q_n, per_shift(shift_f), fb, cut)
        return sg, sg2

    if outline.mode == "depth":
        err = _depth_error(outline, F, q, cam, th, cut, normF, sums)
    else:
        from ibs_force.estimator.offset import RANGE_BOUND_SIGMAS, range_segment_shifts, range_variants

        variants = range_variants(cam, th.f, outline)
        dev = [np.abs(force_from_segments(th, a, b, cut=cut, fast=True) - F) for a, b in variants]
        uniform = np.max(dev[:-1], axis=0) if len(dev) > 1 else np.zeros(3)
        # each part of the outline at its own depth: every segment at its worst, sum |g shift|
        _, _, worst = edge_sensitivity_sums(
            th, P_n, Q_n, per_shift(range_segment_shifts(outline, variants[:-1])), ~fb, cut
        )
        err = np.maximum(uniform, worst / RANGE_BOUND_SIGMAS) + dev[-1]
        share = float(np.max(err)) / normF
        q.flag(
            "range_only",
            f"range only: the outline is taken on the plane {outline.range_m:g} m ahead of the camera; "
            f"with its depth unknown by +-{outline.spread_m:.2g} m (the whole outline's, or each part's on its "
            f"own) and rims that may slide, the force is uncertain by {100 * share:.2f} % of |F|",
            share,
        )
    q.depth_err_N = float(np.max(err))
    q.force_err_N = float(np.hypot(q.force_err_N, np.max(err)))


def _depth_error(outline, F, q: Quality, cam: Camera, th: Thruster, cut: bool, normF: float, sums) -> np.ndarray:
    """A depth image's part of the error (3,), N (``diagnose_lift``), and its flags."""
    from ibs_force.estimator import offset
    from ibs_force.estimator.hidden import crease_shifts

    rand_f, sys_f = offset.depth_shifts(outline, cam, th.f)
    _, rg2 = sums(rand_f)
    crease, face_on = crease_shifts(outline, cam)
    sg, _ = sums(sys_f + th.f * crease)
    if np.any(face_on > 0):
        share = float(np.max(np.abs(sums(th.f * face_on)[0]))) / normF
        if share > LIFT_SHARE_WARN:
            q.flag(
                "hidden_parts",
                f"a face inside the outline is seen face-on, the apex beside the camera sees round its edge "
                f"along {100 * float(np.mean(face_on > 0)):.1f} % of the outline: a side behind it (a box's) "
                f"as deep as the face is wide would move the force by {100 * share:.2f} % of |F|",
                share,
            )
    err = np.sqrt(NOISE_CORRELATION**2 * rg2 + sg**2)
    lifted = outline.lifted
    if np.any(lifted.reach_f > 0):
        xy_no = outline.xy_rim
        F_no = force_from_segments(th, xy_no[outline.iP], xy_no[outline.iQ], cut=cut, fast=True)
        share = float(np.linalg.norm(F - F_no)) / normF  # (the move's own error: offset.depth_shifts)
        if share > LIFT_SHARE_WARN:
            q.flag(
                "hidden_parts",
                f"the apex sees surface that is not on the camera's outline (a crease or a face "
                f"behind it, taken from the depth inside the outline): {100 * share:.2f} % of the "
                "force rests on it",
                share,
            )
    band_v = th.f * lifted.band_sig_f
    if np.any(band_v > 0):
        sb, _ = sums(0.5 * (band_v[outline.iP] + band_v[outline.iQ]))
        share = float(np.linalg.norm(sb)) / normF
        if share > LIFT_SHARE_WARN:
            q.flag(
                "hidden_parts",
                f"farther surface lies in the edge's own pixels along "
                f"{100 * float(np.mean(band_v > 0)):.1f} % of the outline (a crease within "
                f"{offset.DEPTH_S0_PX:g} px of the camera's edge, which the depth image cannot place): "
                f"the force is uncertain by {100 * share:.2f} % of |F| there",
                share,
            )
    err = _mismatch_error(outline, err, q, cam, th, cut, normF)
    err = _junction_error(outline, err, q, cam, th, cut, normF)
    unfitted = 1.0 - float(np.mean(lifted.fitted))
    if unfitted > UNFITTED_WARN:
        q.flag(
            "depth_gaps",
            f"{100 * unfitted:.1f} % of the outline has too few depth returns beside it: "
            "their depth is the nearest return's",
        )
    return err


def _junction_error(outline, err: np.ndarray, q: Quality, cam: Camera, th: Thruster, cut: bool, normF: float):
    """``err`` (3,), N, with the occlusion junctions' part added (``hidden.junction_error``:
    where one part passes in front of another, the apex sees behind it by the parallax), and
    the ``hidden_parts`` flag where it matters."""
    from ibs_force.estimator.hidden import junction_error

    j_N, count = junction_error(outline, cam, th, cut)
    share = float(np.max(j_N)) / normF
    if share > LIFT_SHARE_WARN:
        q.flag(
            "hidden_parts",
            f"{count} occlusion junction(s) on the outline (one part in front of another): the apex sees "
            f"behind the front part by the parallax there, which may move the force by {100 * share:.2f} % of |F|",
            share,
        )
    return err + j_N


def _mismatch_error(outline, err: np.ndarray, q: Quality, cam: Camera, th: Thruster, cut: bool, normF: float):
    """``err`` (3,), N, with the part of the vertices where the depth image disagrees with
    the image (``depth_agreement``: fewer than it refuses) added, and their flag: each
    segment's force change for an outward shift, taken in absolute value (the shifts'
    signs unknown), times its shift (``depth_agreement.mismatch_shifts``)."""
    from ibs_force.estimator import depth_agreement

    mis_px = outline.lifted.mismatch_px
    if mis_px is None or not np.any(mis_px > 0):
        return err
    shift_f, seg = depth_agreement.mismatch_shifts(outline, cam, th.f)
    scale = th.f * th.tan_a0
    P_n, Q_n = outline.xy_P / scale, outline.xy_Q / scale
    shift_n = shift_f / scale
    L = np.where(shift_n > 0, np.linalg.norm(Q_n - P_n, axis=1) / np.where(shift_n > 0, shift_n, 1.0), np.inf)
    _, _, s_abs = edge_sensitivity_sums(th, P_n, Q_n, L, seg & (shift_n > 0), cut)
    share = float(np.linalg.norm(s_abs)) / normF
    if share > LIFT_SHARE_WARN:
        edges = mis_px[~on_border(outline.uv_px, (cam.height, cam.width))]
        q.flag(
            "depth_mismatch",
            f"the depth image disagrees with the image along {100 * float(np.mean(edges > 0)):.1f} % of the "
            "outline (no return just inside it, or one at the target's depth just outside: a shadowed part, the "
            f"sensor's gaps, a registration error): the force is uncertain by {100 * share:.2f} % of |F| there",
            share,
        )
    return err + s_abs


# --- the camera file's calibration uncertainty -------------------------------------------
def diagnose_calibration(
    cam: Camera, xy_P: np.ndarray, xy_Q: np.ndarray, outline, F: np.ndarray, q: Quality, th: Thruster, cut: bool
) -> None:
    """The force's 1-sigma error from the camera's calibration uncertainty, linearised
    along each principal axis of ``cam.intrinsics_cov`` (steps delta_i of one sigma;
    var F = sum_i dF_i^2), added to ``force_err_N``; a warning where it matters.

    The outline's segments xy_P -> xy_Q (n, 2), f-plane metres, move with the intrinsics
    as fixed pixels' rays do (the projection's Jacobian,
    ``camera.normalised_sensitivity``): at the apex (``outline`` None) straight onto the
    f-plane; from elsewhere at their depth along the camera's axis (``outline``'s lifted
    points), then projected from the apex. A segment of length L whose midpoint moves
    outward by s changes the force by the pressure there times L s
    (``method3.boundary_pressure``)."""
    from ibs_force.estimator.camera import intrinsics_sigma_deltas
    from ibs_force.estimator.method3 import boundary_pressure

    deltas = intrinsics_sigma_deltas(cam)
    dmid_dp = _midpoint_sensitivity(cam, xy_P, xy_Q, outline, th)
    d = xy_Q - xy_P
    out_L = np.c_[d[:, 1], -d[:, 0]]  # outward normal times length (the target on the left), metres
    scale = th.f * th.tan_a0  # metres per normalised unit
    shift = np.einsum("ni,nik,jk->nj", out_L, dmid_dp, deltas) / scale**2  # (n, steps): L s, normalised
    dF = boundary_pressure(th, 0.5 * (xy_P + xy_Q) / scale, cut).T @ shift  # (3, steps)
    err = float(np.sqrt(np.max(np.sum(dF**2, axis=1))))
    q.force_err_calib_N = err
    q.force_err_N = float(np.hypot(q.force_err_N, err))
    normF = force_scale(F, th, cut)
    if err > CALIB_SHARE_WARN * normF:
        q.flag(
            None,
            f"the camera's calibration is uncertain enough to move the force by {100 * err / normF:.2f} % "
            "of |F| (1 sigma): calibrate with more or wider views of the board",
            err / normF,
        )


def _midpoint_sensitivity(cam: Camera, xy_P: np.ndarray, xy_Q: np.ndarray, outline, th: Thruster) -> np.ndarray:
    """d(segment midpoint on the f-plane) / d(intrinsics), (n, 2, m) metres per unit of
    each intrinsic (``diagnose_calibration``)."""
    from ibs_force.estimator.camera import (
        f_plane_jacobian,
        f_plane_to_normalised,
        normalised_sensitivity,
        pixels_to_normalised,
    )

    if outline is None:
        mid_f = 0.5 * (xy_P + xy_Q)
        xy_n = f_plane_to_normalised(cam, mid_f, th.f)
        return f_plane_jacobian(cam, xy_n, th.f) @ normalised_sensitivity(cam, xy_n)
    R, c_T = cam.R_T_from_cam, cam.t_T_cam
    p_T = outline.lifted.p_T
    z_cam = (p_T - c_T) @ R[:, 2]  # depth along the camera's axis, held
    dxn_dp = normalised_sensitivity(cam, pixels_to_normalised(cam, outline.uv_px))
    dp_dp = z_cam[:, None, None] * np.einsum("ij,kjm->kim", R[:, :2], dxn_dp)  # (k, 3, m)
    pz = p_T[:, 2][:, None, None]
    dv_dp = th.f * (dp_dp[:, :2] * pz - p_T[:, :2, None] * dp_dp[:, 2:3]) / pz**2  # (k, 2, m)
    return 0.5 * (dv_dp[outline.iP] + dv_dp[outline.iQ])
