"""Generated reports (``validate --report``, ``bench --report``): the page exists, carries
the stamp (date, commit, machine, command) and the same figures as ``--json`` of the same
run; its path is checked before any work."""

import json
import os
import platform
import re
import subprocess
from datetime import datetime, timedelta, timezone
from pathlib import Path

import pytest

import ibs_force
from ibs_force.cli import main


def run(capsys, *argv):
    code = main([str(a) for a in argv])
    out, err = capsys.readouterr()
    return code, out, err


def md_tables(text: str) -> dict:
    """{section heading: [row cells]} of a Markdown page's tables ('\\|' unescaped)."""
    tables, heading = {}, None
    for line in text.splitlines():
        if line.startswith("## "):
            heading = line[3:]
        elif line.startswith("|") and not line.startswith("|---"):
            cells = [c.strip().replace("\\|", "|") for c in re.split(r"(?<!\\)\|", line)[1:-1]]
            tables.setdefault(heading, []).append(cells)
    return {k: v[1:] for k, v in tables.items()}  # the header row left out


def check_stamp(text: str, argv: list) -> None:
    """The page's stamp: now (UTC), the commit (or the version), this machine, the command."""
    when = re.search(r"- Generated: (\d{4}-\d\d-\d\d \d\d:\d\d) UTC", text)
    assert when
    stamped = datetime.strptime(when.group(1), "%Y-%m-%d %H:%M").replace(tzinfo=timezone.utc)
    assert abs(datetime.now(timezone.utc) - stamped) < timedelta(minutes=30)
    pkg = Path(ibs_force.__file__).parent
    git = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=pkg, capture_output=True, text=True)
    code = re.search(r"- Code: (\S+)", text).group(1)
    if git.returncode == 0:
        dirty = subprocess.run(
            ["git", "status", "--porcelain", "--untracked-files=no"], cwd=pkg, capture_output=True, text=True
        ).stdout.strip()
        assert code == git.stdout.strip() + ("-dirty" if dirty else "")
    assert f"ibs-force {ibs_force.__version__}" in text
    machine = re.search(r"- Machine: (.*)", text).group(1)
    assert platform.platform() in machine and f"{os.cpu_count()} cores" in machine
    if os.path.exists("/proc/cpuinfo"):
        with open("/proc/cpuinfo") as fh:
            model = next((ln.split(":", 1)[1].strip() for ln in fh if ln.startswith("model name")), None)
        assert model is None or model in machine
    assert f"- Python: CPython {platform.python_version()}" in text or platform.python_version() in text
    assert f"- Command: `ibs-force {' '.join(map(str, argv))}`" in text


def close(cell: str, value, rel: float) -> bool:
    if value is None:
        return cell == "-"
    return float(cell) == pytest.approx(value, rel=rel, abs=1e-300)


@pytest.mark.parametrize("offset", [None, pytest.param("0.5,0,0", marks=pytest.mark.slow)])
def test_validate_report_carries_the_runs_figures(capsys, tmp_path, offset):
    import numpy as np

    page = tmp_path / "validation.md"
    argv = ["validate", "--size", "64", "--supersample", "1", "--json", "--report", page]
    if offset:
        argv += ["--camera-offset", offset]
    code, out, _ = run(capsys, *argv)
    assert code == 0
    cases = json.loads(out)["cases"]
    text = page.read_text()
    check_stamp(text, argv)
    tables = md_tables(text)
    heading = next(h for h in tables if h.startswith("64 x 64 px"))
    rows = tables[heading]
    assert len(rows) == len(cases) == 27
    for cells, c in zip(rows, cases):
        assert cells[:2] == [c["target"], str(c["case"])]
        Fi, F1 = c["force_N"]["image"], c["force_N"]["method1"]
        for cell, v in zip(cells[2:8], Fi + F1):
            assert close(cell, v, 1e-6), (cells, c)
        norm = float(np.linalg.norm(F1))
        assert close(cells[8], c["rel_error"], 1e-3)
        assert close(cells[9], c["force_err_N"] / norm if norm else None, 1e-3)
        ratio = np.max(np.abs(np.subtract(Fi, F1))) / c["force_err_N"]
        assert close(cells[10], ratio, 5e-3)
        assert close(cells[12], c["naive_rel_error"], 1e-3)
        assert cells[13] == str(len(c["warnings"]))
    summary = {r[0]: r for r in tables["Summary"]}
    worst = max(cases, key=lambda c: c["rel_error"])
    value, goal = summary["largest error / |F|"][1:]
    assert value == f"{worst['rel_error']:.3e} ({worst['target']} {worst['case']})"
    assert ("FORCE_REL_IMAGE_1024" if offset is None else "FORCE_REL_OFFSET_DEPTH") in goal
    assert "not this run's setting" in goal  # the goals hold at 1024 px


def test_validate_report_path_is_checked_before_any_work(capsys, tmp_path):
    code, out, err = run(capsys, "validate", "--size", "64", "--report", tmp_path / "nodir" / "v.md")
    assert code == 2 and out == "" and "--report" in err and "does not exist" in err
    code, _, err = run(capsys, "validate", "--size", "64", "--report", tmp_path / "p.png", "--plot", tmp_path / "p.png")
    assert code == 2 and "name the same file" in err
    assert list(tmp_path.iterdir()) == []


def test_bench_report_path_is_checked_before_any_work(capsys, tmp_path):
    (tmp_path / "afolder").mkdir()
    code, out, err = run(capsys, "bench", "--quick", "--report", tmp_path / "afolder")
    assert code == 2 and out == "" and "is a folder" in err and len(err.strip().splitlines()) == 1


def check_bench_page(text: str, d: dict) -> None:
    """Every figure of ``--json`` in the page's figures with its value, and each ratio."""
    from ibs_force.cli.bench import RATIOS, ROWS

    tables = md_tables(text)
    figures = {r[0].strip("`"): r for r in tables["Figures"]}
    assert set(figures) == set(d)
    for key, v in d.items():
        assert close(figures[key][2], v, 1e-3), (key, figures[key], v)
    units = {k: unit for k, _, unit, _ in ROWS}
    assert units["stream_ms_per_frame"] == "ms" and units["startup_s"] == "s"
    for key, r in figures.items():
        assert r[3] == units.get(key, "ms" if key.endswith("_ms") else ""), r
    ratios = {r[0].strip("`"): r for r in tables["Ratios against this run's baselines"]}
    assert set(ratios) == {k for k in RATIOS if k in d} and ratios
    for key, r in ratios.items():
        num, den = RATIOS[key]
        assert close(r[3], d[num] / d[den], 1e-3)


def test_bench_report_and_json_share_one_run(capsys, tmp_path, monkeypatch):
    """The page and ``--json`` come from one run of the benchmarks (here fixed figures, one
    per row and one the human table leaves out; the real run is the slow test below)."""
    from ibs_force.cli import bench

    def fake_run(repeat, quick):
        out = {k: 1.5 + i for i, (k, *_) in enumerate(bench.ROWS[:-4])}  # --quick leaves the 1 M torus out
        for k in bench.RATIOS:
            if k in out:
                out[k] = bench.ratio(out, k)
        out["stream_frames"] = 100
        out["_rows"] = list(bench.ROWS)
        return out

    monkeypatch.setattr(bench, "run_bench", fake_run)
    page = tmp_path / "perf.md"
    argv = ["bench", "--quick", "--json", "--report", page]
    code, out, _ = run(capsys, *argv)
    assert code == 0
    d = json.loads(out)
    assert "silhouette_1M_s" not in d and d["stream_frames"] == 100
    text = page.read_text()
    check_stamp(text, argv)
    check_bench_page(text, d)


@pytest.mark.slow
def test_bench_quick_report_matches_its_json(capsys, tmp_path):
    page = tmp_path / "performance.md"
    argv = ["bench", "--quick", "--json", "--report", page]
    code, out, _ = run(capsys, *argv)
    assert code == 0
    text = page.read_text()
    check_stamp(text, argv)
    check_bench_page(text, json.loads(out))
