"""The command line's error boundary: what a user can cause is one line and exit status 2;
a bug is one line, exit status 1 and a request to report it."""

from __future__ import annotations

import argparse
import sys

#: exit statuses
EXIT_USER = 2
EXIT_BUG = 1


class UserError(ValueError):
    """Bad input from the user: a file, a parameter, an image."""


class OneLineParser(argparse.ArgumentParser):
    """argparse with its errors on one line (no usage block): ``ibs-force CMD: error: ...``."""

    def error(self, message: str):
        self.exit(EXIT_USER, f"{self.prog}: error: {message} (see {self.prog} --help)\n")


def _one_line(text: str) -> str:
    return " ".join(str(text).split())


def report(command: str, exc: BaseException) -> int:
    """Print one line for ``exc`` on stderr; the exit status."""
    from ibs_force.cli.extras import MissingExtra, as_missing_extra

    missing = exc if isinstance(exc, MissingExtra) else as_missing_extra(command, exc)
    if missing is not None:  # an optional dependency: which extra to install
        print(missing.line, file=sys.stderr)
        return EXIT_USER
    if isinstance(exc, (UserError, ValueError)):
        print(f"ibs-force {command}: error: {_one_line(exc)}", file=sys.stderr)
        return EXIT_USER
    if isinstance(exc, OSError):  # a path of the user's: missing, a folder, not permitted, disk full
        where = f"{exc.filename}: " if getattr(exc, "filename", None) else ""
        print(f"ibs-force {command}: error: {where}{_one_line(exc.strerror or exc)}", file=sys.stderr)
        return EXIT_USER
    if isinstance(exc, MemoryError):
        print(f"ibs-force {command}: error: out of memory (a smaller image size or fewer cases?)", file=sys.stderr)
        return EXIT_USER
    print(
        f"ibs-force {command}: internal error (a bug, not your input): {type(exc).__name__}: {_one_line(exc)}; "
        "please report it with the command line (IBS_FORCE_DEBUG=1 shows the traceback)",
        file=sys.stderr,
    )
    return EXIT_BUG
