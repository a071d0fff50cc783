"""Streams of frames: one estimate per image, or per (image, depth) pair of an RGB-D camera.

``estimate_stream`` checks the camera and the beam once and hands every frame the same
``Camera`` object, so what ``estimate`` keeps per camera object (the cut cone's blocks,
the pixels' rays of a distorted lens, the cone's place in the view) is built on the first
frame and reused on the others. A frame that cannot be estimated (an unreadable image, a
depth image of another size, one that disagrees with its image) yields a ``FrameError``
and the stream goes on.
"""

from __future__ import annotations

from collections.abc import Iterable, Iterator
from dataclasses import dataclass

from ibs_force.estimator.estimate import Estimate, estimate
from ibs_force.estimator.validators import check_camera, check_thruster


@dataclass
class FrameError:
    """A frame of a stream without an estimate: its ``index`` (0-based, in the stream's
    order), the exception's type name ``kind`` and its message ``error``."""

    index: int
    kind: str
    error: str

    def to_dict(self) -> dict:
        """Plain JSON-ready values."""
        return {"frame": self.index, "error": self.error, "kind": self.kind}


def _split(frame):
    """A frame as (image, depth): an image alone, or an (image, depth) pair (a tuple or
    list of two)."""
    if isinstance(frame, (tuple, list)) and len(frame) == 2:
        return frame[0], frame[1]
    return frame, None


def estimate_stream(
    frames: Iterable,
    camera,
    *,
    thruster=None,
    com=None,
    cut: bool = True,
    threshold: float | None = None,
    range_m: float | None = None,
) -> Iterator[Estimate | FrameError]:
    """One ``estimate`` per frame of ``frames``, lazily, in order.

    Parameters
    ----------
    frames : iterable
        Images (each as ``estimate``'s ``image``: an array (h, w[, c]) or a path), or
        ``(image, depth)`` pairs (``depth`` as ``estimate``'s: (h, w) z-depth, metres, or
        a path; None for an image alone).
    camera : Camera or str or Path
        The camera of every frame (read once when a path).
    thruster, com, cut, threshold, range_m
        As ``estimate``'s, the same for every frame (``range_m`` for frames without depth).

    Yields
    ------
    Estimate or FrameError
        The frame's estimate (force_N (3,) N, frame T, ...), or why it has none.

    Raises
    ------
    TypeError, ValueError
        A camera or thruster that is not one (checked before the first frame).
    """
    cam = check_camera(camera)
    th = check_thruster(thruster)
    for k, frame in enumerate(frames):
        image, depth = _split(frame)
        try:
            rng = None if depth is not None else range_m
            yield estimate(image, cam, thruster=th, com=com, cut=cut, threshold=threshold, depth=depth, range_m=rng)
        except (TypeError, ValueError, OSError) as exc:
            yield FrameError(k, type(exc).__name__, str(exc))
