"""``render-sequence`` through a camera's sensor, lighting and depth options, the body's own
motion smearing each frame over its exposure, and the bench's ``track_ms_per_frame``.

References, independent of the code under test: single renders (``render_target``) at
the poses the motion gives, with the sensors the options name; the image's own geometry
(its soft edge's width against the width the motion sweeps, its principal axis against
the sharp frames' at the exposure's start and middle, its noise against the sensor's);
and the truth table, for ``track`` on a smeared run.
"""

from __future__ import annotations

import os

os.environ.setdefault("PYOPENGL_PLATFORM", "egl")

import json
import math
from dataclasses import replace

import cv2
import numpy as np
import pytest

from ibs_force.estimator.frames import R_T_from_M_krylov
from ibs_force.render.images import Lighting, render_target
from ibs_force.render.sensor import DepthSensor, Sensor
from ibs_force.study import validation_camera
from ibs_force.tracking.motion import Tumble, inertia_of
from ibs_force.tracking.sequence import (
    SUBFRAME_STEP_PX,
    SUBFRAMES_MAX,
    box_target,
    exposed_image,
    exposures,
    render_sequence,
    subframe_counts,
    truth_arrays,
)
from ibs_force.tracking.table import read_table

#: render-sequence's defaults: the box, its CoM, attitude and body rates at t = 0
BOX = (1.4, 0.9, 0.5)
COM0_T = (0.1, 0.05, 7.0)
ANGLES_DEG = (20.0, 30.0, 10.0)
OMEGA0_M = (0.3, 0.2, 0.5)
FPS = 10.0


def _default_motion(target, omega_M=OMEGA0_M, angles=ANGLES_DEG):
    return Tumble(inertia_of(target), R_T_from_M_krylov(*angles), omega_M, COM0_T, (0.0, 0.0, 0.0))


def _spin(target, rate_rad_s: float):
    """A pure spin about the box's major axis (z_M, its shortest edge), that axis along
    the optical axis z_T: the box seen face on, turning in the image plane."""
    return Tumble(inertia_of(target), np.eye(3), (0.0, 0.0, rate_rad_s), COM0_T)


def _read(path):
    return cv2.imread(str(path), cv2.IMREAD_UNCHANGED)


# --- the options reach the frames; the default is what it was --------------------------------
def test_cli_default_and_sensor_options_are_single_renders_at_the_poses(tmp_path, cli):
    """Each frame is ``render_target`` at the motion's pose at k / fps with the sensors the
    options make, the seeds stepped per frame: by default ``Sensor()`` and ``DepthSensor()``
    (the images of before these options), and with them the sensor, lighting,
    supersampling and depth noise they name."""
    target = box_target(BOX)
    cam = validation_camera(96)
    poses = _default_motion(target).poses(np.arange(3) / FPS)
    base = ["render-sequence", "--frames", 3, "--size", "96x96", "--depth", "--quiet"]
    code, _, err = cli(*base, "--out", tmp_path / "d")
    assert code == 0, err
    opts = ["--psf", 0.8, "--noise", 0.01, "--bits", 12, "--seed", 5, "--lighting", "sun", "--ambient", 0.2]
    opts += ["--supersample", 2, "--depth-noise", 0.01, "--depth-step", 0.001]
    code, _, err = cli(*base, "--out", tmp_path / "o", *opts)
    assert code == 0, err
    sensor = Sensor(psf_sigma_px=0.8, noise=0.01, bits=12, seed=5)
    depth = DepthSensor(noise_m=0.01, step_m=0.001, seed=6)
    light = Lighting("sun", ambient=0.2)
    for k, pose in enumerate(poses):
        img, z = render_target(target, pose, cam, sensor=Sensor(seed=k), depth=DepthSensor(seed=1 + k))
        np.testing.assert_array_equal(_read(tmp_path / "d" / "frames" / f"frame_{k:04d}.png"), img)
        np.testing.assert_array_equal(np.load(tmp_path / "d" / "depth" / f"frame_{k:04d}.npy"), z)
        sens, dep = replace(sensor, seed=5 + k), replace(depth, seed=6 + k)
        img, z = render_target(target, pose, cam, supersample=2, lighting=light, sensor=sens, depth=dep)
        got = _read(tmp_path / "o" / "frames" / f"frame_{k:04d}.png")
        assert got.dtype == np.uint16 and got.max() <= 4095
        np.testing.assert_array_equal(got, img)
        np.testing.assert_array_equal(np.load(tmp_path / "o" / "depth" / f"frame_{k:04d}.npy"), z)
    assert "exposure_s" not in read_table(tmp_path / "d" / "truth.csv")  # no smear: the table of before


def test_cli_camera_offset_is_the_depth_options_one(tmp_path, cli):
    """``--camera-offset`` (the depth options' own, as ``render`` has it) still puts the
    camera beside the apex and writes depth; its checks are ``render``'s."""
    code, out, err = cli("render-sequence", "--out", tmp_path / "s", "--frames", 2, "--size", "96x96",
                         "--camera-offset", "0.5,0,0")  # fmt: skip
    assert code == 0, err
    assert "depth images" in out and len(list((tmp_path / "s" / "depth").glob("*.npy"))) == 2
    cam = json.loads((tmp_path / "s" / "camera.json").read_text())
    np.testing.assert_allclose(cam["t_T_cam"], [0.5, 0.0, 0.0])


def test_cli_bad_sensor_and_exposure_options_write_nothing(tmp_path, cli):
    out = tmp_path / "o"
    cases = [
        ("--exposure", 0.2),  # longer than the frame interval, 0.1 s at 10 fps
        ("--exposure", -0.01),
        ("--exposure", "nan"),
        ("--depth-noise", 0.01),  # no depth image to shape
        ("--supersample", 0),
        ("--sun", "1,0,0"),  # uniform lighting
        ("--camera-offset", "500,0,0"),
        ("--camera-offset", "0,0,9"),  # beyond the target
        ("--bits", 10),
    ]
    for opt in cases:
        code, _, err = cli("render-sequence", "--out", out, "--frames", 2, "--size", "64x64", *opt)
        assert code == 2, (opt, err)
        assert len(err.strip().splitlines()) == 1, err
        assert not out.exists(), opt


# --- the smear of the body's own motion ------------------------------------------------------
def _pinhole_px(cam, p_T):
    p_cam = (np.asarray(p_T) - cam.t_T_cam) @ cam.R_T_from_cam
    return (p_cam @ cam.K.T)[..., :2] / p_cam[..., 2:3]


def _path_px(target, motion, cam, t0: float, t1: float, n: int = 400) -> np.ndarray:
    """Each vertex's image path over [t0, t1] (n + 1 points): (n + 1, vertices, 2) px."""
    R, c, _ = motion.states(np.linspace(t0, t1, n + 1))
    return _pinhole_px(cam, c[:, None, :] + np.einsum("pij,vj->pvi", R, target.V_M))


def test_subframes_keep_the_outline_within_half_a_pixel_per_step():
    """The sub-frame count per frame is odd, its neighbouring sub-frames are at most
    SUBFRAME_STEP_PX apart along the fastest vertex's path (measured here on a fine
    path), and two fewer would not be; a still body takes one, a fast spin the cap."""
    target = box_target(BOX)
    cam = validation_camera(256)
    motion = _default_motion(target, omega_M=(0.9, 0.6, 1.5))
    t_s, e = np.arange(4) / FPS, 0.08
    counts = subframe_counts(target, motion, cam, t_s, e)
    ex = exposures(target, motion, cam, t_s, e)
    np.testing.assert_array_equal(ex.counts, counts)
    assert np.all(counts % 2 == 1) and np.all(counts >= 9), counts
    for k, t in enumerate(t_s):
        m = counts[k]
        step = np.linalg.norm(np.diff(_pinhole_px(cam, [p.to_T(target.V_M) for p in ex.poses(k)]), axis=0), axis=2)
        assert step.max() <= SUBFRAME_STEP_PX * 1.01, (k, step.max())
        fine = _path_px(target, motion, cam, t, t + e)
        length = np.linalg.norm(np.diff(fine, axis=0), axis=2).sum(axis=0).max()
        assert length / (m - 2) > SUBFRAME_STEP_PX  # the smallest odd count that holds
        # the sub-frames at the mid-times of the exposure's m equal parts, the middle at t + e / 2
        np.testing.assert_allclose(ex.t_s[ex.first[k] : ex.first[k] + m], t + e * (np.arange(m) + 0.5) / m)
        assert ex.t_s[ex.mid[k]] == t + e / 2
    still = Tumble(inertia_of(target), np.eye(3), (0.0, 0.0, 0.0), COM0_T)
    np.testing.assert_array_equal(subframe_counts(target, still, cam, t_s, e), 1)
    np.testing.assert_array_equal(subframe_counts(target, _spin(target, 50.0), cam, t_s, e), SUBFRAMES_MAX)


def _level(img, sensor):
    """The image as a share of the target's level above the black level: 0 space, 1 the target."""
    x = img.astype(float) / sensor.full_scale - sensor.offset
    return x / np.percentile(x, 99.5)


def _edge_width_px(x) -> float:
    """The soft edge's mean width, px: the pixels between 10 % and 90 % of the target's
    level over the outline's length (its 50 % contour)."""
    soft = np.count_nonzero((x > 0.1) & (x < 0.9))
    contours, _ = cv2.findContours((x >= 0.5).astype(np.uint8), cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
    return soft / max(cv2.arcLength(c, True) for c in contours)


def _axis_angle(x) -> float:
    """The image's principal axis, radians from +u towards +v (its second moments)."""
    m = cv2.moments(np.clip(x, 0.0, None).astype(np.float32))
    return 0.5 * math.atan2(2 * m["mu11"], m["mu20"] - m["mu02"])


def test_a_fast_spin_smears_the_edge_by_what_it_sweeps():
    """A box spinning at 5 rad/s face on, 0.05 s exposure (it turns 0.25 rad): its soft edge
    is several times as wide as the sharp frame's, and wider by what a linear ramp over
    the sweep gives (10-90 %: 0.8 of the sweep, a point s along an edge from the spin
    centre's foot sweeping |s| theta), within the measure's coarseness; its principal
    axis is the sharp frame's at mid-exposure, not at the exposure's start."""
    target = box_target(BOX)
    cam = validation_camera(256)
    rate, e = 5.0, 0.05
    motion = _spin(target, rate)
    smeared = render_sequence(target, motion, cam, 1, FPS, exposure_s=e)
    sharp = render_sequence(target, motion, cam, 2, 2 / e)  # frames at 0 and at mid-exposure
    x, x0, x_mid = (_level(img, Sensor()) for img in (smeared.images[0], *sharp.images))
    w, w_mid = _edge_width_px(x), _edge_width_px(x_mid)
    assert w_mid < 1.5 and w > 4 * w_mid, (w, w_mid)
    a, b = BOX[0] / 2, BOX[1] / 2  # the mean |s| over the rectangle's outline
    mean_s_px = (4 * a * a / 2 + 4 * b * b / 2) / (4 * a + 4 * b) * cam.K[0, 0] / COM0_T[2]
    predicted = 0.8 * rate * e * mean_s_px
    assert 0.7 * predicted < w - w_mid < 1.15 * predicted, (w - w_mid, predicted)
    theta = rate * e
    assert abs(_axis_angle(x) - _axis_angle(x_mid)) < 0.02 * theta
    assert abs(_axis_angle(x) - _axis_angle(x0) - theta / 2) < 0.02 * theta
    assert smeared.truth["time_s"][0] == e / 2 and smeared.truth["subframes"][0] == smeared.truth["subframes"].max()
    np.testing.assert_allclose(truth_arrays(smeared.truth, "omega_{}_T_rad_s")[0], [0, 0, rate], atol=1e-9)


def test_the_sensor_sees_the_mean_once():
    """The sub-frames are averaged before the sensor: space's noise is the sensor's own
    sigma (drawn once per frame, not averaged down over the sub-frames), and without
    noise the frame is the sensor's quantisation of the sub-frames' mean radiance."""
    target = box_target(BOX)
    cam = validation_camera(128)
    motion = _spin(target, 1.0)
    e = 0.02
    ex = exposures(target, motion, cam, np.zeros(1), e)
    assert ex.counts[0] >= 3
    noisy = Sensor(noise=0.02, bits=16, seed=3)
    img, z = exposed_image(target, ex.poses(0), cam, noisy)
    assert z is None
    space = img[:24, :24].astype(float) / noisy.full_scale
    assert 0.9 * noisy.noise < space.std() < 1.1 * noisy.noise, space.std()
    # no noise, 16 bits: each sub-frame's exact image (one pose) averaged in linear light
    exact = Sensor(bits=16, black_level=0.0)
    mean = np.mean([exposed_image(target, [p], cam, exact)[0].astype(float) for p in ex.poses(0)], axis=0)
    got = exposed_image(target, ex.poses(0), cam, exact)[0].astype(float)
    assert np.max(np.abs(got - mean)) <= 1.0  # each rounded once (the mean's, the sub-frames')
    assert np.count_nonzero(np.abs(got - exposed_image(target, [ex.poses(0)[0]], cam, exact)[0]) > 100) > 50


def test_one_subframe_and_the_depth_image_are_single_renders():
    """One pose through ``exposed_image`` is ``render_target``'s frame bit for bit; a
    smeared frame's depth image is the one at mid-exposure (the middle sub-frame's pose,
    the motion's state at t + e / 2)."""
    target = box_target(BOX)
    cam = validation_camera(96)
    motion = _default_motion(target, omega_M=(0.9, 0.6, 1.5))
    e, t = 0.1, 0.3
    ex = exposures(target, motion, cam, np.array([0.0, t]), e)
    sens, dep = Sensor.real_camera(seed=2), DepthSensor(noise_m=0.003, seed=4)
    mid = ex.poses(1)[ex.counts[1] // 2]
    R, c, _ = motion.states(np.array([t + e / 2]))
    np.testing.assert_allclose(mid.R_T_from_M, R[0], atol=1e-10)
    np.testing.assert_allclose(mid.com_T, c[0], atol=1e-12)
    img1, z1 = exposed_image(target, [mid], cam, sens, dep)
    ref_img, ref_z = render_target(target, mid, cam, sensor=sens, depth=dep)
    np.testing.assert_array_equal(img1, ref_img)
    np.testing.assert_array_equal(z1, ref_z)
    img, z = exposed_image(target, ex.poses(1), cam, sens, dep)
    np.testing.assert_array_equal(z, ref_z)
    assert np.count_nonzero(img != ref_img) > 20  # the image is smeared, the depth is not


def test_track_on_a_smeared_run_holds_its_stated_errors(tmp_path, cli):
    """``render-sequence --exposure`` (the default tumble over a whole frame interval, 0.1 s,
    its outline sweeping several pixels), then ``track``: each frame's force within 3 of
    its stated error of the table's truth (at mid-exposure), the smoothed force within 3
    sigma in every frame but at most one of 20, the impulse within 3 of its sigma."""
    seq = tmp_path / "s"
    code, out, err = cli("render-sequence", "--out", seq, "--frames", 20, "--size", "256x256", "--exposure", 0.1)
    assert code == 0, err
    assert "sub-frames over its 0.1 s exposure" in out
    truth = read_table(seq / "truth.csv")
    assert np.all(truth["subframes"] >= 9)
    np.testing.assert_allclose(truth["time_s"], np.arange(20) / FPS + 0.05, atol=1e-15)
    code, out, err = cli("track", seq / "frames", "--camera", seq / "camera.json", "--fps", FPS, "--json",
                         "--table", tmp_path / "t.csv")  # fmt: skip
    assert code == 0, err
    s, tb = json.loads(out), read_table(tmp_path / "t.csv")
    F = truth_arrays(truth, "force_{}_N")
    z = np.stack([tb[f"force_{a}_N"] for a in "xyz"], 1)
    assert s["rejected"] == []
    assert np.all(np.abs(z - F) <= 3 * tb["force_err_N"][:, None])
    Fs = np.stack([tb[f"force_s_{a}_N"] for a in "xyz"], 1)
    sd = np.stack([tb[f"force_s_sd_{a}_N"] for a in "xyz"], 1)
    assert np.mean(np.all(np.abs(Fs - F) <= 3 * sd, axis=1)) >= 0.95
    J_true = F.sum(0) / FPS
    assert np.all(np.abs(np.array(s["impulse_Ns"]) - J_true) <= 3 * np.array(s["impulse_err_Ns_xyz"]))


# --- the bench's track_ms_per_frame ----------------------------------------------------------
def test_bench_track_scene_is_the_depth_path_at_1024_px():
    """The bench's run: 1024 px through a camera beside the apex with depth images, turning
    far enough over the quick run to fix its CoM; its row in the bench's table."""
    from ibs_force.cli import bench, bench_track

    n = bench_track.TRACK_FRAMES[True]
    assert 20 <= n <= 40
    sc = bench_track.track_scene(n)
    assert sc.camera.width == sc.camera.height == 1024 and not sc.camera.at_apex and sc.depth is not None
    R, _, _ = sc.motion.states(np.array([0.0, (n - 1) / sc.fps]))
    turned = math.degrees(math.acos(np.clip((np.trace(R[0].T @ R[1]) - 1) / 2, -1, 1)))
    assert turned > 30, turned
    rows = {r[0]: r for r in bench.ROWS}
    assert rows["track_ms_per_frame"][2] == "ms" and "10 ms" in rows["track_ms_per_frame"][3]


def test_bench_track_ms_per_frame_leaves_the_estimates_out(monkeypatch):
    """``track_figures`` times what ``track`` does beyond the per-frame estimates: each
    estimate slowed by a sleep, the figure's time over the run fits in the calls' wall time
    outside the estimates (no clock is compared with a limit; with the estimates in it, it
    would not)."""
    import sys
    import time

    from ibs_force.cli import bench_track

    target = box_target(BOX)
    cam = validation_camera(128)
    run = render_sequence(target, _default_motion(target), cam, 30, FPS, depth=DepthSensor())
    est_mod = sys.modules["ibs_force.estimator.estimate"]
    real, inside = est_mod.estimate, []

    def slow(*a, **kw):
        t0 = time.perf_counter()
        time.sleep(0.05)
        try:
            return real(*a, **kw)
        finally:
            inside.append(time.perf_counter() - t0)

    monkeypatch.setattr(est_mod, "estimate", slow)
    t0 = time.perf_counter()
    fig = bench_track.track_figures(run.images, run.depths, cam, FPS, repeat=1)
    wall_s = time.perf_counter() - t0
    assert fig["track_frames"] == 30 and len(inside) == 2 * 30  # the warm-up and the timed run
    assert 0 < fig["track_ms_per_frame"] < math.inf
    assert 30 * fig["track_ms_per_frame"] / 1e3 <= wall_s - sum(inside)
    with pytest.raises(RuntimeError, match="fixed no CoM"):  # no depth path to time: said, not measured
        still = Tumble(inertia_of(target), np.eye(3), (0.0, 0.0, 0.0), COM0_T)
        run = render_sequence(target, still, cam, 6, FPS, depth=DepthSensor())
        bench_track.track_figures(run.images, run.depths, cam, FPS)
