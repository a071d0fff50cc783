import os

os.environ.setdefault("PYOPENGL_PLATFORM", "egl")

import subprocess
import sys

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
    cmd = [sys.executable, "-m", "ibs_force.cli", "compile"]
    procs = [
        subprocess.Popen(cmd + args, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        for args in (["--types", "uint8"], ["--types", "uint16,float32", "--no-offset"])
    ]
    for p in procs:
        p.wait()


@pytest.fixture(scope="session")
def th():
    return Thruster()


def rel_err(F, ref):
    """Largest component error over the reference's norm (the study thruster's floor)."""
    return rel_error(F, ref, Thruster())


def run_cli(capsys, *argv) -> tuple[int, str, str]:
    """``ibs-force ARGV...`` in this process (``ibs_force.cli.main``): (exit status, stdout,
    stderr). Arguments are turned into strings (paths welcome); argparse's refusals
    (``SystemExit``) give their status like any other."""
    from ibs_force.cli import main

    try:
        code = main([str(a) for a in argv])
    except SystemExit as exc:
        code = exc.code
    out, err = capsys.readouterr()
    return code, out, err


@pytest.fixture
def cli(capsys):
    """``cli(*argv)``: ``run_cli`` with this test's captured output."""
    return lambda *argv: run_cli(capsys, *argv)


def run_process(*args, env=None, cwd=None, timeout=600) -> tuple[int, str, str]:
    """``python ARGS...`` (this interpreter) in a new process: (exit status, stdout, stderr).

    env: variables set on top of this process's environment (a value of None removes the
    variable); PYOPENGL_PLATFORM=egl unless given. cwd: the process's folder.
    """
    full = {**os.environ, "PYOPENGL_PLATFORM": "egl"}
    for k, v in (env or {}).items():
        if v is None:
            full.pop(k, None)
        else:
            full[k] = str(v)
    r = subprocess.run(
        [sys.executable, *map(str, args)], capture_output=True, text=True, env=full, cwd=cwd, timeout=timeout
    )
    return r.returncode, r.stdout, r.stderr


def run_cli_process(*argv, **kw) -> tuple[int, str, str]:
    """``ibs-force ARGV...`` as a new process (``python -m ibs_force.cli``), as a user runs
    it: (exit status, stdout, stderr); keywords as ``run_process``."""
    return run_process("-m", "ibs_force.cli", *argv, **kw)
