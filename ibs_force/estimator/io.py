"""Files: images in, anything out whole or not at all."""
from __future__ import annotations

import os
import tempfile
from pathlib import Path

import numpy as np


def atomic_write(path: str | Path, data: bytes) -> None:
    """Write ``data`` to ``path`` whole or not at all (see ``write_all``)."""
    write_all({path: data})


def write_all(outputs: dict) -> None:
    """Write several files, {path: bytes}, all or none: each goes to a temporary file beside
    it first (its name cut to 200 characters so that any legal name serves); only when all
    are written are they renamed into place."""
    staged = []
    try:
        for path, data in outputs.items():
            path = Path(path)
            fd, tmp = tempfile.mkstemp(dir=path.parent if str(path.parent) else ".", prefix=f".{path.name[:200]}.")
            staged.append((tmp, path))
            with os.fdopen(fd, "wb") as fh:
                fh.write(data)
            umask = os.umask(0)
            os.umask(umask)
            os.chmod(tmp, 0o666 & ~umask)  # mkstemp's 0600 is not what a user expects of an output
        for tmp, path in staged:
            os.replace(tmp, path)
    except BaseException:
        for tmp, _ in staged:
            if os.path.exists(tmp):
                os.unlink(tmp)
        raise


def png_bytes(img: np.ndarray, what="image") -> bytes:
    """An 8- or 16-bit grey PNG's bytes."""
    import cv2

    ok, buf = cv2.imencode(".png", img)
    if not ok:
        raise ValueError(f"cannot encode the {what} as PNG")
    return buf.tobytes()


def check_output_path(path: str | Path, option: str, inputs=()) -> Path:
    """The one check of an output path, before any work: a ``ValueError`` naming the
    option and the path if it is empty, a folder, under a missing folder or a file, not
    writable, too long a name for the file system, or one of the ``inputs``."""
    if not str(path).strip():
        raise ValueError(f"{option}: the output path is empty")
    p = Path(path)
    if any(len(part.encode()) > 255 for part in p.parts):
        raise ValueError(f"{option}: a name in the path is longer than the file system allows (255 bytes)")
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
    for inp in inputs:
        if inp is not None and Path(inp).exists() and p.exists() and p.resolve() == Path(inp).resolve():
            raise ValueError(f"{option} {p}: is also an input; choose another file")
    return p


def check_input_path(path: str | Path, what: str) -> Path:
    """The one check of an input file: a ``ValueError`` naming ``what`` ("image file",
    "camera file", "mesh file") and the path if it is a folder, missing or not readable."""
    p = Path(path)
    if p.is_dir():
        raise ValueError(f"{what} {p}: is a folder, not a file")
    if not p.is_file():
        raise ValueError(f"{what} not found: {p}")
    if not os.access(p, os.R_OK):
        raise ValueError(f"{what} {p}: no permission to read it")
    return p


def read_image(path: str | Path) -> np.ndarray:
    """An image file as an array, as stored: (h, w) or (h, w, c), uint8, uint16 or
    float32; ValueError with a one-line message if it is missing, empty or not an image."""
    import cv2

    p = check_input_path(path, "image file")
    if p.stat().st_size == 0:
        raise ValueError(f"image file is empty: {p}")
    try:
        img = cv2.imread(str(p), cv2.IMREAD_UNCHANGED)
    except cv2.error as exc:  # e.g. a declared size beyond OpenCV's pixel limit
        why = ("it declares more pixels than OpenCV reads (2^30)" if "MAX_IMAGE_PIXELS" in str(exc)
               else "OpenCV refused it")
        raise ValueError(f"cannot read image {p}: {why}") from None
    if img is None or img.size == 0:
        raise ValueError(f"cannot read image {p}: not an image format OpenCV reads, or corrupt")
    if img.dtype not in (np.uint8, np.uint16, np.float32):
        img = img.astype(np.float32)
    return img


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


#: a 16-bit PNG depth image holds millimetres
DEPTH_PNG_M = 0.001


def read_depth(path: str | Path) -> np.ndarray:
    """A depth image file as z-depth in metres, (h, w) float (NaN: no return): ``.npy``
    of floats in metres (NaN or 0: no return), or a 16-bit PNG of millimetres (0: no
    return). ValueError with a one-line message naming the file otherwise."""
    p = check_input_path(path, "depth image")
    if p.suffix.lower() == ".npy":
        try:
            z = np.load(p, allow_pickle=False)
        except (ValueError, OSError, EOFError) as exc:
            raise ValueError(f"depth image {p}: not a NumPy array file ({' '.join(str(exc).split())})") from None
        if not np.issubdtype(z.dtype, np.floating):
            raise ValueError(f"depth image {p}: a .npy depth image holds floats in metres, got {z.dtype}")
        return np.where(z > 0, z, np.nan)
    img = read_image(p)
    if img.dtype != np.uint16 or img.ndim != 2:
        raise ValueError(f"depth image {p}: a PNG depth image is one channel of 16 bits (millimetres), "
                         f"got {img.dtype} with shape {img.shape}")
    return np.where(img > 0, img * DEPTH_PNG_M, np.nan)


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
            raise ValueError(f"{path}: depths beyond {65535 * DEPTH_PNG_M:g} m do not fit a 16-bit PNG of "
                             "millimetres; write .npy")
        return png_bytes(mm.astype(np.uint16), "depth image")
    raise ValueError(f"{path}: a depth image is written as .npy (metres) or .png (16-bit millimetres)")
