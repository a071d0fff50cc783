"""Faint parts (``estimator.faint``): a dark side a few noise deviations above space, and
faces darker than a bright background, kept in the silhouette; a glow space's plane does
not follow, and plain noise, not taken for one.

Each scene goes through the sensor model (blur, read noise, stray light, bits); the
truth is method 1 on the mesh. The figure of merit is the error with the faint parts
against the error without them (the per-pixel mask alone, ``faint_parts`` switched off),
and the true error against the stated one."""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("pyrender")

from ibs_force.estimator import contour  # noqa: E402
from ibs_force.estimator.estimate import estimate  # noqa: E402
from ibs_force.estimator.thruster import Thruster  # noqa: E402
from ibs_force.honesty.scenes import Part, build_target  # noqa: E402
from ibs_force.render.images import Lighting, render_target  # noqa: E402
from ibs_force.render.sensor import Sensor  # noqa: E402
from ibs_force.render.targets import method1  # noqa: E402
from ibs_force.study import Pose, abs_error, rel_error, validation_camera  # noqa: E402

TH = Thruster()
SIZE = 512
#: the honesty standard: the true error within 3x the stated 1-sigma
WITHIN = 3.0


def _target(kind: str, extents_m: tuple):
    return build_target([Part(kind, extents_m, (0.0, 0.0, 0.0), tuple(map(tuple, np.eye(3))))], kind)


def _run(target, pose, lighting, sensor, monkeypatch=None):
    cam = validation_camera(SIZE, TH.alpha0_deg)
    img = render_target(target, pose, cam, supersample=4, lighting=lighting, sensor=sensor)
    if monkeypatch is not None:
        monkeypatch.setattr(contour, "faint_parts", lambda *a, **k: None)
    return estimate(img, cam, thruster=TH)


def _errors(target, pose, lighting, sensor, monkeypatch):
    ref = method1(TH, target, pose).force_N
    est = _run(target, pose, lighting, sensor)
    with monkeypatch.context() as m:
        without = _run(target, pose, lighting, sensor, m)
    return est, rel_error(est.force_N, ref, TH), rel_error(without.force_N, ref, TH), abs_error(est.force_N, ref)


# a cylinder lit across the line of sight: half of it in the dark, at 5 % ambient of a
# level 0.8 (0.04 of full scale) under read noise 0.01: 4 noise deviations, below the
# per-pixel threshold's 6
CYLINDER = (_target("cylinder", (0.35, 1.1)), Pose((0.1, -0.05, 7.0), (20.0, 70.0, 10.0)))
SIDE_SUN = Lighting("sun", 0.8, (1.0, 0.1, 0.15), 0.05)


def test_a_dark_side_at_four_noise_deviations_is_kept(monkeypatch):
    target, pose = CYLINDER
    sensor = Sensor(psf_sigma_px=0.6, noise=0.01, black_level=0.03, bits=12, seed=3)
    est, err, err_without, err_N = _errors(target, pose, SIDE_SUN, sensor, monkeypatch)
    assert err_without > 0.05  # the dark side carries a large share: the test can fail
    assert err < 0.1 * err_without
    assert err_N <= WITHIN * est.force_err_N
    flag = {f.name: f for f in est.quality.flag_details}["faint_parts"]
    assert "dark side" in flag.message and err <= flag.share


def test_faces_darker_than_a_bright_background_are_kept(monkeypatch):
    target = _target("box", (0.9, 0.6, 0.5))
    pose = Pose((-0.1, 0.1, 7.5), (30.0, 40.0, 15.0))
    # the dark faces at 0.05 x 0.7 of full scale, space at 0.10 behind them
    sensor = Sensor(psf_sigma_px=0.6, noise=0.008, background=0.10, bits=12, seed=5)
    est, err, err_without, err_N = _errors(
        target, pose, Lighting("sun", 0.7, (0.3, -1.0, 0.2), 0.05), sensor, monkeypatch
    )
    assert err_without > 0.05
    assert err < 0.1 * err_without
    assert err_N <= WITHIN * est.force_err_N
    flag = {f.name: f for f in est.quality.flag_details}["faint_parts"]
    assert "darker than space" in flag.message


def test_a_glow_space_s_plane_does_not_follow_is_not_a_part():
    """Stray light clipped at the black level across the frame: a kink, not a plane. Its
    bright half has no edge: it is not joined to the target."""
    target, pose = CYLINDER
    sensor = Sensor(psf_sigma_px=0.6, noise=0.002, background=0.0, gradient=0.03, gradient_deg=40.0, bits=16, seed=2)
    est = _run(target, pose, Lighting("uniform", 0.8), sensor)
    assert est.sil.faint is None
    assert "faint_parts" not in est.quality.flags


@pytest.mark.parametrize("seed", range(4))
def test_noise_alone_makes_no_faint_part(seed):
    """A uniformly lit target under read noise and stray light: nothing faint to find
    (false alarms of the block means: about 6e-7 per block)."""
    target, pose = CYLINDER
    sensor = Sensor(psf_sigma_px=0.8, noise=0.02, background=0.05, bits=8, seed=seed)
    est = _run(target, pose, Lighting("uniform", 0.6), sensor)
    assert est.sil.faint is None


@pytest.mark.parametrize("sun_dir_T", [(1.0, 0.1, 0.15), (0.0, 1.0, 0.2)])
def test_an_unseen_dark_side_is_flagged_with_an_interval(sun_dir_T):
    """No ambient light and black space: the dark half of the cylinder cannot be seen at
    all. The answer is not confident: flagged ``dark_side``, and its interval starts at
    the visible force, below the truth's z component (hidden parts only add to it)."""
    target, pose = CYLINDER
    ref = method1(TH, target, pose).force_N
    est = _run(target, pose, Lighting("sun", 0.8, sun_dir_T, 0.0), Sensor.real_camera(seed=1))
    assert rel_error(est.force_N, ref, TH) > 0.05  # a large miss: what the flag is for
    assert "dark_side" in est.quality.flags
    lo, hi = est.quality.force_interval_N
    assert lo[2] == pytest.approx(est.force_N[2]) and lo[2] < ref[2] and hi[2] > lo[2]
    assert est.to_dict()["quality"]["force_interval_N"] == est.quality.force_interval_N.tolist()


def test_a_depth_image_sees_the_dark_side_the_image_loses(monkeypatch):
    """A camera 0.5 m beside the apex with a depth image: the dark half of the cylinder
    (no ambient light) is not in the image but is in the depth's returns; the outline
    follows them there (``depth_outline``), and the answer is honest."""
    from ibs_force.estimator import estimate as estimate_module
    from ibs_force.render.sensor import DepthSensor
    from ibs_force.study import offset_camera

    target, pose = CYLINDER
    cam = offset_camera(SIZE, TH.alpha0_deg, (0.5, 0.0, 0.0), pose.com_T)
    lighting = Lighting("sun", 0.8, (1.0, 0.1, 0.15), 0.0)
    img, depth_m = render_target(
        target, pose, cam, supersample=4, lighting=lighting, sensor=Sensor.real_camera(seed=4), depth=DepthSensor()
    )
    ref = method1(TH, target, pose).force_N
    est = estimate(img, cam, thruster=TH, depth=depth_m)
    assert "depth_outline" in est.quality.flags
    assert abs_error(est.force_N, ref) <= WITHIN * est.force_err_N
    with monkeypatch.context() as m:  # the image alone: the dark half is lost, or the depth refused
        m.setattr(estimate_module, "depth_beyond", lambda *a: None)
        try:
            err_without = rel_error(estimate(img, cam, thruster=TH, depth=depth_m).force_N, ref, TH)
        except ValueError:
            err_without = None
    err = rel_error(est.force_N, ref, TH)
    assert err < 0.01  # the dark half carries about a third of the force
    assert err_without is None or err < 0.2 * err_without


def test_a_depth_image_that_ends_at_a_terminator_says_the_body_ends_there():
    """The worked tracking example's frame 300 as rendered (its sensor's and depth's seeds
    stepped by the frame): under the sun the bus's shading falls to space's level along
    part of its outline, and with one range the answer is flagged ``dark_side``. A depth
    image that agrees with the image there (its returns end where the outline does, no
    mismatch) sees the dark side: the body ends there, no ``dark_side``, and the answer
    holds the truth within WITHIN of its stated error."""
    from dataclasses import replace

    from ibs_force.render.sensor import DepthSensor
    from ibs_force.tracking.scenes import envisat_scene
    from ibs_force.tracking.sequence import exposed_image, exposures

    k = 300
    sc = envisat_scene(1024)
    pose = exposures(sc.body.target, sc.motion, sc.camera, np.array([k / sc.fps]), 0.0).poses(0)[0]
    ref = method1(sc.thruster, sc.body.target, pose).force_N
    depth = replace(DepthSensor(noise_m=0.01), seed=DepthSensor().seed + k)
    sensor = replace(sc.sensor, seed=sc.sensor.seed + k)
    img, depth_m = exposed_image(sc.body.target, [pose], sc.camera, sensor, depth, lighting=sc.lighting)
    ranged = estimate(img, sc.camera, thruster=sc.thruster, range_m=float(np.nanmedian(depth_m)))
    assert "dark_side" in ranged.quality.flags
    est = estimate(img, sc.camera, thruster=sc.thruster, depth=depth_m)
    assert "dark_side" not in est.quality.flags and est.quality.force_interval_N is None
    assert abs_error(est.force_N, ref) <= WITHIN * est.force_err_N
