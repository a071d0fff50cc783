"""Output files: checked before any work, written whole or not at all.

The command line's output-path policy and the writers of images, depth images and
figures. Outside the onboard core (``ibs_force.estimator`` reads, it does not write
outputs).

What stands at an output path decides how it is written (``output_kind``), the same in
the check and in the writer:

* nothing, or a regular file: a temporary file beside it, renamed over it when every
  output is written;
* a symlink: written through. Its final target is what counts: a regular file there is
  replaced atomically (the temporary file in the target's folder, the link left as it
  is); a dangling symlink is refused (its target is not created);
* a character device (``/dev/null``, a terminal) or a FIFO (a named pipe, a shell's
  ``>(...)``): opened and written directly, never replaced by a regular file;
* a folder, a block device or a socket: refused.
"""

from __future__ import annotations

import os
import stat
import tempfile
from pathlib import Path

import numpy as np

from ibs_force.estimator.io import DEPTH_PNG_M

#: what ``output_kind`` finds at a path
NEW, FILE, STREAM = "new", "file", "stream"


def output_kind(path: str | Path) -> tuple[str, Path]:
    """What stands at an output path and where the bytes go: ``(kind, where)``.

    kind : NEW (nothing there: ``where`` is the path), FILE (a regular file, or a symlink
        to one: ``where`` is the final target, replaced atomically) or STREAM (a character
        device or a FIFO, directly or through symlinks: ``where`` is the path, opened and
        written as it is).

    Raises ``ValueError`` (one line) for a folder, a dangling symlink, a block device or a
    socket."""
    p = Path(path)
    try:
        lst = os.lstat(p)
    except FileNotFoundError:
        return NEW, p
    try:
        st = os.stat(p)  # through every symlink
    except FileNotFoundError:
        raise ValueError(f"{p}: is a symlink to {os.readlink(p)}, which does not exist") from None
    if stat.S_ISDIR(st.st_mode):
        raise ValueError(f"{p}: is a folder; give a file name")
    if stat.S_ISCHR(st.st_mode) or stat.S_ISFIFO(st.st_mode):
        return STREAM, p
    if stat.S_ISREG(st.st_mode):
        return FILE, (Path(os.path.realpath(p)) if stat.S_ISLNK(lst.st_mode) else p)
    what = "a block device" if stat.S_ISBLK(st.st_mode) else "a socket" if stat.S_ISSOCK(st.st_mode) else "not a file"
    raise ValueError(f"{p}: is {what}; give a file name")


def check_output_path(path: str | Path, option: str, inputs=()) -> Path:
    """The one check of an output path, before any work: a ``ValueError`` naming the
    option and the path if it is empty, a folder, under a missing folder or a file, not
    writable, too long a name for the file system, one of the ``inputs``, a dangling
    symlink, a block device or a socket (``output_kind``). A symlink is checked at its
    final target; a character device or a FIFO needs only to be writable."""
    if not str(path).strip():
        raise ValueError(f"{option}: the output path is empty")
    p = Path(path)
    if any(len(part.encode()) > 255 for part in p.parts):
        raise ValueError(f"{option}: a name in the path is longer than the file system allows (255 bytes)")
    try:
        kind, where = output_kind(p)
    except ValueError as exc:
        raise ValueError(f"{option} {exc}") from None
    if kind == STREAM:
        if not os.access(p, os.W_OK):
            raise ValueError(f"{option} {p}: is not writable")
        return p
    _check_folder(where, p, option)
    if kind == FILE:
        if not os.access(where, os.W_OK):
            raise ValueError(f"{option} {p}: the file is read-only" + (f" ({where})" if where != p else ""))
        for inp in inputs:
            if inp is not None and Path(inp).exists() and os.path.samefile(p, inp):
                raise ValueError(f"{option} {p}: is also an input; choose another file")
    return p


def _check_folder(where: Path, p: Path, option: str) -> None:
    """The folder that receives ``where``'s temporary file: there, a folder, writable."""
    parent = where.parent if str(where.parent) else Path(".")
    if not parent.exists():
        raise ValueError(f"{option} {p}: the folder {parent} does not exist")
    if not parent.is_dir():
        raise ValueError(f"{option} {p}: {parent} is a file, not a folder")
    if not os.access(parent, os.W_OK | os.X_OK):
        raise ValueError(f"{option} {p}: the folder {parent} is not writable")


def check_output_paths(named, inputs=()) -> None:
    """``check_output_path`` of each (option, path) pair whose path is not None, and no two
    naming the same file (``same_output``)."""
    given = [(opt, path) for opt, path in named if path is not None]
    for opt, path in given:
        check_output_path(path, opt, inputs)
    for i, (o1, p1) in enumerate(given):
        for o2, p2 in given[i + 1 :]:
            if same_output(p1, p2):
                raise ValueError(f"{o1} and {o2} name the same file")


def same_output(a: str | Path, b: str | Path) -> bool:
    """Whether two output paths name the same file (through symlinks, ``..``, or the
    same existing file by two names)."""
    if os.path.realpath(a) == os.path.realpath(b):
        return True
    try:
        return os.path.samefile(a, b)
    except OSError:
        return False


def atomic_write(path: str | Path, data: bytes) -> None:
    """Write ``data`` to ``path`` whole or not at all (see ``write_all``)."""
    write_all({path: data})


def write_all(outputs: dict) -> None:
    """Write several files, {path: bytes}, all or none, each by what stands at its path
    (``output_kind``): a file goes to a temporary file in its (final target's) folder first,
    its name cut to 200 characters so that any legal name serves; a character device or a
    FIFO is written directly, after every temporary file is written and before any is
    renamed into place (a stream cannot be taken back: a failure there leaves every file
    as it was)."""
    plan = [(output_kind(path), data) for path, data in outputs.items()]
    staged = []
    try:
        for (kind, where), data in plan:
            if kind != STREAM:
                staged.append((_stage(where, data), where))
        for (kind, where), data in plan:
            if kind == STREAM:
                _write_stream(where, data)
        for tmp, where in staged:
            os.replace(tmp, where)
    except BaseException:
        for tmp, _ in staged:
            if os.path.exists(tmp):
                os.unlink(tmp)
        raise


def _stage(where: Path, data: bytes) -> str:
    """A temporary file beside ``where`` holding ``data``, with the mode a new file gets."""
    fd, tmp = tempfile.mkstemp(dir=where.parent if str(where.parent) else ".", prefix=f".{where.name[:200]}.")
    try:
        with os.fdopen(fd, "wb") as fh:
            fh.write(data)
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(tmp, 0o666 & ~umask)  # mkstemp's 0600 is not what a user expects of an output
    except BaseException:
        os.unlink(tmp)
        raise
    return tmp


def _write_stream(path: Path, data: bytes) -> None:
    """Write ``data`` into a character device or a FIFO as it stands (a FIFO waits for its
    reader); an ``OSError`` names the path."""
    try:
        fd = os.open(path, os.O_WRONLY | getattr(os, "O_CLOEXEC", 0))
        try:
            view = memoryview(data)
            while view:
                view = view[os.write(fd, view) :]
        finally:
            os.close(fd)
    except OSError as exc:
        raise OSError(exc.errno, exc.strerror, str(path)) from None


def png_bytes(img: np.ndarray, what="image") -> bytes:
    """An 8- or 16-bit grey PNG's bytes."""
    import cv2

    ok, buf = cv2.imencode(".png", img)
    if not ok:
        raise ValueError(f"cannot encode the {what} as PNG")
    return buf.tobytes()


def figure_png(fig) -> bytes:
    """A matplotlib figure's PNG bytes; the figure is closed."""
    import io

    import matplotlib.pyplot as plt

    buf = io.BytesIO()
    fig.savefig(buf, format="png", bbox_inches="tight")
    plt.close(fig)
    return buf.getvalue()


def write_png(path, img: np.ndarray) -> None:
    """Write an 8- or 16-bit grey PNG whole or not at all."""
    atomic_write(path, png_bytes(img, str(path)))


def depth_bytes(depth_m: np.ndarray, path: str | Path) -> bytes:
    """A depth image's file bytes by the path's suffix: ``.npy`` float32 metres (NaN: no
    return) or ``.png`` 16-bit millimetres (0: no return; depths beyond 65.535 m refused)."""
    import io

    suffix = Path(path).suffix.lower()
    if suffix == ".npy":
        buf = io.BytesIO()
        np.save(buf, np.asarray(depth_m, np.float32))
        return buf.getvalue()
    if suffix == ".png":
        mm = np.where(np.isfinite(depth_m), np.rint(np.nan_to_num(depth_m) / DEPTH_PNG_M), 0)
        if mm.max() > 65535:
            raise ValueError(
                f"{path}: depths beyond {65535 * DEPTH_PNG_M:g} m do not fit a 16-bit PNG of millimetres; write .npy"
            )
        return png_bytes(mm.astype(np.uint16), "depth image")
    raise ValueError(f"{path}: a depth image is written as .npy (metres) or .png (16-bit millimetres)")
