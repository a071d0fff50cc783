import os

os.environ.setdefault("PYOPENGL_PLATFORM", "egl")

import pytest

from ibs_force.estimator.thruster import Thruster
from ibs_force.study import rel_error


@pytest.fixture(scope="session")
def th():
    return Thruster()


def rel_err(F, ref):
    """Largest component error over the reference's norm (the study thruster's floor)."""
    return rel_error(F, ref, Thruster())
