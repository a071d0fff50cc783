"""Subcommands on images: render, estimate, validate."""
from __future__ import annotations

import math
import os
import sys

import numpy as np

from ibs_force.cli.common import print_json
from ibs_force.cli.errors import UserError


def _size(text: str) -> tuple:
    try:
        w, h = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise UserError(f"--size takes WxH in pixels, got {text!r}") from None
    if w < 16 or h < 16 or w > 8192 or h > 8192:
        raise UserError(f"--size must lie between 16x16 and 8192x8192, got {text!r}")
    return w, h


def lighting_from_args(args):
    from ibs_force.render.images import Lighting
    from ibs_force.cli.common import _floats

    kw = {"mode": args.lighting}
    if args.lighting != "sun" and (args.sun or args.ambient is not None):
        raise UserError("--sun and --ambient shade a sunlit target: add --lighting sun")
    if args.sun:
        kw["sun_dir_T"] = _floats(args.sun, 3, "--sun")
    if args.ambient is not None:
        kw["ambient"] = args.ambient
    try:
        return Lighting(**kw)
    except ValueError as exc:
        raise UserError(str(exc)) from None


def add_lighting_options(p) -> None:
    """Lighting and sensor options (render, validate)."""
    from ibs_force.cli.common import add_sensor_options

    p.add_argument("--lighting", choices=("uniform", "sun"), default="uniform",
                   help="uniform grey target (default), or Lambert shading under a sun")
    p.add_argument("--sun", default=None, help="direction the sunlight travels, frame T: x,y,z")
    p.add_argument("--ambient", type=float, default=None, help="dark side's level, fraction of the lit level")
    p.add_argument("--supersample", type=int, default=4, help="render at N times the resolution (default 4)")
    add_sensor_options(p)


def cmd_render(args) -> int:
    import math

    from ibs_force.estimator.camera import camera_bytes, camera_from_fov, load_camera, validation_camera
    from ibs_force.cli.common import _check_int, _floats, console, sensor_from_args, target_from_args, thruster_from_args
    from ibs_force.estimator.io import check_output_path, png_bytes, write_all
    from ibs_force.render.images import render_target

    from ibs_force.cli.common import camera_offset_from_args, depth_sensor_from_args
    from ibs_force.estimator.io import depth_bytes

    inputs = [p for p in (args.camera, args.target) if p]
    outs = [(o, v) for o, v in (("--out", args.out), ("--camera-out", args.camera_out), ("--depth-out", args.depth_out))
            if v is not None]
    for opt, path in outs:
        check_output_path(path, opt, inputs)
    for i, (o1, p1) in enumerate(outs):
        for o2, p2 in outs[i + 1:]:
            if os.path.abspath(p1) == os.path.abspath(p2):
                raise UserError(f"{o1} and {o2} name the same file")
    if args.depth_out is not None and not args.depth_out.lower().endswith((".npy", ".png")):
        raise UserError(f"--depth-out {args.depth_out}: a depth image is .npy (metres) or .png (16-bit millimetres)")
    _check_int(args.supersample, 1, 8, "--supersample")
    th = thruster_from_args(args)
    lighting, sensor = lighting_from_args(args), sensor_from_args(args)
    depth = depth_sensor_from_args(args) if args.depth_out is not None else None
    if depth is None and (args.depth_noise or args.depth_step):
        raise UserError("--depth-noise and --depth-step shape the depth image: add --depth-out FILE")
    c_T = camera_offset_from_args(args)
    target, pose = target_from_args(args)
    if args.camera and c_T is not None:
        raise UserError("--camera-offset places a camera of its own: give it or --camera, not both")
    if args.camera:
        cam = load_camera(args.camera)
    elif c_T is not None:
        from ibs_force.estimator.camera import offset_camera

        w, h = _size(args.size)
        if w != h or args.fov is not None or args.principal or args.aspect != 1.0:
            raise UserError("--camera-offset makes a square validation camera: leave out --fov, --aspect, "
                            "--principal and give --size NxN (or write a camera file and use --camera)")
        cam = offset_camera(w, th.alpha0_deg, c_T, pose.com_T)
    else:
        w, h = _size(args.size)
        if args.fov is None:
            base = validation_camera(w, th.alpha0_deg)
            fov = 2 * math.degrees(math.atan(w / 2 / base.K[0, 0]))
        else:
            fov = args.fov
        if not (math.isfinite(args.aspect) and 0.1 <= args.aspect <= 10):
            raise UserError(f"--aspect (fy / fx) must lie between 0.1 and 10, got {args.aspect}")
        off = _floats(args.principal, 2, "--principal") if args.principal else (0.0, 0.0)
        cam = camera_from_fov(w, h, fov, aspect=args.aspect, principal_offset_px=off)
    img = render_target(target, pose, cam, supersample=args.supersample, lighting=lighting, sensor=sensor, depth=depth)
    if depth is not None:
        img, depth_m = img
    outputs = {args.out: png_bytes(img, args.out)}
    if args.camera_out is not None:
        outputs[args.camera_out] = camera_bytes(cam)
    if depth is not None:
        outputs[args.depth_out] = depth_bytes(depth_m, args.depth_out)
    write_all(outputs)
    if not args.quiet:
        con = console()
        con.print(f"wrote {args.out} ({cam.width} x {cam.height}, {args.bits}-bit)"
                  + (f", {args.camera_out}" if args.camera_out else "")
                  + (f", depth {args.depth_out}" if args.depth_out else ""))
        if args.truth:
            from ibs_force.render.targets import method1

            F = method1(th, target, pose).force_N
            con.print(f"mesh truth (method 1): F = [{F[0]: .6e}, {F[1]: .6e}, {F[2]: .6e}] N")
    return 0


#: exit status of ``estimate`` when the image holds no meaningful answer (noise, no target)
EXIT_NO_ANSWER = 3
NO_ANSWER_FLAGS = ("noise_only",)


def cmd_estimate(args) -> int:
    from ibs_force.estimator.camera import load_camera
    from ibs_force.estimator.estimate import check_conical, data_full_scale, estimate_force
    from ibs_force.estimator.io import atomic_write, check_output_path, read_image
    from ibs_force.cli.common import _floats, console, thruster_from_args

    th = thruster_from_args(args)
    check_conical(th)
    from ibs_force.cli import stream

    com = _floats(args.com, 3, "--com") if args.com else None
    if com is not None and com[2] <= 0:
        raise UserError(f"--com must lie ahead of the beam's apex (z_T > 0), got {args.com}")
    if args.threshold is not None and not (math.isfinite(args.threshold) and args.threshold > 0):
        raise UserError(f"--threshold must lie between 0 and the image's full scale, got {args.threshold:g}")
    many = stream.is_stream(args.image)
    if many and args.overlay is not None:
        raise UserError("--overlay draws one image: give one image, not a stream of frames")
    if args.format is not None and not many:
        raise UserError("--format is for a stream of frames (several images, a folder or a video); "
                        "one image prints --json")
    if args.overlay is not None:
        check_output_path(args.overlay, "--overlay", inputs=(*args.image, args.camera, args.depth))
    if args.depth is not None and args.range is not None:
        raise UserError("--depth and --range are two sources of the target's depth: give one")
    if args.range is not None and not (math.isfinite(args.range) and args.range > 0):
        raise UserError(f"--range must be a positive distance in metres, got {args.range:g}")
    if args.depth is not None and many:
        raise UserError("--depth belongs to one image: give one image with it (a stream takes --range)")
    cam = load_camera(args.camera)
    if not cam.at_apex and args.depth is None and args.range is None:
        raise UserError(f"camera file {args.camera} places the camera away from the beam's apex "
                        f"(t_T_cam = {', '.join(f'{v:g}' for v in cam.t_T_cam)} m): give its depth image "
                        "(--depth FILE) or the target's range (--range R)")
    if many:
        return _estimate_stream(args, cam, th, com)
    depth_m = None
    if args.depth is not None:
        from ibs_force.estimator.io import read_depth
        from ibs_force.estimator.offset import check_depth_image

        depth_m = check_depth_image(read_depth(args.depth), cam, name=f"depth image {args.depth}")
    img = read_image(args.image[0])
    if args.threshold is not None:
        full = data_full_scale(img)
        if not args.threshold < full:
            raise UserError(f"--threshold must lie between 0 and the image's full scale ({full:g}), "
                            f"got {args.threshold:g}")
    from ibs_force.estimator.precompile import kernels_compiled

    compiled_before = kernels_compiled()  # this estimate's compiling, not the process's (``main`` in-process)
    est = estimate_force(img, cam, th, com_T=com, threshold=args.threshold, cut=not args.no_cut,
                         depth_m=depth_m, range_m=args.range)
    compiled_now = kernels_compiled() > compiled_before
    if args.overlay is not None:
        from ibs_force.cli.overlay import overlay_png

        atomic_write(args.overlay, overlay_png(img, est, cam, th))
    if args.json:
        print_json(est.to_dict())
        for w in est.warnings:
            print(f"warning: {w}", file=sys.stderr)
    else:
        con = console()
        F = est.force_N
        con.print(f"force  F = [{F[0]: .6e}, {F[1]: .6e}, {F[2]: .6e}] N  (frame T)")
        con.print(f"        +- {est.force_err_N:.2e} N per component (1 sigma, {100 * est.force_err_N / max(np.linalg.norm(F), 1e-300):.3f} % of |F|)"
                  if np.any(F) else f"        +- {est.force_err_N:.2e} N per component (1 sigma)")
        if est.quality.force_err_calib_N is not None:
            con.print(f"        of which the calibration's uncertainty: {est.quality.force_err_calib_N:.2e} N")
        else:
            con.print("        (the camera file states no calibration uncertainty, K_std: the error leaves it out)")
        if est.torque_Nm is not None:
            T = est.torque_Nm
            con.print(f"torque T = [{T[0]: .6e}, {T[1]: .6e}, {T[2]: .6e}] N m  (about the CoM)")
        q = est.quality
        con.print(f"contours: {est.n_contours}   edge blur: sigma {q.psf_sigma_px:.2f} px   "
                  f"space: {100 * q.background:.1f} % of full scale   noise: {100 * q.noise:.2f} %")
        con.print("time: " + ", ".join(f"{k} {v:.2f} ms" for k, v in est.timings_ms.items()))
        if compiled_now:
            con.print("      (these times include compiling the kernels for this image type, cached now: "
                      "`ibs-force compile` does it ahead)")
        for w in est.warnings:
            con.print(f"[bold yellow]warning:[/bold yellow] {w}")
    return EXIT_NO_ANSWER if any(f in NO_ANSWER_FLAGS for f in est.quality.flags) else 0


#: PSF sigmas, px, of ``validate --plot``'s second panel
PLOT_PSF_PX = (0.0, 0.5, 1.0, 1.5, 2.0)


def _estimate_stream(args, cam, th, com) -> int:
    """estimate on many frames: one record per frame on stdout (JSON lines or CSV), a
    progress bar on a terminal, a summary line on stderr; status 2 if no frame could be
    estimated."""
    from rich.progress import Progress

    from ibs_force.cli import stream
    from ibs_force.cli.common import console

    sources = stream.expand_sources(args.image)
    writer = stream.Writer(sys.stdout, args.format or "jsonl")
    with Progress(console=console(stderr=True), transient=True, disable=not sys.stderr.isatty()) as prog:
        task = prog.add_task("frames", total=stream.frame_count(sources))
        done, bad = stream.run_stream(stream.iter_frames(sources), cam, th, com, not args.no_cut, args.threshold,
                                      writer, progress=lambda: prog.advance(task), range_m=args.range)
    if done == 0:
        raise UserError(f"no frame could be estimated ({bad} refused: see their records' \"error\")")
    if bad:
        print(f"warning: {bad} of {done + bad} frames refused (their records say why)", file=sys.stderr)
    return 0


def cmd_validate(args) -> int:
    from rich.progress import Progress

    from dataclasses import replace

    from ibs_force.tolerances import (FORCE_REL_IMAGE_1024, FORCE_REL_OFFSET_DEPTH, FORCE_REL_OFFSET_DEPTH_NOISE,
                                      FORCE_REL_PSF15)
    from ibs_force.cli.common import (_check_int, camera_offset_from_args, console, depth_sensor_from_args,
                                      sensor_from_args, thruster_from_args)
    from ibs_force.cli.validate import PLOT_OFFSETS_M, errors_png, offsets_png, validate
    from ibs_force.estimator.io import atomic_write, check_output_path

    th = thruster_from_args(args)
    if args.size < 64 or args.size > 4096:
        raise UserError("--size must lie between 64 and 4096 pixels")
    c_T = camera_offset_from_args(args)
    if c_T is None and (args.range_only or args.depth_noise or args.depth_step):
        raise UserError("--range-only, --depth-noise and --depth-step are for a camera away from the apex: "
                        "add --camera-offset X,Y,Z")
    depth = depth_sensor_from_args(args)
    modes = ("range",) if args.range_only else ("depth",)
    sizes = [args.size]
    if args.plot is not None and c_T is None:
        sizes = sorted({256, 512, 1024, 2048, args.size})
    lighting = lighting_from_args(args)
    sensor = sensor_from_args(args)
    if args.plot is not None:
        check_output_path(args.plot, "--plot")
    _check_int(args.supersample, 1, 8, "--supersample")
    psfs = PLOT_PSF_PX if args.plot is not None and c_T is None else ()
    # the plot's lateral offsets, less the one the main rows already have
    lateral = c_T is not None and c_T[1] == 0 and c_T[2] == 0
    offsets = [o for o in PLOT_OFFSETS_M if not (lateral and o == c_T[0])] if args.plot is not None and c_T is not None else []
    with Progress(console=console(stderr=True), transient=True, disable=not sys.stderr.isatty()) as prog:
        task = prog.add_task("rendering and estimating", total=27 * (len(sizes) + len(psfs) + len(offsets)))
        tick = lambda: prog.advance(task)  # noqa: E731
        rows = validate(th, sizes, args.supersample, lighting, sensor, progress=tick, camera_offset=c_T, depth=depth,
                        modes=("depth", "range") if args.plot is not None and c_T is not None else modes)
        psf_rows = []
        for psf in psfs:
            psf_rows += validate(th, [args.size], args.supersample, lighting, replace(sensor, psf_sigma_px=psf),
                                 progress=tick, psf_sigma_px=psf)
        off_rows = []
        for o in offsets:
            off_rows += validate(th, [args.size], args.supersample, lighting, sensor, progress=tick,
                                 camera_offset=(o, 0.0, 0.0), depth=depth, modes=("depth", "range"))
    if args.plot is not None:
        goal = FORCE_REL_OFFSET_DEPTH_NOISE if (args.depth_noise or args.depth_step) else FORCE_REL_OFFSET_DEPTH
        atomic_write(args.plot, offsets_png(rows + off_rows, goal) if c_T is not None
                     else errors_png(rows, psf_rows, FORCE_REL_IMAGE_1024, FORCE_REL_PSF15))
    main_rows = [r for r in rows if r["size_px"] == args.size and r["mode"] in modes + ("apex",)]
    if args.json:
        keys = ("target", "case", "size_px", "psf_sigma_px", "camera_offset_m", "mode", "force_N", "rel_error",
                "force_err_N", "naive_rel_error", "warnings")
        every = rows + psf_rows + off_rows if args.plot is not None else main_rows
        print_json({"cases": [{k: r[k] for k in keys} for r in every]})
        return 0
    from rich.table import Table

    where = "at the apex" if c_T is None else (f"at {', '.join(f'{v:g}' for v in c_T)} m in T, "
                                                 + ("one range" if args.range_only else "depth image"))
    t = Table(title=f"Image ({args.size} x {args.size} px, camera {where}) against mesh truth, N (frame T)")
    cols = ["target", "case", "image fx", "image fy", "image fz", "method 1 fz", "error, % of |F|", "stated 1-sigma, %"]
    if c_T is None:
        cols.append("Otsu + findContours, %")
    for col in cols + ["warnings"]:
        t.add_column(col, justify="right")
    for r in main_rows:
        Fi, F1 = r["force_N"]["image"], r["force_N"]["method1"]
        cells = [r["target"], str(r["case"]), *(f"{v: .4e}" for v in Fi), f"{F1[2]: .4e}", f"{100 * r['rel_error']:.5f}",
                 f"{100 * r['force_err_N'] / max(np.linalg.norm(F1), 1e-300):.5f}" if np.any(F1) else "-"]
        if c_T is None:
            cells.append(f"{100 * r['naive_rel_error']:.4f}")
        t.add_row(*cells, str(len(r["warnings"])))
    con = console()
    con.print(t)
    worst = max(r["rel_error"] for r in main_rows)
    if c_T is None:
        con.print(f"largest error: {worst:.2e} of |F| (goal at 1024 px: {FORCE_REL_IMAGE_1024:g})")
    else:
        con.print(f"largest error: {worst:.2e} of |F|" + ("" if args.range_only else
                  f" (goal with a noise-free depth image: {FORCE_REL_OFFSET_DEPTH:g})"))
    if args.plot is not None:
        con.print(f"wrote {args.plot}")
    return 0


def add_parsers(sub) -> None:
    from ibs_force.cli.common import add_beam_options, add_depth_options, add_target_options

    p = sub.add_parser("render", help="render a target through a camera: PNG and camera file")
    add_target_options(p)
    p.add_argument("--size", default="1024x1024", help="WxH pixels (default 1024x1024)")
    p.add_argument("--fov", type=float, default=None,
                   help="horizontal field of view, degrees (default: the cut cone with a 15 %% margin)")
    p.add_argument("--aspect", type=float, default=1.0, help="fy / fx (non-square pixels)")
    p.add_argument("--principal", default=None, help="principal point offset from the centre, px: dx,dy")
    p.add_argument("--camera", default=None, help="render through this camera file instead")
    p.add_argument("--out", required=True, help="PNG to write")
    p.add_argument("--camera-out", default=None, help="camera file (JSON) to write beside it")
    p.add_argument("--truth", action="store_true", help="also print the mesh-truth force")
    p.add_argument("--quiet", action="store_true", help="print nothing")
    p.add_argument("--depth-out", default=None, metavar="FILE",
                   help="also write the registered depth image: .npy (metres, NaN: no return) or .png (16-bit mm)")
    add_lighting_options(p)
    add_depth_options(p)
    add_beam_options(p)
    p.set_defaults(func=cmd_render)

    p = sub.add_parser("estimate", help="force on the target an image shows")
    p.add_argument("image", nargs="+", help="the camera's image (PNG, TIFF, ...: 8 or 16 bits, float, grey or "
                   "colour); several images, a folder of them or a video make a stream: one record per frame")
    p.add_argument("--camera", required=True, help="camera file (JSON)")
    p.add_argument("--com", default=None, help="CoM in T, metres, for the torque: x,y,z")
    p.add_argument("--threshold", type=float, default=None, help="grey level of the target (default: automatic)")
    p.add_argument("--no-cut", action="store_true", help="count ions outside the cone at alpha0 too")
    p.add_argument("--overlay", default=None, help="PNG with the contour and the beam's rings drawn on the image")
    p.add_argument("--json", action="store_true", help="one JSON object on stdout (warnings on stderr)")
    p.add_argument("--format", choices=("jsonl", "csv"), default=None,
                   help="a stream's records: JSON lines (default) or CSV with a header")
    p.add_argument("--depth", default=None, metavar="FILE",
                   help="a camera away from the apex: its depth image, registered to the image (.npy metres "
                   "or 16-bit PNG millimetres; 0 or NaN: no return)")
    p.add_argument("--range", type=float, default=None, metavar="R",
                   help="a camera away from the apex without depth: the target's distance along the optical "
                   "axis, metres (the outline taken on that plane; its error stated)")
    add_beam_options(p)
    p.set_defaults(func=cmd_estimate)

    p = sub.add_parser("validate", help="the study's 27 cases rendered, estimated, compared with mesh truth")
    p.add_argument("--size", type=int, default=1024, help="image size, px (default 1024)")
    p.add_argument("--plot", default=None, metavar="PNG",
                   help="PNG: error against image size (256 to 2048 px) and against the PSF's sigma (0 to 2 px); "
                   "with --camera-offset, against the lateral offset (0 to 1.5 m), depth and range modes")
    p.add_argument("--json", action="store_true", help="one JSON object on stdout (warnings on stderr)")
    p.add_argument("--range-only", action="store_true",
                   help="with --camera-offset: estimate from one range (the CoM's) instead of the depth image")
    add_lighting_options(p)
    add_depth_options(p)
    add_beam_options(p)
    p.set_defaults(func=cmd_validate)
