"""``ibs-force estimate``: the force on the target an image shows, for one image or a
stream of frames. Runs on the core install (no extra)."""

from __future__ import annotations

import math
import sys

import numpy as np

from ibs_force.cli.common import json_text
from ibs_force.cli.errors import UserError

#: exit status of ``estimate`` when the image holds no meaningful answer (noise, no target),
#: or when some frames of a stream hold none (refused, never read, or noise)
EXIT_NO_ANSWER = 3
EXIT_STATUSES = (
    "exit status: 0 an answer (for a stream: every frame's); 2 refused, nothing written (a stream: an input "
    "missing, a video that does not open, whose first frame cannot be read or is not the camera's size, or no "
    "frame that could be estimated); 3 no meaningful answer: the image is noise only (a stream: some frames are "
    "noise only, refused or declared by their video but never read: see the records and the warnings on stderr)"
)


def check_threshold_option(threshold, full_scale: float) -> None:
    """``--threshold`` against an image's full scale (``validators.check_threshold``; the
    image's from ``estimate.data_full_scale``, or infinity before any image is read): a
    UserError naming the option, for one image and every frame of a stream alike."""
    from ibs_force.estimator.validators import check_threshold

    try:
        check_threshold(threshold, full_scale)
    except ValueError as exc:
        if math.isinf(full_scale):  # before any image: the lower bound, or not a number
            raise UserError(f"--threshold must lie between 0 and the image's full scale, got {threshold:g}") from None
        raise UserError(f"--{exc}") from None  # its message opens with "threshold must lie"


def checked_gray(img, cam, what: str, threshold) -> np.ndarray:
    """An image read (array) as ``estimate`` takes it (``validators.check_image``: grey, the
    camera's size, every pixel a number) and ``--threshold`` within its full scale: the
    grey image (h, w), or a UserError naming ``what`` ("image a.png")."""
    from ibs_force.cli.stream import named
    from ibs_force.estimator.estimate import data_full_scale
    from ibs_force.estimator.validators import check_image

    try:
        gray = check_image(img, cam)
    except ValueError as exc:
        raise UserError(named(exc, what)) from None
    check_threshold_option(threshold, data_full_scale(gray))
    return gray


def _check_numbers(args):
    """The beam (conical), ``--com`` and ``--threshold`` (a positive number: an image's full
    scale bounds it, ``checked_gray``): (thruster, com (3,) m in T or None)."""
    from ibs_force.cli.common import com_from_args, thruster_from_args
    from ibs_force.estimator.validators import check_conical

    th = thruster_from_args(args)
    check_conical(th)
    com = com_from_args(args.com)
    check_threshold_option(args.threshold, math.inf)
    return th, com


def _check_sources(args, many: bool) -> None:
    """What goes with one image or with a stream: ``--overlay``, ``--format``, ``--depth``,
    ``--range``; the overlay's path."""
    from ibs_force.outputs import check_output_path

    if many and args.overlay is not None:
        raise UserError("--overlay draws one image: give one image, not a stream of frames")
    if args.roi and not many:
        raise UserError("--roi tracks a region of interest over a stream: give several images, a folder or a video")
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
    if args.depth is not None:
        from pathlib import Path

        folder = Path(args.depth).is_dir()
        if many and not folder:
            raise UserError(
                "--depth FILE belongs to one image: a stream takes a folder of depth images (--depth DIR) or --range"
            )
        if folder and not many:
            raise UserError(f"--depth {args.depth} is a folder: it goes with a stream of images (several, a folder)")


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
    from ibs_force.cli.errors import check_stdout

    check_stdout()  # the answer goes there: refused before any work or any file written
    th, com = _check_numbers(args)
    many = stream.is_stream(args.image)
    _check_sources(args, many)
    cam = _camera(args)
    if many:
        return _estimate_stream(args, cam, th, com)
    img, est, compiled_now = _estimate_one(args, cam, th, com)
    text = json_text(est.to_dict()) if args.json else None  # an answer that cannot be printed writes no overlay
    if args.overlay is not None:
        from ibs_force.cli.overlay import overlay_png
        from ibs_force.outputs import atomic_write

        atomic_write(args.overlay, overlay_png(img, est, cam, th))
    if args.json:
        from ibs_force.cli.errors import write_stdout

        write_stdout(text)
        for w in est.warnings:
            print(f"warning: {w}", file=sys.stderr)
    else:
        print_estimate(est, compiled_now)
    return EXIT_NO_ANSWER if any(f in stream.NO_ANSWER_FLAGS for f in est.quality.flags) else 0


def _estimate_one(args, cam, th, com):
    """One image (and its depth image): (image as read, ``Estimate``, whether this estimate
    compiled kernels)."""
    from ibs_force.cli.stream import read_image_quietly
    from ibs_force.estimator.estimate import estimate
    from ibs_force.estimator.precompile import kernels_compiled

    depth_m = None
    if args.depth is not None:
        from ibs_force.estimator.io import read_depth
        from ibs_force.estimator.validators import check_depth_image

        depth_m = check_depth_image(read_depth(args.depth), cam, name=f"depth image {args.depth}")
    img = read_image_quietly(args.image[0])
    if isinstance(img, Exception):
        raise UserError(str(img))
    gray = checked_gray(img, cam, f"image {args.image[0]}", args.threshold)
    compiled_before = kernels_compiled()  # this estimate's compiling, not the process's (``main`` in-process)
    cut = not args.no_cut
    est = estimate(
        gray, cam, thruster=th, com=com, threshold=args.threshold, cut=cut, depth=depth_m, range_m=args.range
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
    progress bar on a terminal, what went wrong summed up on stderr (``EXIT_STATUSES``)."""
    from ibs_force.cli import stream
    from ibs_force.cli.console import progress

    sources = stream.expand_sources(args.image)
    declared = stream.probe_videos(sources, cam)
    frames = stream.Frames(sources, declared)
    writer = stream.Writer(None, args.format or "jsonl")
    depths = None if args.depth is None else stream.depth_frames(args.depth, sources)
    with progress("frames", stream.frame_total(sources, declared)) as advance:
        done, refused = stream.run_stream(
            frames,
            cam,
            th,
            com,
            not args.no_cut,
            args.threshold,
            writer,
            progress=advance,
            range_m=args.range,
            depths=depths,
            roi=args.roi,
        )
    total = done + refused
    lines = []
    if refused:
        lines.append(f"{refused} of {total} frames refused (their records say why)")
    for src, n, want in frames.missing:
        lines.append(
            f"video {src} ended after {n} of the {want} frames it declares: {want - n} could not be read "
            "(the file is cut short or damaged)"
        )
    if writer.no_answer:
        lines.append(f"{writer.no_answer} of {total} frames hold no meaningful answer (flag noise_only)")
    for line in lines:
        print(f"warning: {line}", file=sys.stderr)
    return EXIT_NO_ANSWER if lines else 0


def add_parser(sub) -> None:
    from ibs_force.cli.common import add_beam_options

    p = sub.add_parser("estimate", help="force on the target an image shows", epilog=EXIT_STATUSES)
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
        "or 16-bit PNG millimetres; 0 or NaN: no return); with a stream, a folder of them, matched to "
        "the images by name, else by order",
    )
    p.add_argument(
        "--range",
        type=float,
        default=None,
        metavar="R",
        help="a camera away from the apex without depth: the target's distance along the optical "
        "axis, metres (the outline taken on that plane; its error stated)",
    )
    p.add_argument(
        "--roi",
        action="store_true",
        help="a stream on a big sensor: each frame estimated on a region around the last one's target, "
        "with the last full frame's levels of space (the whole frame again periodically, and when the target "
        "nears the region's border)",
    )
    add_beam_options(p)
    p.set_defaults(func=cmd_estimate)
