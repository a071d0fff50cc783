import os

os.environ.setdefault("PYOPENGL_PLATFORM", "egl")

import numpy as np
import pytest

from estimator.thruster import Thruster


@pytest.fixture(scope="session")
def th():
    return Thruster()


def rel_err(F, ref):
    """Largest component error over the reference's norm."""
    return float(np.max(np.abs(np.asarray(F) - np.asarray(ref))) / np.linalg.norm(ref))
