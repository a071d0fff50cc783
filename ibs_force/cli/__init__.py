"""The ``ibs-force`` command line: one subcommand per module, each importing what it needs
when it runs. ``main`` is the entry point."""

from ibs_force.cli.main import main

__all__ = ["main"]
