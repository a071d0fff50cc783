"""The project's corpus of bad and hostile inputs, built in a folder: every subcommand, every
class of mistake a user makes (output paths, numbers, camera files, images, meshes) and the
image classes that must be flagged. ``build(folder)`` writes the input files and returns
the cases; ``tests/test_bad_inputs.py`` runs them.

Each case: ``(name, argv, status)``; status 2 (refused: one line on stderr, nothing
written), or for images that hold no answer, the status ``estimate`` gives them with its
warning (3: noise only; 0: flagged with a warning).
"""

from __future__ import annotations

import json
import os
import zlib
from pathlib import Path

import numpy as np

SIZE = 64  # the corpus's camera and images: small, so that nothing takes long


def _png_header(w: int, h: int) -> bytes:
    """A PNG whose header declares w x h pixels, with one empty data chunk."""
    import struct

    def chunk(kind, data):
        return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data) & 0xFFFFFFFF)

    return (
        b"\x89PNG\r\n\x1a\n"
        + chunk(b"IHDR", struct.pack(">IIBBBBB", w, h, 8, 0, 0, 0, 0))
        + chunk(b"IDAT", zlib.compress(b""))
        + chunk(b"IEND", b"")
    )


def _camera(**change) -> dict:
    d = {"image_size": [SIZE, SIZE], "K": [[260.0, 0, 31.5], [0, 260.0, 31.5], [0, 0, 1]], "dist": [0, 0, 0, 0, 0]}
    d.update(change)
    return {k: v for k, v in d.items() if v is not None}


def build(d: Path) -> list[tuple[str, list[str], int]]:
    import cv2
    import trimesh

    d = Path(d)
    # --- good inputs, for the cases whose mistake is elsewhere
    cam = d / "cam.json"
    cam.write_text(json.dumps(_camera()))
    yy, xx = np.mgrid[:SIZE, :SIZE]
    disc = (((xx - 30) ** 2 + (yy - 33) ** 2) < 15**2).astype(np.uint8) * 200 + 5
    img = d / "img.png"
    cv2.imwrite(str(img), disc)
    box = d / "box.stl"
    trimesh.creation.box((1, 1, 1)).export(box)
    (d / "afile").write_text("a file, not a folder\n")
    (d / "afolder").mkdir()
    ro = d / "readonly"
    ro.mkdir()
    ro_file = d / "ro.png"
    ro_file.write_bytes(b"keep")

    cases: list[tuple[str, list[str], int]] = []

    def add(name, argv, status=2):
        cases.append((name, [str(a) for a in argv], status))

    # --- 1. output paths of every command that writes --------------------------------
    outputs = {
        "render --out": (["render", "--size", "64x64", "--out"], ["--quiet"]),
        "render --camera-out": (["render", "--size", "64x64", "--out", d / "r.png", "--camera-out"], ["--quiet"]),
        "estimate --overlay": (["estimate", img, "--camera", cam, "--overlay"], []),
        "validate --plot": (["validate", "--size", "64", "--plot"], []),
        "calibrate -o": (["calibrate", img, "-o"], []),
        "calibrate --plot": (["calibrate", img, "-o", d / "cal.json", "--plot"], []),
        "camera -o": (["camera", "-o"], []),
    }
    bad_paths = {
        "existing folder": d / "afolder",
        "under a file": d / "afile" / "x.out",
        "missing folder": d / "nodir" / "x.out",
        "empty": "",
        "blank": "   ",
        "too long a name": d / ("n" * 300 + ".png"),
    }
    if os.geteuid() != 0:  # root writes anywhere: the permission cases need a normal user
        ro.chmod(0o555)
        ro_file.chmod(0o444)
        bad_paths["read-only folder"] = ro / "x.out"
        bad_paths["read-only file"] = ro_file
    for what, (pre, post) in outputs.items():
        for why, path in bad_paths.items():
            add(f"{what}: {why}", pre + [path] + post)
    add(
        "render --out equals --camera-out",
        ["render", "--size", "64x64", "--out", d / "same", "--camera-out", d / "same"],
    )
    add("render --out onto the camera file", ["render", "--camera", cam, "--out", cam])
    add("render --out onto the mesh", ["render", "--target", box, "--com", "0,0,8", "--out", box])
    add("estimate --overlay onto the image", ["estimate", img, "--camera", cam, "--overlay", img])
    add("estimate --overlay onto the camera", ["estimate", img, "--camera", cam, "--overlay", cam])
    add("calibrate -o onto an image", ["calibrate", img, "-o", img])
    add("calibrate --plot equals -o", ["calibrate", img, "-o", d / "c.json", "--plot", d / "c.json"])
    add("render-board --out onto a file", ["render-board", "--camera", cam, "-n", "2", "--out", d / "afile"])
    add("render-board --out under a file", ["render-board", "--camera", cam, "-n", "2", "--out", d / "afile" / "b"])
    add(
        "render-board --out under a missing folder",
        ["render-board", "--camera", cam, "-n", "2", "--out", d / "nodir" / "b"],
    )
    add("render-board --out empty", ["render-board", "--camera", cam, "-n", "2", "--out", ""])
    boards = d / "boards"
    boards.mkdir()
    (boards / "board_01.png").mkdir()  # a board's file name taken by a folder
    add("render-board: a board file is a folder", ["render-board", "--camera", cam, "-n", "2", "--out", boards])
    add(
        "render-board: bad option after a good folder",
        ["render-board", "--camera", cam, "-n", "2", "--out", d / "newboards", "--psf", "-1"],
    )
    add(
        "render-board: bad camera, new folder",
        ["render-board", "--camera", d / "nope.json", "-n", "2", "--out", d / "newboards2"],
    )

    # --- 2. numbers and options ----------------------------------------------------------
    for name in ("R0", "m_ion", "n0", "u0", "alpha0_deg", "C", "Te_eV", "f"):
        for val in ("nan", "inf", "-1", "0", "abc", ""):
            add(f"--set {name}={val}", ["truth", "--set", f"{name}={val}"])
    for val in ("1e200", "1e300"):
        add(f"--set u0={val} (overflow)", ["truth", "--set", f"u0={val}", "--json"])
        add(f"--set n0={val} (overflow)", ["paper", "--set", f"n0={val}", "--set", "u0=1e150", "--json"])
    add("--set alpha0_deg=90", ["truth", "--set", "alpha0_deg=90"])
    add("--set unknown", ["truth", "--set", "speed=3"])
    add("--set no value", ["truth", "--set", "u0"])
    add("--set model=warp", ["truth", "--set", "model=warp"])
    add("estimate --set model=selfsimilar", ["estimate", img, "--camera", cam, "--set", "model=selfsimilar"])
    for opt, vals in {
        "--size": ["10x10", "0x0", "-64x64", "64", "axb", "99999x99999", "64x64x3"],
        "--fov": ["0", "-5", "180", "nan", "inf"],
        "--aspect": ["0", "-1", "nan", "100"],
        "--principal": ["1", "1,2,3", "nan,0", "a,b"],
        "--supersample": ["0", "-2", "64"],
        "--angles": ["1,2", "nan,0,0", "x,y,z"],
        "--com": ["0,0,0", "0,0,-3", "0,0", "inf,0,5", "1,2,nan"],
        "--psf": ["-1", "nan", "100"],
        "--defocus": ["-1", "nan"],
        "--motion": ["3", "-3,0", "nan,0"],
        "--background": ["-0.1", "2", "nan"],
        "--gradient": ["-1", "nan", "5"],
        "--noise": ["-0.1", "2", "nan"],
        "--black-level": ["-0.1", "0.9"],
        "--bits": ["7", "10", "x"],
        "--sun": ["0,0,0", "1,2", "nan,0,1"],
        "--ambient": ["-1", "1.5"],
        "--lighting": ["moon"],
        "--case": ["0", "99", "-1", "x"],
    }.items():
        for v in vals:
            extra = ["--lighting", "sun"] if opt in ("--sun", "--ambient") else []
            add(f"render {opt} {v}", ["render", *extra, f"{opt}={v}", "--out", d / "r2.png"])
    add("render --sun without --lighting sun", ["render", "--sun", "1,0,1", "--out", d / "r3.png"])
    add("render a target behind the apex", ["render", "--com", "0,0,0.1", "--out", d / "r4.png"])
    for v in ("-1", "0", "300", "nan", "inf"):
        add(f"estimate --threshold {v}", ["estimate", img, "--camera", cam, f"--threshold={v}"])
    for v in ("0,0,0", "0,0,-1", "1,2", "nan,0,1"):
        add(f"estimate --com {v}", ["estimate", img, "--camera", cam, f"--com={v}"])
    for v in ("0", "-1", "nan", "inf"):
        add(f"truth --te {v}", ["truth", f"--te={v}"])
        add(f"paper --te {v}", ["paper", f"--te={v}"])
    for opt, v in (("--rings", "0"), ("--rings", "-3"), ("--rings", "100000"), ("--sectors", "0"), ("--rings", "x")):
        add(f"paper {opt} {v}", ["paper", f"{opt}={v}"])
    for v in ("0", "-1", "x"):
        add(f"bench --repeat {v}", ["bench", f"--repeat={v}"])
    for v in ("0", "63", "5000", "x"):
        add(f"validate --size {v}", ["validate", f"--size={v}"])
    for v in ("0", "-1", "501"):
        add(f"render-board -n {v}", ["render-board", "--camera", cam, f"-n={v}", "--out", d / "b3"])
    for v in ("9", "1x1", "axb", "1000x2"):
        add(f"calibrate --board {v}", ["calibrate", img, "-o", d / "c2.json", f"--board={v}"])
    for v in ("0", "-0.03", "nan"):
        add(f"calibrate --square {v}", ["calibrate", img, "-o", d / "c3.json", f"--square={v}"])
    add("calibrate --model magic", ["calibrate", img, "-o", d / "c4.json", "--model", "magic"])
    for v in ("1e300,0,0,0,0", "nan,0,0,0,0", "0,0,0", "a,0,0,0,0"):
        add(f"camera --dist {v}", ["camera", f"--dist={v}", "-o", d / "cam2.json"])
    for v in ("0", "180", "-10"):
        add(f"camera --fov {v}", ["camera", f"--fov={v}", "-o", d / "cam3.json"])
    add("unknown subcommand", ["fly"])
    add("unknown option", ["truth", "--wings", "2"])
    add("no subcommand", [])

    (d / "emptyfolder").mkdir()
    add("estimate: an empty folder", ["estimate", d / "emptyfolder", "--camera", cam])
    add("estimate: a stream with --overlay", ["estimate", img, img, "--camera", cam, "--overlay", d / "o.png"])
    add("estimate: --format on one image", ["estimate", img, "--camera", cam, "--format", "csv"])
    add("estimate: --format unknown", ["estimate", img, img, "--camera", cam, "--format", "xml"])
    add("estimate: a stream of missing files", ["estimate", img, d / "nope.png", "--camera", cam])

    # --- 3. camera files ------------------------------------------------------------------
    def camfile(name, text):
        p = d / f"cam_{name}.json"
        p.write_text(text) if isinstance(text, str) else p.write_bytes(text)
        add(f"camera file: {name}", ["estimate", img, "--camera", p])

    camfile("empty", "")
    camfile("not json", "{not json")
    camfile("binary", os.urandom(200))
    camfile("a list", "[1, 2, 3]")
    camfile("nested deep", "[" * 200000 + "]" * 200000)
    camfile("no K", json.dumps(_camera(K=None)))
    camfile("no size", json.dumps(_camera(image_size=None)))
    camfile("ragged K", json.dumps(_camera(K=[[260, 0, 31.5], [0, 260], [0, 0, 1]])))
    camfile("K of strings", json.dumps(_camera(K=[["a", 0, 1], [0, 1, 1], [0, 0, 1]])))
    camfile("K 2x2", json.dumps(_camera(K=[[260, 0], [0, 260]])))
    camfile("fx 1e-300", json.dumps(_camera(K=[[1e-300, 0, 31.5], [0, 260, 31.5], [0, 0, 1]])))
    camfile("fx negative", json.dumps(_camera(K=[[-260, 0, 31.5], [0, 260, 31.5], [0, 0, 1]])))
    camfile("fx NaN", json.dumps(_camera()).replace("260.0, 0, 31.5]", "NaN, 0, 31.5]", 1))
    camfile("fx 1e300", json.dumps(_camera(K=[[1e300, 0, 31.5], [0, 260, 31.5], [0, 0, 1]])))
    camfile("skew", json.dumps(_camera(K=[[260, 5, 31.5], [0, 260, 31.5], [0, 0, 1]])))
    camfile("cx far outside", json.dumps(_camera(K=[[260, 0, 5000], [0, 260, 31.5], [0, 0, 1]])))
    camfile("dist short", json.dumps(_camera(dist=[0, 0, 0])))
    camfile("dist 1e300", json.dumps(_camera(dist=[1e300, 0, 0, 0, 0])))
    camfile("size float", json.dumps(_camera(image_size=[64.5, 64])))
    camfile("size 1x1", json.dumps(_camera(image_size=[1, 1])))
    camfile("size mismatch", json.dumps(_camera(image_size=[128, 96])))
    camfile("R not a rotation", json.dumps(_camera(R_T_from_cam=[[1, 0, 0], [0, 1, 0], [0, 0, 2]])))
    camfile("R a reflection", json.dumps(_camera(R_T_from_cam=[[1, 0, 0], [0, 1, 0], [0, 0, -1]])))
    camfile("t NaN", json.dumps(_camera()).replace('"dist"', '"t_T_cam": [NaN, 0, 0], "dist"'))
    camfile("away from the apex", json.dumps(_camera(t_T_cam=[0.3, 0, 0])))
    std = dict(K_std=[[0.1, 0, 0.2], [0, 0.1, 0.2], [0, 0, 0]], dist_std=[1e-3, 1e-3, 0, 0, 1e-2])
    camfile("K_std negative", json.dumps(_camera(**{**std, "K_std": [[-0.1, 0, 0.2], [0, 0.1, 0.2], [0, 0, 0]]})))
    camfile("K_std 2x2", json.dumps(_camera(**{**std, "K_std": [[0.1, 0], [0, 0.1]]})))
    camfile("dist_std short", json.dumps(_camera(**{**std, "dist_std": [1e-3]})))
    camfile("dist_std without K_std", json.dumps(_camera(dist_std=std["dist_std"])))
    camfile("dist_std NaN", json.dumps(_camera(**std)).replace("0.01]", "NaN]"))
    camfile("cov not symmetric", json.dumps(_camera(intrinsics_cov=(np.eye(9) + np.eye(9, k=1)).tolist())))
    camfile("cov not a covariance", json.dumps(_camera(intrinsics_cov=(-np.eye(9)).tolist())))
    camfile("cov 5x5", json.dumps(_camera(intrinsics_cov=np.eye(5).tolist())))
    camfile("cov against K_std", json.dumps(_camera(**std, intrinsics_cov=np.eye(9).tolist())))
    add("camera file: missing", ["estimate", img, "--camera", d / "nope.json"])
    add("camera file: a folder", ["estimate", img, "--camera", d / "afolder"])
    add("render --camera: bad file", ["render", "--camera", d / "cam_ragged K.json", "--out", d / "r5.png"])
    add("render-board --camera: bad file", ["render-board", "--camera", d / "cam_fx 1e-300.json", "--out", d / "b4"])

    # --- 4. images ------------------------------------------------------------------------
    def imgfile(name, data, suffix=".png"):
        p = d / f"img_{name}{suffix}"
        p.write_bytes(data)
        add(f"image: {name}", ["estimate", p, "--camera", cam])
        return p

    imgfile("empty", b"")
    imgfile("random bytes", os.urandom(500))
    imgfile("truncated png", (d / "img.png").read_bytes()[:60])
    imgfile("text", b"hello, this is not an image\n")
    imgfile("huge declared size", _png_header(100000, 100000))
    big = np.zeros((96, 128), np.uint8)
    imgfile("wrong size", cv2.imencode(".png", big)[1].tobytes())
    add("image: missing", ["estimate", d / "nope.png", "--camera", cam])
    add("image: a folder", ["estimate", d / "afolder", "--camera", cam])
    add("calibrate: image missing", ["calibrate", d / "nope.png", "-o", d / "c5.json"])
    add("calibrate: image corrupt", ["calibrate", d / "img_random bytes.png", "-o", d / "c6.json"])

    # --- 5. meshes ------------------------------------------------------------------------
    def meshfile(name, data, suffix):
        p = d / f"mesh_{name}{suffix}"
        p.write_bytes(data)
        add(f"mesh: {name}", ["truth", "--target", p, "--com", "0,0,8"])
        add(f"render mesh: {name}", ["render", "--target", p, "--com", "0,0,8", "--out", d / "m.png"])

    meshfile("random bytes", os.urandom(300), ".stl")
    meshfile("empty", b"", ".stl")
    meshfile("garbage obj", b"this is not\nan obj file\n", ".obj")
    meshfile("nan vertices", b"v nan 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n", ".obj")
    meshfile("no faces", b"v 0 0 0\nv 1 0 0\nv 0 1 0\n", ".obj")
    add("mesh: missing", ["truth", "--target", d / "nope.stl", "--com", "0,0,8"])
    add("mesh: a folder", ["truth", "--target", d / "afolder", "--com", "0,0,8"])
    add("mesh: behind the apex", ["truth", "--target", box, "--com", "0,0,0.2"])

    # --- 7. a camera away from the apex: depth, range, pose ------------------------------
    off_cam = d / "offcam.json"
    off_cam.write_text(json.dumps(_camera(t_T_cam=[0.5, 0.0, 0.0])))
    good_depth = np.where(disc > 100, 7.0, np.nan).astype(np.float32)
    np.save(d / "depth.npy", good_depth)
    np.save(d / "depth_small.npy", good_depth[:32, :32])
    np.save(d / "depth_nan.npy", np.full((SIZE, SIZE), np.nan, np.float32))
    np.save(d / "depth_zero.npy", np.zeros((SIZE, SIZE), np.float32))
    np.save(d / "depth_int.npy", np.full((SIZE, SIZE), 7, np.int32))
    np.save(d / "depth_rgb.npy", np.zeros((SIZE, SIZE, 3), np.float32))
    (d / "depth_bad.npy").write_bytes(b"not numpy")
    cv2.imwrite(str(d / "depth8.png"), np.full((SIZE, SIZE), 7, np.uint8))
    est_off = ["estimate", img, "--camera", off_cam]
    add("offset camera, neither --depth nor --range", est_off)
    add("offset camera, a stream with --depth", est_off[:2] + [img] + est_off[2:] + ["--depth", d / "depth.npy"])
    for name in ("small", "nan", "zero", "int", "rgb", "bad"):
        add(f"--depth: {name}", est_off + ["--depth", d / f"depth_{name}.npy"])
    add("--depth: 8-bit PNG", est_off + ["--depth", d / "depth8.png"])
    add("--depth: missing", est_off + ["--depth", d / "nope.npy"])
    add("--depth and --range", est_off + ["--depth", d / "depth.npy", "--range", "7"])
    for val in ("-1", "0", "nan", "inf"):
        add(f"--range {val}", est_off + ["--range", val])
    add("--depth at the apex, wrong size", ["estimate", img, "--camera", cam, "--depth", d / "depth_small.npy"])
    add(
        "render: camera behind the target",
        ["render", "--size", "64x64", "--camera-offset", "0,0,9", "--out", d / "behind.png", "--quiet"],
    )
    add(
        "render: --camera-offset with --camera",
        ["render", "--camera", cam, "--camera-offset", "0.5,0,0", "--out", d / "both.png", "--quiet"],
    )
    add(
        "render: --camera-offset far away",
        ["render", "--size", "64x64", "--camera-offset", "500,0,0", "--out", d / "far.png", "--quiet"],
    )
    add(
        "render: --camera-offset not 3 numbers",
        ["render", "--size", "64x64", "--camera-offset", "0.5,0", "--out", d / "two.png", "--quiet"],
    )
    for opt, val in (
        ("--depth-noise", "-1"),
        ("--depth-noise", "nan"),
        ("--depth-step", "-0.001"),
        ("--depth-step", "inf"),
    ):
        add(
            f"render {opt} {val}",
            ["render", "--size", "64x64", "--out", d / "dn.png", "--depth-out", d / "dn.npy", opt, val, "--quiet"],
        )
    add(
        "render --depth-noise without --depth-out",
        ["render", "--size", "64x64", "--out", d / "dn2.png", "--depth-noise", "0.01", "--quiet"],
    )
    add(
        "render --depth-out .txt",
        ["render", "--size", "64x64", "--out", d / "dt.png", "--depth-out", d / "d.txt", "--quiet"],
    )
    add(
        "render --depth-out equals --out",
        ["render", "--size", "64x64", "--out", d / "dd.png", "--depth-out", d / "dd.png", "--quiet"],
    )
    add("validate --range-only without --camera-offset", ["validate", "--size", "64", "--range-only"])
    add("validate --depth-noise without --camera-offset", ["validate", "--size", "64", "--depth-noise", "0.01"])

    # --- 8. sweeps -------------------------------------------------------------------------
    good_sweep = d / "sweep.toml"
    good_sweep.write_text('[grid]\ncase = ["sphere:11"]\nsize = [64]\n')
    for name, text in (
        ("bad TOML", "[grid\n"),
        ("unknown factor", "[grid]\nspeed = [1]\n"),
        ("bad case", '[grid]\ncase = ["sphere:40"]\n'),
        ("negative psf", "[grid]\npsf = [-1]\n"),
        ("bad draw", "[monte_carlo]\npsf = {mean = 1}\n"),
        ("binary", None),
    ):
        f = d / f"sweep_{name.replace(' ', '_')}.toml"
        if text is None:
            f.write_bytes(bytes(range(256)))
        else:
            f.write_text(text)
        add(f"sweep: {name}", ["sweep", f, "--out", d / "sw.parquet"])
    add("sweep: missing file", ["sweep", d / "nope.toml", "--out", d / "sw.parquet"])
    add("sweep: --out onto the sweep file", ["sweep", good_sweep, "--out", good_sweep])
    add("sweep: --out in a missing folder", ["sweep", good_sweep, "--out", d / "nodir" / "sw.parquet"])
    add("sweep: --workers -1", ["sweep", good_sweep, "--out", d / "sw.parquet", "--workers", "-1"])
    add(
        "sweep: --scheduler with --workers",
        ["sweep", good_sweep, "--out", d / "sw.parquet", "--workers", "2", "--scheduler", "tcp://127.0.0.1:1"],
    )
    add("sweep: --plot equals --out", ["sweep", good_sweep, "--out", d / "sw.parquet", "--plot", d / "sw.parquet"])

    # --- 6. images that hold no answer: a warning (and status 3 for noise alone) ----------
    def flagged(name, arr, status):
        p = d / f"flag_{name}.png"
        cv2.imwrite(str(p), arr)
        cases.append((f"flagged image: {name}", ["estimate", str(p), "--camera", str(cam), "--json"], status))

    flagged("white", np.full((SIZE, SIZE), 255, np.uint8), 0)
    flagged("mid grey", np.full((SIZE, SIZE), 128, np.uint8), 0)
    flagged("inverted", 255 - disc, 0)
    flagged("noise", np.random.default_rng(0).normal(90, 40, (SIZE, SIZE)).clip(0, 255).astype(np.uint8), 3)
    return cases
