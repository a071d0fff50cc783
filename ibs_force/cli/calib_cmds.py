"""Subcommands of the camera: calibrate, render-board, camera."""

from __future__ import annotations

import os
import sys

from ibs_force.cli.common import print_json
from ibs_force.cli.errors import UserError


def _board(args):
    """The board of ``--board``, ``--square`` and ``--pattern``; its size is checked by
    ``Board`` (``calib.board.BOARD_MIN_CORNERS``), its message given as ``--board``'s."""
    import math

    from ibs_force.calib.board import Board

    try:
        cols, rows = (int(v) for v in args.board.lower().split("x"))
    except ValueError:
        raise UserError(f"--board takes COLSxROWS inner corners, e.g. 9x6, got {args.board!r}") from None
    if not (math.isfinite(args.square) and 1e-4 <= args.square <= 10):
        raise UserError(f"--square: a square's side in metres, 1e-4 to 10, got {args.square}")
    try:
        return Board(cols, rows, args.square, pattern=args.pattern)
    except ValueError as exc:
        raise UserError(f"--board {args.board}: {exc}") from None


def cmd_calibrate(args) -> int:
    from ibs_force.calib.calibrate import calibrate_images
    from ibs_force.calib.plot import residuals_png
    from ibs_force.cli.console import progress
    from ibs_force.outputs import check_output_path, write_all

    board = _board(args)
    check_output_path(args.output, "-o", args.images)
    if args.plot is not None:
        check_output_path(args.plot, "--plot", args.images)
        if os.path.abspath(args.plot) == os.path.abspath(args.output):
            raise UserError("--plot and -o name the same file")
    images, unreadable = _read_views(args.images)
    with progress("finding corners", len(images)) as advance:
        cal = calibrate_images(images, board, args.model, args.refinement, progress=advance)
    for why in unreadable.values():
        print(f"warning: not used: {why}", file=sys.stderr)
    for name, why in cal.duplicates.items():
        print(f"warning: not used: {name}: {why}", file=sys.stderr)
    outputs = {args.output: cal.camera_file_bytes()}
    if args.plot is not None:
        outputs[args.plot] = residuals_png(cal)
    write_all(outputs)
    if args.json:
        print_json(cal.to_json())
    else:
        _print_calibration(cal, args)
    return 0


def _read_views(paths) -> tuple[dict, dict]:
    """The board views as grey images (path -> (h, w)), and the unreadable ones (path ->
    why: skipped); UserError with fewer than 3 readable."""
    from ibs_force.estimator.contour import as_gray
    from ibs_force.estimator.io import read_image

    images, unreadable = {}, {}
    for p in paths:  # a view that cannot be read is skipped, with its reason
        try:
            images[p] = as_gray(read_image(p))  # at the file's own depth: 16-bit views refine finer
        except ValueError as exc:
            unreadable[p] = str(exc)
    if len(images) < 3:
        why = "; ".join(unreadable.values()) if unreadable else "give at least 3 views of the board"
        raise UserError(f"only {len(images)} readable image(s) of {len(paths)}; calibration needs at least 3 ({why})")
    return images, unreadable


def _print_calibration(cal, args) -> None:
    """The calibration for a person: the fit, the choice's evidence, each parameter and
    its sigma, each view's error, the views not used."""
    from ibs_force.calib.selection import TANGENTIAL_CHI2
    from ibs_force.cli.common import console
    from ibs_force.estimator.camera import INTRINSIC_NAMES

    con = console()
    con.print(
        f"wrote {args.output}: {len(cal.per_image_px)} views, RMS reprojection error {cal.rms_px:.4f} px "
        f"(model {cal.model}, corners {cal.refinement})"
    )
    if cal.evidence:
        con.print("  held-out RMS reprojection error (px), the choice's evidence:")
        for (m, r), v in cal.evidence.items():
            mark = "  <- used" if (m, r) == (cal.model, cal.refinement) else ""
            con.print(f"    {m:8s} {r:8s} {v:.4f}{mark}")
    if cal.tangential_chi2 is not None:
        con.print(
            f"  tangential terms in a full fit: chi-square {cal.tangential_chi2:.1f} (2 dof; kept beyond "
            f"{TANGENTIAL_CHI2:g})"
        )
    note = cal.model_choice_note()
    if note is not None:
        con.print(f"  {note}")
    std = cal.std()
    for n, v in zip(INTRINSIC_NAMES, cal.camera.intrinsics):
        if n in std:
            con.print(f"  {n:2s} {v: .6g} +- {std[n]:.3g}" + (" px" if n in ("fx", "fy", "cx", "cy") else ""))
    for name, e in cal.per_image_px.items():
        con.print(f"  {name}: {e:.4f} px")
    for name, why in cal.rejected.items():
        con.print(f"[yellow]  not used:[/yellow] {name}: {why}")
    if args.plot is not None:
        con.print(f"wrote {args.plot}")


def cmd_render_board(args) -> int:
    from pathlib import Path

    from ibs_force.calib.board import render_board_views
    from ibs_force.cli.common import _check_int, sensor_from_args
    from ibs_force.estimator.camera import load_camera
    from ibs_force.outputs import check_output_path, png_bytes, write_all

    _check_int(args.n, 1, 500, "-n")
    _check_int(args.supersample, 1, 8, "--supersample")
    board = _board(args)
    out = Path(args.out)
    if not str(args.out).strip():
        raise UserError("--out: the folder name is empty")
    if out.exists() and not out.is_dir():
        raise UserError(f"--out {out}: is a file, not a folder")
    names = [out / f"board_{k:02d}.png" for k in range(args.n)]
    if out.is_dir():
        for p in names:
            check_output_path(p, "--out", [args.camera])
    else:
        check_output_path(out, "--out", [args.camera])  # its parent must exist and be writable
    cam = load_camera(args.camera)
    sensor = sensor_from_args(args, black_level=0.08 if args.black_level is None else args.black_level)
    views, _ = render_board_views(board, cam, args.n, args.seed, args.supersample, sensor)
    blobs = {p: png_bytes(img, str(p)) for p, img in zip(names, views)}
    made = not out.exists()
    out.mkdir(exist_ok=True)
    try:
        write_all(blobs)
    except BaseException:
        if made:
            out.rmdir()
        raise
    print(f"wrote {len(views)} views to {out}/")
    return 0


def cmd_camera(args) -> int:
    from ibs_force.cli.common import _floats
    from ibs_force.cli.image_cmds import _size
    from ibs_force.estimator.camera import camera_from_fov, save_camera
    from ibs_force.outputs import check_output_path

    check_output_path(args.output, "-o")
    w, h = _size(args.size)
    dist = _floats(args.dist, 5, "--dist") if args.dist else (0.0,) * 5
    off = _floats(args.principal, 2, "--principal") if args.principal else (0.0, 0.0)
    cam = camera_from_fov(w, h, args.fov, aspect=args.aspect, principal_offset_px=off, dist=dist)
    save_camera(cam, args.output)
    print(f"wrote {args.output}")
    from ibs_force.estimator.camera import distortion_warning

    warn = distortion_warning(cam)
    if warn:
        print(f"warning: {warn}", file=sys.stderr)
    return 0


def add_pattern_options(p) -> None:
    p.add_argument(
        "--pattern",
        choices=("chessboard", "acircles", "charuco"),
        default="chessboard",
        help="chessboard (default); acircles: OpenCV's asymmetric circle grid (most accurate principal "
        "point); charuco: a chessboard with ArUco markers (views showing part of it count)",
    )
    p.add_argument(
        "--board",
        default="9x6",
        help="COLSxROWS: inner corners (chessboard, charuco) or circles (acircles, e.g. 4x11), default 9x6",
    )
    p.add_argument(
        "--square",
        type=float,
        default=0.03,
        help="square side, metres (acircles: the row spacing; along a row circles are 2 apart), default 0.03",
    )


def add_parsers(sub) -> None:
    from ibs_force.calib.board import BOARD_SUPERSAMPLE
    from ibs_force.calib.corners import REFINEMENTS
    from ibs_force.cli.common import add_sensor_options

    p = sub.add_parser("calibrate", help="camera file from views of a calibration board")
    p.add_argument("images", nargs="+", help="board photos or renders (at least 3 usable views)")
    add_pattern_options(p)
    p.add_argument(
        "--model",
        choices=("auto", "radial", "full", "rational"),
        default="auto",
        help="distortion model: auto (default) picks by held-out reprojection error (where it picks radial, "
        "the sigmas also cover the full model's answer); radial: k1 k2 k3; full: with tangential p1 p2; "
        "rational: with k4 k5 k6 (wide lenses). A model named here is taken as right: its own sigmas alone",
    )
    p.add_argument(
        "--refinement",
        choices=("auto", *REFINEMENTS),
        default="auto",
        help="corner refinement: auto (default) picks by held-out error; fitted: a blurred corner "
        "fitted to the pixels; smoothed: cornerSubPix on a smoothed copy; plain: on the image itself",
    )
    p.add_argument("-o", "--output", required=True, help="camera file (JSON) to write")
    p.add_argument("--plot", default=None, help="PNG of the reprojection residuals")
    p.add_argument("--json", action="store_true", help="one JSON object on stdout")
    p.set_defaults(func=cmd_calibrate)

    p = sub.add_parser("render-board", help="synthetic chessboard views through a camera file")
    p.add_argument("--camera", required=True, help="camera file (JSON) to render through, distortion included")
    p.add_argument("-n", type=int, default=20, help="number of views (default 20)")
    p.add_argument("--out", required=True, help="folder for board_NN.png")
    add_pattern_options(p)
    p.add_argument(
        "--supersample",
        type=int,
        default=BOARD_SUPERSAMPLE,
        help=f"render at N times the resolution (default {BOARD_SUPERSAMPLE})",
    )
    add_sensor_options(p)
    p.set_defaults(func=cmd_render_board)

    p = sub.add_parser("camera", help="write a camera file from a field of view")
    p.add_argument("--size", default="1280x960", help="WxH pixels (default 1280x960)")
    p.add_argument("--fov", type=float, default=40.0, help="horizontal field of view, degrees")
    p.add_argument("--aspect", type=float, default=1.0, help="fy / fx")
    p.add_argument("--principal", default=None, help="principal point offset from the centre, px: dx,dy")
    p.add_argument("--dist", default=None, help="k1,k2,p1,p2,k3")
    p.add_argument("-o", "--output", required=True, help="camera file (JSON) to write")
    p.set_defaults(func=cmd_camera)
