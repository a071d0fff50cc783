"""A tumbling target over time: its motion and rendered sequences (``motion``,
``sequence``), the smoother over per-frame forces (``filter``), the rotation and CoM from
depth images (``registration``) and ``track``, which puts them together (also
``ibs_force.track``).
"""

from ibs_force.tracking.track import TrackResult, track

__all__ = ["TrackResult", "track"]
