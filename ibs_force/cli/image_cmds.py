"""Subcommands on images: render (``cli.render_cmd``), estimate (``cli.estimate_cmd``) and
validate (``cli.validate_cmd``), and the image options they share."""

from __future__ import annotations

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
    from ibs_force.cli.common import _floats
    from ibs_force.render.images import Lighting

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

    p.add_argument(
        "--lighting",
        choices=("uniform", "sun"),
        default="uniform",
        help="uniform grey target (default), or Lambert shading under a sun",
    )
    p.add_argument("--sun", default=None, help="direction the sunlight travels, frame T: x,y,z")
    p.add_argument("--ambient", type=float, default=None, help="dark side's level, fraction of the lit level")
    p.add_argument("--supersample", type=int, default=4, help="render at N times the resolution (default 4)")
    add_sensor_options(p)


def add_parsers(sub) -> None:
    """The render, estimate and validate subcommands, in that order."""
    from ibs_force.cli import estimate_cmd, render_cmd, validate_cmd

    render_cmd.add_parser(sub)
    estimate_cmd.add_parser(sub)
    validate_cmd.add_parser(sub)
