"""Hostile input on the newer features, as a user runs them: streams (truncated, corrupt,
empty and wrong-size videos beside images), a stdout that cannot take the answer, numbers
beyond floating point, meshes that are not manifold or have no surface, fields of view
the pipeline is not validated at, blurs below a pixel, options given empty.

A refusal is exit status 2, exactly one line on stderr naming the user's path or option,
nothing on stdout and no file written; an answer that stands but says less is a flag or one
warning line (and status 3 where the image holds no meaningful answer)."""

import json
import os
import subprocess
import sys

import numpy as np
import pytest
from conftest import rel_err, run_cli

from ibs_force.tolerances import ERR_HONEST_FACTOR, FORCE_REL_CONVERGED

SIZE = 128  # the module's camera and frames: small, so that nothing takes long


@pytest.fixture(scope="module")
def scene(tmp_path_factory):
    """A rendered frame and its camera file (the study's sphere, case 10), a noise image, a
    lossless 5-frame video, the same cut short, one of another size, one without frames
    and one that is no video: the inputs of the stream cases."""
    import cv2

    from ibs_force.cli import main

    d = tmp_path_factory.mktemp("hostile")
    argv = ["render", "--target", "sphere", "--case", "10", "--size", f"{SIZE}x{SIZE}", "--out", str(d / "s.png")]
    assert main([*argv, "--camera-out", str(d / "cam.json"), "--quiet"]) == 0
    img = cv2.imread(str(d / "s.png"), cv2.IMREAD_UNCHANGED)
    rng = np.random.default_rng(0)
    cv2.imwrite(str(d / "noise.png"), rng.integers(0, 256, img.shape).astype(np.uint8))

    def video(name, frames, size=(SIZE, SIZE)):
        w = cv2.VideoWriter(str(d / name), cv2.VideoWriter_fourcc(*"FFV1"), 5.0, size, isColor=False)
        for f in frames:
            w.write(f)
        w.release()

    video("v5.mkv", [img] * 5)
    whole = (d / "v5.mkv").read_bytes()
    (d / "cut.mkv").write_bytes(whole[: 2 * len(whole) // 5])
    video("small.mkv", [cv2.resize(img, (SIZE // 2, SIZE // 2))] * 3, (SIZE // 2, SIZE // 2))
    video("empty.mkv", [])
    (d / "bad.mp4").write_bytes(b"\x00\x00\x00\x18ftypmp42" + bytes(range(256)) * 8)
    png = bytearray((d / "s.png").read_bytes())
    png[len(png) // 2 : len(png) // 2 + 40] = bytes(40)  # its data's checksum broken: libpng speaks
    (d / "crc.png").write_bytes(bytes(png))
    nan = img.astype(np.float32) / 255
    nan[5:9, 5:9] = np.nan
    cv2.imwrite(str(d / "nan.tiff"), nan)
    return d


def _files(folder) -> set:
    return {p.relative_to(folder) for p in folder.rglob("*")}


def _refused(code, out, err, *names):
    """Exit 2, nothing on stdout, one line on stderr holding every one of ``names``."""
    lines = err.splitlines()
    assert code == 2 and out == "" and len(lines) == 1, (code, out[:200], err)
    assert "Traceback" not in err and all(n in lines[0] for n in names), lines[0]


# --- streams ---------------------------------------------------------------------------
STREAM_REFUSALS = {
    "corrupt-video-beside-an-image": (["bad.mp4", "s.png"], ["video", "bad.mp4", "cannot be opened"]),
    "video-without-frames": (["empty.mkv"], ["video", "empty.mkv"]),
    "video-of-another-size": (["small.mkv", "s.png"], ["small.mkv", "64 x 64", f"{SIZE} x {SIZE}"]),
    "no-frame-readable": (["crc.png", "crc.png"], ["no frame could be estimated", "crc.png"]),
    "threshold-beyond-every-frame": (["s.png", "s.png", "--threshold", "1000"], ["--threshold", "255"]),
    "threshold-beyond-one-image": (["s.png", "--threshold", "1000"], ["--threshold", "255"]),
    "threshold-negative-in-a-stream": (["s.png", "v5.mkv", "--threshold", "-1"], ["--threshold"]),
}


@pytest.mark.parametrize("case", list(STREAM_REFUSALS))
def test_stream_refusals_write_nothing(capsys, scene, case):
    """What can be checked before any record is (every video opens, yields its first frame,
    of the camera's size), and records that would all be errors are never written: the
    stream is refused like one image, in one line."""
    argv, names = STREAM_REFUSALS[case]
    before = _files(scene)
    code, out, err = run_cli(
        capsys,
        "estimate",
        *[scene / a if a.endswith(("png", "mkv", "mp4")) else a for a in argv],
        "--camera",
        scene / "cam.json",
    )
    _refused(code, out, err, *names)
    assert _files(scene) == before


def test_a_video_cut_short_says_so(capsys, scene):
    """The frames it holds are records; the ones it declares and never yields are one
    warning line, and the status (3) says some frames have no answer."""
    code, out, err = run_cli(capsys, "estimate", scene / "cut.mkv", "--camera", scene / "cam.json")
    recs = [json.loads(line) for line in out.splitlines()]
    assert code == 3 and 1 <= len(recs) < 5 and all(r["error"] is None for r in recs)
    (line,) = err.splitlines()
    assert line.startswith("warning: video") and "cut.mkv" in line and f"{len(recs)} of the 5 frames" in line


def test_a_whole_video_exits_0(capsys, scene):
    code, out, err = run_cli(capsys, "estimate", scene / "v5.mkv", "--camera", scene / "cam.json", "--format", "csv")
    assert code == 0 and len(out.splitlines()) == 6 and err == ""


@pytest.mark.parametrize(
    "inputs,warning",
    [
        (["noise.png", "s.png"], "1 of 2 frames hold no meaningful answer"),
        (["crc.png", "s.png"], "1 of 2 frames refused"),
    ],
    ids=["noise-in-a-stream", "unreadable-frame-in-a-stream"],
)
def test_a_stream_with_frames_without_an_answer_exits_3(capsys, scene, inputs, warning):
    """As one noise image does (3): every frame has its record, and one warning line
    counts the frames without an answer."""
    code, out, err = run_cli(capsys, "estimate", *[scene / a for a in inputs], "--camera", scene / "cam.json")
    recs = [json.loads(line) for line in out.splitlines()]
    assert code == 3 and [r["frame"] for r in recs] == [0, 1] and recs[1]["force_N"] is not None
    (line,) = err.splitlines()
    assert line.startswith(f"warning: {warning}")


def test_noise_alone_exits_3(capsys, scene):
    code, out, err = run_cli(capsys, "estimate", scene / "noise.png", "--camera", scene / "cam.json", "--json")
    assert code == 3 and json.loads(out)["quality"]["flags"] == ["noise_only"]


def _process(argv, close_stdout=False, stdout=subprocess.PIPE):
    """``ibs-force ARGV`` in a new process, stdout closed or given: (status, stdout, stderr)."""
    r = subprocess.run(
        [sys.executable, "-m", "ibs_force.cli", *map(str, argv)],
        stdout=None if close_stdout else stdout,
        stderr=subprocess.PIPE,
        text=True,
        env={**os.environ, "PYOPENGL_PLATFORM": "egl"},
        preexec_fn=(lambda: os.close(1)) if close_stdout else None,
        timeout=600,
    )
    return r.returncode, r.stdout or "", r.stderr


@pytest.mark.parametrize(
    "inputs,names",
    [(["bad.mp4"], ["bad.mp4", "FFmpeg"]), (["crc.png"], ["crc.png", "libpng"]), (["crc.png", "v5.mkv"], [])],
    ids=["corrupt-video", "corrupt-png", "corrupt-png-in-a-stream"],
)
def test_native_libraries_say_nothing_on_stderr(scene, inputs, names):
    """FFmpeg's and libpng's own lines are taken off stderr (their reason is in ours)."""
    code, out, err = _process(["estimate", *[scene / a for a in inputs], "--camera", scene / "cam.json"])
    lines = err.splitlines()
    assert len(lines) == 1 and all(n in lines[0] for n in names), err
    assert "[" not in lines[0].split(":")[0] and "libpng error" not in err and "@ 0x" not in err
    assert code == (2 if len(inputs) == 1 else 3)


@pytest.mark.parametrize("command", ["estimate-json", "estimate", "render"])
def test_a_closed_stdout_is_an_error_and_writes_nothing(scene, tmp_path, command):
    """The answer (or what was written) has nowhere to go: refused before any file."""
    out = tmp_path / "o.png"
    if command == "render":
        argv = ["render", "--size", "64x64", "--out", out]
    else:
        argv = ["estimate", scene / "s.png", "--camera", scene / "cam.json", "--overlay", out]
        argv += ["--json"] if command == "estimate-json" else []
    code, _, err = _process(argv, close_stdout=True)
    assert code == 2 and err.splitlines() == [
        f"ibs-force {argv[0]}: error: stdout is closed: the answer has nowhere to go (redirect it to a file or a pipe)"
    ]
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize("inputs", [["s.png", "--json"], ["s.png", "s.png"]], ids=["json", "stream"])
def test_a_full_stdout_is_an_error(scene, inputs):
    if not os.path.exists("/dev/full"):
        pytest.skip("no /dev/full (a device whose every write fails) on this system")
    with open("/dev/full", "w") as full:
        code, _, err = _process(
            ["estimate", *[scene / a if a.endswith("png") else a for a in inputs], "--camera", scene / "cam.json"],
            stdout=full,
        )
    assert code == 2 and len(err.splitlines()) == 1 and "stdout" in err


def test_a_nan_image_writes_no_overlay_and_names_the_image(capsys, scene, tmp_path):
    overlay = tmp_path / "o.png"
    code, out, err = run_cli(
        capsys, "estimate", scene / "nan.tiff", "--camera", scene / "cam.json", "--json", "--overlay", overlay
    )
    _refused(code, out, err, "nan.tiff", "NaN")
    assert not overlay.exists()


# --- numbers beyond floating point -------------------------------------------------------
@pytest.mark.parametrize(
    "argv",
    [["truth", "--set", "n0=1e300"], ["truth", "--set", "C=1e300"], ["paper", "--set", "C=1e300", "--rings", "2"]],
    ids=["truth-n0", "truth-C", "paper-C"],
)
def test_numpy_warnings_are_one_line(capsys, argv):
    """Numbers beyond floating point: numpy's warnings (how many depends on numpy's version;
    some versions raise none here) reach stderr as at most one summary line."""
    code, out, err = run_cli(capsys, *argv, "--json")
    lines = err.splitlines()
    assert code == 0 and len(lines) <= 1
    assert all(line.startswith("warning: the arithmetic left the range") for line in lines)
    assert "RuntimeWarning" not in err and json.loads(out)


def test_a_flood_of_numpy_warnings_is_one_line(capsys, monkeypatch):
    """The summary itself, on warnings raised for certain: a command whose arithmetic
    overflows many times over prints one line."""
    import numpy as np

    import ibs_force.cli.truth as truth_cmd

    real = truth_cmd.truth

    def overflowing(*a, **kw):
        big = np.full(17, 1e300)
        for k in range(17):
            _ = big[k:] * big[k:]  # each an overflow RuntimeWarning
        return real(*a, **kw)

    monkeypatch.setattr(truth_cmd, "truth", overflowing)
    code, out, err = run_cli(capsys, "truth", "--json")
    lines = err.splitlines()
    assert code == 0 and len(lines) == 1 and lines[0].startswith("warning: the arithmetic left the range")


@pytest.mark.parametrize(
    "argv,names",
    [
        (["truth", "--com", "0,0,1e200"], ["--com", "nearer"]),
        (["render", "--com", "0,0,1e300", "--size", "64x64"], ["--com"]),
        (["truth", "--set", "C=1e-300"], ["not a finite number", "--set"]),
    ],
    ids=["truth-far", "render-far", "truth-C-tiny"],
)
def test_far_targets_and_broken_beams_are_refused(capsys, tmp_path, argv, names):
    code, out, err = run_cli(capsys, *argv, *(["--out", tmp_path / "x.png"] if argv[0] == "render" else []))
    _refused(code, out, err, *names)
    assert list(tmp_path.iterdir()) == []


# --- meshes ------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def meshes(tmp_path_factory):
    """Meshes that are valid but not manifold (two boxes sharing an edge, a box with a fin),
    a plate with one side, and ones without a surface (collinear, one point, 1e-30 m), NaN."""
    import trimesh

    d = tmp_path_factory.mktemp("meshes")
    a, b = trimesh.creation.box((1, 1, 1)), trimesh.creation.box((1, 1, 1))
    b.apply_translation((1, 1, 0))
    two = trimesh.util.concatenate([a, b])
    two.merge_vertices()
    two.export(d / "twobox.stl")
    edge = [i for i, v in enumerate(a.vertices) if np.allclose(v[:2], [0.5, -0.5])]
    trimesh.Trimesh(
        np.vstack([a.vertices, [[1.5, -0.5, 0.0]]]), np.vstack([a.faces, [[*edge, 8]]]), process=False
    ).export(d / "fin.obj")
    plate = [[0, 0, 0], [1, 0, 0], [0, 1, 0], [1, 1, 0]]
    trimesh.Trimesh(plate, [[0, 1, 2], [1, 3, 2]], process=False).export(d / "plate.obj")  # its normal +z
    trimesh.Trimesh([[0, 0, 0], [1, 0, 0], [2, 0, 0]], [[0, 1, 2]], process=False).export(d / "line.obj")
    trimesh.Trimesh([[1, 1, 1]] * 3, [[0, 1, 2]], process=False).export(d / "point.obj")
    tiny = trimesh.creation.box((1e-30, 1e-30, 1e-30))
    trimesh.Trimesh(tiny.vertices, tiny.faces, process=False).export(d / "tiny.stl")
    (d / "nan.obj").write_text("v 0 0 0\nv 1 0 0\nv nan 1 0\nv 0 0 1\nf 1 2 3\nf 1 2 4\nf 1 3 4\nf 2 3 4\n")
    return d


#: method 1 against exact method 3 where one box shades the other: method 1 resolves a shadow's
#: edge to its finest cell (``Quadrature.max_shadow_depth``), coarser than its converged accuracy
SHADOW_REL = 1e-3


@pytest.mark.parametrize(
    "mesh,angles,tol",
    [("twobox.stl", "0,0,0", FORCE_REL_CONVERGED), ("twobox.stl", "10,20,30", SHADOW_REL), ("fin.obj", "0,0,0", 1e-4)],
)
def test_truth_on_a_non_manifold_mesh_is_finite(capsys, meshes, mesh, angles, tol):
    """Method 1 on a mesh with an edge of four faces (along the beam's axis at 0,0,0: faces
    seen edge-on) and one with a fin (an edge of three): finite, and exact method 3's."""
    code, out, err = run_cli(capsys, "truth", "--target", meshes / mesh, "--com", "0,0,7", "--angles", angles, "--json")
    assert code == 0, err
    F = json.loads(out)["force_N"]
    assert np.all(np.isfinite(F["method1"])) and rel_err(F["method1"], F["method3_exact"]) < tol


@pytest.mark.parametrize(
    "argv,names",
    [
        (["truth", "--target", "line.obj"], ["line.obj", "no area", "collinear"]),
        (["truth", "--target", "point.obj"], ["point.obj", "no area", "coincide"]),
        (["truth", "--target", "tiny.stl"], ["tiny.stl", "1e-30 m across"]),
        (["truth", "--target", "twobox.stl", "--scale", "1e-300"], ["twobox.stl", "--scale 1e-300"]),
        (["render", "--target", "nan.obj"], ["nan.obj", "not finite"]),
        (["truth", "--target", "nan.obj"], ["nan.obj", "not finite"]),
    ],
    ids=["collinear", "one-point", "1e-30-m", "scale-1e-300", "render-nan-vertex", "truth-nan-vertex"],
)
def test_meshes_without_a_surface_are_refused_naming_them(capsys, meshes, tmp_path, argv, names):
    argv = [meshes / a if a.endswith((".obj", ".stl")) else a for a in argv]
    code, out, err = run_cli(
        capsys, *argv, "--com", "0,0,7", *(["--out", tmp_path / "x.png"] if "render" in argv else [])
    )
    _refused(code, out, err, *names)
    assert list(tmp_path.iterdir()) == []


def test_a_plate_seen_from_behind_is_drawn(capsys, meshes, tmp_path, th):
    """A mesh that is not closed shows both sides of its faces: the plate, its normal away
    from the camera, is in the image and the estimate is its truth."""
    code, out, _ = run_cli(capsys, "truth", "--target", meshes / "plate.obj", "--com", "0,0,7", "--json")
    truth = json.loads(out)["force_N"]["method1"]
    img, cam = tmp_path / "p.png", tmp_path / "c.json"
    argv = ["--target", meshes / "plate.obj", "--com", "0,0,7", "--size", "256x256", "--out", img, "--camera-out", cam]
    assert run_cli(capsys, "render", *argv, "--quiet")[0] == 0
    code, out, err = run_cli(capsys, "estimate", img, "--camera", cam, "--json")
    est = json.loads(out)
    assert code == 0 and est["contours"] == 1 and rel_err(est["force_N"], truth) < 1e-3


# --- fields of view ----------------------------------------------------------------------
@pytest.mark.parametrize("fov", ["151", "165", "179"])
def test_render_refuses_fields_of_view_beyond_the_validated(capsys, tmp_path, fov):
    code, out, err = run_cli(capsys, "render", "--size", "64x64", "--fov", fov, "--out", tmp_path / "w.png")
    _refused(code, out, err, f"--fov {fov}", "150")
    assert list(tmp_path.iterdir()) == []


def test_estimate_refuses_a_camera_file_beyond_the_validated_field(capsys, scene, tmp_path):
    cam = json.loads((scene / "cam.json").read_text())
    cam["K"][0][0] = cam["K"][1][1] = SIZE / 2 / np.tan(np.radians(165 / 2))
    (tmp_path / "wide.json").write_text(json.dumps(cam))
    code, out, err = run_cli(capsys, "estimate", scene / "s.png", "--camera", tmp_path / "wide.json")
    _refused(code, out, err, "wide.json", "field of view", "150")


def test_the_widest_field_is_honest(capsys, tmp_path):
    """At the widest field of view allowed, the estimate lies within its stated error
    (ERR_HONEST_FACTOR of it) of the mesh truth: the study's default target and view."""
    code, out, _ = run_cli(capsys, "truth", "--json")
    truth = json.loads(out)["force_N"]["method1"]
    img, cam = tmp_path / "w.png", tmp_path / "w.json"
    assert run_cli(capsys, "render", "--fov", "150", "--out", img, "--camera-out", cam, "--quiet")[0] == 0
    code, out, _ = run_cli(capsys, "estimate", img, "--camera", cam, "--json")
    est = json.loads(out)
    err = np.max(np.abs(np.subtract(est["force_N"], truth)))
    assert code == 0 and err <= ERR_HONEST_FACTOR * est["force_err_N"]


# --- blurs below a pixel -----------------------------------------------------------------
def test_small_blurs_act_and_the_measured_blur_grows_with_sigma(th):
    """PSF sigmas of 0.1 and 0.2 px change the image (they used to leave it as sharp as
    sigma 0), and the blur the estimate measures on the edges grows with the sigma asked
    for, and meets it from 0.3 px up."""
    import ibs_force
    from ibs_force.render.images import render_exposures
    from ibs_force.render.sensor import Sensor
    from ibs_force.render.targets import study_target
    from ibs_force.study import get_case, validation_camera

    case = get_case("sphere", 10)
    cam = validation_camera(256, th.alpha0_deg)
    sigmas = [0.0, 0.1, 0.2, 0.3, 0.4, 0.6, 0.8]
    images = render_exposures(study_target("sphere"), case.pose, cam, [Sensor(psf_sigma_px=s) for s in sigmas])
    assert all(np.any(im != images[0]) for im in images[1:])
    measured = [ibs_force.estimate(im, cam).quality.psf_sigma_px for im in images]
    assert np.all(np.diff(measured) > 0), measured
    assert np.allclose(measured[3:], sigmas[3:], atol=0.05), measured


@pytest.mark.parametrize("sigma", [1e-4, 0.05, 0.1, 0.2, 0.3, 0.5, 0.6, 0.8])
def test_the_psf_kernel_has_the_variance_asked_for(sigma):
    from ibs_force.render.sensor import Sensor, blur_kernel

    k = blur_kernel(Sensor(psf_sigma_px=sigma))
    x = np.arange(k.shape[0]) - k.shape[0] // 2
    assert k.sum() == pytest.approx(1.0) and (k.sum(axis=0) * x**2).sum() == pytest.approx(sigma**2, rel=1e-4)


def test_blurs_of_a_pixel_and_more_keep_their_kernel():
    """Sampling keeps their variance: their kernel is the sampled Gaussian, to the bit."""
    from ibs_force.render.sensor import Sensor, blur_kernel

    for s in (1.0, 1.5, 2.0):
        r = int(np.ceil(4 * s))
        g = np.exp(-0.5 * (np.arange(-r, r + 1) / s) ** 2)
        k = np.outer(g, g)
        assert np.array_equal(blur_kernel(Sensor(psf_sigma_px=s)), k / k.sum())


# --- options given empty or out of range -------------------------------------------------
@pytest.mark.parametrize(
    "argv,names",
    [
        (["truth", "--com", ""], ["--com", "''"]),
        (["render", "--com", "", "--size", "64x64", "--out", "OUT"], ["--com"]),
        (["estimate", "IMG", "--camera", "CAM", "--com", ""], ["--com"]),
        (["truth", "--com-mesh", "0,0,0"], ["--com-mesh", "cylinder"]),
        (["render", "--target", "sphere", "--com-mesh", "0,0,0", "--out", "OUT"], ["--com-mesh", "sphere"]),
        (["truth", "--scale", "0.001"], ["--scale", "cylinder"]),
        (["render", "--seed", "-1", "--size", "64x64", "--out", "OUT"], ["--seed", "-1"]),
        (["render", "--seed", str(2**40), "--size", "64x64", "--out", "OUT"], ["--seed"]),
    ],
    ids=[
        "truth-com-empty",
        "render-com-empty",
        "estimate-com-empty",
        "truth-com-mesh-study",
        "render-com-mesh-study",
        "truth-scale-study",
        "seed-negative",
        "seed-huge",
    ],
)
def test_options_given_empty_or_meaningless_are_refused(capsys, scene, tmp_path, argv, names):
    subst = {"OUT": tmp_path / "x.png", "IMG": scene / "s.png", "CAM": scene / "cam.json"}
    code, out, err = run_cli(capsys, *[subst.get(a, a) for a in argv])
    _refused(code, out, err, *names)
    assert list(tmp_path.iterdir()) == []
