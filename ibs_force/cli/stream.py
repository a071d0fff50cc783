"""``ibs-force estimate`` on a stream of frames: many images, a folder, or a video, in one
process; one record per frame as JSON lines or CSV.

What can be checked before any record is written is: every input exists, a folder holds
images, and every video opens and yields a first frame of the camera's size
(``probe_videos``). A frame that cannot be read or estimated later is an error record;
frames a video declares but never yields (a file cut short) are counted
(``Frames.missing``); records that would all be errors are never written
(``run_stream``): the stream is then refused in one line, like one image."""

from __future__ import annotations

import csv
import json
import math
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ibs_force.cli.errors import NativeStderr, UserError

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
#: the flags that mark a frame without a meaningful answer (its force stands, zero, but says nothing)
NO_ANSWER_FLAGS = ("noise_only",)


def is_stream(paths: list[str]) -> bool:
    """True if the inputs are more than one image, a folder or a video."""
    return len(paths) > 1 or any(Path(p).is_dir() or is_video(Path(p)) for p in paths)


def is_video(p: Path) -> bool:
    return p.suffix.lower() in VIDEO_SUFFIXES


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


def named(exc: Exception, what: str) -> str:
    """A refusal of an image's (``validators.check_image``: "image is ...", "image: ...")
    on one line, the image named: ``what`` ("image a.png", "frame 3 of video v.mkv")."""
    msg = " ".join(str(exc).split())
    return what + msg[len("image") :] if msg.startswith("image") else f"{what}: {msg}"


def _open_video(src: Path):
    """``cv2.VideoCapture`` of a video, FFmpeg's own lines kept off stderr: (capture, the
    native reason if it did not open, else "")."""
    import cv2

    with NativeStderr() as native:
        cap = cv2.VideoCapture(str(src))
        opened = cap.isOpened()
    return cap, ("" if opened else native.reason or "no reason given")


def _read(cap):
    """One frame of an open capture, FFmpeg's lines kept off stderr: (ok, frame, reason)."""
    with NativeStderr() as native:
        ok, frame = cap.read()
    return ok, frame, native.reason


def probe_videos(sources: list[Path], cam) -> dict:
    """Every video of the stream checked before any record: it opens, and its first frame
    is read and fits the camera (``validators.check_image``). Returns its declared frame
    count by path (None where the container does not say); a one-line UserError naming the
    video otherwise."""
    import cv2

    from ibs_force.estimator.validators import check_image

    declared = {}
    for src in sources:
        if not is_video(src):
            continue
        cap, why = _open_video(src)
        try:
            if why:
                raise UserError(f"video {src}: cannot be opened: not a video OpenCV reads, or no frames in it ({why})")
            n = int(cap.get(cv2.CAP_PROP_FRAME_COUNT))
            ok, frame, why = _read(cap)
            if not ok:
                raise UserError(f"video {src}: no frame of it can be read ({why or 'it holds none'})")
            try:
                check_image(frame, cam)
            except ValueError as exc:
                raise UserError(named(exc, f"frame 0 of video {src}")) from None
        finally:
            with NativeStderr():
                cap.release()
        declared[src] = n if n > 0 else None
    return declared


def frame_total(sources: list[Path], declared: dict) -> int | None:
    """Frames to come (None if a video does not say how many it holds)."""
    counts = [declared[s] if is_video(s) else 1 for s in sources]
    return None if None in counts else sum(counts)


@dataclass
class Frames:
    """The frames of the sources in order: iterate for (frame index, source, timestamp in s
    or None, image array or the ValueError that refused it), images read with
    ``io.read_image`` and videos with ``cv2.VideoCapture`` (timestamps from the container),
    native lines kept off stderr. ``declared``: videos' declared frame counts
    (``probe_videos``). After the iteration, ``missing`` lists (video, frames read, frames
    declared) for each video that ended short of its count."""

    sources: list
    declared: dict = field(default_factory=dict)
    missing: list = field(default_factory=list)

    def __iter__(self) -> Iterator[tuple[int, str, float | None, object]]:
        k = 0
        for src in self.sources:
            if is_video(src):
                for t, frame in self._video(src):
                    yield k, str(src), t, frame
                    k += 1
            else:
                yield k, str(src), None, read_image_quietly(src)
                k += 1

    def _video(self, src: Path):
        import cv2

        cap, why = _open_video(src)
        if why:  # it opened at the probe: something changed since
            yield None, ValueError(f"cannot open video {src} ({why})")
            return
        n = 0
        try:
            while True:
                ok, frame, _ = _read(cap)
                if not ok:
                    break
                t = cap.get(cv2.CAP_PROP_POS_MSEC) / 1e3
                yield (t if math.isfinite(t) else None), frame
                n += 1
        finally:
            with NativeStderr():
                cap.release()
        want = self.declared.get(src)
        if want is not None and n < want:
            self.missing.append((str(src), n, want))


#: the files of a folder of depth images (``--depth DIR``): ``io.read_depth``'s formats
DEPTH_SUFFIXES = {".npy", ".png"}


def depth_frames(depth_dir, sources: list[Path]):
    """A stream's depth images from a folder of them (``--depth DIR``): a function
    (frame index, source) -> the frame's depth file, matched to the images by stem (a.png
    and a.npy), else (no image's stem among them, or frames of a video) by order. A frame
    without one raises ValueError (its record's error: the stream goes on). A UserError
    for a folder without depth files (depth_dir: str or Path)."""
    depth_dir = Path(depth_dir)
    files = sorted(q for q in depth_dir.iterdir() if q.is_file() and q.suffix.lower() in DEPTH_SUFFIXES)
    if not files:
        raise UserError(f"--depth folder {depth_dir} holds no depth images (.npy metres or 16-bit PNG millimetres)")
    by_stem = {}
    for q in files:
        by_stem.setdefault(q.stem, q)
    by_name = any(p.stem in by_stem for p in sources if not is_video(p))

    def find(k: int, src: str) -> Path:
        if by_name and not is_video(Path(src)):
            q = by_stem.get(Path(src).stem)
            why = f"no depth image {Path(src).stem}.npy or .png"
        else:
            q = files[k] if k < len(files) else None
            why = f"no depth image number {k + 1} (it holds {len(files)})"
        if q is None:
            raise ValueError(f"{why} in {depth_dir} for frame {k} ({src})")
        return q

    return find


def read_frame_depth(path: Path, cam) -> np.ndarray:
    """A frame's depth image read and checked against the camera (``io.read_depth``,
    ``validators.check_depth_image``): (h, w) metres, or the ValueError naming it."""
    from ibs_force.estimator.io import read_depth
    from ibs_force.estimator.validators import check_depth_image

    return check_depth_image(read_depth(path), cam, name=f"depth image {path}")


def read_image_quietly(src: Path):
    """An image file (``io.read_image``), libpng's own lines kept off stderr and their
    reason added to the refusal: the array, or the ValueError."""
    from ibs_force.estimator.io import read_image

    with NativeStderr() as native:
        try:
            return read_image(src)
        except ValueError as exc:
            err = exc
    return ValueError(f"{err} ({native.reason})" if native.reason else str(err))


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
    """Records as JSON lines or CSV (a header before the first record) to a text stream,
    or to stdout (``out`` None), each flushed (``errors.write_stdout``: a stdout that fails
    is an error). Counts what it wrote: ``written`` records, ``no_answer`` of them
    flagged without a meaningful answer (``NO_ANSWER_FLAGS``)."""

    def __init__(self, out=None, fmt: str = "jsonl"):
        self.out, self.fmt = out, fmt
        self.written = self.no_answer = 0

    def write(self, rec: dict) -> None:
        from ibs_force.cli.errors import write_stdout

        if self.fmt == "jsonl":
            text = json.dumps(rec, allow_nan=False) + "\n"
        else:
            import io

            buf = io.StringIO()
            out = csv.writer(buf, lineterminator="\n")
            if not self.written:
                out.writerow(CSV_FIELDS)
            F = rec["force_N"] or [None] * 3
            T = rec["torque_Nm"] or [None] * 3
            out.writerow(
                [rec["frame"], rec["source"], rec["timestamp_s"], *F, rec["force_err_N"], *T, " ".join(rec["flags"])]
                + [rec["error"] or ""]
            )
            text = buf.getvalue()
        if self.out is None:
            write_stdout(text)
        else:
            self.out.write(text)
            self.out.flush()
        self.written += 1
        self.no_answer += any(f in NO_ANSWER_FLAGS for f in rec["flags"])


def run_stream(
    frames,
    cam,
    th,
    com,
    cut: bool,
    threshold,
    writer: Writer,
    progress=None,
    range_m: float | None = None,
    depths=None,
    roi: bool = False,
) -> tuple[int, int]:
    """Estimate every frame, one record each, in order: (frames estimated, frames refused).
    A refused frame (unreadable, the wrong size, ``--threshold`` beyond its full scale) is
    a record with its error, and the stream goes on; error records are held until a frame
    is estimated, so that a stream of which no frame can be estimated writes nothing and
    is refused (a UserError naming the first frame and why). ``depths``: each frame's depth
    image (``depth_frames``; a missing or refused one is that frame's error record).
    ``roi``: a tracked region of interest (``estimator.stream.RegionTracker``)."""
    from ibs_force.cli.estimate_cmd import checked_gray
    from ibs_force.estimator.estimate import estimate
    from ibs_force.estimator.stream import ROI_FULL_EVERY, RegionTracker

    tracker = RegionTracker(cam, th, cut, ROI_FULL_EVERY) if roi else None
    done = refused = 0
    held = []
    for k, src, t, img in frames:
        try:
            if isinstance(img, Exception):
                raise img
            gray = checked_gray(img, cam, "image", threshold)
            depth_m = None if depths is None else read_frame_depth(depths(k, src), cam)
            kw = dict(thruster=th, com=com, threshold=threshold, cut=cut)
            if tracker is None:
                est = estimate(gray, cam, depth=depth_m, range_m=range_m, **kw)
            else:
                est = tracker.frame(gray, depth_m, range_m, kw)  # (--depth and --range: one or neither)
            rec = record(k, src, t, est)
        except ValueError as exc:
            if tracker is not None:  # a frame refused before the tracker saw it: the next one whole
                tracker.lost()
            rec = record(k, src, t, error=" ".join(str(exc).split()))
        if rec["error"] is None:
            for r in held:
                writer.write(r)
            held = []
            writer.write(rec)
            done += 1
        else:
            refused += 1
            (held.append if not writer.written else writer.write)(rec)
        if progress:
            progress()
    if not writer.written:
        first = held[0] if held else None
        more = f" (and {refused - 1} more refused)" if refused > 1 else ""
        where = f"frame {first['frame']} ({first['source']}): {first['error']}" if first else "no frames"
        raise UserError(f"no frame could be estimated: {where}{more}")
    return done, refused
