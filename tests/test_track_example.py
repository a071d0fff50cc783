"""The worked example (``ibs_force.tracking.example``): its three commands, end to end on a
small run, and the guide's block, which only ``report`` writes.

References: the run's own files (the truth table ``render`` wrote, the summary and table
``track`` wrote), scored independently of the report's formatting (``score``)."""

from __future__ import annotations

import os

os.environ.setdefault("PYOPENGL_PLATFORM", "egl")

import json
from pathlib import Path

import numpy as np
import pytest

from ibs_force.tracking import example
from ibs_force.tracking.table import read_table

GUIDE = Path(__file__).resolve().parents[1] / "docs" / "guide" / "tracking.md"


@pytest.fixture(scope="module")
def small_run(tmp_path_factory):
    """``render`` and ``track`` on 30 frames of 128 px (3 s of the example)."""
    from ibs_force.cli import main

    run = tmp_path_factory.mktemp("ex") / "envisat"
    assert example.main(["render", "--out", str(run), "--size", "128", "--frames", "30"]) == 0
    import contextlib
    import io

    buf = io.StringIO()
    with contextlib.redirect_stdout(buf):
        code = main(["track", str(run / "frames"), "--camera", str(run / "camera.json"), "--fps", "10",
                     "--depth", str(run / "depth"), "--table", str(run / "track.csv"), "--json"])  # fmt: skip
    assert code == 0
    (run / "summary.json").write_text(buf.getvalue())
    return run


def test_render_writes_the_example_scene(small_run):
    info = json.loads((small_run / "render.json").read_text())
    assert info["frames"] == 30 and info["size_px"] == 128 and info["camera_T_m"] == [0.5, 0.0, 0.0]
    assert abs(info["spin_period_s"] - 135.0) < 1e-9 and info["omega_cone_deg"][1] > 5  # it nutates
    assert (
        len(list((small_run / "frames").glob("*.png"))) == 30 and len(list((small_run / "depth").glob("*.npy"))) == 30
    )
    truth = read_table(small_run / "truth.csv")
    assert len(truth["frame"]) == 30 and np.all(np.asarray(truth["force_z_N"]) > 0)


def test_report_writes_its_figures_between_the_markers_only(small_run, tmp_path):
    """The block between the markers replaced, every goal a row, the rest of the page as
    it was; the impulse's figure that of the run's own files, scored here."""
    from ibs_force.tracking import TrackResult
    from ibs_force.tracking.score import score

    page = tmp_path / "guide.md"
    head, tail = "# guide\n\ntext before\n\n", "\n\ntext after\n"
    page.write_text(f"{head}{example.BEGIN}\nold\n{example.END}{tail}")
    assert example.main(["report", str(small_run), "--guide", str(page)]) == 0
    text = page.read_text()
    assert text.startswith(head + example.BEGIN) and text.endswith(example.END + tail) and "\nold\n" not in text
    block = text[len(head) + len(example.BEGIN) : -len(example.END + tail)]
    assert "Command: `python -m ibs_force.tracking.example report" in block
    for name, *_ in example.GOALS:
        assert f"| {name} |" in block, name
    s = json.loads((small_run / "summary.json").read_text())
    fig = score(
        TrackResult(read_table(small_run / "track.csv"), s, s["rejected"]), read_table(small_run / "truth.csv"), 10.0
    )
    assert f"| {example.GOALS[0][0]} | {fig['impulse']['rel_error']:.3g} |" in block


def test_commands_refuse_bad_folders(tmp_path, small_run, capsys):
    assert example.main(["render", "--out", str(small_run), "--size", "64", "--frames", "2"]) == 2
    assert example.main(["report", str(tmp_path), "--guide", str(tmp_path / "g.md")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 2 and all("error" in e for e in err)


def test_the_guide_holds_the_reports_block():
    """docs/guide/tracking.md: the markers once each, between them a block ``report``
    wrote (its stamp, its command, every goal a row)."""
    text = GUIDE.read_text()
    assert text.count(example.BEGIN) == 1 and text.count(example.END) == 1
    block = text.split(example.BEGIN)[1].split(example.END)[0]
    assert "- Generated: " in block and "Command: `python -m ibs_force.tracking.example report" in block
    for name, *_ in example.GOALS:
        assert f"| {name} |" in block, name
