import os

os.environ.setdefault("PYOPENGL_PLATFORM", "egl")

import pytest

from ibs_force.estimator.thruster import Thruster
from ibs_force.study import rel_error


def pytest_configure(config):
    """On several workers (pytest-xdist), the controller first compiles the kernels into
    the cache, in two processes at once (8-bit with the camera beside the apex; 16-bit and
    float), where each worker would compile all of them itself (``ibs-force compile``;
    instant when cached). A failure here is left to the tests to show."""
    if hasattr(config, "workerinput") or not getattr(config.option, "numprocesses", None):
        return
    import subprocess
    import sys

    cmd = [sys.executable, "-m", "ibs_force.cli", "compile"]
    procs = [subprocess.Popen(cmd + args, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
             for args in (["--types", "uint8"], ["--types", "uint16,float32", "--no-offset"])]
    for p in procs:
        p.wait()


@pytest.fixture(scope="session")
def th():
    return Thruster()


def rel_err(F, ref):
    """Largest component error over the reference's norm (the study thruster's floor)."""
    return rel_error(F, ref, Thruster())
