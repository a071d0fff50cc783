"""Input files: images and depth images, checked and read."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np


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
        why = (
            "it declares more pixels than OpenCV reads (2^30)"
            if "MAX_IMAGE_PIXELS" in str(exc)
            else "OpenCV refused it"
        )
        raise ValueError(f"cannot read image {p}: {why}") from None
    if img is None or img.size == 0:
        raise ValueError(f"cannot read image {p}: not an image format OpenCV reads, or corrupt")
    if img.dtype not in (np.uint8, np.uint16, np.float32):
        img = img.astype(np.float32)
    return img


#: a 16-bit PNG depth image holds millimetres
DEPTH_PNG_M = 0.001
#: the depth image formats read, by suffix: what each holds
DEPTH_FORMATS = {".npy": "a NumPy array of floats in metres", ".png": "a 16-bit PNG of millimetres"}


def read_depth(path: str | Path) -> np.ndarray:
    """A depth image file as z-depth in metres, (h, w) float (NaN: no return): ``.npy``
    of floats in metres (NaN or 0: no return), or a 16-bit PNG of millimetres (0: no
    return): ``DEPTH_FORMATS``. ValueError with a one-line message naming the file
    otherwise: another suffix, or a file that is not what its suffix says."""
    p = check_input_path(path, "depth image")
    suffix = p.suffix.lower()
    if suffix not in DEPTH_FORMATS:
        kind = f"a {suffix} file" if suffix else "a file without a suffix"
        formats = " or ".join(f"{k} ({v})" for k, v in DEPTH_FORMATS.items())
        raise ValueError(f"depth image {p}: {kind} is not a depth image format read here: give {formats}")
    if suffix == ".npy":
        try:
            z = np.load(p, allow_pickle=False)
        except (ValueError, OSError, EOFError) as exc:
            raise ValueError(f"depth image {p}: not a NumPy array file ({' '.join(str(exc).split())})") from None
        if not np.issubdtype(z.dtype, np.floating):
            raise ValueError(f"depth image {p}: a .npy depth image holds floats in metres, got {z.dtype}")
        return np.where(z > 0, z, np.nan)
    img = read_image(p)
    if img.dtype != np.uint16 or img.ndim != 2:
        raise ValueError(
            f"depth image {p}: a PNG depth image is one channel of 16 bits (millimetres), "
            f"got {img.dtype} with shape {img.shape}"
        )
    return np.where(img > 0, img * DEPTH_PNG_M, np.nan)
