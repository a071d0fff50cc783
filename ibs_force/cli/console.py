"""The command line's console, tables and progress bars: ``rich`` when it is installed
(the ``plot`` extra), plain text otherwise (the core install). The same words either way;
rich adds the table's lines, colour and a progress bar on a terminal."""

from __future__ import annotations

import re
import sys
from contextlib import contextmanager

#: rich's markup tags the commands use (``[bold yellow]warning:[/bold yellow]``), dropped in plain text
_MARKUP = re.compile(r"\[/?(?:bold|italic|dim|red|green|yellow|blue|magenta|cyan|white)(?: [a-z]+)*\]")


def has_rich() -> bool:
    """Whether ``rich`` can be imported."""
    try:
        import rich.console  # noqa: F401
    except ImportError:
        return False
    return True


def console(stderr: bool = False):
    """A console on stdout (or stderr) with ``print(text_or_table)``: rich's, no wrapping
    (140 columns when not a terminal), or a plain one."""
    stream = sys.stderr if stderr else sys.stdout
    if not has_rich():
        return PlainConsole(stream)
    from rich.console import Console

    return Console(stderr=stderr, highlight=False, soft_wrap=True, width=None if stream.isatty() else 140)


def table(title: str | None = None):
    """A table with ``add_column(name, justify=...)`` and ``add_row(*cells, end_section=...)``
    for ``console().print``: rich's, or a plain one."""
    if not has_rich():
        return PlainTable(title)
    from rich.table import Table

    return Table(title=title)


@contextmanager
def progress(label: str, total: int | None, completed: int = 0):
    """A progress bar on stderr while the block runs (a terminal only, and only with rich):
    yields the function that advances it by one."""
    if not has_rich():
        yield lambda: None
        return
    from rich.progress import Progress

    with Progress(console=console(stderr=True), transient=True, disable=not sys.stderr.isatty()) as prog:
        task = prog.add_task(label, total=total, completed=completed)
        yield lambda: prog.advance(task)


class PlainConsole:
    """``print`` of text (rich's markup tags dropped) and of ``PlainTable`` on a stream."""

    def __init__(self, stream):
        self.stream = stream

    def print(self, obj="") -> None:
        text = obj.render() if isinstance(obj, PlainTable) else _MARKUP.sub("", str(obj))
        print(text, file=self.stream)


class PlainTable:
    """A text table: the title, a header, columns aligned, a rule between sections."""

    def __init__(self, title: str | None = None):
        self.title, self.columns, self.justify, self.rows = title, [], [], []

    def add_column(self, name: str, justify: str = "left") -> None:
        self.columns.append(name)
        self.justify.append(justify)

    def add_row(self, *cells, end_section: bool = False) -> None:
        self.rows.append([str(c) for c in cells])
        if end_section:
            self.rows.append(None)

    def render(self) -> str:
        body = [r for r in self.rows if r is not None]
        widths = [max([len(c)] + [len(r[k]) for r in body]) for k, c in enumerate(self.columns)]

        def line(cells):
            return "  ".join(
                c.rjust(w) if j == "right" else c.center(w) if j == "center" else c.ljust(w)
                for c, w, j in zip(cells, widths, self.justify)
            ).rstrip()

        rule = "  ".join("-" * w for w in widths)
        out = ([self.title] if self.title else []) + [line(self.columns), rule]
        for r in self.rows[:-1] if self.rows and self.rows[-1] is None else self.rows:
            out.append(rule if r is None else line(r))
        return "\n".join(out)
