"""The command line's error boundary: what a user can cause is one line and exit status 2;
a bug is one line, exit status 1 and a request to report it."""

from __future__ import annotations

import argparse
import os
import re
import sys
import tempfile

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


#: native libraries' prefixes on their lines, and who they are: FFmpeg's "[matroska,webm @
#: 0x55...] ", libpng's "libpng error: ", OpenCV's logger's "OpenCV: FFMPEG: "
_NATIVE_PREFIXES = (
    (re.compile(r"^\[[^\]]* @ 0x[0-9a-f]+\]\s*"), "FFmpeg"),
    (re.compile(r"^libpng (?:error|warning):\s*"), "libpng"),
    (re.compile(r"^OpenCV:\s*(?:FFMPEG:\s*)?"), "OpenCV"),
)
#: characters of a native line kept in a message
NATIVE_REASON_CHARS = 100


class NativeStderr:
    """What native libraries (FFmpeg, libpng, OpenCV's logger) write to the process's
    stderr while the block runs, taken off it: file descriptor 2 goes to a temporary file
    and back. ``reason`` is their last line, shortened, to add to one's own message (or
    ""); nothing of it reaches the user's terminal. Python's own ``sys.stderr`` writes in
    the block would be taken too: wrap native calls only."""

    def __init__(self):
        self.lines: list[str] = []

    def __enter__(self):
        self._saved = self._tmp = None
        try:
            sys.stderr.flush()
            self._saved = os.dup(2)
        except (OSError, ValueError, AttributeError):  # no stderr to take: nothing to do
            return self
        self._tmp = tempfile.TemporaryFile()
        os.dup2(self._tmp.fileno(), 2)
        return self

    def __exit__(self, *exc) -> bool:
        if self._saved is not None:
            os.dup2(self._saved, 2)
            os.close(self._saved)
            self._tmp.seek(0)
            self.lines += [ln for ln in self._tmp.read().decode(errors="replace").splitlines() if ln.strip()]
            self._tmp.close()
        return False

    @property
    def reason(self) -> str:
        if not self.lines:
            return ""
        line = _one_line(self.lines[-1])
        for prefix, who in _NATIVE_PREFIXES:
            if prefix.match(line):
                line = f"{who}: {prefix.sub('', line)}"
                break
        return line[:NATIVE_REASON_CHARS]


_CLOSED = "stdout is closed: the answer has nowhere to go (redirect it to a file or a pipe)"


class ClosedStdout:
    """Stands for ``sys.stdout`` when the process was started without one (Python sets it
    to None): a command that prints nothing runs; the first write is a UserError."""

    def write(self, text: str) -> int:
        if text:
            raise UserError(_CLOSED)
        return 0

    def flush(self) -> None:
        pass

    def isatty(self) -> bool:
        return False


def drop_stdout() -> None:
    """Point stdout's descriptor at the null device: what is still buffered goes there at
    exit, not into a second error about the same closed pipe."""
    try:
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
    except (OSError, ValueError, AttributeError):
        pass


def check_stdout() -> None:
    """A UserError if the process has no stdout to print its answer on (before any work
    or any file is written)."""
    if sys.stdout is None or isinstance(sys.stdout, ClosedStdout):
        raise UserError(_CLOSED)


def write_stdout(text: str) -> None:
    """``text`` on stdout, flushed: the answer delivered, or a UserError saying it could
    not be (stdout closed, a full disk, a reader that has gone)."""
    out = sys.stdout
    if out is None:
        raise UserError(_CLOSED)
    try:
        out.write(text)
        out.flush()
    except BrokenPipeError:
        drop_stdout()
        raise UserError("stdout: the reader closed the pipe before the answer was written") from None
    except (OSError, ValueError) as exc:  # ValueError: a closed file object
        why = getattr(exc, "strerror", None) or exc
        raise UserError(f"cannot write the answer to stdout: {_one_line(why)}") from None


#: warnings that speak to the user: the others (deprecations of the libraries' own) are not theirs
USER_WARNINGS = (RuntimeWarning, UserWarning)


def summarise_warnings(caught) -> list[str]:
    """Python warnings caught while a command ran (``warnings.catch_warnings(record=True)``)
    as lines for stderr, at most one per concern: every numeric RuntimeWarning (numpy's
    overflow, invalid value, division by zero) is one concern, told once; another user
    warning (``USER_WARNINGS``) once per distinct message; the libraries' deprecations not."""
    numeric, other = [], []
    for w in caught:
        if not issubclass(w.category, USER_WARNINGS):
            continue
        text = _one_line(w.message)
        if issubclass(w.category, RuntimeWarning) and re.search(r"overflow|invalid value|divide|underflow", text):
            numeric.append(text.split(" encountered")[0])
        elif text not in other:
            other.append(text)
    lines = [f"warning: {t}" for t in other]
    if numeric:
        kinds = ", ".join(dict.fromkeys(numeric))
        lines.append(
            f"warning: the arithmetic left the range of floating-point numbers ({kinds}): the inputs lie "
            "far outside the ones the models are checked for; treat the result with care"
        )
    return lines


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
