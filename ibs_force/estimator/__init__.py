"""ibs-force estimator: the onboard side and the physics shared by all layers.

Plain numpy/scipy/OpenCV on SI floats, kernels compiled with numba. Nothing here imports
``render``, ``calib``, ``cli``, ``sweep``, ``study`` or ``tolerances``, nor matplotlib.
The image pipeline: ``estimate`` (the stages and the public ``estimate``), ``validators``
(its arguments' checks), ``quality`` (the error model and the flags), ``_runtime``
(process tuning).
"""

from ibs_force.estimator.frames import R_T_from_M_krylov
from ibs_force.estimator.thruster import Thruster

__all__ = ["Thruster", "R_T_from_M_krylov"]
