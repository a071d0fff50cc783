"""``ibs-force validate``: the study's 27 cases rendered, estimated and compared with mesh
truth; a table, ``--json``, a figure (``--plot``) and a Markdown page (``--report``)."""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from ibs_force.cli.common import print_json
from ibs_force.cli.errors import UserError

#: PSF sigmas, px, of ``validate --plot``'s second panel
PLOT_PSF_PX = (0.0, 0.5, 1.0, 1.5, 2.0)

#: the keys of a row in ``--json``
JSON_KEYS = (
    "target",
    "case",
    "size_px",
    "psf_sigma_px",
    "camera_offset_m",
    "mode",
    "force_N",
    "rel_error",
    "force_err_N",
    "naive_rel_error",
    "warnings",
)


@dataclass
class Plan:
    """What one ``validate`` run renders: the main rows (``sizes`` x 27 cases in ``modes``)
    and, for ``--plot``, the PSF sigmas (px) and the lateral camera offsets (m) beside them."""

    th: object
    c_T: tuple | None  # the camera's centre, metres in T (None: at the apex)
    depth: object  # DepthSensor
    lighting: object
    sensor: object
    modes: tuple  # the main rows' modes
    sizes: list
    psfs: tuple
    offsets: list


def plan_validate(args) -> Plan:
    """The options checked (output paths included, before any work) into a ``Plan``."""
    from ibs_force.cli.common import (
        _check_int,
        camera_offset_from_args,
        depth_sensor_from_args,
        sensor_from_args,
        thruster_from_args,
    )
    from ibs_force.cli.image_cmds import lighting_from_args
    from ibs_force.cli.validate import PLOT_OFFSETS_M
    from ibs_force.outputs import check_output_paths

    th = thruster_from_args(args)
    if args.size < 64 or args.size > 4096:
        raise UserError("--size must lie between 64 and 4096 pixels")
    c_T = camera_offset_from_args(args)
    if c_T is None and (args.range_only or args.depth_noise or args.depth_step):
        raise UserError(
            "--range-only, --depth-noise and --depth-step are for a camera away from the apex: "
            "add --camera-offset X,Y,Z"
        )
    depth = depth_sensor_from_args(args)
    plot = args.plot is not None
    sizes = sorted({256, 512, 1024, 2048, args.size}) if plot and c_T is None else [args.size]
    lighting, sensor = lighting_from_args(args), sensor_from_args(args)
    check_output_paths((("--plot", args.plot), ("--report", args.report)))
    _check_int(args.supersample, 1, 8, "--supersample")
    lateral = c_T is not None and c_T[1] == 0 and c_T[2] == 0  # the plot's offsets, less the main rows' one
    offsets = [o for o in PLOT_OFFSETS_M if not (lateral and o == c_T[0])] if plot and c_T is not None else []
    return Plan(
        th=th,
        c_T=c_T,
        depth=depth,
        lighting=lighting,
        sensor=sensor,
        modes=("range",) if args.range_only else ("depth",),
        sizes=sizes,
        psfs=PLOT_PSF_PX if plot and c_T is None else (),
        offsets=offsets,
    )


def run_plan(args, plan: Plan) -> tuple[list, list, list]:
    """Render, estimate, compare: (rows, the PSF rows, the offset rows), with a progress bar."""
    from ibs_force.cli.console import progress
    from ibs_force.cli.validate import validate

    th, ss = plan.th, args.supersample
    total = 27 * (len(plan.sizes) + len(plan.psfs) + len(plan.offsets))
    with progress("rendering and estimating", total) as tick:
        modes = ("depth", "range") if args.plot is not None and plan.c_T is not None else plan.modes
        rows = validate(
            th,
            plan.sizes,
            ss,
            plan.lighting,
            plan.sensor,
            progress=tick,
            camera_offset=plan.c_T,
            depth=plan.depth,
            modes=modes,
        )
        psf_rows = []
        for psf in plan.psfs:
            sensor = replace(plan.sensor, psf_sigma_px=psf)
            psf_rows += validate(th, [args.size], ss, plan.lighting, sensor, progress=tick, psf_sigma_px=psf)
        off_rows = []
        for o in plan.offsets:
            off_rows += validate(
                th,
                [args.size],
                ss,
                plan.lighting,
                plan.sensor,
                progress=tick,
                camera_offset=(o, 0.0, 0.0),
                depth=plan.depth,
                modes=("depth", "range"),
            )
    return rows, psf_rows, off_rows


def goal(args, plan: Plan) -> tuple[str, str, float | None, bool]:
    """The tolerance the run's largest error is held to: (what it is, its name in
    ``ibs_force.tolerances``, its value or None, whether this run is one it applies to)."""
    from ibs_force import tolerances as tol

    if plan.c_T is None:
        return "goal at 1024 px", "FORCE_REL_IMAGE_1024", tol.FORCE_REL_IMAGE_1024, args.size == 1024
    if args.range_only:
        return "no goal with one range", "", None, False
    at_1024 = args.size == 1024
    if args.depth_noise or args.depth_step:  # its goal: 1 cm noise quantised to 1 mm at most
        small = args.depth_noise <= 0.01 and args.depth_step <= 0.001
        return (
            "goal at 1024 px with up to 1 cm depth noise in 1 mm steps",
            "FORCE_REL_OFFSET_DEPTH_NOISE",
            tol.FORCE_REL_OFFSET_DEPTH_NOISE,
            at_1024 and small,
        )
    return (
        "goal at 1024 px with a noise-free depth image",
        "FORCE_REL_OFFSET_DEPTH",
        tol.FORCE_REL_OFFSET_DEPTH,
        at_1024,
    )


def plot_png(args, plan: Plan, rows, psf_rows, off_rows) -> bytes:
    """``--plot``'s figure: errors against the offset, or against the size and the PSF."""
    from ibs_force.cli.validate import errors_png, offsets_png
    from ibs_force.tolerances import (
        FORCE_REL_IMAGE_1024,
        FORCE_REL_OFFSET_DEPTH,
        FORCE_REL_OFFSET_DEPTH_NOISE,
        FORCE_REL_PSF15,
    )

    if plan.c_T is not None:
        limit = FORCE_REL_OFFSET_DEPTH_NOISE if (args.depth_noise or args.depth_step) else FORCE_REL_OFFSET_DEPTH
        return offsets_png(rows + off_rows, limit)
    return errors_png(rows, psf_rows, FORCE_REL_IMAGE_1024, FORCE_REL_PSF15)


def camera_words(args, plan: Plan) -> str:
    """Where the camera is, for a title."""
    if plan.c_T is None:
        return "at the apex"
    return f"at {', '.join(f'{v:g}' for v in plan.c_T)} m in T, " + ("one range" if args.range_only else "depth image")


def cmd_honesty(args) -> int:
    """``validate --honesty N``: N random scenes of ``--seed`` (``ibs_force.honesty``), how the
    stated error holds over them: a summary, ``--json``, ``--plot`` and ``--report``. With
    ``--range-only``: N scenes whose camera is away from the apex, each given one range."""
    from ibs_force.cli.common import SEED_MAX, _check_int, thruster_from_args
    from ibs_force.cli.console import progress
    from ibs_force.honesty.page import honesty_page, honesty_png
    from ibs_force.honesty.report import confident_wrong, reproducer, summarize
    from ibs_force.honesty.run import run_honesty
    from ibs_force.outputs import check_output_paths, write_all

    _check_int(args.honesty, 1, 10000, "--honesty")
    _check_int(args.seed, 0, SEED_MAX, "--seed")
    _check_int(args.supersample, 1, 8, "--supersample")
    if not 64 <= args.size <= 4096:
        raise UserError("--size must lie between 64 and 4096 pixels")
    if args.camera_offset is not None:
        raise UserError("--honesty draws each scene's camera itself: drop --camera-offset")
    th = thruster_from_args(args)
    check_output_paths((("--plot", args.plot), ("--report", args.report)))
    with progress("random scenes", args.honesty) as tick:
        rows = run_honesty(
            args.honesty, args.seed, th, args.size, args.supersample, progress=tick, range_only=args.range_only
        )
    summary = summarize(rows)
    outputs = {}
    if args.plot is not None:
        outputs[args.plot] = honesty_png(rows)
    if args.report is not None:
        from ibs_force.cli.stamp import provenance

        title = f"{args.honesty} scenes of seed {args.seed}, {args.size} x {args.size} px" + (
            ", each camera away from the apex given one range" if args.range_only else ""
        )
        outputs[args.report] = honesty_page(provenance(args.argv), title, summary, rows, args.supersample).encode()
    write_all(outputs)
    wrong = [{"index": r["index"], "reproducer": reproducer(r, args.supersample)} for r in confident_wrong(rows)]
    if args.json:
        print_json({"summary": summary, "confident_wrong": wrong, "scenes": rows})
        return 0
    print_honesty(args, summary, wrong)
    return 0


def print_honesty(args, summary: dict, wrong: list) -> None:
    """The honesty run's summary for a person: the goals (``honesty.page.goal_rows``), the
    confident wrong answers' reproducers and how often each flag fired."""
    from ibs_force.cli.console import console
    from ibs_force.honesty.page import goal_rows

    con, s = console(), summary
    within = ", ".join(f"{k} {100 * v:.1f} %" for k, v in s["within"].items() if v is not None)
    how = ", cameras away from the apex given one range" if args.range_only else ""
    con.print(
        f"{s['scenes']} scenes of seed {args.seed} at {args.size} px{how}, {s['failed']} refused by the estimator"
    )
    con.print(f"true error within the stated 1-sigma times: {within or '-'}")
    for figure, value, goal_text, met in goal_rows(s):
        con.print(f"{figure}: {value} (goal {goal_text}: {met})")
    con.print(
        f"confident wrong against exact method 3 on the mesh's projection: {s['confident_wrong_silhouette']}; "
        f"truth uncertain (not judged): {s['truth_uncertain']}"
    )
    for w in wrong:
        con.print(f'  scene {w["index"]}: python -c "{w["reproducer"]}"')
    for name, v in s["flags"].items():
        con.print(f"flag {name}: {v['fired']} scenes")
    for path in (args.plot, args.report):
        if path is not None:
            con.print(f"wrote {path}")


def cmd_validate(args) -> int:
    if args.size is None:
        args.size = 512 if args.honesty is not None else 1024
    if args.honesty is not None:
        return cmd_honesty(args)
    plan = plan_validate(args)
    rows, psf_rows, off_rows = run_plan(args, plan)
    main_rows = [r for r in rows if r["size_px"] == args.size and r["mode"] in plan.modes + ("apex",)]
    every = rows + psf_rows + off_rows if args.plot is not None else main_rows
    outputs = {}
    if args.plot is not None:
        outputs[args.plot] = plot_png(args, plan, rows, psf_rows, off_rows)
    if args.report is not None:
        from ibs_force.cli.pages import validation_page
        from ibs_force.cli.stamp import provenance

        title = f"{args.size} x {args.size} px, camera {camera_words(args, plan)}"
        outputs[args.report] = validation_page(
            provenance(args.argv), title, main_rows, every, goal(args, plan)
        ).encode()
    if outputs:
        from ibs_force.outputs import write_all

        write_all(outputs)
    if args.json:
        print_json({"cases": [{k: r[k] for k in JSON_KEYS} for r in every]})
        return 0
    print_table(args, plan, main_rows)
    return 0


def print_table(args, plan: Plan, main_rows: list) -> None:
    """The main rows against mesh truth for a person, the largest error and its goal."""
    from ibs_force.cli.console import console, table

    t = table(
        f"Image ({args.size} x {args.size} px, camera {camera_words(args, plan)}) against mesh truth, N (frame T)"
    )
    cols = ["target", "case", "image fx", "image fy", "image fz", "method 1 fz", "error, % of |F|", "stated 1-sigma, %"]
    if plan.c_T is None:
        cols.append("Otsu + findContours, %")
    for col in cols + ["warnings"]:
        t.add_column(col, justify="right")
    for r in main_rows:
        Fi, F1 = r["force_N"]["image"], r["force_N"]["method1"]
        cells = [
            r["target"],
            str(r["case"]),
            *(f"{v: .4e}" for v in Fi),
            f"{F1[2]: .4e}",
            f"{100 * r['rel_error']:.5f}",
            f"{100 * r['force_err_N'] / max(np.linalg.norm(F1), 1e-300):.5f}" if np.any(F1) else "-",
        ]
        if plan.c_T is None:
            cells.append(f"{100 * r['naive_rel_error']:.4f}")
        t.add_row(*cells, str(len(r["warnings"])))
    con = console()
    con.print(t)
    worst = max(r["rel_error"] for r in main_rows)
    if plan.c_T is None:
        from ibs_force.tolerances import FORCE_REL_IMAGE_1024

        con.print(f"largest error: {worst:.2e} of |F| (goal at 1024 px: {FORCE_REL_IMAGE_1024:g})")
    else:
        from ibs_force.tolerances import FORCE_REL_OFFSET_DEPTH

        con.print(
            f"largest error: {worst:.2e} of |F|"
            + ("" if args.range_only else f" (goal with a noise-free depth image: {FORCE_REL_OFFSET_DEPTH:g})")
        )
    for path in (args.plot, args.report):
        if path is not None:
            con.print(f"wrote {path}")


def add_parser(sub) -> None:
    from ibs_force.cli.common import add_beam_options, add_depth_options
    from ibs_force.cli.image_cmds import add_lighting_options

    p = sub.add_parser("validate", help="the study's 27 cases rendered, estimated, compared with mesh truth")
    p.add_argument("--size", type=int, default=None, help="image size, px (default 1024; 512 with --honesty)")
    p.add_argument(
        "--plot",
        default=None,
        metavar="PNG",
        help="PNG: error against image size (256 to 2048 px) and against the PSF's sigma (0 to 2 px); "
        "with --camera-offset, against the lateral offset (0 to 1.5 m), depth and range modes",
    )
    p.add_argument(
        "--report",
        default=None,
        metavar="MD",
        help="Markdown page of this run (e.g. docs/validation.md): its date, commit, machine and command, "
        "every case's error against mesh truth, the stated error, the naive baseline, the worst case and its goal",
    )
    p.add_argument("--json", action="store_true", help="one JSON object on stdout (warnings on stderr)")
    p.add_argument(
        "--honesty",
        type=int,
        default=None,
        metavar="N",
        help="instead of the study's cases: N random composite scenes drawn from --seed (their own lighting, "
        "sensor and camera; the image options are not used), how the stated error holds over them; "
        "--size defaults to 512 here",
    )
    p.add_argument(
        "--range-only",
        action="store_true",
        help="with --camera-offset: estimate from one range (the CoM's) instead of the depth image; "
        "with --honesty: N scenes whose camera is away from the apex, each given one range",
    )
    add_lighting_options(p)
    add_depth_options(p)
    add_beam_options(p)
    p.set_defaults(func=cmd_validate)
