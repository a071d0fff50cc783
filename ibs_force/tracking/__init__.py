"""A tumbling target over time: its motion and rendered sequences (``motion``,
``sequence``), the smoother over per-frame forces (``filter``), the rotation and CoM from
depth images (``registration``) and ``track``, which puts them together.

``ibs_force.track`` is both this package and the API's function: once the package is
imported it stands in ``ibs_force``'s namespace, so the package itself is callable and
calls ``track.track`` (``ibs_force.track(frames, camera, fps)`` whatever was imported
first).
"""

import sys
import types

from ibs_force.track.track import TrackResult, track

__all__ = ["TrackResult", "track"]


class _CallablePackage(types.ModuleType):
    def __call__(self, *args, **kwargs):
        return track(*args, **kwargs)


sys.modules[__name__].__class__ = _CallablePackage
