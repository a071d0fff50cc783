"""A tumbling target over time: its motion, bodies, scenes and rendered sequences
(``motion``, ``bodies``, ``scenes``, ``sequence``), the smoother over per-frame forces
(``filter``), the motion between depth images and the spin and CoM from it
(``registration``, ``kinematics``), the figures against a sequence's truth (``score``) and
``track``, which puts them together (also ``ibs_force.track``).
"""

from ibs_force.tracking.track import TrackResult, track

__all__ = ["TrackResult", "track"]
