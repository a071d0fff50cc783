"""The corpus of bad inputs (tests/bad_inputs.py), each run as a user runs it: the promised
exit status, exactly one line on stderr (no traceback), nothing on stdout for a refusal,
and no file created, changed or removed anywhere in the corpus's folder."""
import hashlib
import json
import os
from pathlib import Path

import pytest

from bad_inputs import build
from ibs_force.cli import main


def _snapshot(root: Path) -> dict:
    out = {}
    for dirpath, dirnames, filenames in os.walk(root):
        for n in dirnames:
            out[os.path.join(dirpath, n)] = "dir"
        for n in filenames:
            p = os.path.join(dirpath, n)
            with open(p, "rb") as fh:
                out[p] = hashlib.sha1(fh.read()).hexdigest()
    return out


@pytest.fixture(scope="module")
def corpus(tmp_path_factory):
    d = tmp_path_factory.mktemp("corpus")
    return d, build(d)


def test_the_corpus_is_large_and_covers_every_command(corpus):
    _, cases = corpus
    assert len(cases) >= 150
    commands = {argv[0] for _, argv, _ in cases if argv}
    assert commands >= {"render", "estimate", "validate", "calibrate", "render-board", "camera", "truth", "paper",
                        "bench", "sweep"}


def test_every_bad_input_is_refused_cleanly(corpus, capsys):
    d, cases = corpus
    failures = []
    for name, argv, status in cases:
        before = _snapshot(d)
        try:
            code = main(argv)
        except SystemExit as exc:  # argparse's refusals
            code = exc.code
        out, err = capsys.readouterr()
        lines = err.strip().splitlines()
        why = []
        if code != status:
            why.append(f"exit {code}, expected {status}")
        if "Traceback" in err or "internal error" in err:
            why.append("a traceback or an internal error")
        if status == 2:
            if len(lines) != 1:
                why.append(f"{len(lines)} lines on stderr")
            if out.strip():
                why.append("output on stdout")
        else:  # an answer with its warning
            if not lines or not all(ln.startswith("warning: ") for ln in lines):
                why.append("no warning")
            json.loads(out)
        if _snapshot(d) != before:
            why.append("files created or changed")
        if why:
            failures.append(f"{name}: {'; '.join(why)} | {err.strip()[:200]}")
    assert not failures, "\n".join(failures)


def test_native_libraries_add_nothing_to_stderr(corpus):
    """OpenCV and trimesh write to the process's stderr themselves (libpng, the pixel limit):
    run as a separate process, a refusal is still one line."""
    import subprocess
    import sys

    d, cases = corpus
    chosen = [c for c in cases if c[0] in ("image: huge declared size", "image: truncated png", "mesh: random bytes")]
    assert len(chosen) == 3
    for name, argv, status in chosen:
        r = subprocess.run([sys.executable, "-m", "ibs_force.cli", *argv], capture_output=True, text=True,
                           env={**os.environ, "PYOPENGL_PLATFORM": "egl"})
        assert r.returncode == status and len(r.stderr.strip().splitlines()) == 1 and r.stdout == "", (name, r.stderr)
