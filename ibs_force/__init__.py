"""ibs-force: the force of an ion beam shepherd's plume on space debris, from what a camera sees.

The Python API (physics and conventions: docs/physics.md in the repository):

* ``estimate(image, camera, *, thruster=None, com=None, cut=True, threshold=None,
  depth=None, range_m=None, levels=None)`` -> ``Estimate``: force (N) and torque (N m) in the thruster
  frame T from one image, its stated error and what was found wrong (``Estimate.quality``);
  bad arguments raise TypeError or ValueError naming them;
* ``load_camera(path)`` -> ``Camera``: a camera file;
* ``Thruster``: beam parameters, the study's LEOSWEEP thruster by default.

Subpackages: ``ibs_force.estimator`` (the onboard core: beam models, frames, methods 1-3,
image to force), ``ibs_force.render`` (synthetic images, mesh truth), ``ibs_force.calib``
(camera calibration), ``ibs_force.cli`` (the ``ibs-force`` command).
Names are imported when first used, so ``import ibs_force`` costs nothing.
"""

from __future__ import annotations

from ibs_force._lazy import lazy_names

__version__ = "0.2.0"

_API = {
    "estimate": "ibs_force.estimator.estimate",
    "Estimate": "ibs_force.estimator.estimate",
    "load_camera": "ibs_force.estimator.camera",
    "Camera": "ibs_force.estimator.camera",
    "Thruster": "ibs_force.estimator.thruster",
    "track": "ibs_force.tracking.track",
    "TrackResult": "ibs_force.tracking.track",
    "estimate_stream": "ibs_force.estimator.stream",
}

__all__ = ["__version__", *_API]


__getattr__, __dir__ = lazy_names("ibs_force", globals(), _API)
