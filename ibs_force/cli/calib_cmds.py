"""Subcommands of the camera: calibrate, render-board, camera."""
from __future__ import annotations

import json
import sys

from ibs_force.cli.errors import UserError


def _board(args):
    from ibs_force.calib.board import Board

    try:
        cols, rows = (int(v) for v in args.board.lower().split("x"))
        return Board(cols, rows, args.square)
    except ValueError as exc:
        raise UserError(f"--board takes COLSxROWS inner corners and --square a side in metres: {exc}") from None


def cmd_calibrate(args) -> int:
    from rich.progress import Progress

    from ibs_force.calib.calibrate import calibrate_images, plot_residuals
    from ibs_force.estimator.camera import save_camera
    from ibs_force.estimator.io import read_image
    from ibs_force.cli.common import console

    board = _board(args)
    images = {}
    for p in args.images:
        try:
            images[p] = read_image(p, gray=True)
        except ValueError as exc:
            raise UserError(str(exc)) from None
    with Progress(console=console(stderr=True), transient=True, disable=not sys.stderr.isatty()) as prog:
        task = prog.add_task("finding corners", total=len(images))
        cal = calibrate_images(images, board, args.model, progress=lambda: prog.advance(task))
    save_camera(cal.camera, args.output)
    if args.plot:
        plot_residuals(cal, args.plot)
    if args.json:
        print(json.dumps(cal.to_json()))
        return 0
    con = console()
    K, d = cal.camera.K, cal.camera.dist
    con.print(f"wrote {args.output}: {len(cal.per_image_px)} views, RMS reprojection error {cal.rms_px:.4f} px "
              f"(model {args.model})")
    con.print(f"  fx {K[0, 0]:.3f}  fy {K[1, 1]:.3f}  cx {K[0, 2]:.3f}  cy {K[1, 2]:.3f} px")
    con.print("  k1 {:.6f}  k2 {:.6f}  p1 {:.6f}  p2 {:.6f}  k3 {:.6f}".format(*d))
    for name, e in cal.per_image_px.items():
        con.print(f"  {name}: {e:.4f} px")
    for name, why in cal.rejected.items():
        con.print(f"[yellow]  not used:[/yellow] {name}: {why}")
    if args.plot:
        con.print(f"wrote {args.plot}")
    return 0


def cmd_render_board(args) -> int:
    from pathlib import Path

    from ibs_force.calib.board import render_board_views
    from ibs_force.estimator.camera import load_camera
    from ibs_force.cli.common import sensor_from_args
    from ibs_force.estimator.io import write_png

    if not 1 <= args.n <= 500:
        raise UserError("-n must lie between 1 and 500")
    cam = load_camera(args.camera)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    views, _ = render_board_views(_board(args), cam, args.n, args.seed, args.supersample,
                                  sensor_from_args(args, black_level=0.08 if args.black_level is None else args.black_level))
    for k, img in enumerate(views):
        write_png(out / f"board_{k:02d}.png", img)
    print(f"wrote {len(views)} views to {out}/")
    return 0


def cmd_camera(args) -> int:
    from ibs_force.estimator.camera import camera_from_fov, save_camera
    from ibs_force.cli.common import _floats
    from ibs_force.cli.image_cmds import _size

    w, h = _size(args.size)
    dist = _floats(args.dist, 5, "--dist") if args.dist else (0.0,) * 5
    off = _floats(args.principal, 2, "--principal") if args.principal else (0.0, 0.0)
    cam = camera_from_fov(w, h, args.fov, aspect=args.aspect, principal_offset_px=off, dist=dist)
    save_camera(cam, args.output)
    print(f"wrote {args.output}")
    return 0


def add_parsers(sub) -> None:
    from ibs_force.cli.common import add_sensor_options

    p = sub.add_parser("calibrate", help="camera file from chessboard images")
    p.add_argument("images", nargs="+")
    p.add_argument("--board", default="9x6", help="inner corners COLSxROWS (OpenCV's pattern size), default 9x6")
    p.add_argument("--square", type=float, default=0.03, help="square side, metres (default 0.03)")
    p.add_argument("--model", choices=("radial", "full"), default="radial",
                   help="radial: k1 k2 k3 (default); full: with tangential p1 p2")
    p.add_argument("-o", "--output", required=True, help="camera file (JSON) to write")
    p.add_argument("--plot", default=None, help="PNG of the reprojection residuals")
    p.add_argument("--json", action="store_true")
    p.set_defaults(func=cmd_calibrate)

    p = sub.add_parser("render-board", help="synthetic chessboard views through a camera file")
    p.add_argument("--camera", required=True)
    p.add_argument("-n", type=int, default=20)
    p.add_argument("--out", required=True, help="folder for board_NN.png")
    p.add_argument("--board", default="9x6")
    p.add_argument("--square", type=float, default=0.03)
    p.add_argument("--supersample", type=int, default=2, help="render at N times the resolution (default 2)")
    add_sensor_options(p)
    p.set_defaults(func=cmd_render_board)

    p = sub.add_parser("camera", help="write a camera file from a field of view")
    p.add_argument("--size", default="1280x960")
    p.add_argument("--fov", type=float, default=40.0, help="horizontal field of view, degrees")
    p.add_argument("--aspect", type=float, default=1.0, help="fy / fx")
    p.add_argument("--principal", default=None, help="principal point offset from the centre, px: dx,dy")
    p.add_argument("--dist", default=None, help="k1,k2,p1,p2,k3")
    p.add_argument("-o", "--output", required=True)
    p.set_defaults(func=cmd_camera)
