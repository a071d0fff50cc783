"""``ibs-force track``: a folder of frames over time: the smoothed force, the impulse, the
frames left out and (with depth images) the spin and the CoM (``ibs_force.track``)."""

from __future__ import annotations

import math

from ibs_force.cli.errors import UserError


def _check_args(args):
    """Every option, before any work: fps, the CoM, the outputs' paths and kinds."""
    from pathlib import Path

    from ibs_force.cli.common import _floats
    from ibs_force.outputs import check_output_paths
    from ibs_force.tracking.table import TABLE_SUFFIXES

    if not (math.isfinite(args.fps) and args.fps > 0):
        raise UserError(f"--fps must be a positive number of frames per second, got {args.fps:g}")
    if not Path(args.frames).is_dir():
        raise UserError(f"{args.frames}: not a folder of frames")
    if args.depth is not None and not Path(args.depth).is_dir():
        raise UserError(f"--depth {args.depth}: not a folder of depth images")
    if args.table is not None and not args.table.lower().endswith(TABLE_SUFFIXES):
        raise UserError(f"--table {args.table}: a table is .csv or .parquet")
    if args.plot is not None and not args.plot.lower().endswith(".png"):
        raise UserError(f"--plot {args.plot}: the figure is a .png")
    check_output_paths((("--table", args.table), ("--plot", args.plot)), [args.camera])
    return _floats(args.com, 3, "--com") if args.com else None


def cmd_track(args) -> int:
    from ibs_force.cli.common import print_json, thruster_from_args
    from ibs_force.outputs import write_all
    from ibs_force.tracking import track

    com = _check_args(args)
    res = track(args.frames, args.camera, args.fps, depth=args.depth, thruster=thruster_from_args(args), com=com)
    outputs = {}
    if args.table is not None:
        from ibs_force.tracking.table import table_bytes

        outputs[args.table] = table_bytes(res.table, args.table)
    if args.plot is not None:
        from ibs_force.tracking.plot import track_figure_png

        outputs[args.plot] = track_figure_png(res)
    write_all(outputs)
    if args.json:
        print_json(res.summary)
    else:
        _print_summary(res.summary)
    return 0


def _print_summary(s: dict) -> None:
    from ibs_force.cli.console import console

    con = console()
    J = s["impulse_Ns"]
    con.print(f"{s['frames']} frames at {s['fps']:g} fps, {len(s['rejected'])} left out")
    con.print(f"impulse J = [{J[0]: .6e}, {J[1]: .6e}, {J[2]: .6e}] N s  +- {s['impulse_err_Ns']:.2e} (1 sigma)")
    if "angular_impulse_Nms" in s:
        L = s["angular_impulse_Nms"]
        con.print(
            f"angular impulse L = [{L[0]: .6e}, {L[1]: .6e}, {L[2]: .6e}] N m s  +- "
            f"{s['angular_impulse_err_Nms']:.2e} (1 sigma)"
        )
    if "com_T_m" in s:
        c = s["com_T_m"]
        con.print(f"CoM at the first frame [{c[0]:.4f}, {c[1]:.4f}, {c[2]:.4f}] m  +- {s['com_err_m']:.2e} m")
    if "spin_rate_rad_s" in s:
        a = s["spin_axis_T"]
        con.print(f"spin {s['spin_rate_rad_s']:.6f} rad/s about [{a[0]:.5f}, {a[1]:.5f}, {a[2]:.5f}] (T)")
    for r in s["rejected"]:
        con.print(f"  frame {r['frame']} left out: {r['reason']}")
    for w in s["warnings"]:
        con.print(f"warning: {w}")


def add_parser(sub) -> None:
    from ibs_force.cli.common import add_beam_options

    p = sub.add_parser("track", help="a run of frames: smoothed force, impulse, frames left out, spin and CoM")
    p.add_argument("frames", help="folder of the frames (PNG or TIFF, in name order)")
    p.add_argument("--camera", required=True, help="camera file (JSON)")
    p.add_argument("--fps", type=float, required=True, help="frames per second")
    p.add_argument("--depth", default=None, metavar="DIR", help="folder of depth images, one per frame (.npy or .png)")
    p.add_argument("--com", default=None, help="the CoM in T, metres: x,y,z (instead of the depth images')")
    p.add_argument("--json", action="store_true", help="one JSON object on stdout: the summary")
    p.add_argument("--table", default=None, metavar="FILE", help="per-frame table: .csv or .parquet")
    p.add_argument("--plot", default=None, metavar="PNG", help="figure of the force over time")
    add_beam_options(p)
    p.set_defaults(func=cmd_track)
