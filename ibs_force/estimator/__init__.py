"""ibs-force estimator: the onboard side and the physics shared by all layers.

Plain numpy/scipy on SI floats. Nothing here imports ``render`` or ``calib``.
"""
from ibs_force.estimator.thruster import Thruster
from ibs_force.estimator.frames import R_T_from_M_krylov

__all__ = ["Thruster", "R_T_from_M_krylov"]
