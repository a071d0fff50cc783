"""A track against its sequence's truth: the figures the goals are stated in.

``score(result, truth, fps)`` compares a ``TrackResult`` with the truth table of the
sequence it ran on (``sequence.truth_columns``): the share of frames whose smoothed force
lies within 3 of its stated sigma of method 1's (every component), the impulse's and the
angular impulse's errors over their norms and over their stated sigmas, the share of
frames whose torque lies within 3 sigma, and with depth the CoM's error (at the first
frame), the spin rate's and the spin axis's, each against the truth's own definition
(the intervals' rotations, ``kinematics.spin``).
"""

from __future__ import annotations

import numpy as np

from ibs_force.tracking.sequence import truth_arrays


def true_spin(truth: dict, fps: float):
    """The truth's spin over its frames: (rate rad/s, axis (3,) frame T), the mean of the
    intervals' rotation vectors over their interval as ``kinematics.spin`` takes it."""
    from ibs_force.tracking.kinematics import spin
    from ibs_force.tracking.motion import quat_to_R
    from ibs_force.tracking.registration import R_to_rotvec

    R = quat_to_R(np.stack([np.asarray(truth[f"q_{a}"], float) for a in "wxyz"], axis=1))
    return spin(R_to_rotvec(np.einsum("nij,nkj->nik", R[1:], R[:-1])) * fps)


def _within(value, ref, sd) -> float:
    """The share of rows (n, 3) all of whose components lie within 3 sd of ref."""
    return float(np.mean(np.all(np.abs(np.asarray(value) - ref) <= 3 * np.asarray(sd), axis=1)))


def _sum_figures(summary: dict, key: str, truth_sum: np.ndarray) -> dict:
    """A sum's (impulse, angular impulse) error over the truth's norm and, per component,
    over its stated sigma (the largest)."""
    got = np.asarray(summary[key], float)
    sig = np.asarray(summary[key.replace("_Ns", "_err_Ns_xyz").replace("_Nms", "_err_Nms_xyz")], float)
    err = np.abs(got - truth_sum)
    return {"rel_error": float(err.max() / np.linalg.norm(truth_sum)), "over_sigma": float(np.max(err / sig))}


def score(result, truth: dict, fps: float) -> dict:
    """The figures of a ``TrackResult`` against ``truth`` (the sequence's table, its first
    ``result.summary["frames"]`` rows): ``force_within_3sigma`` (share of frames),
    ``impulse`` {rel_error, over_sigma}, ``rejected`` (count), and where the track gives
    them ``angular_impulse`` {rel_error, over_sigma}, ``torque_within_3sigma``,
    ``com_error_m`` (norm), ``com_over_sigma`` (largest component), ``spin_rate_rel_error``
    and ``spin_axis_error_deg``."""
    n = int(result.summary["frames"])
    truth = {k: np.asarray(v)[:n] for k, v in truth.items()}
    tb, s = result.table, result.summary
    F = truth_arrays(truth, "force_{}_N")
    Fs = np.stack([tb[f"force_s_{a}_N"] for a in "xyz"], axis=1)
    sd = np.stack([tb[f"force_s_sd_{a}_N"] for a in "xyz"], axis=1)
    out = {
        "frames": n,
        "rejected": len(s["rejected"]),
        "force_within_3sigma": _within(Fs, F, sd),
        "impulse": _sum_figures(s, "impulse_Ns", F.sum(axis=0) / fps),
    }
    if "angular_impulse_Nms" in s:
        T = truth_arrays(truth, "torque_{}_Nm")
        out["angular_impulse"] = _sum_figures(s, "angular_impulse_Nms", T.sum(axis=0) / fps)
        Ts = np.stack([tb[f"torque_s_{a}_Nm"] for a in "xyz"], axis=1)
        Tsd = np.stack([tb[f"torque_s_sd_{a}_Nm"] for a in "xyz"], axis=1)
        out["torque_within_3sigma"] = _within(Ts, T, Tsd)
    if "com_T_m" in s:
        d = np.asarray(s["com_T_m"]) - truth_arrays(truth, "com_{}_T_m")[0]
        out["com_error_m"] = float(np.linalg.norm(d))
        out["com_over_sigma"] = float(np.max(np.abs(d) / np.asarray(s["com_err_T_m"])))
    if "spin_rate_rad_s" in s:
        rate, axis = true_spin(truth, fps)
        out["spin_rate_rel_error"] = float(s["spin_rate_rad_s"] / rate - 1)
        cos = float(np.clip(np.dot(s["spin_axis_T"], axis), -1.0, 1.0))
        out["spin_axis_error_deg"] = float(np.degrees(np.arccos(cos)))
    return out


def evaluate(scene) -> tuple:
    """Render a ``scenes.Scene``, track it (``ibs_force.track``, with its depth images if
    it has them) and score the track: (TrackResult, ``score``'s figures)."""
    from ibs_force.tracking.scenes import render_scene
    from ibs_force.tracking.track import track

    seq = render_scene(scene)
    res = track(seq.images, seq.camera, seq.fps, depth=seq.depths, thruster=scene.thruster)
    return res, score(res, seq.truth, seq.fps)
