"""Process tuning for a stream of frames: the allocator keeps a frame's buffers for the
next, and OpenCV runs a frame's small operations on one thread. Neither changes a result."""

from __future__ import annotations

from functools import lru_cache

#: glibc's allocator: blocks below this many bytes come from the heap, and up to
#: KEEP_FREED_BYTES of freed heap stay with the process (``keep_freed_memory``): more
#: than one frame's masks and OpenCV's work buffers at the image sizes the project reads
HEAP_BLOCK_BYTES = 32 << 20
KEEP_FREED_BYTES = 64 << 20


@lru_cache(maxsize=1)
def keep_freed_memory() -> bool:
    """Keep a frame's buffers for the next frame (glibc on Linux; elsewhere nothing).

    By default glibc hands every buffer over 128 KiB back to the system when it is freed
    and maps fresh pages for the next, so each frame's masks and OpenCV's work buffers
    page-fault again (``ibs-force bench`` counts the faults). Called on the first
    ``estimate``; it raises glibc's mmap threshold to HEAP_BLOCK_BYTES and its trim
    threshold to KEEP_FREED_BYTES for the whole process, which then keeps up to that
    much freed memory.

    Returns
    -------
    bool
        True if the allocator was tuned.
    """
    import ctypes
    import sys

    if not sys.platform.startswith("linux"):
        return False
    try:
        libc = ctypes.CDLL("libc.so.6")
        mallopt = libc.mallopt
    except (OSError, AttributeError):  # not glibc
        return False
    M_TRIM_THRESHOLD, M_MMAP_THRESHOLD = -1, -3  # glibc's malloc.h
    return bool(mallopt(M_MMAP_THRESHOLD, HEAP_BLOCK_BYTES)) and bool(mallopt(M_TRIM_THRESHOLD, KEEP_FREED_BYTES))


class SerialOpenCV:
    """OpenCV on one thread for the duration of a ``with`` block, then as it was (also
    when the block raises): on a frame's small operations its thread pool's hand-offs
    cost more than they gain."""

    def __enter__(self):
        import cv2

        self._n = cv2.getNumThreads()
        cv2.setNumThreads(1)
        return self

    def __exit__(self, *exc):
        import cv2

        cv2.setNumThreads(self._n)
