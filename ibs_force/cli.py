"""The ``ibs-force`` command. Each subcommand imports what it needs when it runs."""
from __future__ import annotations

import argparse
import json
import sys

from ibs_force.errors import UserError


def _floats(text: str, n: int, what: str) -> tuple:
    try:
        vals = tuple(float(v) for v in text.split(","))
    except ValueError:
        raise UserError(f"{what} takes {n} comma-separated numbers, got {text!r}") from None
    if len(vals) != n:
        raise UserError(f"{what} takes {n} comma-separated numbers, got {text!r}")
    import math

    if not all(math.isfinite(v) for v in vals):
        raise UserError(f"{what} must be finite, got {text!r}")
    return vals


def thruster_from_args(args, **overrides):
    """Thruster from ``--set NAME=VALUE`` options (the study's values by default)."""
    from dataclasses import fields

    from estimator.thruster import Thruster

    names = {f.name for f in fields(Thruster)}
    kw = dict(overrides)
    for item in getattr(args, "set", None) or []:
        key, _, val = item.partition("=")
        if key not in names or not val:
            raise UserError(f"--set takes NAME=VALUE with NAME one of {sorted(names)}, got {item!r}")
        try:
            kw[key] = val if key == "model" else float(val)
        except ValueError:
            raise UserError(f"--set {key}: not a number: {val!r}") from None
    try:
        return Thruster(**kw)
    except ValueError as exc:
        raise UserError(str(exc)) from None


def _add_beam_options(p):
    p.add_argument("--set", action="append", metavar="NAME=VALUE",
                   help="change a thruster parameter (R0, m_ion, n0, u0, alpha0_deg, C, Te_eV, f)")


def console(stderr: bool = False):
    from rich.console import Console

    stream = sys.stderr if stderr else sys.stdout
    return Console(stderr=stderr, highlight=False, soft_wrap=True,
                   width=None if stream.isatty() else 140)


# --- paper ----------------------------------------------------------------------------
def cmd_paper(args) -> int:
    import numpy as np

    from ibs_force import paper
    from ibs_force.report import paper_tables

    if args.rings < 1 or (args.sectors is not None and args.sectors < 1):
        raise UserError("--rings and --sectors must be positive integers")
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
            print(json.dumps({"target": case.target, "case": case.case, "method3_exact": ref.tolist(),
                              "rows": [{"rings": I, "sectors": 2 * I, "force_N": F.tolist(), "rel_error": e}
                                       for I, F, e in rows]}))
        else:
            from ibs_force.report import convergence_tables

            convergence_tables(console(), case, ref, rows)
        return 0
    from rich.progress import Progress

    with Progress(console=console(stderr=True), transient=True, disable=not sys.stderr.isatty()) as prog:
        task = prog.add_task("27 cases", total=27)
        results = paper.compute_all(th, progress=lambda: prog.advance(task), rings=args.rings,
                                    sectors=args.sectors, cut=cut, method1_thruster=m1_th)
    if args.json:
        print(json.dumps({"cases": [r.to_json() for r in results]}))
    else:
        paper_tables(console(), results, th, args.rings, args.sectors or 2 * args.rings, cut, args.te)
    return 0


# --- truth ----------------------------------------------------------------------------
def add_target_options(p) -> None:
    p.add_argument("--target", default="cylinder", help="cylinder, sphere or a mesh file (STL, OBJ, GLB, PLY; metres)")
    p.add_argument("--case", type=int, default=None, help="the study's case number (cylinder 1-15, sphere 1-12)")
    p.add_argument("--com", default=None, help="CoM in T, metres: x,y,z")
    p.add_argument("--angles", default=None, help="Krylov angles theta,phi,psi in degrees")
    p.add_argument("--com-mesh", default=None, help="the CoM in the mesh file's coordinates (default: its centre of mass)")


def target_from_args(args):
    from ibs_force.truth import resolve_target

    com = _floats(args.com, 3, "--com") if args.com else None
    ang = _floats(args.angles, 3, "--angles") if args.angles else None
    com_M = _floats(args.com_mesh, 3, "--com-mesh") if args.com_mesh else None
    if args.case is None and com is None and args.target in ("cylinder", "sphere"):
        args.case = 9 if args.target == "cylinder" else 10
    return resolve_target(args.target, args.case, com, ang, com_M)


def cmd_truth(args) -> int:
    from ibs_force.truth import truth

    th = thruster_from_args(args, **({"model": "selfsimilar", "Te_eV": args.te} if args.te else {}))
    target, pose = target_from_args(args)
    out = truth(th, target, pose, cut=not args.no_cut)
    if args.json:
        print(json.dumps(out))
    else:
        con = console()
        con.print(f"{out['target']} at B = {out['com_m']} m, angles {out['angles_deg']} deg "
                  f"({out['model']} beam, {'cut at alpha0' if out['cut'] else 'no cut'})")
        for k in ("method1", "method3_exact"):
            f, t = out["force_N"][k], out["torque_Nm"][k]
            con.print(f"  {k:14s} F = [{f[0]: .6e}, {f[1]: .6e}, {f[2]: .6e}] N   "
                      f"T = [{t[0]: .6e}, {t[1]: .6e}, {t[2]: .6e}] N m")
    return 0


# --- bench ----------------------------------------------------------------------------
def cmd_bench(args) -> int:
    from ibs_force.bench import run_bench

    out = run_bench(repeat=args.repeat, quick=args.quick)
    if args.json:
        print(json.dumps({k: v for k, v in out.items() if not k.startswith("_")}))
    else:
        from ibs_force.report import bench_report

        bench_report(console(), out)
    return 0


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="ibs-force", description=(
        "Force of an ion beam shepherd's plume on a space-debris target, from its central "
        "projection (Fokov & Khoroshylov, 2016)."))
    sub = ap.add_subparsers(dest="command", required=True)

    p = sub.add_parser("paper", help="reproduce the study's tables (methods 1, 2, 3)")
    p.add_argument("--rings", type=int, default=20, help="I, rings of the grid method 3 (default 20)")
    p.add_argument("--sectors", type=int, default=None, help="J, sectors (default 2I)")
    p.add_argument("--te", type=float, default=None, metavar="EV",
                   help="electron temperature: methods 1 and 2 then use the self-similar beam (Table 8)")
    p.add_argument("--no-cut", action="store_true", help="count ions outside the cone at alpha0 too")
    p.add_argument("--convergence", action="store_true", help="Tables 7 and 9: error against I, sphere case 11")
    p.add_argument("--json", action="store_true", help="one JSON object on stdout")
    _add_beam_options(p)
    p.set_defaults(func=cmd_paper)

    p = sub.add_parser("truth", help="mesh truth (method 1) and exact method 3 for any target at any pose")
    add_target_options(p)
    p.add_argument("--te", type=float, default=None, metavar="EV", help="self-similar beam at this Te (method 1)")
    p.add_argument("--no-cut", action="store_true")
    p.add_argument("--json", action="store_true")
    _add_beam_options(p)
    p.set_defaults(func=cmd_truth)

    p = sub.add_parser("bench", help="benchmarks (ratios against baselines of the same run)")
    p.add_argument("--json", action="store_true")
    p.add_argument("--repeat", type=int, default=200, help="repetitions of the fast timings")
    p.add_argument("--quick", action="store_true", help="fewer repetitions")
    p.set_defaults(func=cmd_bench)

    from ibs_force import cli_calib, cli_image

    cli_image.add_parsers(sub)
    cli_calib.add_parsers(sub)
    return ap


def main(argv=None) -> int:
    ap = build_parser()
    args = ap.parse_args(argv)
    try:
        return args.func(args)
    except (UserError, ValueError, FileNotFoundError) as exc:
        print(f"ibs-force {args.command}: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("ibs-force: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
