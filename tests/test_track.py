"""A tumbling target over time (``ibs_force.track``).

References, independent of the tracker: the sequence's method-1 mesh truth per frame (force
and torque about the true CoM), the simulated motion (its rotations, CoM and drift), and
for the motion itself the conservation of angular momentum and energy and the closed form
of a spin about a principal axis. Sequences are small (a box target, 256-384 px, 30-40
frames): a camera at the apex for the force, a separate depth sequence for the spin and
the CoM.
"""

from __future__ import annotations

import os

os.environ.setdefault("PYOPENGL_PLATFORM", "egl")

import numpy as np
import pytest

from ibs_force.estimator.frames import R_T_from_M_krylov
from ibs_force.render.sensor import DepthSensor
from ibs_force.study import validation_camera
from ibs_force.tracking import track
from ibs_force.tracking.filter import smooth
from ibs_force.tracking.kinematics import spin
from ibs_force.tracking.motion import Tumble, inertia_of, quat_to_R
from ibs_force.tracking.registration import R_to_rotvec
from ibs_force.tracking.sequence import add_glint, box_target, render_sequence, sequence_files, truth_arrays
from ibs_force.tracking.table import read_table

FPS = 10.0
GLINT = 17
BOX = (1.4, 0.9, 0.5)
#: a general tumble (body rates off every principal axis, so the spin axis moves and the
#: CoM is seen in full) and a slow drift
OMEGA0_M = (0.3, 0.2, 0.5)
COM0_T, V_T = (0.1, 0.05, 7.0), (0.002, -0.001, 0.0)


def _motion(target):
    return Tumble(inertia_of(target), R_T_from_M_krylov(20, 30, 10), OMEGA0_M, COM0_T, V_T)


@pytest.fixture(scope="module")
def apex_run():
    """40 frames at 384 px, camera at the apex; the images without a glint."""
    target = box_target(BOX)
    cam = validation_camera(384)
    return render_sequence(target, _motion(target), cam, 40, FPS)


@pytest.fixture(scope="module")
def apex_track(apex_run):
    return track(apex_run.images, apex_run.camera, FPS)


@pytest.fixture(scope="module")
def depth_run():
    """30 frames at 256 px with their depth images."""
    target = box_target(BOX)
    cam = validation_camera(256)
    return render_sequence(target, _motion(target), cam, 30, FPS, depth=DepthSensor())


@pytest.fixture(scope="module")
def depth_track(depth_run):
    return track(depth_run.images, depth_run.camera, FPS, depth=depth_run.depths)


def test_motion_keeps_angular_momentum_and_energy():
    """Torque-free: L_T = R I w_M and w . L constant to 1e-9 over 30 s of a general tumble."""
    target = box_target(BOX)
    m = _motion(target)
    t = np.linspace(0, 30, 301)
    R, com, w_T = m.states(t)
    I_T = np.einsum("nij,jk,nlk->nil", R, m.I_M, R)
    L = np.einsum("nij,nj->ni", I_T, w_T)
    E = np.einsum("ni,ni->n", w_T, L)
    assert np.max(np.abs(L - L[0])) < 1e-9 * np.linalg.norm(L[0])
    assert np.max(np.abs(E - E[0])) < 1e-9 * E[0]
    assert np.linalg.norm(w_T[-1] / np.linalg.norm(w_T[-1]) - w_T[0] / np.linalg.norm(w_T[0])) > 0.05  # it tumbles
    np.testing.assert_allclose(com[-1], np.array(COM0_T) + 30 * np.array(V_T), atol=1e-12)


def test_spin_about_a_principal_axis_is_the_closed_form():
    I_M = np.diag([1.0, 2.0, 3.0])
    m = Tumble(I_M, np.eye(3), (0.0, 0.0, 0.7), (0, 0, 7.0))
    R, _, _ = m.states(np.array([0.0, 2.0]))
    c, s = np.cos(1.4), np.sin(1.4)
    np.testing.assert_allclose(R[1], [[c, -s, 0], [s, c, 0], [0, 0, 1]], atol=1e-10)


def test_smoother_error_is_honest_on_white_noise():
    """A smooth force with white noise of the stated sigma: about 68 % of the smoothed
    values within their posterior's 1 sigma of the truth (55-80 % over 3 x 400 values),
    the stated 1 sigma the frames' own (their errors taken as fully correlated), the sum's
    independent error that of white noise, the smoothed sum off the measured one by
    little, and a 20-sigma outlier left out by name."""
    from ibs_force.tracking.filter import smooth_rejecting

    rng = np.random.default_rng(1)
    t = np.arange(400) / FPS
    F = np.c_[1e-4 * np.sin(0.5 * t), 2e-4 * np.cos(0.3 * t), 0.03 + 1e-3 * np.sin(0.2 * t)]
    sig = np.full(400, 2e-6)
    z = F + sig[:, None] * rng.standard_normal(F.shape)
    sm = smooth(t, z, sig, np.ones(400, bool))
    share = np.mean(np.abs(sm.force_N - F) <= sm.force_sd_indep_N)  # the posterior's, the errors independent
    assert 0.55 <= share <= 0.80, share
    # the stated sigma takes the errors as fully correlated: the smoother of the frames' sigma
    assert np.all(sm.force_sd_N >= sm.force_sd_indep_N)
    np.testing.assert_allclose(sm.force_sd_N, 2e-6, rtol=0.01)
    indep, corr = sm.sum_errors(np.ones((400, 1)))
    np.testing.assert_allclose(indep[:, 0], np.sqrt(400) * 2e-6, rtol=0.05)  # the sum of white noise's
    assert np.all(corr[:, 0] >= 0.95 * 400 * 2e-6)  # fully correlated: no averaging down
    # the smoothed sum errs as the measurements' own sum does (no bias of its own)
    assert np.all(np.abs(sm.force_N.sum(0) - z.sum(0)) <= 0.3 * indep[:, 0])
    z[123, 1] += 20 * sig[123]
    _, out = smooth_rejecting(t, z, sig, np.ones(400, bool))
    assert [k for k, _ in out] == [123]


def test_impulse_matches_the_truth(apex_run, apex_track):
    """Over 40 frames: the impulse within 1e-4 of |J| of the truth's sum_k F_k / fps and
    within 3 of its stated sigma per component; no frame left out."""
    F = truth_arrays(apex_run.truth, "force_{}_N")
    J_true = F.sum(0) / FPS
    s = apex_track.summary
    J = np.array(s["impulse_Ns"])
    assert s["rejected"] == []
    assert np.max(np.abs(J - J_true)) <= 1e-4 * np.linalg.norm(J_true), (J - J_true) / np.linalg.norm(J_true)
    assert np.all(np.abs(J - J_true) <= 3 * np.array(s["impulse_err_Ns_xyz"])), (J - J_true) / s["impulse_err_Ns_xyz"]
    assert s["impulse_err_Ns"] < 1e-3 * np.linalg.norm(J_true)  # a sigma that says something


def test_smoothed_force_within_three_sigma(apex_run, apex_track):
    F = truth_arrays(apex_run.truth, "force_{}_N")
    tb = apex_track.table
    Fs = np.stack([tb[f"force_s_{a}_N"] for a in "xyz"], 1)
    sd = np.stack([tb[f"force_s_sd_{a}_N"] for a in "xyz"], 1)
    assert np.all(sd > 0)
    share = np.mean(np.all(np.abs(Fs - F) <= 3 * sd, axis=1))
    assert share >= 0.95, share


def test_a_glint_is_left_out_and_the_impulse_holds(apex_run, apex_track):
    """A saturated flash on the target's edge in one frame: that frame, and only it, left
    out with its reason (its edges next to saturated pixels, where its neighbours' are not);
    the impulse moves by less than its sigma."""
    images = list(apex_run.images)
    images[GLINT] = add_glint(images[GLINT])
    r = track(images, apex_run.camera, FPS)
    assert [x["frame"] for x in r.rejected] == [GLINT]
    assert "saturated" in r.rejected[0]["reason"] and "neighbours are not" in r.rejected[0]["reason"]
    dJ = np.array(r.summary["impulse_Ns"]) - np.array(apex_track.summary["impulse_Ns"])
    assert np.all(np.abs(dJ) < np.array(apex_track.summary["impulse_err_Ns_xyz"])), dJ
    est = apex_track.estimates[GLINT].force_N
    assert np.max(np.abs(r.estimates[GLINT].force_N - est)) > 5 * apex_track.estimates[GLINT].force_err_N  # it mattered


def test_a_frame_half_out_of_view_is_left_out(apex_run, apex_track):
    """One frame whose target is shifted so that it crosses the image's left border (half
    of it out of view): that frame, and only it, left out with its reason; the impulse
    moves by less than its sigma."""
    images = list(apex_run.images)
    img = images[GLINT]
    cols = np.nonzero((img > (int(img.min()) + int(img.max())) / 2).any(axis=0))[0]
    shift = (cols[0] + cols[-1]) // 2  # the target's middle onto column 0
    out = np.full_like(img, img.min())
    out[:, : img.shape[1] - shift] = img[:, shift:]
    images[GLINT] = out
    r = track(images, apex_run.camera, FPS)
    assert [x["frame"] for x in r.rejected] == [GLINT], r.rejected
    dJ = np.array(r.summary["impulse_Ns"]) - np.array(apex_track.summary["impulse_Ns"])
    assert np.all(np.abs(dJ) < np.array(apex_track.summary["impulse_err_Ns_xyz"])), dJ


def test_a_frame_without_the_target_is_left_out_by_its_flag(apex_run):
    import ibs_force

    images = list(apex_run.images)
    images[5] = np.full_like(images[5], images[5].min())
    r = ibs_force.track(images[:20], apex_run.camera, FPS)  # the API's name
    assert [x["frame"] for x in r.rejected] == [5]
    assert r.rejected[0]["reason"].startswith("flagged no_target")
    assert r.table["used"][5] == 0 and np.isfinite(r.table["force_s_x_N"][5])


def test_tracking_costs_little_beyond_the_estimates(apex_track):
    """The filter, the rejections and the sums: at most 10 ms per frame (no depth)."""
    assert apex_track.summary["timings_ms"]["track_per_frame"] <= 10.0, apex_track.summary["timings_ms"]


def test_a_given_com_gives_the_angular_impulse(apex_run, apex_track):
    """With the true CoM given per frame (no depth), the angular impulse within 3 of its
    sigma (the force's alone) and within 1e-3 of |L| of the truth's sum of method-1
    torques; without a CoM, none."""
    com = truth_arrays(apex_run.truth, "com_{}_T_m")
    r = track(apex_run.images, apex_run.camera, FPS, com=com)
    L_true = truth_arrays(apex_run.truth, "torque_{}_Nm").sum(0) / FPS
    L = np.array(r.summary["angular_impulse_Nms"])
    assert np.all(np.abs(L - L_true) <= 3 * np.array(r.summary["angular_impulse_err_Nms_xyz"])), L - L_true
    assert np.max(np.abs(L - L_true)) <= 1e-3 * np.linalg.norm(L_true)
    assert "angular_impulse_Nms" not in apex_track.summary and "com_T_m" not in r.summary


def _true_increments(truth):
    R = quat_to_R(np.stack([truth[f"q_{a}"] for a in "wxyz"], 1))
    return R_to_rotvec(np.einsum("nij,nkj->nik", R[1:], R[:-1])) * FPS


def test_spin_and_com_from_depth(depth_run, depth_track):
    """From the depth images alone: the spin rate within 0.1 %, its axis within 0.2 degrees
    of the simulated rotation's (the same definition: the intervals' rotations), the CoM
    within 2 cm and within 3 of its stated sigma per component, and each interval's
    angular velocity within 0.5 % of the rate."""
    s = depth_track.summary
    rate, axis = spin(_true_increments(depth_run.truth))
    assert abs(s["spin_rate_rad_s"] / rate - 1) <= 1e-3
    assert np.degrees(np.arccos(min(1.0, float(np.dot(s["spin_axis_T"], axis))))) <= 0.2
    d = np.array(s["com_T_m"]) - np.array(COM0_T)
    assert np.linalg.norm(d) <= 0.02, d
    assert np.all(np.abs(d) <= 3 * np.array(s["com_err_T_m"])), d / s["com_err_T_m"]
    w = np.stack([depth_track.table[f"omega_{a}_T_rad_s"] for a in "xyz"], 1)[1:]
    np.testing.assert_allclose(w, _true_increments(depth_run.truth), atol=5e-3 * rate)  # each interval: 0.5 %


def test_angular_impulse_about_the_found_com(depth_run, depth_track):
    """The angular impulse about the CoM found from depth, within 3 of its sigma (the
    CoM's uncertainty in it) of the truth's sum of method-1 torques about the true CoM."""
    T = truth_arrays(depth_run.truth, "torque_{}_Nm")
    L_true = T.sum(0) / FPS
    s = depth_track.summary
    L = np.array(s["angular_impulse_Nms"])
    assert np.all(np.abs(L - L_true) <= 3 * np.array(s["angular_impulse_err_Nms_xyz"])), L - L_true
    assert s["angular_impulse_err_Nms"] < 0.2 * np.linalg.norm(L_true)


def test_a_depth_frame_without_returns_costs_the_spin_not_the_force(depth_run, depth_track):
    """A depth image with no return in one frame: the run still gives the force and the
    impulse (as without it), and a warning naming the frame instead of spin and CoM."""
    depths = list(depth_run.depths)
    depths[10] = np.full_like(depths[10], np.nan)
    r = track(depth_run.images, depth_run.camera, FPS, depth=depths)
    assert any("depth frame 10" in w for w in r.summary["warnings"]), r.summary["warnings"]
    assert "com_T_m" not in r.summary and "spin_rate_rad_s" not in r.summary
    np.testing.assert_array_equal(r.summary["impulse_Ns"], depth_track.summary["impulse_Ns"])


def test_a_fixed_spin_axis_does_not_fix_the_com():
    """About a fixed axis the CoM's place along it is unseen: no CoM, a warning, no torque."""
    from ibs_force.tracking.kinematics import Motions, RankError, com_from_motions

    t = np.arange(10) / FPS
    R = np.array([[[np.cos(a), -np.sin(a), 0], [np.sin(a), np.cos(a), 0], [0, 0, 1]] for a in 0.1 * np.arange(10)])
    c = np.array([0.1, 0.2, 7.0])
    ref = np.r_[0, np.arange(9)]  # each frame registered to the one before
    dR = np.einsum("nij,nkj->nik", R, R[ref])
    m = Motions(ref, dR, c - dR @ c, R, c - R @ c, np.zeros((9, 3)), np.zeros(10))
    with pytest.raises(RankError):
        com_from_motions(m, t)
    tilt = R_T_from_M_krylov(0, 30, 0)  # a tumble: the axis tilted half-way
    R2 = np.concatenate([R[:5], np.einsum("ij,njk->nik", tilt, R[5:])])
    dR2 = np.einsum("nij,nkj->nik", R2, R2[ref])
    c0, v, _ = com_from_motions(Motions(ref, dR2, c - dR2 @ c, R2, c - R2 @ c, np.zeros((9, 3)), np.zeros(10)), t)
    np.testing.assert_allclose(c0, c, atol=1e-9)  # then it is seen
    np.testing.assert_allclose(v, 0, atol=1e-8)


def test_cli_track_writes_the_summary_and_the_table(tmp_path, depth_run, cli):
    from ibs_force.outputs import write_all

    files = sequence_files(depth_run, tmp_path / "seq")
    for p in {f.parent for f in files}:
        p.mkdir(parents=True, exist_ok=True)
    write_all(files)
    seq = tmp_path / "seq"
    code, out, err = cli(
        "track", seq / "frames", "--camera", seq / "camera.json", "--fps", FPS, "--depth", seq / "depth",
        "--json", "--table", tmp_path / "t.parquet", "--plot", tmp_path / "f.png",
    )  # fmt: skip
    assert code == 0, err
    import json

    s = json.loads(out)
    for k in ("frames", "impulse_Ns", "impulse_err_Ns", "angular_impulse_Nms", "angular_impulse_err_Nms", "rejected",
              "com_T_m", "com_err_m", "spin_rate_rad_s", "spin_axis_T"):  # fmt: skip
        assert k in s, k
    assert s["frames"] == 30 and len(s["impulse_Ns"]) == 3
    tb = read_table(tmp_path / "t.parquet")
    assert len(tb["frame"]) == 30
    np.testing.assert_allclose(tb["force_s_z_N"].sum() / FPS, s["impulse_Ns"][2], rtol=1e-12)
    assert (tmp_path / "f.png").read_bytes()[:4] == b"\x89PNG"
    truth = read_table(seq / "truth.csv")
    np.testing.assert_array_equal(truth["force_z_N"], depth_run.truth["force_z_N"])


def test_cli_render_sequence_truth_is_method_one(tmp_path, cli):
    """render-sequence's table: each frame's force is method 1 at the pose the table
    states (CoM, quaternion)."""
    from ibs_force.estimator.thruster import Thruster
    from ibs_force.render.targets import method1
    from ibs_force.tracking.motion import BodyPose

    out = tmp_path / "s"
    code, _, err = cli("render-sequence", "--out", out, "--frames", 4, "--size", "96x96", "--depth", "--quiet")
    assert code == 0, err
    assert len(list((out / "frames").glob("*.png"))) == 4 and len(list((out / "depth").glob("*.npy"))) == 4
    tb = read_table(out / "truth.csv")
    R = quat_to_R(np.stack([tb[f"q_{a}"] for a in "wxyz"], 1))
    k = 3
    pose = BodyPose(tuple(tb[f"com_{a}_T_m"][k] for a in "xyz"), R[k])
    F = method1(Thruster(), box_target(BOX), pose).force_N
    np.testing.assert_allclose([tb[f"force_{a}_N"][k] for a in "xyz"], F, rtol=1e-9, atol=1e-15)


def test_cli_bad_inputs_write_nothing(tmp_path, cli):
    (tmp_path / "empty").mkdir()
    img = tmp_path / "frames"
    img.mkdir()
    from ibs_force.estimator.camera import save_camera
    from ibs_force.outputs import write_png

    cam = validation_camera(64)
    save_camera(cam, tmp_path / "cam.json")
    for k in range(6):
        write_png(img / f"f{k}.png", np.zeros((64, 64), np.uint8))
    (tmp_path / "depth").mkdir()
    np.save(tmp_path / "depth" / "d0.npy", np.zeros((64, 64), np.float32))
    table = tmp_path / "t.csv"
    cases = [
        ("track", img, "--camera", tmp_path / "cam.json", "--fps", 0, "--table", table),
        ("track", tmp_path / "empty", "--camera", tmp_path / "cam.json", "--fps", 10, "--table", table),
        ("track", img, "--camera", tmp_path / "cam.json", "--fps", 10, "--depth", tmp_path / "depth", "--table", table),
        ("track", img, "--camera", tmp_path / "cam.json", "--fps", 10, "--table", tmp_path / "t.txt"),
        ("render-sequence", "--out", tmp_path / "o", "--fps", 0),
        ("render-sequence", "--out", tmp_path / "o", "--inertia", "1,1,5", "--size", "64x64"),
        ("render-sequence", "--out", tmp_path / "o", "--target", "sphere", "--size", "64x64"),  # M not at its centroid
        ("render-sequence", "--out", tmp_path / "frames", "--frames", 3),
    ]
    for argv in cases:
        code, out, err = cli(*argv)
        assert code == 2, (argv, err)
        assert len(err.strip().splitlines()) == 1, err
        assert not table.exists() and not (tmp_path / "o").exists() and not (tmp_path / "t.txt").exists()


@pytest.mark.slow
def test_force_goals_through_a_real_camera():
    """The same run through a real camera's optics and noise (``Sensor.real_camera()``):
    the impulse within 1e-4 of |J| and 3 sigma, the smoothed force within 3 sigma in
    >= 95 % of frames, a glint left out and the impulse holding to its sigma."""
    from ibs_force.render.sensor import Sensor

    target = box_target(BOX)
    cam = validation_camera(384)
    run = render_sequence(target, _motion(target), cam, 40, FPS, sensor=Sensor.real_camera())
    r = track(run.images, cam, FPS)
    F = truth_arrays(run.truth, "force_{}_N")
    J_true, J = F.sum(0) / FPS, np.array(r.summary["impulse_Ns"])
    sig = np.array(r.summary["impulse_err_Ns_xyz"])
    assert r.rejected == []
    assert np.max(np.abs(J - J_true)) <= 1e-4 * np.linalg.norm(J_true)
    assert np.all(np.abs(J - J_true) <= 3 * sig)
    Fs = np.stack([r.table[f"force_s_{a}_N"] for a in "xyz"], 1)
    sd = np.stack([r.table[f"force_s_sd_{a}_N"] for a in "xyz"], 1)
    assert np.mean(np.all(np.abs(Fs - F) <= 3 * sd, axis=1)) >= 0.95
    images = list(run.images)
    images[GLINT] = add_glint(images[GLINT])
    r2 = track(images, cam, FPS)
    assert [x["frame"] for x in r2.rejected] == [GLINT]
    assert np.all(np.abs(np.array(r2.summary["impulse_Ns"]) - J) < sig)
