"""The command line as its user runs it: JSON for scripts, one-line errors, exit status 2."""
import json
import subprocess
import sys

import numpy as np
import pytest

from conftest import rel_err
from ibs_force.tolerances import FORCE_REL_CONVERGED
from ibs_force.cli import main
from test_method3 import REF_VALUES


def run(capsys, *argv):
    code = main([str(a) for a in argv])
    out, err = capsys.readouterr()
    return code, out, err


@pytest.fixture(scope="module")
def paper_json():
    proc = subprocess.run([sys.executable, "-m", "ibs_force.cli", "paper", "--json"],
                          capture_output=True, text=True, check=True)
    return json.loads(proc.stdout)


def test_paper_json_has_all_cases_and_methods(paper_json):
    cases = paper_json["cases"]
    assert len(cases) == 27
    assert sum(c["target"] == "cylinder" for c in cases) == 15
    for c in cases:
        keys = {"method1", "method3", "method3_exact"} | ({"method2"} if c["target"] == "sphere" else set())
        assert set(c["force_N"]) == keys and set(c["torque_Nm"]) == keys
        assert len(c["com_m"]) == 3 and len(c["angles_deg"]) == 3
    by = {(c["target"], c["case"]): c for c in cases}
    for key, (ref_cut, ref_nocut) in REF_VALUES.items():
        for m in ("method1", "method3_exact"):
            assert rel_err(by[key]["force_N"][m], ref_cut) < FORCE_REL_CONVERGED
    # method 2 is never cut (the study's convention): it matches the no-cut reference
    assert rel_err(by[("sphere", 10)]["force_N"]["method2"], REF_VALUES[("sphere", 10)][1]) < 1e-5


def test_paper_convergence_json(capsys):
    code, out, _ = run(capsys, "paper", "--convergence", "--json")
    d = json.loads(out)
    assert code == 0 and d["target"] == "sphere" and d["case"] == 11
    errs = [r["rel_error"] for r in d["rows"]]
    assert errs[-1] < errs[0]


def test_paper_tables_print(capsys):
    code, out, _ = run(capsys, "paper", "--convergence")
    assert code == 0 and "Tables 7, 9" in out


def test_truth_json_for_a_mesh_file(capsys, tmp_path):
    import trimesh

    trimesh.creation.box([1.0, 0.8, 0.6]).export(tmp_path / "box.stl")
    code, out, _ = run(capsys, "truth", "--target", str(tmp_path / "box.stl"), "--com", "0.1,0,5",
                       "--angles", "10,20,30", "--json")
    d = json.loads(out)
    assert code == 0
    assert rel_err(d["force_N"]["method1"], d["force_N"]["method3_exact"]) < FORCE_REL_CONVERGED
    assert d["force_N"]["method1"][2] > 0


@pytest.mark.parametrize("argv,msg", [
    (["paper", "--rings", "0"], "between 1 and 1000"),
    (["paper", "--set", "alpha0_deg=-3"], "alpha0_deg"),
    (["paper", "--set", "colour=3"], "NAME=VALUE"),
    (["paper", "--te", "-1", "--convergence"], "--te"),
    (["truth", "--com", "0,0,0.5"], "behind"),
    (["truth", "--com", "0,0"], "3 comma-separated"),
    (["truth", "--target", "sphere", "--case", "13"], "sphere cases 1-12"),
    (["truth", "--target", "/nonexistent/x.stl", "--com", "0,0,5"], "not found"),
    (["compile", "--types", "uint8,int8"], "--types 'uint8,int8': 'int8' is not an image type the kernels read: "
                                           "choose among uint8, uint16, float32"),
    (["compile", "--types", ","], "--types ',': no image type given"),
])
def test_bad_input_is_one_line_and_status_2(capsys, argv, msg):
    code, out, err = run(capsys, *argv)
    assert code == 2
    assert msg in err and len(err.strip().splitlines()) == 1 and "Traceback" not in err
    assert out == ""


def test_corrupt_mesh_file_status_2(capsys, tmp_path):
    p = tmp_path / "junk.obj"
    p.write_bytes(b"\x00\x01garbage")
    code, _, err = run(capsys, "truth", "--target", str(p), "--com", "0,0,5")
    assert code == 2 and "cannot load" in err


def test_bench_json_quick(capsys):
    code, out, _ = run(capsys, "bench", "--json", "--quick")
    d = json.loads(out)
    assert code == 0
    # what the bench claims, each able to fail: the exact method 3 beats the grid, method 1
    # is converged, the stream estimated every frame, the start-up was measured
    assert d["method3_exact_over_grid"] < 1
    assert d["method1_cylinder_rel_error"] < FORCE_REL_CONVERGED
    assert d["stream_frames"] == 100 and np.isfinite(d["stream_ms_per_frame"])
    assert d["startup_s"] > d["python_numpy_startup_s"]
    assert d["silhouette_90k_over_all_faces"] < 1  # the silhouette builder beats the union of every face
    import platform

    if platform.system() == "Linux" and platform.libc_ver()[0] == "glibc":  # buffers kept: about 480 before
        assert d["estimate_page_faults_per_frame"] < 50


def test_every_subcommand_and_option_explains_itself():
    import argparse

    from ibs_force.cli.main import build_parser

    ap = build_parser()
    sub = next(a for a in ap._actions if isinstance(a, argparse._SubParsersAction))
    for name, p in sub.choices.items():
        assert p.description and len(p.description) > 20, name
        for a in p._actions:
            if not isinstance(a, argparse._HelpAction):
                assert a.help and len(a.help) > 5, (name, a.option_strings or a.dest)


def test_mesh_in_millimetres(capsys, tmp_path):
    """A box in millimetres: refused with a hint without --units, then the same force as the
    box in metres with --units mm (and --scale 0.001)."""
    import trimesh

    trimesh.creation.box((1000, 800, 600)).export(tmp_path / "mm.stl")
    trimesh.creation.box((1.0, 0.8, 0.6)).export(tmp_path / "m.stl")
    code, out, err = run(capsys, "truth", "--target", tmp_path / "mm.stl", "--com", "0.1,0,6")
    assert code == 2 and "--units mm" in err
    ref = json.loads(run(capsys, "truth", "--target", tmp_path / "m.stl", "--com", "0.1,0,6", "--json")[1])
    for opt in (["--units", "mm"], ["--scale", "0.001"]):
        d = json.loads(run(capsys, "truth", "--target", tmp_path / "mm.stl", "--com", "0.1,0,6", "--json", *opt)[1])
        # STL holds float32 coordinates (6e-8 relative): the two files differ by that rounding
        assert rel_err(d["force_N"]["method1"], ref["force_N"]["method1"]) < 1e-6
