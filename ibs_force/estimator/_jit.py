"""The numba set-up of the compiled kernels (the ``_*_kernels`` modules of this package).

The kernel modules take ``njit`` from here, so that before any kernel is decorated:

* numba's cache folder is the user's cache folder, never the install (public
  configuration, always applied);
* for the numba versions ``NUMBA_PATCHED``, three patches of numba's private API: the
  kernels' cache is keyed by their content rather than their path (``_cache_by_content``),
  saves into it are serialised by a file lock (``_serialise_cache_saves``), and numba's
  numpy implementations are registered without its BLAS probe
  (``_register_numpy_without_blas_probe``).

Outside ``NUMBA_PATCHED``, or where numba lacks a private name the patches use, they are
all skipped with one ``NumbaVersionWarning``: the kernels then compile and cache as numba
does by default.
"""

from __future__ import annotations

import hashlib
import os
import re
import sys
import warnings
from pathlib import Path

#: the numba versions (major, minor) from ``NUMBA_PATCHED[0]`` up to, not including,
#: ``NUMBA_PATCHED[1]`` whose private API the patches were written against: in
#: ``numba.core.caching`` ``UserProvidedCacheLocator`` (its ``from_function`` and
#: ``get_suitable_cache_subpath``), ``CacheImpl._locator_classes``, ``_hash_source_file``
#: (the source stamped by content, new in 0.68) and ``IndexDataCacheFile`` (``save``,
#: ``_index_path``); ``numba.np.linalg.ensure_blas`` and ``numba.np.arraymath``.
#: pyproject.toml's numba requirement ends at the same version.
NUMBA_PATCHED = ((0, 68), (0, 69))

#: the folder prefix of the kernels' content-keyed cache (``_cache_by_content``)
CACHE_FOLDER_PREFIX = "ibs_force_kernels_"

#: the kernel modules' files: every ``_*_kernels.py`` beside this file (absolute paths, sorted)
KERNEL_FILES = tuple(sorted(str(p) for p in Path(os.path.abspath(__file__)).parent.glob("_*_kernels.py")))

#: the kernel modules' names (``ibs_force.estimator._contour_kernels``, ...), as KERNEL_FILES
KERNEL_MODULES = tuple(f"{__package__}.{Path(f).stem}" for f in KERNEL_FILES)


class NumbaVersionWarning(UserWarning):
    """The installed numba is not one the kernels' cache patches were written for."""


def _user_cache_dir() -> str:
    """Where the compiled kernels are cached: the user's cache folder, never the install
    (``$NUMBA_CACHE_DIR`` if set, else ``$XDG_CACHE_HOME/ibs-force/numba`` or
    ``~/.cache/ibs-force/numba``)."""
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return str(Path(base) / "ibs-force" / "numba")


if "numba" in sys.modules:  # numba read its configuration already: tell it directly
    import numba

    if not numba.config.CACHE_DIR:
        numba.config.CACHE_DIR = _user_cache_dir()
else:
    os.environ.setdefault("NUMBA_CACHE_DIR", _user_cache_dir())

import numba  # noqa: E402  (after the cache folder is set)
from numba import njit  # noqa: E402, F401  (the kernel modules' decorator)


def _numba_version(version: str) -> tuple[int, int] | None:
    """(major, minor) of a numba version string; None where it does not start so."""
    m = re.match(r"(\d+)\.(\d+)", version)
    return (int(m.group(1)), int(m.group(2))) if m else None


def _private_api_missing() -> list[str]:
    """The private names of NUMBA_PATCHED's API that this numba lacks (none: [])."""
    from numba.core import caching

    missing = [
        name
        for name in ("UserProvidedCacheLocator", "CacheImpl", "_hash_source_file", "IndexDataCacheFile")
        if not hasattr(caching, name)
    ]
    if not isinstance(getattr(getattr(caching, "CacheImpl", None), "_locator_classes", None), list):
        missing.append("CacheImpl._locator_classes")
    if not callable(getattr(getattr(caching, "IndexDataCacheFile", None), "save", None)):
        missing.append("IndexDataCacheFile.save")
    try:
        import numba.np.linalg as numba_linalg
    except ImportError:
        numba_linalg = None
    if not callable(getattr(numba_linalg, "ensure_blas", None)):
        missing.append("numba.np.linalg.ensure_blas")
    return missing


def _patchable(version: str) -> bool:
    """Whether numba ``version`` lies in NUMBA_PATCHED and has the private names the
    patches use; else a NumbaVersionWarning (once: this module runs once a process)."""
    lo, hi = NUMBA_PATCHED
    v = _numba_version(version)
    if v is None or not lo <= v < hi:
        found = f"numba {version} is installed"
    else:
        missing = _private_api_missing()
        if not missing:
            return True
        found = f"numba {version} lacks {', '.join(missing)}"
    warnings.warn(
        f"ibs-force: the kernels' cache patches target numba's private caching API of versions "
        f"{lo[0]}.{lo[1]} to before {hi[0]}.{hi[1]}, and {found}: the patches are skipped, and the kernels "
        "are compiled and cached by numba's defaults (a cache per install, its saves not locked: compile "
        "once, e.g. `ibs-force compile`, before running processes in parallel)",
        NumbaVersionWarning,
        stacklevel=2,
    )
    return False


def _kernels_digest() -> str:
    """16 hex digits of the SHA-256 of every kernel module's content, in KERNEL_FILES' order."""
    h = hashlib.sha256()
    for f in KERNEL_FILES:
        h.update(Path(f).name.encode() + b"\0" + Path(f).read_bytes() + b"\0")
    return h.hexdigest()[:16]


def _cache_by_content() -> None:
    """Numba names a module's cache folder after the module's path, so every clone and
    virtual environment would compile the kernels anew. Their folder is named after the
    kernel modules' content instead, all of them together (numba's own check of each
    file's content stays): every install of the same kernels shares one cache. All of
    them, because a kernel's cached code holds the kernels it calls or inlines from the
    other modules, which numba's per-file check does not see."""
    from numba.core import caching

    files = frozenset(KERNEL_FILES)
    folder = CACHE_FOLDER_PREFIX + _kernels_digest()
    locators = caching.CacheImpl._locator_classes

    class _ContentKeyedLocator(caching.UserProvidedCacheLocator):
        @classmethod
        def get_suitable_cache_subpath(cls, py_file):
            return folder

        @classmethod
        def from_function(cls, py_func, py_file):
            return super().from_function(py_func, py_file) if os.path.abspath(py_file) in files else None

    if not any(c.__name__ == "_ContentKeyedLocator" for c in locators):
        locators.insert(0, _ContentKeyedLocator)


def _serialise_cache_saves() -> None:
    """Numba saves a cache entry by reading the function's index, taking the first free
    data-file number and writing both back, with no lock: two processes compiling one
    kernel for two image types at once (the test controller's two compile steps, a Dask
    cluster's workers on a new machine) could both take the same number, and the index
    of one then names the other's code, for other array types. Saves into the kernels'
    cache hold an exclusive lock on a file beside the index (POSIX ``fcntl``; elsewhere
    numba's own saves)."""
    try:
        import fcntl
    except ImportError:
        return
    from numba.core import caching

    cls = caching.IndexDataCacheFile
    save = cls.save
    if getattr(save, "serialised", False):
        return

    def locked_save(self, key, data):
        index = getattr(self, "_index_path", "")
        if not os.path.basename(os.path.dirname(index)).startswith(CACHE_FOLDER_PREFIX):
            return save(self, key, data)
        with open(index + ".lock", "a") as lock:
            fcntl.flock(lock, fcntl.LOCK_EX)  # released when the file closes
            return save(self, key, data)

    locked_save.serialised = True
    cls.save = locked_save


def _register_numpy_without_blas_probe() -> None:
    """Numba registers its numpy implementations on the first call of a compiled kernel;
    the module of numpy's array functions probes for BLAS by importing ``scipy.linalg``,
    a noticeable part of a one-image ``estimate``'s start-up. No kernel uses BLAS, and
    scipy is a dependency, so that module is imported now with the probe answering yes
    at once; numba's linear algebra keeps its own check (restored at once)."""
    import numba.np.linalg as numba_linalg

    if "numba.np.arraymath" in sys.modules:
        return
    probe = numba_linalg.ensure_blas
    numba_linalg.ensure_blas = lambda: None
    try:
        import numba.np.arraymath  # noqa: F401
    finally:
        numba_linalg.ensure_blas = probe


if _patchable(numba.__version__):
    _cache_by_content()
    _serialise_cache_saves()
    _register_numpy_without_blas_probe()
