"""``ibs-force render-sequence``: a target tumbling free of torque, rendered frame by frame
with its truth table (``ibs_force.tracking.sequence``)."""

from __future__ import annotations

import math

from ibs_force.cli.errors import UserError


def _check_args(args):
    """Every option, before any work: (initial CoM (3,), angles (3,), body rates (3,),
    drift (3,), box extents (3,), camera offset or None, glint frames)."""
    from pathlib import Path

    from ibs_force.cli.common import _check_int, _floats, camera_offset_from_args
    from ibs_force.tracking.sequence import check_exposure, checked_glints
    from ibs_force.tracking.table import TABLE_SUFFIXES

    _check_int(args.frames, 1, 100000, "--frames")
    if not (math.isfinite(args.fps) and args.fps > 0):
        raise UserError(f"--fps must be a positive number of frames per second, got {args.fps:g}")
    if not args.table.lower().endswith(TABLE_SUFFIXES) or Path(args.table).name != args.table:
        raise UserError(f"--table {args.table}: a file name (in --out) ending in .csv or .parquet")
    out = Path(args.out)
    if out.exists() and (not out.is_dir() or any(out.iterdir())):
        raise UserError(f"--out {out}: exists and is not an empty folder")
    if not out.parent.is_dir():
        raise UserError(f"--out {out}: its folder {out.parent} does not exist")
    vals = [_floats(getattr(args, k), 3, f"--{k.replace('_', '-')}") for k in ("com", "angles", "omega", "velocity")]
    ext = _floats(args.extents, 3, "--extents")
    if vals[0][2] <= 0 or min(ext) <= 0:
        raise UserError("--com must lie ahead of the apex (z > 0) and --extents be positive")
    try:
        glints = checked_glints(args.glint or [], args.frames)
    except ValueError as exc:
        raise UserError(f"--glint: {exc}") from None
    try:
        check_exposure(args.exposure, args.fps)
    except ValueError as exc:
        raise UserError(f"--exposure: {exc}") from None
    return (*vals, ext, camera_offset_from_args(args), glints)


def _sensors(args, off):
    """The options' (lighting, sensor, depth sensor or None): a depth image with
    ``--depth`` or a camera away from the apex (``off``)."""
    from ibs_force.cli.common import _check_int, depth_sensor_from_args, sensor_from_args
    from ibs_force.cli.image_cmds import lighting_from_args

    _check_int(args.supersample, 1, 8, "--supersample")
    lighting, sensor = lighting_from_args(args), sensor_from_args(args)
    if not (args.depth or off is not None):
        if args.depth_noise or args.depth_step:
            raise UserError("--depth-noise and --depth-step shape the depth image: add --depth")
        return lighting, sensor, None
    return lighting, sensor, depth_sensor_from_args(args)


def _inertia(args, target):
    """``--inertia``'s principal moments as a diagonal tensor in M, else the mesh's."""
    import numpy as np

    from ibs_force.cli.common import _floats
    from ibs_force.tracking.motion import inertia_of

    if args.inertia is not None:
        I_M = _floats(args.inertia, 3, "--inertia")
        if min(I_M) <= 0 or max(I_M) > min(I_M[0] + I_M[1], I_M[1] + I_M[2], I_M[0] + I_M[2]):
            raise UserError(f"--inertia {args.inertia}: principal moments are positive, none above the others' sum")
        return np.diag(I_M)
    try:
        return inertia_of(target)
    except ValueError as exc:
        raise UserError(f"{exc} (--inertia A,B,C)") from None


def cmd_render_sequence(args) -> int:
    from pathlib import Path

    from ibs_force.cli.common import thruster_from_args
    from ibs_force.cli.console import progress
    from ibs_force.cli.image_cmds import _size
    from ibs_force.estimator.frames import R_T_from_M_krylov
    from ibs_force.outputs import write_all
    from ibs_force.study import offset_camera, validation_camera
    from ibs_force.tracking.motion import Tumble
    from ibs_force.tracking.sequence import box_target, render_sequence, sequence_files

    com, angles, omega, vel, ext, off, glints = _check_args(args)
    w, h = _size(args.size)
    if w != h:
        raise UserError("--size must be square (NxN): the validation cameras are")
    th = thruster_from_args(args)
    lighting, sensor, depth = _sensors(args, off)
    if args.target == "box":
        target = box_target(ext)
    else:
        from ibs_force.cli.truth import resolve_target

        target, _ = resolve_target(args.target, None, com, angles)
    try:
        cam = validation_camera(w, th.alpha0_deg) if off is None else offset_camera(w, th.alpha0_deg, off, com)
    except ValueError as exc:  # its own placement, or the field of view it needs
        raise UserError(f"--camera-offset {args.camera_offset}: {exc}") from None
    motion = Tumble(_inertia(args, target), R_T_from_M_krylov(*angles), omega, com, vel)
    kw = dict(thruster=th, sensor=sensor, depth=depth, lighting=lighting, glints=glints)
    with progress("frames", args.frames) as advance:
        seq = render_sequence(
            target, motion, cam, args.frames, args.fps, progress=advance, supersample=args.supersample,
            exposure_s=args.exposure, **kw,
        )  # fmt: skip
    files = sequence_files(seq, args.out, args.table)
    for p in {Path(f).parent for f in files}:
        p.mkdir(parents=True, exist_ok=True)
    write_all(files)
    if not args.quiet:
        print(
            f"wrote {args.frames} frames{_smear_note(seq.truth)}{' and depth images' if depth else ''}, "
            f"camera.json and {args.table} in {args.out}"
        )
    return 0


def _smear_note(truth: dict) -> str:
    """What the summary line says of a smeared run's sub-frames (empty for none)."""
    if "subframes" not in truth:
        return ""
    lo, hi = int(truth["subframes"].min()), int(truth["subframes"].max())
    n = f"{lo}" if lo == hi else f"{lo}-{hi}"
    return f" (each the mean of {n} sub-frames over its {truth['exposure_s'][0]:g} s exposure)"


def add_parser(sub) -> None:
    from ibs_force.cli.common import add_beam_options, add_depth_options
    from ibs_force.cli.image_cmds import add_lighting_options

    p = sub.add_parser("render-sequence", help="render a target tumbling free of torque: frames, depth, truth table")
    p.add_argument("--out", required=True, help="folder to write (new or empty): frames/, depth/, camera.json, table")
    p.add_argument("--frames", type=int, default=30, help="number of frames (default 30)")
    p.add_argument("--fps", type=float, default=10.0, help="frames per second (default 10)")
    p.add_argument("--target", default="box", help="box (default), cylinder, sphere or a closed mesh file (metres)")
    p.add_argument("--extents", default="1.4,0.9,0.5", help="the box's edges, metres: a,b,c")
    p.add_argument("--com", default="0.1,0.05,7", help="the CoM at t = 0 in T, metres: x,y,z")
    p.add_argument("--angles", default="20,30,10", help="Krylov angles at t = 0, degrees")
    p.add_argument("--omega", default="0.3,0.2,0.5", help="body rates at t = 0, rad/s, frame M")
    p.add_argument("--velocity", default="0,0,0", help="the CoM's drift in T, m/s")
    p.add_argument(
        "--inertia",
        default=None,
        metavar="A,B,C",
        help="principal moments of inertia along x_M, y_M, z_M, any unit; without it, the mesh's at uniform density",
    )
    p.add_argument("--size", default="512x512", help="NxN pixels (default 512x512)")
    p.add_argument(
        "--depth",
        action="store_true",
        help="write a depth image per frame (depth/*.npy; always with --camera-offset)",
    )
    p.add_argument(
        "--exposure",
        type=float,
        default=0.0,
        metavar="SECONDS",
        help="exposure from each frame's time, up to 1 / fps: the body's motion smears the frame, "
        "the truth is at mid-exposure (default 0)",
    )
    p.add_argument("--glint", type=int, action="append", metavar="K", help="put a glint into frame K (repeatable)")
    p.add_argument("--table", default="truth.csv", help="the truth table's name in --out: .csv or .parquet")
    p.add_argument("--quiet", action="store_true", help="print nothing")
    add_lighting_options(p)
    add_depth_options(p)
    add_beam_options(p)
    p.set_defaults(func=cmd_render_sequence)
