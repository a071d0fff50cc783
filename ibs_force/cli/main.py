"""The ``ibs-force`` command. Each subcommand imports what it needs when it runs."""

from __future__ import annotations

import sys

from ibs_force.cli.common import (
    add_beam_options,
    add_target_options,
    console,
    print_json,
    target_from_args,
    thruster_from_args,
)
from ibs_force.cli.errors import UserError


# --- paper ----------------------------------------------------------------------------
def cmd_paper(args) -> int:
    import numpy as np

    from ibs_force.cli import paper
    from ibs_force.cli.report import paper_tables

    if not 1 <= args.rings <= 1000 or (args.sectors is not None and not 1 <= args.sectors <= 2000):
        raise UserError("--rings must lie between 1 and 1000 and --sectors between 1 and 2000")
    th = thruster_from_args(args)
    m1_th = None
    if args.te is not None:
        if not (args.te > 0 and np.isfinite(args.te)):
            raise UserError(f"--te must be a positive number of eV, got {args.te}")
        m1_th = th.with_(model="selfsimilar", Te_eV=args.te)
    cut = not args.no_cut
    if args.convergence:
        case = paper.default_convergence_case()
        ref, rows = paper.convergence(th, case, cut=cut)
        if args.json:
            print_json(
                {
                    "target": case.target,
                    "case": case.case,
                    "method3_exact": ref.tolist(),
                    "rows": [{"rings": I, "sectors": 2 * I, "force_N": F.tolist(), "rel_error": e} for I, F, e in rows],
                }
            )
        else:
            from ibs_force.cli.report import convergence_tables

            convergence_tables(console(), case, ref, rows)
        return 0
    from ibs_force.cli.console import progress

    with progress("27 cases", 27) as advance:
        results = paper.compute_all(
            th,
            progress=advance,
            rings=args.rings,
            sectors=args.sectors,
            cut=cut,
            method1_thruster=m1_th,
        )
    if args.json:
        print_json({"cases": [r.to_json() for r in results]})
    else:
        paper_tables(console(), results, th, args.rings, args.sectors or 2 * args.rings, cut, args.te)
    return 0


# --- truth ----------------------------------------------------------------------------
def cmd_truth(args) -> int:
    import numpy as np

    from ibs_force.cli.truth import truth

    if args.te is not None and not (args.te > 0 and np.isfinite(args.te)):
        raise UserError(f"--te must be a positive number of eV, got {args.te}")
    th = thruster_from_args(args, **({"model": "selfsimilar", "Te_eV": args.te} if args.te is not None else {}))
    target, pose = target_from_args(args)
    study = args.target in ("cylinder", "sphere")
    out = truth(th, target, pose, cut=not args.no_cut, what=args.target if study else f"mesh {args.target}")
    if args.json:
        print_json(out)
    else:
        con = console()
        con.print(
            f"{out['target']} at B = {out['com_m']} m, angles {out['angles_deg']} deg "
            f"({out['model']} beam, {'cut at alpha0' if out['cut'] else 'no cut'})"
        )
        for k in ("method1", "method3_exact"):
            f, t = out["force_N"][k], out["torque_Nm"][k]
            con.print(
                f"  {k:14s} F = [{f[0]: .6e}, {f[1]: .6e}, {f[2]: .6e}] N   "
                f"T = [{t[0]: .6e}, {t[1]: .6e}, {t[2]: .6e}] N m"
            )
    warn = facet_warning(out)
    if warn:
        print(f"warning: {warn}", file=sys.stderr)
    return 0


def facet_warning(out: dict):
    """A sentence when ``truth``'s faceted outline may matter beyond method 1's own
    accuracy (FORCE_REL_CONVERGED of |F|), else None."""
    import numpy as np

    from ibs_force.tolerances import FORCE_REL_CONVERGED

    normF = float(np.linalg.norm(out["force_N"]["method1"]))
    if normF == 0 or out["facet_err_N"] <= FORCE_REL_CONVERGED * normF:
        return None
    return (
        f"the mesh's outline is faceted (its faces turn by up to {out['facet_max_turn_deg']:.1f} degrees there): "
        f"if it stands for a curved body, the force may be off by up to {100 * out['facet_err_N'] / normF:.2g} % "
        f"of |F| (more than method 1's {FORCE_REL_CONVERGED:g}); give a finer mesh"
    )


# --- bench ----------------------------------------------------------------------------
def cmd_bench(args) -> int:
    from ibs_force.cli import bench

    if not 1 <= args.repeat <= 100000:
        raise UserError(f"--repeat must lie between 1 and 100000, got {args.repeat}")
    if args.report is not None:
        from ibs_force.outputs import check_output_path

        check_output_path(args.report, "--report")
    out = bench.run_bench(repeat=args.repeat, quick=args.quick)
    if args.sweep:
        out.update(bench.bench_sweep())
        out["_rows"] = out["_rows"] + bench.SWEEP_ROWS
    if args.report is not None:
        from ibs_force.cli.pages import performance_page
        from ibs_force.cli.stamp import provenance
        from ibs_force.outputs import atomic_write

        atomic_write(args.report, performance_page(provenance(args.argv), out, bench.RATIOS).encode())
    if args.json:
        print_json({k: v for k, v in out.items() if not k.startswith("_")})
    else:
        from ibs_force.cli.report import bench_report

        bench_report(console(), out)
        if args.report is not None:
            console().print(f"wrote {args.report}")
    return 0


# --- compile --------------------------------------------------------------------------
def cmd_compile(args) -> int:
    from ibs_force.estimator.contour import KERNEL_IMAGE_TYPES
    from ibs_force.estimator.precompile import compile_kernels

    types = KERNEL_IMAGE_TYPES if args.types is None else [t.strip() for t in args.types.split(",") if t.strip()]
    try:
        out = compile_kernels(types, offset=not args.no_offset)
    except ValueError as exc:  # the types: checked there
        raise UserError(f"--types {args.types!r}: {exc} (comma-separated)") from None
    if args.json:
        print_json({"seconds": out})
    else:
        for k, v in out.items():
            print(f"{k:8s} {v:6.1f} s" + ("  (camera beside the apex, depth image)" if k == "offset" else ""))
    return 0


def build_parser():
    from ibs_force.cli.errors import OneLineParser

    ap = OneLineParser(
        prog="ibs-force",
        description=(
            "Force of an ion beam shepherd's plume on a space-debris target, from its central "
            "projection (Fokov & Khoroshylov, 2016)."
        ),
    )
    from ibs_force import __version__

    ap.add_argument("--version", action="version", version=f"ibs-force {__version__}")
    sub = ap.add_subparsers(dest="command", required=True, parser_class=OneLineParser)

    p = sub.add_parser("paper", help="reproduce the study's tables (methods 1, 2, 3)")
    p.add_argument("--rings", type=int, default=20, help="I, rings of the grid method 3 (default 20)")
    p.add_argument("--sectors", type=int, default=None, help="J, sectors (default 2I)")
    p.add_argument(
        "--te",
        type=float,
        default=None,
        metavar="EV",
        help="electron temperature: methods 1 and 2 then use the self-similar beam (Table 8)",
    )
    p.add_argument("--no-cut", action="store_true", help="count ions outside the cone at alpha0 too")
    p.add_argument("--convergence", action="store_true", help="Tables 7 and 9: error against I, sphere case 11")
    p.add_argument("--json", action="store_true", help="one JSON object on stdout")
    add_beam_options(p)
    p.set_defaults(func=cmd_paper)

    p = sub.add_parser("truth", help="mesh truth (method 1) and exact method 3 for any target at any pose")
    add_target_options(p)
    p.add_argument("--te", type=float, default=None, metavar="EV", help="self-similar beam at this Te (method 1)")
    p.add_argument("--no-cut", action="store_true", help="count ions outside the cone at alpha0 too")
    p.add_argument("--json", action="store_true", help="one JSON object on stdout")
    add_beam_options(p)
    p.set_defaults(func=cmd_truth)

    p = sub.add_parser("bench", help="benchmarks (ratios against baselines of the same run)")
    p.add_argument("--json", action="store_true", help="one JSON object on stdout")
    p.add_argument("--repeat", type=int, default=200, help="repetitions of the fast timings")
    p.add_argument("--quick", action="store_true", help="fewer repetitions")
    p.add_argument("--sweep", action="store_true", help="also a 200-task sweep on 1 and on 2 Dask workers (3 min)")
    p.add_argument(
        "--report",
        default=None,
        metavar="MD",
        help="Markdown page of this run (e.g. docs/performance.md): its date, commit, machine and command, "
        "every figure with its unit, and the ratios against this run's baselines",
    )
    p.set_defaults(func=cmd_bench)

    p = sub.add_parser(
        "compile",
        help="compile the image kernels into the user's cache ahead of the first frame "
        "(about 15 s for the first image type, 7 s for each further one; instant once cached)",
    )
    p.add_argument(
        "--types",
        default=None,
        metavar="T1,T2",
        help="image types to compile for: uint8, uint16, float32 (default: all three)",
    )
    p.add_argument("--no-offset", action="store_true", help="leave out the kernels of a camera away from the apex")
    p.add_argument("--json", action="store_true", help="one JSON object on stdout: seconds per image type")
    p.set_defaults(func=cmd_compile)

    from ibs_force.cli import calib_cmds, image_cmds, sweep_cmd

    image_cmds.add_parsers(sub)
    calib_cmds.add_parsers(sub)
    sweep_cmd.add_parsers(sub)
    from ibs_force.cli import sequence_cmd, track_cmd

    sequence_cmd.add_parser(sub)
    track_cmd.add_parser(sub)
    for choice in sub._choices_actions:  # each subcommand's --help opens with its one-line summary
        sub.choices[choice.dest].description = (
            sub.choices[choice.dest].description or choice.help[0].upper() + choice.help[1:] + "."
        )
    return ap


def main(argv=None) -> int:
    import os

    from ibs_force.cli.errors import report

    argv = list(sys.argv[1:] if argv is None else argv)
    ap = build_parser()
    args = ap.parse_args(argv)
    args.argv = argv  # the exact command, for the reports' stamp
    try:
        code, lines = _run(args)
    except KeyboardInterrupt:
        print("ibs-force: interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:  # a print's: the reader (head, less) has gone before the output was written
        from ibs_force.cli.errors import drop_stdout

        drop_stdout()
        print(f"ibs-force {args.command}: error: stdout: the reader closed the pipe", file=sys.stderr)
        return 2
    except Exception as exc:  # the one error boundary (cli.errors)
        if os.environ.get("IBS_FORCE_DEBUG"):
            raise
        return report(args.command, exc)
    for line in lines:
        print(line, file=sys.stderr)
    return code


def _run(args) -> tuple[int, list[str]]:
    """The command, its Python warnings caught (``errors.summarise_warnings``: at most one
    line per concern, printed by ``main`` after a success; a refusal is its one line) and
    its output flushed (a failed write to stdout is an error): (exit status, warning lines)."""
    import warnings

    from ibs_force.cli.errors import ClosedStdout, summarise_warnings, write_stdout
    from ibs_force.cli.extras import needed_extras, require

    if sys.stdout is None:  # started without a stdout: a command that prints fails at its first line
        sys.stdout = ClosedStdout()
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always", RuntimeWarning)
        require(args.command, needed_extras(args))
        code = args.func(args)
        write_stdout("")  # what is still buffered, delivered or an error
    return code, summarise_warnings(caught)


if __name__ == "__main__":
    sys.exit(main())
