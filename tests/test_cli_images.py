"""render, estimate and validate as a user runs them; bad input is one line and status 2."""

import json

import numpy as np
import pytest
from conftest import rel_err

from ibs_force.cli import main
from ibs_force.tolerances import ERR_HONEST_FACTOR, FORCE_REL_CONVERGED, FORCE_REL_IMAGE_1024


@pytest.fixture(scope="module")
def rendered(tmp_path_factory):
    d = tmp_path_factory.mktemp("r")
    code = main(
        [
            "render",
            "--target",
            "sphere",
            "--case",
            "10",
            "--out",
            str(d / "s10.png"),
            "--camera-out",
            str(d / "cam.json"),
            "--quiet",
        ]
    )
    assert code == 0
    return d


def test_render_writes_image_and_camera_file(rendered):
    import cv2

    img = cv2.imread(str(rendered / "s10.png"), cv2.IMREAD_UNCHANGED)
    cam = json.loads((rendered / "cam.json").read_text())
    assert img.shape == (1024, 1024) and img.dtype == np.uint8
    # the default camera (render --help): at the apex, aligned with T, no distortion, its
    # width the cut cone (alpha0 = 7 deg) with a 15 % margin, its principal point the centre
    fx = 512 / (1.15 * np.tan(np.radians(7.0)))
    assert cam["image_size"] == [1024, 1024] and cam["dist"] == [0.0] * 5
    np.testing.assert_allclose(cam["K"], [[fx, 0, 511.5], [0, fx, 511.5], [0, 0, 1]], rtol=1e-12)
    assert cam["R_T_from_cam"] == np.eye(3).tolist() and cam["t_T_cam"] == [0.0, 0.0, 0.0]
    assert img.max() > 150 and img.min() < 10


def test_estimate_json_matches_truth(cli, rendered, tmp_path):
    code, out, _ = cli("truth", "--target", "sphere", "--case", "10", "--json")
    truth = json.loads(out)["force_N"]["method1"]
    code, out, err = cli(
        "estimate",
        rendered / "s10.png",
        "--camera",
        rendered / "cam.json",
        "--com",
        "1.7,0,7",
        "--json",
        "--overlay",
        tmp_path / "ov.png",
    )
    d = json.loads(out)
    assert code == 0 and set(d) == {"force_N", "torque_Nm", "force_err_N", "contours", "warnings", "quality"}
    q = d["quality"]
    assert q["psf_sigma_px"] < 0.3 and q["flags"] == [] and q["full_scale"] == 255
    assert 0 < d["force_err_N"] < 1e-3 * np.linalg.norm(truth)
    assert d["contours"] == 1 and d["warnings"] == []
    assert rel_err(d["force_N"], truth) < FORCE_REL_IMAGE_1024
    # torque about the CoM: -B x F
    np.testing.assert_allclose(d["torque_Nm"], -np.cross([1.7, 0, 7], d["force_N"]), rtol=1e-12)
    assert (tmp_path / "ov.png").stat().st_size > 1000


def test_estimate_human_output(cli, rendered, monkeypatch):
    code, out, _ = cli("estimate", rendered / "s10.png", "--camera", rendered / "cam.json")
    assert code == 0 and "force" in out and "contours: 1" in out
    assert "compiling" not in out  # the kernels came from the cache
    # an estimate that compiled kernels says its times include it; kernels compiled before
    # it in the same process (``main`` called in-process, as here) are not its own
    import itertools

    import ibs_force.estimator.precompile as pre

    counts = itertools.count(0, 5)
    monkeypatch.setattr(pre, "kernels_compiled", lambda: next(counts))
    code, out, _ = cli("estimate", rendered / "s10.png", "--camera", rendered / "cam.json")
    assert code == 0 and "include compiling the kernels" in out and "ibs-force compile" in out
    monkeypatch.setattr(pre, "kernels_compiled", lambda: 12)
    code, out, _ = cli("estimate", rendered / "s10.png", "--camera", rendered / "cam.json")
    assert code == 0 and "compiling" not in out


def test_render_16_bit_and_lit(cli, tmp_path):
    import cv2

    code, _, _ = cli(
        "render",
        "--case",
        "9",
        "--size",
        "640x480",
        "--fov",
        "20",
        "--bits",
        "16",
        "--lighting",
        "sun",
        "--noise",
        "0.005",
        "--out",
        tmp_path / "c9.png",
        "--camera-out",
        tmp_path / "c.json",
        "--quiet",
    )
    img = cv2.imread(str(tmp_path / "c9.png"), cv2.IMREAD_UNCHANGED)
    assert code == 0 and img.dtype == np.uint16 and img.shape == (480, 640)
    code, out, _ = cli("estimate", tmp_path / "c9.png", "--camera", tmp_path / "c.json", "--json")
    assert code == 0 and json.loads(out)["force_N"][2] > 0


def test_real_camera_through_the_cli(cli, tmp_path):
    """The issue's failing image: bright space (30 % of full scale, a 20 % glow) through a
    real lens and sensor, as a user renders it and estimates it: within FORCE_REL_IMAGE_1024
    of method 1, no warning, the blur measured, and the stated error honest."""
    code, out, _ = cli("truth", "--target", "sphere", "--case", "11", "--json")
    truth = json.loads(out)["force_N"]["method1"]
    code, _, _ = cli(
        "render",
        "--target",
        "sphere",
        "--case",
        "11",
        "--psf",
        "0.8",
        "--noise",
        "0.005",
        "--background",
        "0.3",
        "--gradient",
        "0.2",
        "--out",
        tmp_path / "s.png",
        "--camera-out",
        tmp_path / "c.json",
        "--quiet",
    )
    assert code == 0
    code, out, err = cli("estimate", tmp_path / "s.png", "--camera", tmp_path / "c.json", "--json")
    d = json.loads(out)
    assert code == 0 and d["warnings"] == [] and err == ""
    assert rel_err(d["force_N"], truth) < FORCE_REL_IMAGE_1024
    assert abs(d["quality"]["psf_sigma_px"] - 0.8) < 0.15 and abs(d["quality"]["background"] - 0.3) < 0.02
    assert np.max(np.abs(np.subtract(d["force_N"], truth))) < 3 * d["force_err_N"]


def test_noise_without_a_target_exits_3_with_a_warning(cli, rendered, tmp_path):
    import cv2

    img = np.random.default_rng(0).normal(80, 30, (1024, 1024)).clip(0, 255).astype(np.uint8)
    cv2.imwrite(str(tmp_path / "noise.png"), img)
    code, out, err = cli("estimate", tmp_path / "noise.png", "--camera", rendered / "cam.json", "--json")
    assert code == 3 and json.loads(out)["quality"]["flags"] == ["noise_only"] and "warning: no target" in err


def test_inverted_image_warns(cli, rendered, tmp_path):
    import cv2

    img = cv2.imread(str(rendered / "s10.png"), cv2.IMREAD_UNCHANGED)
    cv2.imwrite(str(tmp_path / "inv.png"), 255 - img)
    code, out, err = cli("estimate", tmp_path / "inv.png", "--camera", rendered / "cam.json")
    assert code == 0 and "may be inverted" in out


@pytest.mark.parametrize(
    "argv,msg",
    [
        (["--threshold", "-1"], "--threshold must lie between 0"),
        (["--threshold", "300"], "full scale (255)"),
        (["--set", "model=selfsimilar", "--set", "Te_eV=3"], "conical beam"),
    ],
)
def test_estimate_refuses_bad_options(cli, rendered, argv, msg):
    code, out, err = cli("estimate", rendered / "s10.png", "--camera", rendered / "cam.json", *argv)
    assert code == 2 and out == "" and msg in err and len(err.strip().splitlines()) == 1


def test_overlay_onto_the_input_is_refused(cli, rendered, tmp_path):
    import shutil

    img = tmp_path / "in.png"
    shutil.copy(rendered / "s10.png", img)
    before = img.read_bytes()
    code, out, err = cli("estimate", img, "--camera", rendered / "cam.json", "--overlay", img)
    assert code == 2 and "also an input" in err and img.read_bytes() == before


@pytest.mark.slow
def test_validate_json_small(cli, th):
    """validate at 256 px: the study's 27 cases at the apex, each image's force against
    method 1 (itself against the exact method 3 of the analytic outline), the error it
    reports recomputed, the stated error honest, the naive polygon worse."""
    from ibs_force.estimator.method3 import force_exact
    from ibs_force.study import get_case, study_silhouette_f

    code, out, _ = cli("validate", "--size", "256", "--json")
    d = json.loads(out)
    assert code == 0
    assert [(c["target"], c["case"]) for c in d["cases"]] == [("cylinder", k) for k in range(1, 16)] + [
        ("sphere", k) for k in range(1, 13)
    ]
    honest = 0
    for c in d["cases"]:
        name = (c["target"], c["case"])
        assert (c["size_px"], c["psf_sigma_px"], c["camera_offset_m"], c["mode"]) == (256, 0.0, [0.0] * 3, "apex")
        F, F1 = c["force_N"]["image"], c["force_N"]["method1"]
        assert rel_err(F1, force_exact(th, [study_silhouette_f(get_case(*name), th.f)])) < FORCE_REL_CONVERGED, name
        assert c["rel_error"] == pytest.approx(rel_err(F, F1), rel=1e-9, abs=1e-15), name
        assert c["rel_error"] < FORCE_REL_IMAGE_1024, name
        honest += np.max(np.abs(np.subtract(F, F1))) <= ERR_HONEST_FACTOR * c["force_err_N"]
        if c["naive_rel_error"] > 1e-9:  # the outline cuts the beam: half a pixel inside costs
            assert c["naive_rel_error"] > c["rel_error"], name
        assert all(isinstance(w, str) and w for w in c["warnings"]), name
    assert honest >= 0.95 * len(d["cases"])


def _bad_camera(tmp_path, name, **change):
    d = {"image_size": [1024, 1024], "K": [[3600.0, 0, 511.5], [0, 3600.0, 511.5], [0, 0, 1]], "dist": [0, 0, 0, 0, 0]}
    d.update(change)
    for k, v in list(d.items()):
        if v is None:
            del d[k]
    p = tmp_path / name
    p.write_text(json.dumps(d).replace('"NaN"', "NaN"))
    return p


@pytest.mark.parametrize(
    "what,msg",
    [
        ("corrupt", "cannot read image"),
        ("empty", "empty"),
        ("missing", "not found"),
        ("size", "camera file says"),
        ("cam_noK", "missing K"),
        ("cam_nan", "finite"),
        ("cam_json", "not valid JSON"),
        ("cam_shape", "shape"),
        ("cam_away", "away from the beam's apex"),
    ],
)
def test_estimate_bad_input(cli, rendered, tmp_path, what, msg):
    img, cam = rendered / "s10.png", rendered / "cam.json"
    if what == "corrupt":
        img = tmp_path / "bad.png"
        img.write_bytes(b"\x89PNG\r\n\x1a\n garbage")
    elif what == "empty":
        img = tmp_path / "empty.png"
        img.write_bytes(b"")
    elif what == "missing":
        img = tmp_path / "nope.png"
    elif what == "size":
        cam = _bad_camera(tmp_path, "c.json", image_size=[640, 480])
    elif what == "cam_noK":
        cam = _bad_camera(tmp_path, "c.json", K=None)
    elif what == "cam_nan":
        cam = _bad_camera(tmp_path, "c.json", dist=[0, "NaN", 0, 0, 0])
    elif what == "cam_json":
        cam = tmp_path / "c.json"
        cam.write_text("{not json")
    elif what == "cam_shape":
        cam = _bad_camera(tmp_path, "c.json", dist=[0, 0, 0])
    elif what == "cam_away":
        cam = _bad_camera(tmp_path, "c.json", t_T_cam=[0.2, 0, 0])
    code, out, err = cli("estimate", img, "--camera", cam, "--json")
    assert code == 2 and out == ""
    assert msg in err and len(err.strip().splitlines()) == 1 and "Traceback" not in err


def test_render_bad_input_writes_nothing(cli, tmp_path):
    out = tmp_path / "x.png"
    code, _, err = cli("render", "--case", "9", "--size", "10x10", "--out", out)
    assert code == 2 and "--size" in err and not out.exists()
    code, _, err = cli("render", "--com", "0,0,-3", "--out", out)
    assert code == 2 and "ahead of the beam" in err and not out.exists()
    code, _, err = cli("render", "--case", "9", "--noise", "2", "--out", out)
    assert code == 2 and "noise" in err and not out.exists()
    assert list(tmp_path.iterdir()) == []


def test_estimate_on_a_stream_of_frames(cli, rendered, tmp_path):
    """A folder of frames (one of them corrupt) and a lossless video, one process: a record
    per frame in order, each force equal to the one-image estimate of the same frame, the
    video's timestamps from its container, the corrupt frame an error record (and the
    stream's exit status 3: a frame without an answer, as for one image), CSV too."""
    import cv2

    img = cv2.imread(str(rendered / "s10.png"), cv2.IMREAD_UNCHANGED)
    rng = np.random.default_rng(3)
    frames = [np.clip(img + rng.normal(0, 1.5, img.shape), 0, 255).astype(np.uint8) for _ in range(3)]
    folder = tmp_path / "frames"
    folder.mkdir()
    for k, f in enumerate(frames):
        cv2.imwrite(str(folder / f"f{k}.png"), f)
    (folder / "f9.png").write_bytes(b"not a png")
    video = tmp_path / "v.mkv"
    w = cv2.VideoWriter(str(video), cv2.VideoWriter_fourcc(*"FFV1"), 5.0, img.shape[::-1], isColor=False)
    for f in frames:
        w.write(f)
    w.release()
    code, out, err = cli("estimate", folder, video, "--camera", rendered / "cam.json")
    recs = [json.loads(line) for line in out.splitlines()]
    assert code == 3 and [r["frame"] for r in recs] == list(range(7))
    assert recs[3]["error"].startswith("cannot read image") and recs[3]["force_N"] is None
    assert "1 of 7 frames refused" in err
    for k in range(len(frames)):
        code1, out1, _ = cli("estimate", folder / f"f{k}.png", "--camera", rendered / "cam.json", "--json")
        assert recs[k]["force_N"] == json.loads(out1)["force_N"]
        assert recs[4 + k]["force_N"] == recs[k]["force_N"]  # FFV1 is lossless
        assert recs[4 + k]["timestamp_s"] == pytest.approx(k / 5.0)
    code, out, _ = cli("estimate", video, "--camera", rendered / "cam.json", "--format", "csv")
    rows = out.splitlines()
    assert code == 0 and rows[0].startswith("frame,source,timestamp_s,fx_N") and len(rows) == 4


@pytest.mark.parametrize(
    "argv,msg",
    [
        (["EMPTY"], "holds no image files"),
        (["EMPTY", "--overlay", "o.png"], "one image"),
        (["ONE", "--format", "csv"], "stream of frames"),
    ],
)
def test_stream_bad_input(cli, rendered, tmp_path, argv, msg):
    (tmp_path / "empty").mkdir()
    argv = [{"EMPTY": tmp_path / "empty", "ONE": rendered / "s10.png"}.get(a, a) for a in argv]
    code, out, err = cli("estimate", *argv, "--camera", rendered / "cam.json")
    assert code == 2 and out == "" and msg in err


def test_a_legal_long_output_name_is_written(cli, tmp_path):
    """254 characters: legal, though the temporary name beside it would not be if it grew
    with the name."""
    out = tmp_path / ("n" * 250 + ".png")
    code, _, err = cli("render", "--size", "64x64", "--out", out, "--quiet")
    assert code == 0 and out.stat().st_size > 0 and err == ""
    assert sorted(p.name for p in tmp_path.iterdir()) == [out.name]


def test_distortion_that_cannot_be_inverted_warns(cli, tmp_path):
    """k1 = -0.6 over a 60-degree view folds the image's corners back: the camera command
    and every estimate through that camera say so."""
    import cv2

    code, _, err = cli("camera", "--size", "256x256", "--fov", "60", "--dist=-0.6,0,0,0,0", "-o", tmp_path / "c.json")
    assert code == 0 and "cannot be inverted" in err
    cv2.imwrite(str(tmp_path / "i.png"), np.full((256, 256), 5, np.uint8))
    code, out, err = cli("estimate", tmp_path / "i.png", "--camera", tmp_path / "c.json", "--json")
    assert code == 0 and "distortion" in json.loads(out)["quality"]["flags"] and "cannot be inverted" in err
    code, _, err = cli("camera", "--size", "256x256", "--fov", "60", "--dist=-0.2,0,0,0,0", "-o", tmp_path / "ok.json")
    assert code == 0 and err == ""
