"""The corpus of bad inputs (tests/bad_inputs.py), each case a test of its own, run as a user
runs it: the promised exit status, exactly one line on stderr (no traceback), nothing on
stdout for a refusal, and no file created, changed or removed anywhere in the corpus's
folder.

Every worker (pytest-xdist) builds its own corpus in its own folder; the case names are
known at collection from a corpus built in a throwaway folder (``build`` only writes small
files). A case that changes the corpus fails, and the worker's next case gets a new one, so
that no case depends on which cases ran before it, nor in what order."""

import hashlib
import json
import os
import tempfile
from pathlib import Path

import pytest
from bad_inputs import build
from conftest import run_cli, run_cli_process


def _names() -> list[str]:
    with tempfile.TemporaryDirectory() as d:
        return [name for name, _, _ in build(d)]


NAMES = _names()


def _snapshot(root: Path) -> dict:
    """Every folder and file under root: path -> "dir" or the file's SHA-1."""
    out = {}
    for dirpath, dirnames, filenames in os.walk(root):
        for n in dirnames:
            out[os.path.join(dirpath, n)] = "dir"
        for n in filenames:
            p = os.path.join(dirpath, n)
            with open(p, "rb") as fh:
                out[p] = hashlib.sha1(fh.read()).hexdigest()
    return out


class Corpus:
    """This worker's corpus: its folder and its cases, name -> (argv, status)."""

    def __init__(self, tmp_path_factory):
        self._factory = tmp_path_factory
        self.renew()

    def renew(self) -> None:
        """A new corpus in a new folder (after a case changed the old one)."""
        self.folder = self._factory.mktemp("corpus")
        built = build(self.folder)
        self.cases = {name: (argv, status) for name, argv, status in built}
        assert [name for name, _, _ in built] == NAMES, "the corpus is not the one collected"


@pytest.fixture(scope="module")
def corpus(tmp_path_factory):
    return Corpus(tmp_path_factory)


def test_the_corpus_is_large_and_covers_every_command(corpus):
    assert len(NAMES) >= 150 and len(set(NAMES)) == len(NAMES)
    commands = {argv[0] for argv, _ in corpus.cases.values() if argv}
    assert commands >= {
        "render",
        "estimate",
        "validate",
        "calibrate",
        "render-board",
        "camera",
        "truth",
        "paper",
        "bench",
        "sweep",
    }


def _changes(before: dict, after: dict) -> list[str]:
    return sorted(p for p in before.keys() | after.keys() if before.get(p) != after.get(p))


@pytest.mark.parametrize("name", NAMES)
def test_a_bad_input_is_refused_cleanly(corpus, capsys, name):
    argv, status = corpus.cases[name]
    before = _snapshot(corpus.folder)
    code, out, err = run_cli(capsys, *argv)
    changed = _changes(before, _snapshot(corpus.folder))
    if changed:
        corpus.renew()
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
        try:
            json.loads(out)
        except ValueError:
            why.append("no JSON answer on stdout")
    if changed:
        why.append(f"files created, changed or removed: {changed[:5]}")
    assert not why, f"{'; '.join(why)} | {err.strip()[:200]}"


def test_native_libraries_add_nothing_to_stderr(corpus):
    """OpenCV and trimesh write to the process's stderr themselves (libpng, the pixel limit):
    run as a separate process, a refusal is still one line."""
    chosen = ("image: huge declared size", "image: truncated png", "mesh: random bytes")
    assert set(chosen) <= set(NAMES)
    for name in chosen:
        argv, status = corpus.cases[name]
        code, out, err = run_cli_process(*argv)
        assert code == status and len(err.strip().splitlines()) == 1 and out == "", (name, err)
