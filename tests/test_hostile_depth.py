"""Depth images that disagree with the image: refused in one line, or flagged with an error.

A camera 0.5 m beside the apex sees the study's sphere case 10 (its CoM 7 m ahead, its
outline 5.4-6.6 m from the camera); the image and the depth image are the project's own
renders (``ibs_force.render``), the reference force the analytic silhouette's. Each hostile
depth image is shown to matter: with the check out of the way, the force is far off.
"""

from __future__ import annotations

import os

os.environ.setdefault("PYOPENGL_PLATFORM", "egl")

import cv2
import numpy as np
import pytest

from ibs_force.estimator import depth_agreement, validators
from ibs_force.estimator.estimate import estimate
from ibs_force.estimator.method3 import force_from_segments
from ibs_force.estimator.thruster import Thruster
from ibs_force.render.images import render_target
from ibs_force.render.sensor import DepthSensor
from ibs_force.render.targets import study_target
from ibs_force.study import get_case, offset_camera, rel_error, study_silhouette_f
from ibs_force.tolerances import ERR_HONEST_FACTOR, FORCE_REL_OFFSET_DEPTH

TH = Thruster()
BESIDE = (0.5, 0.0, 0.0)
#: a force this far off (share of |F|) is wrong, not inaccurate: what the hostile depth
#: images give with their check out of the way
FAR_OFF = 0.05


def _render(target: str, case_no: int, size: int = 512):
    case = get_case(target, case_no)
    cam = offset_camera(size, TH.alpha0_deg, BESIDE, case.pose.com_T)
    img, depth_m = render_target(study_target(case.target), case.pose, cam, depth=DepthSensor())
    S = study_silhouette_f(case, TH.f)
    return cam, img, depth_m, force_from_segments(TH, S, np.roll(S, -1, axis=0), cut=True)


@pytest.fixture(scope="module")
def sphere():
    return _render("sphere", 10)


def _unchecked(monkeypatch):
    """The estimator without the depth's checks: no unit bound, every vertex agreeing."""
    monkeypatch.setattr(validators, "WORKING_DEPTH_MAX_M", np.inf)

    def agree(cam, uv_px, n_out_px, depth_m, z_m, seen, s0_px, jump_share, mask=None):
        none = np.zeros(len(uv_px), bool)
        return none, none, none, np.zeros(len(uv_px))

    monkeypatch.setattr(depth_agreement, "outline_agreement", agree)


def _one_line_value_error(fn) -> str:
    with pytest.raises(ValueError) as info:
        fn()
    msg = str(info.value)
    assert "\n" not in msg
    return msg


def test_good_depth_gives_the_same_answer_with_the_checks(sphere, monkeypatch):
    """The checks change nothing for a depth image that agrees: force and error bit for
    bit, the same flags (no depth_mismatch), and the force right."""
    cam, img, depth_m, F_ref = sphere
    checked = estimate(img, cam, thruster=TH, depth=depth_m)
    _unchecked(monkeypatch)
    plain = estimate(img, cam, thruster=TH, depth=depth_m)
    np.testing.assert_array_equal(checked.force_N, plain.force_N)
    assert checked.force_err_N == plain.force_err_N
    assert checked.quality.flags == plain.quality.flags
    assert "depth_mismatch" not in checked.quality.flags
    assert rel_error(checked.force_N, F_ref, TH) <= FORCE_REL_OFFSET_DEPTH


@pytest.mark.parametrize("unit, per_m", [("millimetres", 1000.0), ("centimetres", 100.0)])
def test_depth_in_millimetres_or_centimetres_is_refused_saying_the_unit(sphere, monkeypatch, unit, per_m):
    cam, img, depth_m, F_ref = sphere
    z = depth_m * per_m
    msg = _one_line_value_error(lambda: estimate(img, cam, thruster=TH, depth=z))
    assert msg.startswith("depth image: its returns' median depth is"), msg
    assert f"as metres, beyond the {validators.WORKING_DEPTH_MAX_M:g} m a shepherd works within" in msg, msg
    said = float(msg.split(f"in {unit} ")[1].split(" m")[0])
    assert np.nanmin(depth_m) <= said <= np.nanmax(depth_m), msg
    _unchecked(monkeypatch)
    assert rel_error(estimate(img, cam, thruster=TH, depth=z).force_N, F_ref, TH) > FAR_OFF


@pytest.mark.parametrize("axis", [0, 1], ids=["rows", "columns"])
def test_depth_shifted_by_20_px_is_refused(sphere, monkeypatch, axis):
    cam, img, depth_m, F_ref = sphere
    z = np.roll(depth_m, 20, axis=axis)
    msg = _one_line_value_error(lambda: estimate(img, cam, thruster=TH, depth=z))
    assert msg.startswith("depth image disagrees with the image: along "), msg
    assert "registered to this image" in msg, msg
    share = int(msg.split("along ")[1].split(" %")[0])
    assert share > 100 * depth_agreement.DISAGREE_REFUSE
    _unchecked(monkeypatch)
    assert rel_error(estimate(img, cam, thruster=TH, depth=z).force_N, F_ref, TH) > FAR_OFF


def test_constant_depth_over_the_whole_frame_is_refused(sphere, monkeypatch):
    cam, img, depth_m, F_ref = sphere
    z = np.full_like(depth_m, 7.0)
    msg = _one_line_value_error(lambda: estimate(img, cam, thruster=TH, depth=z))
    assert msg.startswith("depth image disagrees with the image: it has returns over 100 % of the frame"), msg
    assert "constant or filled depth field" in msg, msg
    _unchecked(monkeypatch)
    assert rel_error(estimate(img, cam, thruster=TH, depth=z).force_N, F_ref, TH) > FAR_OFF


def test_depth_with_gaps_along_part_of_the_rim_is_flagged(sphere):
    """The sensor lost its returns within 5 px of the rim over a band of rows (a tenth of
    the outline): not refused; flagged depth_mismatch with its share of the force, which the
    stated error holds, and the force still within it."""
    cam, img, depth_m, F_ref = sphere
    good = estimate(img, cam, thruster=TH, depth=depth_m)
    ret = np.isfinite(depth_m)
    rows = np.flatnonzero(ret.any(axis=1))
    band = np.zeros_like(ret)
    y0 = rows[0] + len(rows) // 5
    band[y0 : y0 + len(rows) // 10] = True
    inner = cv2.erode(ret.astype(np.uint8), np.ones((11, 11), np.uint8)).astype(bool)
    z = np.where(band & ret & ~inner, np.nan, depth_m)
    est = estimate(img, cam, thruster=TH, depth=z)
    flags = [f for f in est.quality.flag_details if f.name == "depth_mismatch"]
    assert len(flags) == 1 and flags[0].share > 0, est.warnings
    assert "disagrees with the image along" in flags[0].message
    normF = np.linalg.norm(est.force_N)
    assert est.force_err_N >= flags[0].share * normF / np.sqrt(3)  # the share's error is in the stated one
    assert est.force_err_N > good.force_err_N
    assert np.max(np.abs(est.force_N - F_ref)) <= ERR_HONEST_FACTOR * est.force_err_N


def test_depth_shifted_by_2_px_is_covered_by_the_stated_error(monkeypatch):
    """Cylinder case 8 with its depth 2 px off along the rows: a few of its vertices
    disagree (not refused); without their error the stated one is far short of the
    force's, with it the force is within it."""
    cam, img, depth_m, F_ref = _render("cylinder", 8)
    z = np.roll(depth_m, 2, axis=1)
    est = estimate(img, cam, thruster=TH, depth=z)
    dev = np.max(np.abs(est.force_N - F_ref))
    assert dev <= ERR_HONEST_FACTOR * est.force_err_N
    _unchecked(monkeypatch)
    assert dev > ERR_HONEST_FACTOR * estimate(img, cam, thruster=TH, depth=z).force_err_N


@pytest.mark.parametrize("t_s", [30.0, 110.6])
def test_registered_depth_of_thin_parts_gaps_and_corners_is_no_mismatch(t_s, monkeypatch):
    """The worked tracking example (a real camera 0.5 m beside the apex, 1024 px, a
    noise-free registered depth image) at two moments: a solar array seen nearly edge-on
    (a sliver too thin for the depth sensor's half-covered pixels), narrow gaps between
    the parts, corners whose normal runs along an edge. Held against the image's own mask
    and the nearest return (``depth_agreement.THIN_IN_PX``, ``nearest_return_px``), none
    is a mismatch; held against the outline alone, they were, with an error of up to a
    seventh of |F| (the depth's edge read along the normal only, out to 96 px)."""
    pytest.importorskip("pyrender")
    from ibs_force.render.targets import method1
    from ibs_force.tracking.scenes import envisat_scene
    from ibs_force.tracking.sequence import exposed_image, exposures

    sc = envisat_scene(1024)
    pose = exposures(sc.body.target, sc.motion, sc.camera, np.array([t_s]), 0.0).poses(0)[0]
    F_ref = method1(sc.thruster, sc.body.target, pose).force_N
    img, depth_m = exposed_image(sc.body.target, [pose], sc.camera, sc.sensor, DepthSensor(), lighting=sc.lighting)
    est = estimate(img, sc.camera, thruster=sc.thruster, depth=depth_m)
    assert "depth_mismatch" not in est.quality.flags, est.warnings
    assert np.max(np.abs(est.force_N - F_ref)) <= ERR_HONEST_FACTOR * est.force_err_N
    outline_only = depth_agreement.outline_agreement
    monkeypatch.setattr(depth_agreement, "nearest_return_px", lambda depth_m, uv_px: np.full(len(uv_px), np.inf))
    monkeypatch.setattr(depth_agreement, "outline_agreement", lambda *a: outline_only(*a[:8]))
    blind = estimate(img, sc.camera, thruster=sc.thruster, depth=depth_m)
    assert "depth_mismatch" in blind.quality.flags
    assert blind.force_err_N > est.force_err_N


@pytest.fixture
def files(sphere, tmp_path):
    from ibs_force.estimator.camera import save_camera

    cam, img, depth_m, _ = sphere
    save_camera(cam, tmp_path / "cam.json")
    cv2.imwrite(str(tmp_path / "img.png"), img)
    return tmp_path, depth_m


def _cli(argv, capsys) -> tuple[int, list]:
    from ibs_force.cli import main

    status = main(["estimate", *map(str, argv)])
    return status, capsys.readouterr().err.strip().splitlines()


@pytest.mark.parametrize("name", ["depth.npz", "depth.tif", "depth"])
def test_cli_depth_of_an_unsupported_format_is_one_line(files, capsys, name):
    d, depth_m = files
    if name.endswith(".npz"):
        np.savez(d / name, depth=depth_m)
    else:
        (d / name).write_bytes(b"\0" * 64)
    status, err = _cli([d / "img.png", "--camera", d / "cam.json", "--depth", d / name], capsys)
    assert status == 2 and len(err) == 1, err
    assert str(d / name) in err[0] and ".npy" in err[0] and ".png" in err[0], err
    assert "internal error" not in err[0]


def test_cli_depth_in_millimetres_names_the_file(files, capsys):
    d, depth_m = files
    np.save(d / "mm.npy", depth_m * 1000.0)
    status, err = _cli([d / "img.png", "--camera", d / "cam.json", "--depth", d / "mm.npy"], capsys)
    assert status == 2 and len(err) == 1, err
    assert f"depth image {d / 'mm.npy'}: its returns' median depth is" in err[0] and "millimetres" in err[0], err


def test_cli_shifted_depth_is_one_line(files, capsys):
    d, depth_m = files
    np.save(d / "shifted.npy", np.roll(depth_m, 20, axis=1))
    status, err = _cli([d / "img.png", "--camera", d / "cam.json", "--depth", d / "shifted.npy"], capsys)
    assert status == 2 and len(err) == 1, err
    assert "depth image disagrees with the image" in err[0], err


def test_range_in_millimetres_is_refused_saying_the_unit(sphere):
    cam, img, _, _ = sphere
    msg = _one_line_value_error(lambda: estimate(img, cam, thruster=TH, range_m=7000.0))
    assert msg.startswith("range_m = 7000 is, as metres, beyond the"), msg
    assert "in millimetres 7 m" in msg, msg
