"""``ibs-force render``: a target through a camera, written as a PNG (and a camera file,
a depth image)."""

from __future__ import annotations

import math

from ibs_force.cli.errors import UserError


def check_render_outputs(args) -> None:
    """The output paths (``--out``, ``--camera-out``, ``--depth-out``): each writable, none
    an input, no two the same file, a depth image's suffix known."""
    from ibs_force.outputs import check_output_paths

    outs = (("--out", args.out), ("--camera-out", args.camera_out), ("--depth-out", args.depth_out))
    check_output_paths(outs, [p for p in (args.camera, args.target) if p])
    if args.depth_out is not None and not args.depth_out.lower().endswith((".npy", ".png")):
        raise UserError(f"--depth-out {args.depth_out}: a depth image is .npy (metres) or .png (16-bit millimetres)")


def render_camera(args, th, pose, c_T):
    """The camera to render through: ``--camera``'s file, ``--camera-offset``'s (``c_T``,
    metres in T, or None) square validation camera, or one from ``--size``, ``--fov``,
    ``--aspect``, ``--principal``."""
    from ibs_force.cli.image_cmds import _size
    from ibs_force.estimator.camera import load_camera

    if args.camera and c_T is not None:
        raise UserError("--camera-offset places a camera of its own: give it or --camera, not both")
    if args.camera:
        return load_camera(args.camera)
    w, h = _size(args.size)
    if c_T is not None:
        from ibs_force.study import offset_camera

        if w != h or args.fov is not None or args.principal or args.aspect != 1.0:
            raise UserError(
                "--camera-offset makes a square validation camera: leave out --fov, --aspect, "
                "--principal and give --size NxN (or write a camera file and use --camera)"
            )
        try:
            return offset_camera(w, th.alpha0_deg, c_T, pose.com_T)
        except ValueError as exc:  # its own placement, or the field of view it needs (``camera.FOV_MAX_DEG``)
            raise UserError(f"--camera-offset {args.camera_offset}: {exc}") from None
    return _fov_camera(args, w, h, th)


def _fov_camera(args, w: int, h: int, th):
    """A pinhole camera of w x h px from ``--fov`` (default: the validation camera's view
    of the cut cone), ``--aspect`` and ``--principal``."""
    from ibs_force.cli.common import _floats
    from ibs_force.estimator.camera import camera_from_fov
    from ibs_force.study import validation_camera

    if args.fov is None:
        try:
            base = validation_camera(w, th.alpha0_deg)
        except ValueError as exc:
            why = f"the default field of view, the cut cone's at alpha0 = {th.alpha0_deg:g} degrees: {exc}"
            raise UserError(f"{why} (give --fov)") from None
        fov = 2 * math.degrees(math.atan(w / 2 / base.K[0, 0]))
    else:
        fov = args.fov
    if not (math.isfinite(args.aspect) and 0.1 <= args.aspect <= 10):
        raise UserError(f"--aspect (fy / fx) must lie between 0.1 and 10, got {args.aspect}")
    off = _floats(args.principal, 2, "--principal") if args.principal is not None else (0.0, 0.0)
    try:
        return camera_from_fov(w, h, fov, aspect=args.aspect, principal_offset_px=off)
    except ValueError as exc:  # the camera's own limits (field of view: ``camera.FOV_MAX_DEG``)
        aspect = f" with --aspect {args.aspect:g}" if args.aspect != 1.0 else ""
        raise UserError(f"--fov {fov:g}{aspect}: {exc}") from None


def cmd_render(args) -> int:
    from ibs_force.cli.common import (
        _check_int,
        camera_offset_from_args,
        depth_sensor_from_args,
        sensor_from_args,
        target_from_args,
        thruster_from_args,
    )
    from ibs_force.cli.image_cmds import lighting_from_args
    from ibs_force.estimator.camera import camera_bytes
    from ibs_force.outputs import depth_bytes, png_bytes, write_all
    from ibs_force.render.images import render_target

    if not args.quiet:
        from ibs_force.cli.errors import check_stdout

        check_stdout()  # it says what it wrote there: refused before writing anything
    check_render_outputs(args)
    _check_int(args.supersample, 1, 8, "--supersample")
    th = thruster_from_args(args)
    lighting, sensor = lighting_from_args(args), sensor_from_args(args)
    depth = depth_sensor_from_args(args) if args.depth_out is not None else None
    if depth is None and (args.depth_noise or args.depth_step):
        raise UserError("--depth-noise and --depth-step shape the depth image: add --depth-out FILE")
    c_T = camera_offset_from_args(args)
    target, pose = target_from_args(args)
    cam = render_camera(args, th, pose, c_T)
    img = render_target(target, pose, cam, supersample=args.supersample, lighting=lighting, sensor=sensor, depth=depth)
    if depth is not None:
        img, depth_m = img
    outputs = {args.out: png_bytes(img, args.out)}
    if args.camera_out is not None:
        outputs[args.camera_out] = camera_bytes(cam)
    if depth is not None:
        outputs[args.depth_out] = depth_bytes(depth_m, args.depth_out)
    F = _truth_force(args, th, target, pose) if args.truth else None  # before any file: it may fail
    write_all(outputs)
    if not args.quiet:
        _print_written(args, cam, F)
    return 0


def _truth_force(args, th, target, pose):
    """``--truth``: method 1's force (3,) N in T, or a UserError naming the target if it is
    not finite."""
    import numpy as np

    from ibs_force.render.targets import method1

    F = method1(th, target, pose).force_N
    if not np.all(np.isfinite(F)):
        raise UserError(f"--truth: method 1's force on {args.target} at this pose is not finite (NaN or infinity)")
    return F


def _print_written(args, cam, F) -> None:
    """What was written; with ``--truth``, method 1's force ``F`` (3,) N."""
    from ibs_force.cli.console import console

    con = console()
    con.print(
        f"wrote {args.out} ({cam.width} x {cam.height}, {args.bits}-bit)"
        + (f", {args.camera_out}" if args.camera_out else "")
        + (f", depth {args.depth_out}" if args.depth_out else "")
    )
    if F is not None:
        con.print(f"mesh truth (method 1): F = [{F[0]: .6e}, {F[1]: .6e}, {F[2]: .6e}] N")


def add_parser(sub) -> None:
    from ibs_force.cli.common import add_beam_options, add_depth_options, add_target_options
    from ibs_force.cli.image_cmds import add_lighting_options
    from ibs_force.estimator.camera import FOV_MAX_DEG

    p = sub.add_parser("render", help="render a target through a camera: PNG and camera file")
    add_target_options(p)
    p.add_argument("--size", default="1024x1024", help="WxH pixels (default 1024x1024)")
    p.add_argument(
        "--fov",
        type=float,
        default=None,
        help=f"horizontal field of view, degrees, at most {FOV_MAX_DEG:g} (default: the cut cone with a 15 %% margin)",
    )
    p.add_argument("--aspect", type=float, default=1.0, help="fy / fx (non-square pixels)")
    p.add_argument("--principal", default=None, help="principal point offset from the centre, px: dx,dy")
    p.add_argument("--camera", default=None, help="render through this camera file instead")
    p.add_argument("--out", required=True, help="PNG to write")
    p.add_argument("--camera-out", default=None, help="camera file (JSON) to write beside it")
    p.add_argument("--truth", action="store_true", help="also print the mesh-truth force")
    p.add_argument("--quiet", action="store_true", help="print nothing")
    p.add_argument(
        "--depth-out",
        default=None,
        metavar="FILE",
        help="also write the registered depth image: .npy (metres, NaN: no return) or .png (16-bit mm)",
    )
    add_lighting_options(p)
    add_depth_options(p)
    add_beam_options(p)
    p.set_defaults(func=cmd_render)
