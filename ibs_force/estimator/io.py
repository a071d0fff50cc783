"""Files: images in, anything out whole or not at all."""
from __future__ import annotations

import os
import tempfile
from pathlib import Path

import numpy as np


def atomic_write(path: str | Path, data: bytes) -> None:
    """Write ``data`` to ``path`` whole or not at all (a temporary file beside it, its name
    cut to 200 characters so that any legal name serves, then renamed)."""
    path = Path(path)
    fd, tmp = tempfile.mkstemp(dir=path.parent if str(path.parent) else ".", prefix=f".{path.name[:200]}.")
    try:
        with os.fdopen(fd, "wb") as fh:
            fh.write(data)
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(tmp, 0o666 & ~umask)  # mkstemp's 0600 is not what a user expects of an output
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def check_output_path(path: str | Path, option: str, inputs=()) -> Path:
    """The one check of an output path, before any work: a ``ValueError`` naming the
    option and the path if it is empty, a folder, under a missing folder or a file, not
    writable, too long a name for the file system, or one of the ``inputs``."""
    if not str(path).strip():
        raise ValueError(f"{option}: the output path is empty")
    p = Path(path)
    if p.is_dir():
        raise ValueError(f"{option} {p}: is a folder; give a file name")
    parent = p.parent if str(p.parent) else Path(".")
    if not parent.exists():
        raise ValueError(f"{option} {p}: the folder {parent} does not exist")
    if not parent.is_dir():
        raise ValueError(f"{option} {p}: {parent} is a file, not a folder")
    if not os.access(parent, os.W_OK | os.X_OK):
        raise ValueError(f"{option} {p}: the folder {parent} is not writable")
    if p.exists() and not os.access(p, os.W_OK):
        raise ValueError(f"{option} {p}: the file is read-only")
    if len(p.name.encode()) > 255:
        raise ValueError(f"{option} {p}: the file name is too long ({len(p.name)} characters)")
    for inp in inputs:
        if inp is not None and Path(inp).exists() and p.exists() and p.resolve() == Path(inp).resolve():
            raise ValueError(f"{option} {p}: is also an input; choose another file")
    return p


def read_image(path: str | Path, gray: bool = False) -> np.ndarray:
    """An image file as an array ((h, w) grey, or as stored: uint8, uint16 or float32);
    ValueError with a one-line message if it is missing, empty or not an image."""
    import cv2

    p = Path(path)
    if not p.is_file():
        raise ValueError(f"image file not found: {p}")
    if p.stat().st_size == 0:
        raise ValueError(f"image file is empty: {p}")
    img = cv2.imread(str(p), cv2.IMREAD_GRAYSCALE if gray else cv2.IMREAD_UNCHANGED)
    if img is None or img.size == 0:
        raise ValueError(f"cannot read image {p}: not an image format OpenCV reads, or corrupt")
    if img.dtype not in (np.uint8, np.uint16, np.float32):
        img = img.astype(np.float32)
    return img


def write_png(path, img: np.ndarray) -> None:
    """Write an 8- or 16-bit grey PNG whole or not at all."""
    import cv2

    ok, buf = cv2.imencode(".png", img)
    if not ok:
        raise ValueError(f"cannot encode {path} as PNG")
    atomic_write(path, buf.tobytes())
