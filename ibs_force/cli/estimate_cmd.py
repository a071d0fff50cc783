"""``ibs-force estimate``: the force on the target an image shows, for one image or a
stream of frames. Runs on the core install (no extra)."""

from __future__ import annotations

import math
import sys

import numpy as np

from ibs_force.cli.common import print_json
from ibs_force.cli.errors import UserError

#: exit status of ``estimate`` when the image holds no meaningful answer (noise, no target)
EXIT_NO_ANSWER = 3
NO_ANSWER_FLAGS = ("noise_only",)


def _check_numbers(args):
    """The beam (conical), ``--com`` and ``--threshold``: (thruster, com (3,) m in T or None)."""
    from ibs_force.cli.common import _floats, thruster_from_args
    from ibs_force.estimator.validators import check_conical

    th = thruster_from_args(args)
    check_conical(th)
    com = _floats(args.com, 3, "--com") if args.com else None
    if com is not None and com[2] <= 0:
        raise UserError(f"--com must lie ahead of the beam's apex (z_T > 0), got {args.com}")
    if args.threshold is not None and not (math.isfinite(args.threshold) and args.threshold > 0):
        raise UserError(f"--threshold must lie between 0 and the image's full scale, got {args.threshold:g}")
    return th, com


def _check_sources(args, many: bool) -> None:
    """What goes with one image or with a stream: ``--overlay``, ``--format``, ``--depth``,
    ``--range``; the overlay's path."""
    from ibs_force.outputs import check_output_path

    if many and args.overlay is not None:
        raise UserError("--overlay draws one image: give one image, not a stream of frames")
    if args.format is not None and not many:
        raise UserError(
            "--format is for a stream of frames (several images, a folder or a video); one image prints --json"
        )
    if args.overlay is not None:
        check_output_path(args.overlay, "--overlay", inputs=(*args.image, args.camera, args.depth))
    if args.depth is not None and args.range is not None:
        raise UserError("--depth and --range are two sources of the target's depth: give one")
    if args.range is not None and not (math.isfinite(args.range) and args.range > 0):
        raise UserError(f"--range must be a positive distance in metres, got {args.range:g}")
    if args.depth is not None and many:
        raise UserError("--depth belongs to one image: give one image with it (a stream takes --range)")


def _camera(args):
    """The camera file; one away from the apex needs ``--depth`` or ``--range``."""
    from ibs_force.estimator.camera import load_camera

    cam = load_camera(args.camera)
    if not cam.at_apex and args.depth is None and args.range is None:
        raise UserError(
            f"camera file {args.camera} places the camera away from the beam's apex "
            f"(t_T_cam = {', '.join(f'{v:g}' for v in cam.t_T_cam)} m): give its depth image "
            "(--depth FILE) or the target's range (--range R)"
        )
    return cam


def cmd_estimate(args) -> int:
    from ibs_force.cli import stream

    th, com = _check_numbers(args)
    many = stream.is_stream(args.image)
    _check_sources(args, many)
    cam = _camera(args)
    if many:
        return _estimate_stream(args, cam, th, com)
    img, est, compiled_now = _estimate_one(args, cam, th, com)
    if args.overlay is not None:
        from ibs_force.cli.overlay import overlay_png
        from ibs_force.outputs import atomic_write

        atomic_write(args.overlay, overlay_png(img, est, cam, th))
    if args.json:
        print_json(est.to_dict())
        for w in est.warnings:
            print(f"warning: {w}", file=sys.stderr)
    else:
        print_estimate(est, compiled_now)
    return EXIT_NO_ANSWER if any(f in NO_ANSWER_FLAGS for f in est.quality.flags) else 0


def _estimate_one(args, cam, th, com):
    """One image (and its depth image): (image, ``Estimate``, whether this estimate
    compiled kernels)."""
    from ibs_force.estimator.estimate import data_full_scale, estimate
    from ibs_force.estimator.io import read_image
    from ibs_force.estimator.precompile import kernels_compiled

    depth_m = None
    if args.depth is not None:
        from ibs_force.estimator.io import read_depth
        from ibs_force.estimator.validators import check_depth_image

        depth_m = check_depth_image(read_depth(args.depth), cam, name=f"depth image {args.depth}")
    img = read_image(args.image[0])
    if args.threshold is not None:
        full = data_full_scale(img)
        if not args.threshold < full:
            raise UserError(
                f"--threshold must lie between 0 and the image's full scale ({full:g}), got {args.threshold:g}"
            )
    compiled_before = kernels_compiled()  # this estimate's compiling, not the process's (``main`` in-process)
    est = estimate(
        img, cam, thruster=th, com=com, threshold=args.threshold, cut=not args.no_cut, depth=depth_m, range_m=args.range
    )
    return img, est, kernels_compiled() > compiled_before


def print_estimate(est, compiled_now: bool) -> None:
    """The estimate for a person: force and its error, torque, image quality, times, warnings."""
    from ibs_force.cli.console import console

    con = console()
    F = est.force_N
    con.print(f"force  F = [{F[0]: .6e}, {F[1]: .6e}, {F[2]: .6e}] N  (frame T)")
    con.print(
        f"        +- {est.force_err_N:.2e} N per component "
        f"(1 sigma, {100 * est.force_err_N / max(np.linalg.norm(F), 1e-300):.3f} % of |F|)"
        if np.any(F)
        else f"        +- {est.force_err_N:.2e} N per component (1 sigma)"
    )
    if est.quality.force_err_calib_N is not None:
        con.print(f"        of which the calibration's uncertainty: {est.quality.force_err_calib_N:.2e} N")
    else:
        con.print("        (the camera file states no calibration uncertainty, K_std: the error leaves it out)")
    if est.torque_Nm is not None:
        T = est.torque_Nm
        con.print(f"torque T = [{T[0]: .6e}, {T[1]: .6e}, {T[2]: .6e}] N m  (about the CoM)")
    q = est.quality
    con.print(
        f"contours: {est.n_contours}   edge blur: sigma {q.psf_sigma_px:.2f} px   "
        f"space: {100 * q.background:.1f} % of full scale   noise: {100 * q.noise:.2f} %"
    )
    con.print("time: " + ", ".join(f"{k} {v:.2f} ms" for k, v in est.timings_ms.items()))
    if compiled_now:
        con.print(
            "      (these times include compiling the kernels for this image type, cached now: "
            "`ibs-force compile` does it ahead)"
        )
    for w in est.warnings:
        con.print(f"[bold yellow]warning:[/bold yellow] {w}")


def _estimate_stream(args, cam, th, com) -> int:
    """estimate on many frames: one record per frame on stdout (JSON lines or CSV), a
    progress bar on a terminal, a summary line on stderr; status 2 if no frame could be
    estimated."""
    from ibs_force.cli import stream
    from ibs_force.cli.console import progress

    sources = stream.expand_sources(args.image)
    writer = stream.Writer(sys.stdout, args.format or "jsonl")
    with progress("frames", stream.frame_count(sources)) as advance:
        done, bad = stream.run_stream(
            stream.iter_frames(sources),
            cam,
            th,
            com,
            not args.no_cut,
            args.threshold,
            writer,
            progress=advance,
            range_m=args.range,
        )
    if done == 0:
        raise UserError(f'no frame could be estimated ({bad} refused: see their records\' "error")')
    if bad:
        print(f"warning: {bad} of {done + bad} frames refused (their records say why)", file=sys.stderr)
    return 0


def add_parser(sub) -> None:
    from ibs_force.cli.common import add_beam_options

    p = sub.add_parser("estimate", help="force on the target an image shows")
    p.add_argument(
        "image",
        nargs="+",
        help="the camera's image (PNG, TIFF, ...: 8 or 16 bits, float, grey or "
        "colour); several images, a folder of them or a video make a stream: one record per frame",
    )
    p.add_argument("--camera", required=True, help="camera file (JSON)")
    p.add_argument("--com", default=None, help="CoM in T, metres, for the torque: x,y,z")
    p.add_argument("--threshold", type=float, default=None, help="grey level of the target (default: automatic)")
    p.add_argument("--no-cut", action="store_true", help="count ions outside the cone at alpha0 too")
    p.add_argument("--overlay", default=None, help="PNG with the contour and the beam's rings drawn on the image")
    p.add_argument("--json", action="store_true", help="one JSON object on stdout (warnings on stderr)")
    p.add_argument(
        "--format",
        choices=("jsonl", "csv"),
        default=None,
        help="a stream's records: JSON lines (default) or CSV with a header",
    )
    p.add_argument(
        "--depth",
        default=None,
        metavar="FILE",
        help="a camera away from the apex: its depth image, registered to the image (.npy metres "
        "or 16-bit PNG millimetres; 0 or NaN: no return)",
    )
    p.add_argument(
        "--range",
        type=float,
        default=None,
        metavar="R",
        help="a camera away from the apex without depth: the target's distance along the optical "
        "axis, metres (the outline taken on that plane; its error stated)",
    )
    add_beam_options(p)
    p.set_defaults(func=cmd_estimate)
