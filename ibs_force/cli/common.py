"""Helpers shared by the subcommands: option parsing into the library's types, the console."""
from __future__ import annotations

import sys

from ibs_force.cli.errors import UserError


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

    from ibs_force.estimator.thruster import Thruster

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


def add_beam_options(p):
    p.add_argument("--set", action="append", metavar="NAME=VALUE",
                   help="change a thruster parameter (R0, m_ion, n0, u0, alpha0_deg, C, Te_eV, f)")


def console(stderr: bool = False):
    from rich.console import Console

    stream = sys.stderr if stderr else sys.stdout
    return Console(stderr=stderr, highlight=False, soft_wrap=True,
                   width=None if stream.isatty() else 140)


def add_target_options(p) -> None:
    p.add_argument("--target", default="cylinder", help="cylinder, sphere or a mesh file (STL, OBJ, GLB, PLY; metres)")
    p.add_argument("--case", type=int, default=None, help="the study's case number (cylinder 1-15, sphere 1-12)")
    p.add_argument("--com", default=None, help="CoM in T, metres: x,y,z")
    p.add_argument("--angles", default=None, help="Krylov angles theta,phi,psi in degrees")
    p.add_argument("--com-mesh", default=None, help="the CoM in the mesh file's coordinates (default: its centre of mass)")


def target_from_args(args):
    from ibs_force.cli.truth import resolve_target

    com = _floats(args.com, 3, "--com") if args.com else None
    ang = _floats(args.angles, 3, "--angles") if args.angles else None
    com_M = _floats(args.com_mesh, 3, "--com-mesh") if args.com_mesh else None
    if args.case is None and com is None and args.target in ("cylinder", "sphere"):
        args.case = 9 if args.target == "cylinder" else 10
    return resolve_target(args.target, args.case, com, ang, com_M)
