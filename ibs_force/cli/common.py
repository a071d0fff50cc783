"""Helpers shared by the subcommands: option parsing into the library's types; the console
(``cli.console``)."""

from __future__ import annotations

import math

from ibs_force.cli.console import console  # noqa: F401 (the subcommands' console, here for their imports)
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


def _check_int(value: int, lo: int, hi: int, option: str) -> int:
    """An integer option within [lo, hi], or a UserError naming it."""
    if not lo <= value <= hi:
        raise UserError(f"{option} must lie between {lo} and {hi}, got {value}")
    return value


def json_text(obj) -> str:
    """One JSON object as a line of text; a result that is not finite (NaN, infinity) is a
    UserError, never printed."""
    import json

    try:
        return json.dumps(obj, allow_nan=False) + "\n"
    except ValueError:
        raise UserError(
            "the result is not finite (NaN or infinity): a parameter or the camera file is out of "
            "the range the models hold for"
        ) from None


def print_json(obj) -> None:
    """One JSON object on stdout (``json_text``); a stdout that cannot take it is an error
    (``errors.write_stdout``)."""
    from ibs_force.cli.errors import write_stdout

    write_stdout(json_text(obj))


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
    p.add_argument(
        "--set",
        action="append",
        metavar="NAME=VALUE",
        help="change a thruster parameter (R0, m_ion, n0, u0, alpha0_deg, C, Te_eV, f)",
    )


def add_target_options(p) -> None:
    p.add_argument("--target", default="cylinder", help="cylinder, sphere or a mesh file (STL, OBJ, GLB, PLY; metres)")
    p.add_argument("--case", type=int, default=None, help="the study's case number (cylinder 1-15, sphere 1-12)")
    p.add_argument("--com", default=None, help="CoM in T, metres: x,y,z")
    p.add_argument("--angles", default=None, help="Krylov angles theta,phi,psi in degrees")
    p.add_argument(
        "--com-mesh", default=None, help="the CoM in the mesh file's coordinates (default: its centre of mass)"
    )
    p.add_argument(
        "--units",
        choices=("m", "cm", "mm", "in", "ft"),
        default="m",
        help="length unit of the mesh file's coordinates (default m)",
    )
    p.add_argument(
        "--scale",
        type=float,
        default=None,
        metavar="M_PER_UNIT",
        help="metres per unit of the mesh file, instead of --units",
    )


def com_from_args(text: str | None):
    """``--com x,y,z``: the CoM (3,) metres in T, ahead of the apex, or None when not given
    (an empty value is a mistake, not "not given")."""
    if text is None:
        return None
    com = _floats(text, 3, "--com")
    if com[2] <= 0:
        raise UserError(f"--com must lie ahead of the beam's apex (z_T > 0), got {text}")
    return com


def target_from_args(args):
    from ibs_force.cli.truth import resolve_target

    com = com_from_args(args.com)
    ang = _floats(args.angles, 3, "--angles") if args.angles is not None else None
    com_M = _floats(args.com_mesh, 3, "--com-mesh") if args.com_mesh is not None else None
    study = args.target in ("cylinder", "sphere")
    if study and (com_M is not None or args.units != "m" or args.scale is not None):
        given = "--com-mesh" if com_M is not None else ("--scale" if args.scale is not None else "--units")
        raise UserError(
            f"{given} is for a mesh file's coordinates: the study's {args.target} is in metres with its CoM at "
            "its centre (give --com for where it is, or --target FILE)"
        )
    if args.case is None and com is None and study:
        args.case = 9 if args.target == "cylinder" else 10
    from ibs_force.render.targets import UNITS_M

    if args.scale is not None and args.units != "m":
        raise UserError("give --units or --scale, not both")
    scale = UNITS_M[args.units] if args.scale is None else args.scale
    if not (scale > 0 and scale < 1e6):
        raise UserError(f"--scale must be a positive number of metres per unit, got {args.scale}")
    scale_option = f"--scale {args.scale:g}" if args.scale is not None else f"--units {args.units}"
    return resolve_target(args.target, args.case, com, ang, com_M, scale, scale_option)


#: the largest noise seed: the depth image's noise takes the next one (``depth_sensor_from_args``),
#: and numpy's generators take seeds >= 0
SEED_MAX = 2**32 - 2


def add_sensor_options(p, default_bits: int = 8) -> None:
    """The sensor model's options (``ibs_force.render.sensor.Sensor``), shared by render,
    render-board and validate. The defaults are sharp and dark."""
    g = p.add_argument_group(
        "camera sensor and optics (defaults: sharp, dark, noise-free; "
        "a real camera: --psf 0.6 --noise 0.005 --black-level 0.03)"
    )
    g.add_argument("--psf", type=float, default=0.0, metavar="SIGMA", help="Gaussian optics blur, sigma in pixels")
    g.add_argument("--defocus", type=float, default=0.0, metavar="RADIUS", help="defocus disc, radius in pixels")
    g.add_argument(
        "--motion",
        default=None,
        metavar="LENGTH,ANGLE",
        help="linear motion smear: length in pixels, direction in degrees from +u towards +v",
    )
    g.add_argument(
        "--background",
        type=float,
        default=0.0,
        metavar="LEVEL",
        help="space's level behind the target, fraction of full scale (stray light, Earth glow)",
    )
    g.add_argument(
        "--gradient",
        type=float,
        default=0.0,
        metavar="G",
        help="linear glow across the frame: the space level changes by G (fraction of full scale) corner to corner",
    )
    g.add_argument("--noise", type=float, default=0.0, help="read noise sigma, fraction of full scale")
    g.add_argument(
        "--black-level",
        type=float,
        default=None,
        metavar="LEVEL",
        help="sensor offset, fraction of full scale (default max(0.02, 4 x noise))",
    )
    g.add_argument(
        "--bits",
        type=int,
        choices=(8, 12, 16),
        default=default_bits,
        help=f"8 (uint8 PNG), 12 (12-bit data in a 16-bit PNG) or 16 (default {default_bits})",
    )
    g.add_argument("--seed", type=int, default=0, help=f"noise seed, 0 to {SEED_MAX}")


def sensor_from_args(args, **overrides):
    """A ``Sensor`` from the options of ``add_sensor_options``."""
    from ibs_force.render.sensor import Sensor

    _check_int(args.seed, 0, SEED_MAX, "--seed")
    kw = {
        "psf_sigma_px": args.psf,
        "defocus_px": args.defocus,
        "background": args.background,
        "gradient": args.gradient,
        "noise": args.noise,
        "black_level": args.black_level,
        "bits": args.bits,
        "seed": args.seed,
    }
    if args.motion:
        kw["motion_px"], kw["motion_deg"] = _floats(args.motion, 2, "--motion")
    kw.update(overrides)
    try:
        return Sensor(**kw)
    except ValueError as exc:
        raise UserError(str(exc)) from None


def add_depth_options(p) -> None:
    """The depth camera's options (``ibs_force.render.sensor.DepthSensor``): render, validate,
    render-sequence."""
    g = p.add_argument_group("a camera away from the apex and its depth")
    g.add_argument(
        "--camera-offset",
        default=None,
        metavar="X,Y,Z",
        help="camera centre in T, metres, turned to look at the beam's axis at the target's depth",
    )
    g.add_argument(
        "--depth-noise", type=float, default=0.0, metavar="SIGMA_M", help="the depth image's noise sigma, metres"
    )
    g.add_argument(
        "--depth-step",
        type=float,
        default=0.0,
        metavar="M",
        help="the depth image's quantisation step, metres (0.001: millimetres)",
    )


def depth_sensor_from_args(args):
    """A ``DepthSensor`` from the options of ``add_depth_options``."""
    from ibs_force.render.sensor import DepthSensor

    _check_int(args.seed, 0, SEED_MAX, "--seed")
    for opt, v in (("--depth-noise", args.depth_noise), ("--depth-step", args.depth_step)):
        if not (math.isfinite(v) and 0 <= v <= 10):
            raise UserError(f"{opt} must be a number of metres between 0 and 10, got {v:g}")
    return DepthSensor(noise_m=args.depth_noise, step_m=args.depth_step, seed=args.seed + 1)


def camera_offset_from_args(args):
    """The camera centre of ``--camera-offset`` (3,), metres in T, or None."""
    if args.camera_offset is None:
        return None
    c = _floats(args.camera_offset, 3, "--camera-offset")
    if math.hypot(*c) > 100:
        raise UserError(
            f"--camera-offset places the camera {math.hypot(*c):.0f} m from the apex; it rides on the shepherd (metres)"
        )
    return c
