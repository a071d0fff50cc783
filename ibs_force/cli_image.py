"""Subcommands on images: render, estimate, validate, calibrate (added as they land)."""


def add_parsers(sub) -> None:
    pass
