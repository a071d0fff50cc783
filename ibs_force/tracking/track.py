"""A tumbling target over time: per-frame estimates, smoothed, with their impulse.

``track(frames, camera, fps)`` estimates the force in every frame (``ibs_force.estimate``),
leaves out the frames that cannot be trusted (those the estimate refuses, those flagged
``border``, ``cut_out_of_view`` or ``no_target``, and those that disagree with their
neighbours, ``filter.REJECT_SIGMA``),
smooths the rest (``filter``) and sums the impulse, sum_k F_k / fps, over every frame (a
left-out frame counts with its smoothed value). With depth images, the body's rotation
frame to frame gives its spin and its CoM (``kinematics``), so the torque about the CoM,
T = -c x F (the beam's force lines pass through its apex), needs no given CoM, and the
CoM's uncertainty is carried into the torque's and the angular impulse's.
"""

from __future__ import annotations

import numbers
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ibs_force.tracking.filter import REJECT_SIGMA, smooth_rejecting

#: flags of a frame that leave it out whatever its neighbours say: its force is a lower
#: bound (the target at the image border inside the cut cone; the cut cone out of view)
#: or there is no target
REJECT_FLAGS = ("border", "cut_out_of_view", "no_target")
#: flags that leave a frame out where neither neighbour has them: saturated edges for one
#: frame are a glint (a specular flash), not the target's light
TRANSIENT_FLAGS = ("saturated",)
#: the image files a folder of frames is read for, in name order
FRAME_SUFFIXES = (".png", ".tif", ".tiff", ".jpg", ".jpeg", ".bmp")
DEPTH_SUFFIXES = (".npy", ".png")


@dataclass
class TrackResult:
    """``table``: per-frame columns (name -> (n,) array); ``summary``: JSON-ready dict (see
    ``track``); ``rejected``: [{"frame", "reason"}]; ``estimates``: the per-frame
    ``Estimate``s (None for a frame the estimate refused)."""

    table: dict
    summary: dict
    rejected: list
    estimates: list = field(repr=False, default_factory=list)


def list_files(source, suffixes, what: str) -> list:
    """The files of ``source``: a folder (its files with one of ``suffixes``, by name) or a
    sequence of paths or arrays, as given. ValueError if there are none."""
    if isinstance(source, (str, Path)):
        p = Path(source)
        if not p.is_dir():
            raise ValueError(f"{what} {p}: not a folder")
        files = sorted(f for f in p.iterdir() if f.suffix.lower() in suffixes and f.is_file())
        if not files:
            raise ValueError(f"{what} {p}: no {'/'.join(suffixes)} files in it")
        return files
    items = list(source)
    if not items:
        raise ValueError(f"{what}: none given")
    return items


def _cross_matrix(a: np.ndarray) -> np.ndarray:
    """[a]x (..., 3, 3): [a]x b = a x b."""
    z = np.zeros(a.shape[:-1])
    x, y, w = a[..., 0], a[..., 1], a[..., 2]
    return np.stack([np.stack([z, -w, y], -1), np.stack([w, z, -x], -1), np.stack([-y, x, z], -1)], -2)


def _com_track(com, depths, camera, t_s, summary):
    """The CoM per frame (n, 3) m and its covariance per frame (n, 3, 3), and (c0, v) with
    their covariance (6, 6): the given ``com`` (fixed (3,) or per frame (n, 3), no
    uncertainty), else from the depth images (``kinematics``), else None."""
    from ibs_force.tracking import kinematics as kin

    n = len(t_s)
    tau = t_s - t_s[0]
    motions = None
    if depths is not None:
        try:
            motions = kin.register_frames(depths, camera, t_s)
        except ValueError as exc:  # a frame the registration cannot take: no spin, no CoM
            summary["warnings"].append(f"the depth images give no spin and no CoM: {exc}")
        else:
            rate, axis = kin.spin(motions.omega_T)
            summary.update(spin_rate_rad_s=rate, spin_axis_T=axis.tolist())
    if com is not None:
        c = np.broadcast_to(np.asarray(com, float), (n, 3)).copy()
        return c, np.zeros((n, 3, 3)), None, motions
    if motions is None:
        return None, None, None, None
    try:
        c0, v, cov = kin.com_from_motions(motions, t_s)
    except kin.RankError as exc:
        summary["warnings"].append(str(exc))
        return None, None, None, motions
    J = np.concatenate([np.broadcast_to(np.eye(3), (n, 3, 3)), tau[:, None, None] * np.eye(3)], axis=2)  # (n, 3, 6)
    cov_c = np.einsum("nia,ab,njb->nij", J, cov, J)
    summary.update(
        com_T_m=c0.tolist(),
        com_err_m=float(np.sqrt(np.trace(cov[:3, :3]))),
        com_err_T_m=np.sqrt(np.diag(cov[:3, :3])).tolist(),
        com_velocity_T_m_s=v.tolist(),
    )
    return c0 + tau[:, None] * v, cov_c, (c0, v, cov), motions


def _angular_impulse(sm, c, cov_c, cov_fit, fps: float, t_s):
    """The angular impulse (3,) N m s about the CoM, its 1-sigma errors (3,) (the force's,
    frames fully correlated, and the CoM's fit), and the per-frame torque (n, 3) and its
    1-sigma (n, 3). c (n, 3) the CoM per frame, m; cov_c (n, 3, 3) its covariance;
    cov_fit the CoM fit's (c0, v, covariance (6, 6)) or None (a given CoM)."""
    F = sm.force_N
    T = -np.cross(c, F)
    L = T.sum(axis=0) / fps
    u = sm.adjoint(c / fps)  # (3 components of F, n frames, 3 of c)
    sig = np.sqrt(sm.r)  # (n, 3)
    err_F = np.zeros(3)
    for i in range(3):
        e = np.zeros(3)
        e[i] = 1.0
        dL = -np.cross(u[i], e)  # (n, 3): dL / dz[:, i]
        err_F += np.abs(dL * sig[:, i : i + 1]).sum(axis=0)
    var_T = np.einsum("nij,nj,nij->ni", _cross_matrix(c), sm.force_sd_N**2, _cross_matrix(c))
    cov_L = np.zeros((3, 3))
    if cov_fit is not None:
        tau = t_s - t_s[0]
        M = np.concatenate([_cross_matrix(F.sum(axis=0) / fps), _cross_matrix((tau[:, None] * F).sum(axis=0) / fps)], 1)
        cov_L = M @ cov_fit[2] @ M.T
        Fx = _cross_matrix(F)
        var_T += np.einsum("nij,njk,nik->ni", Fx, cov_c, Fx)
    return L, np.sqrt(err_F**2 + np.diag(cov_L)), T, np.sqrt(var_T)


def _estimates(frames, depths, camera, th):
    """Each frame's ``Estimate`` (None where the estimate refused the frame) and the
    reason to leave it out (or None): the estimate's refusal, its REJECT_FLAGS, or its
    TRANSIENT_FLAGS where neither neighbour has them."""
    from ibs_force.estimator.estimate import estimate

    ests, reasons = [], []
    for k, img in enumerate(frames):
        kw = {} if depths is None or camera.at_apex else {"depth": depths[k]}
        try:
            est = estimate(img, camera, thruster=th, **kw)
        except ValueError as exc:
            ests.append(None)
            reasons.append(f"no estimate: {exc}")
            continue
        ests.append(est)
        bad = [f for f in est.quality.flag_details if f.name in REJECT_FLAGS]
        reasons.append(None if not bad else f"flagged {bad[0].name}: {bad[0].message}")
    for k, est in enumerate(ests):
        if est is None or reasons[k] is not None:
            continue
        seen = [e.quality.flags for e in (ests[k - 1] if k else None, ests[k + 1] if k + 1 < len(ests) else None) if e]
        for f in est.quality.flag_details:
            if f.name in TRANSIENT_FLAGS and seen and not any(f.name in s for s in seen):
                reasons[k] = f"flagged {f.name} where its neighbours are not (a glint): {f.message}"
                break
    return ests, reasons


def _check_inputs(frames, depth, com, fps, threshold):
    """The frames (a list), the depth images (a list of arrays, or None) and the CoM (an
    array, or None), checked: ValueError naming what is wrong."""
    from ibs_force.estimator.io import read_depth

    if not (isinstance(fps, numbers.Real) and np.isfinite(fps) and fps > 0):
        raise ValueError(f"fps must be a positive number, got {fps!r}")
    if not (isinstance(threshold, numbers.Real) and threshold > 0):
        raise ValueError(f"threshold must be a positive number of sigma, got {threshold!r}")
    frames = list_files(frames, FRAME_SUFFIXES, "frames")
    n, depths = len(frames), None
    if depth is not None:
        depths = list_files(depth, DEPTH_SUFFIXES, "depth")
        if len(depths) != n:
            raise ValueError(f"{n} frames but {len(depths)} depth images: give one per frame")
        depths = [read_depth(d) if isinstance(d, (str, Path)) else np.asarray(d, float) for d in depths]
    if com is not None:
        com = np.asarray(com, float)
        if com.shape not in ((3,), (n, 3)) or not np.all(np.isfinite(com)):
            raise ValueError(f"com must be 3 finite numbers (metres, frame T) or one such row per frame ({n})")
    return frames, depths, com


def track(frames, camera, fps: float, *, depth=None, thruster=None, com=None, threshold: float = REJECT_SIGMA):
    """The force on a target over a run of frames, smoothed, and its impulse.

    Parameters
    ----------
    frames : str or Path (a folder of images, taken in name order) or sequence
        The frames: arrays or image paths (``ibs_force.estimate``'s ``image``).
    camera : Camera or str or Path
    fps : float
        Frames per second (> 0): frame k is at t = k / fps.
    depth : str or Path (a folder of .npy/.png) or sequence, optional
        A depth image per frame (z-depth, metres), registered to it: the spin, the CoM and,
        for a camera away from the apex, each frame's lifting.
    thruster : Thruster, optional
    com : array_like, shape (3,) or (n, 3), optional
        The CoM, metres, frame T (instead of the depth images' own).
    threshold : float
        Standardised residual beyond which a frame is left out (``filter.REJECT_SIGMA``).

    Returns
    -------
    TrackResult
        ``summary``: ``frames``; ``impulse_Ns`` (3,) N s frame T (every frame, a left-out
        one by its smoothed force) and ``impulse_err_Ns`` (1 sigma, largest component, the
        frames' errors taken as fully correlated; ``impulse_err_Ns_xyz`` per component,
        ``impulse_err_independent_Ns`` as independent); with a CoM ``angular_impulse_Nms``
        (3,) about it and ``angular_impulse_err_Nms``; ``rejected``; with depth
        ``spin_rate_rad_s``, ``spin_axis_T`` and (unless ``com``) ``com_T_m`` (3,) at the
        first frame, ``com_err_m`` (the root of its covariance's trace), ``com_velocity_T_m_s``.
    """
    from ibs_force.estimator.camera import load_camera
    from ibs_force.estimator.thruster import Thruster

    frames, depths, com = _check_inputs(frames, depth, com, fps, threshold)
    cam = camera if not isinstance(camera, (str, Path)) else load_camera(camera)
    th = thruster or Thruster()
    n = len(frames)
    t_s = np.arange(n) / float(fps)
    summary = {"frames": n, "fps": float(fps), "warnings": []}
    t0 = time.perf_counter()
    ests, reasons = _estimates(frames, depths, cam, th)
    t1 = time.perf_counter()
    z = np.array([np.zeros(3) if e is None else e.force_N for e in ests])  # a refused frame: missing
    sig = np.array([1.0 if e is None else max(e.force_err_N, 1e-300) for e in ests])
    usable = np.array([r is None for r in reasons])
    if usable.sum() < 5:
        first = next((f" (frame {k}: {r})" for k, r in enumerate(reasons) if r is not None), "")
        raise ValueError(f"only {usable.sum()} of {n} frames are usable: a run needs at least 5{first}")
    sm, out = smooth_rejecting(t_s, z, sig, usable, threshold)
    for k, chi in out:
        extra = f" (its flags: {', '.join(ests[k].quality.flags)})" if ests[k].quality.flags else ""
        reasons[k] = f"disagrees with its neighbours: {chi:.1f} sigma from the smoothed force (> {threshold:g}){extra}"
    rejected = [{"frame": k, "reason": r} for k, r in enumerate(reasons) if r is not None]
    indep, corr = sm.sum_errors(np.full((n, 1), 1.0 / fps))
    summary.update(
        impulse_Ns=(sm.force_N.sum(axis=0) / fps).tolist(),
        impulse_err_Ns=float(corr.max()),
        impulse_err_Ns_xyz=corr[:, 0].tolist(),
        impulse_err_independent_Ns=indep[:, 0].tolist(),
        rejected=rejected,
        filter_q_N2_s5=sm.q.tolist(),
    )
    table = _table(t_s, z, sig, sm, usable, out)
    c, cov_c, fit, motions = _com_track(com, depths, cam, t_s, summary)
    if c is not None:
        L, L_err, T, T_sd = _angular_impulse(sm, c, cov_c, fit, float(fps), t_s)
        summary.update(angular_impulse_Nms=L.tolist(), angular_impulse_err_Nms=float(L_err.max()))
        summary["angular_impulse_err_Nms_xyz"] = L_err.tolist()
        _columns(table, "com_{}_T_m", c)
        _columns(table, "torque_s_{}_Nm", T)
        _columns(table, "torque_s_sd_{}_Nm", T_sd)
    if motions is not None:
        w = np.vstack([np.full((1, 3), np.nan), motions.omega_T])
        _columns(table, "omega_{}_T_rad_s", w)
    t2 = time.perf_counter()
    summary["timings_ms"] = {"estimate_per_frame": 1e3 * (t1 - t0) / n, "track_per_frame": 1e3 * (t2 - t1) / n}
    return TrackResult(table, summary, rejected, ests)


def _columns(table: dict, name: str, arr: np.ndarray) -> None:
    for i, a in enumerate("xyz"):
        table[name.format(a)] = arr[:, i]


def _table(t_s, z, sig, sm, usable, out) -> dict:
    """The per-frame table: measured and smoothed force, their errors, used or not."""
    used = usable.copy()
    for k, _ in out:
        used[k] = False
    table = {"frame": np.arange(len(t_s)), "time_s": t_s}
    _columns(table, "force_{}_N", z)
    table["force_err_N"] = sig
    _columns(table, "force_s_{}_N", sm.force_N)
    _columns(table, "force_s_sd_{}_N", sm.force_sd_N)
    _columns(table, "force_s_sd_indep_{}_N", sm.force_sd_indep_N)
    table["used"] = used.astype(int)
    table["chi"] = sm.chi
    return table
