"""Optional dependencies ("extras"): which command needs which, checked when the command
starts. ``pip install ibs-force`` is the core (numpy, scipy, OpenCV, numba): ``estimate``,
``camera``, ``compile``, ``calibrate`` and ``paper`` run on it; the rest name the extra to
install in one line and exit with status 2."""

from __future__ import annotations

import importlib.util

#: the extras and the modules each brings (embreex, a faster ray caster, is optional in it)
EXTRAS = {
    "render": ("trimesh", "pyrender", "shapely"),
    "sweep": ("dask", "distributed", "pyarrow"),
    "plot": ("matplotlib",),
}
#: a module of an extra -> the extra (rich: tables and progress bars, plain text without it)
EXTRA_OF = {m: extra for extra, mods in EXTRAS.items() for m in mods} | {
    "embreex": "render",
    "OpenGL": "render",
    "tomli": "sweep",
    "rich": "plot",
}


class MissingExtra(Exception):
    """A command needs an extra that is not installed: ``line`` says which to install."""

    def __init__(self, command: str, extra: str, module: str):
        self.command, self.extra, self.module = command, extra, module
        self.line = (
            f"ibs-force {command} needs the '{extra}' extra (no module {module!r}): pip install 'ibs-force[{extra}]'"
        )
        super().__init__(self.line)


def extra_for_module(name: str | None) -> str | None:
    """The extra that brings module ``name`` (a submodule counts as its package), or None."""
    return EXTRA_OF.get((name or "").split(".")[0])


def missing_module(extra: str) -> str | None:
    """The first of an extra's modules that cannot be found, or None."""
    for mod in EXTRAS[extra]:
        try:
            if importlib.util.find_spec(mod) is None:
                return mod
        except (ImportError, ValueError):
            return mod
    return None


def needed_extras(args) -> list[str]:
    """The extras a parsed command line needs: by its command, and by its options
    (``--plot`` a figure: matplotlib; ``bench --sweep``: Dask)."""
    cmd = args.command
    need = {
        "render": ["render"],
        "validate": ["render"],
        "truth": ["render"],
        "render-board": ["render"],
        "bench": ["render"],
        "sweep": ["sweep", "render"],
        "render-sequence": ["render"],
    }.get(cmd, [])
    if getattr(args, "plot", None) is not None:
        need.append("plot")
    if cmd == "bench" and args.sweep:
        need.append("sweep")
    return need


def require(command: str, extras) -> None:
    """Raise ``MissingExtra`` for the first of ``extras`` not installed."""
    for extra in extras:
        mod = missing_module(extra)
        if mod is not None:
            raise MissingExtra(command, extra, mod)


def as_missing_extra(command: str, exc: BaseException) -> MissingExtra | None:
    """An ``ImportError`` of an extra's module met inside a command, as ``MissingExtra``
    (the error boundary's net for what ``needed_extras`` did not foresee), else None."""
    if not isinstance(exc, ImportError):
        return None
    extra = extra_for_module(getattr(exc, "name", None))
    return None if extra is None else MissingExtra(command, extra, exc.name)
