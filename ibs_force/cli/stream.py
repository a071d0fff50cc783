"""``ibs-force estimate`` on a stream of frames: many images, a folder, or a video, in one
process; one record per frame as JSON lines or CSV."""

from __future__ import annotations

import csv
import json
import math
from collections.abc import Iterator
from pathlib import Path

import numpy as np

from ibs_force.cli.errors import UserError

IMAGE_SUFFIXES = {".png", ".tif", ".tiff", ".jpg", ".jpeg", ".bmp", ".pgm", ".ppm", ".pnm", ".exr", ".webp"}
VIDEO_SUFFIXES = {".mp4", ".avi", ".mov", ".mkv", ".m4v", ".mpg", ".mpeg", ".webm", ".wmv"}
CSV_FIELDS = (
    "frame",
    "source",
    "timestamp_s",
    "fx_N",
    "fy_N",
    "fz_N",
    "force_err_N",
    "tx_Nm",
    "ty_Nm",
    "tz_Nm",
    "flags",
    "error",
)


def is_stream(paths: list[str]) -> bool:
    """True if the inputs are more than one image, a folder or a video."""
    return len(paths) > 1 or any(Path(p).is_dir() or Path(p).suffix.lower() in VIDEO_SUFFIXES for p in paths)


def expand_sources(paths: list[str]) -> list[Path]:
    """The inputs in order, folders replaced by their image files (sorted by name); each
    checked to exist. A one-line UserError otherwise."""
    out = []
    for p in map(Path, paths):
        if p.is_dir():
            files = sorted(q for q in p.iterdir() if q.suffix.lower() in IMAGE_SUFFIXES and q.is_file())
            if not files:
                raise UserError(f"folder {p} holds no image files ({', '.join(sorted(IMAGE_SUFFIXES))})")
            out += files
        elif p.is_file():
            out.append(p)
        else:
            raise UserError(f"input not found: {p}")
    return out


def iter_frames(sources: list[Path]) -> Iterator[tuple[int, str, float | None, object]]:
    """(frame index, source, timestamp in s or None, image array or the ValueError that
    refused it), over images and the frames of videos (``cv2.VideoCapture``; timestamps
    from the container)."""
    import cv2

    from ibs_force.estimator.io import read_image

    k = 0
    for src in sources:
        if src.suffix.lower() in VIDEO_SUFFIXES:
            cap = cv2.VideoCapture(str(src))
            if not cap.isOpened():
                yield k, str(src), None, ValueError(f"cannot open video {src}")
                k += 1
                continue
            try:
                while True:
                    ok, frame = cap.read()
                    if not ok:
                        break
                    t = cap.get(cv2.CAP_PROP_POS_MSEC) / 1e3
                    yield k, str(src), (t if math.isfinite(t) else None), frame
                    k += 1
            finally:
                cap.release()
        else:
            try:
                img = read_image(src)
            except ValueError as exc:
                img = exc
            yield k, str(src), None, img
            k += 1


def frame_count(sources: list[Path]) -> int | None:
    """Frames to come (None if a video does not say)."""
    import cv2

    n = 0
    for src in sources:
        if src.suffix.lower() in VIDEO_SUFFIXES:
            cap = cv2.VideoCapture(str(src))
            m = int(cap.get(cv2.CAP_PROP_FRAME_COUNT)) if cap.isOpened() else 0
            cap.release()
            if m <= 0:
                return None
            n += m
        else:
            n += 1
    return n


def _finite(x) -> bool:
    return x is None or all(math.isfinite(v) for v in np.ravel(x))


def record(k: int, src: str, t: float | None, est=None, error: str | None = None) -> dict:
    """One frame's record: JSON-ready, never NaN (a frame whose force is not finite is an
    error record)."""
    rec = {"frame": k, "source": src, "timestamp_s": t}
    if est is not None and not (_finite(est.force_N) and _finite(est.torque_Nm) and _finite(est.force_err_N)):
        est, error = None, "the force is not finite (NaN or infinity)"
    if est is None:
        rec.update(force_N=None, force_err_N=None, torque_Nm=None, flags=[], warnings=[], error=error)
    else:
        rec.update(
            force_N=est.force_N.tolist(),
            force_err_N=float(est.force_err_N),
            torque_Nm=None if est.torque_Nm is None else est.torque_Nm.tolist(),
            flags=list(est.quality.flags),
            warnings=list(est.warnings),
            error=None,
        )
    return rec


class Writer:
    """Records to a text stream as JSON lines or CSV (a header first)."""

    def __init__(self, out, fmt: str):
        self.out, self.fmt = out, fmt
        if fmt == "csv":
            self.csv = csv.writer(out, lineterminator="\n")
            self.csv.writerow(CSV_FIELDS)

    def write(self, rec: dict) -> None:
        if self.fmt == "jsonl":
            self.out.write(json.dumps(rec, allow_nan=False) + "\n")
        else:
            F = rec["force_N"] or [None] * 3
            T = rec["torque_Nm"] or [None] * 3
            self.csv.writerow(
                [
                    rec["frame"],
                    rec["source"],
                    rec["timestamp_s"],
                    *F,
                    rec["force_err_N"],
                    *T,
                    " ".join(rec["flags"]),
                    rec["error"] or "",
                ]
            )
        self.out.flush()


def run_stream(
    frames, cam, th, com, cut: bool, threshold, writer: Writer, progress=None, range_m: float | None = None
) -> tuple[int, int]:
    """Estimate every frame; (frames done, frames refused). A refused frame (unreadable,
    the wrong size) is a record with its error, and the stream goes on."""
    from ibs_force.estimator.estimate import estimate

    done = bad = 0
    for k, src, t, img in frames:
        if isinstance(img, Exception):
            writer.write(record(k, src, t, error=" ".join(str(img).split())))
            bad += 1
        else:
            try:
                est = estimate(img, cam, thruster=th, com=com, threshold=threshold, cut=cut, range_m=range_m)
                writer.write(record(k, src, t, est))
                done += 1
            except ValueError as exc:
                writer.write(record(k, src, t, error=" ".join(str(exc).split())))
                bad += 1
        if progress:
            progress()
    return done, bad
