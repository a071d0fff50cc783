"""The command line as its user runs it: JSON for scripts, one-line errors, exit status 2."""

import argparse
import json
import math
import os
import re

import numpy as np
import pytest
from conftest import rel_err, run_cli_process
from test_method3 import REF_VALUES

from ibs_force.tolerances import FORCE_REL_CONVERGED, STUDY_SPREAD_FZ


def _spec_pose(target: str, k: int):
    """CoM (m) and Krylov angles (deg) of the study's case k, typed from the table of the
    physics notes (§5)."""
    if target == "cylinder":
        angles = [(0, 0, 0), (45, 0, 0), (45, 45, 0), (45, 45, 45), (90, 45, 45)][(k - 1) // 3]
        return [0.0, (0.0, 0.5, 1.0)[(k - 1) % 3], 7.0], list(map(float, angles))
    return [(0.0, 0.5, 1.0, 1.7)[(k - 1) // 3], 0.0, (7.0, 5.0, 3.0)[(k - 1) % 3]], [0.0, 0.0, 0.0]


#: the study's grid-method-3 cylinder fz at I = 20, J = 40 (physics notes §5)
STUDY_GRID_FZ = {3: 1.766e-2, 9: 2.745e-2}


@pytest.fixture(scope="module")
def paper_json():
    code, out, err = run_cli_process("paper", "--json")
    assert code == 0, err
    return json.loads(out)


def test_paper_json_has_all_cases_and_methods(paper_json, th):
    """Every case at the table's pose; method 1 (mesh faces) and the exact method 3
    (analytic outline) agree; method 2 is the exact integral without cut; the grid is the
    study's I = 20, J = 2I (its documented defaults); torques are -B x F."""
    from ibs_force.estimator.method3 import force_exact, force_grid
    from ibs_force.study import get_case, study_silhouette_f

    cases = paper_json["cases"]
    assert sorted((c["target"], c["case"]) for c in cases) == sorted(
        [("cylinder", k) for k in range(1, 16)] + [("sphere", k) for k in range(1, 13)]
    )
    for c in cases:
        name = (c["target"], c["case"])
        assert [c["com_m"], c["angles_deg"]] == list(_spec_pose(*name)), name
        F, T = c["force_N"], c["torque_Nm"]
        assert (
            set(F)
            == set(T)
            == {"method1", "method3", "method3_exact"} | ({"method2"} if c["target"] == "sphere" else set())
        )
        assert rel_err(F["method1"], F["method3_exact"]) < FORCE_REL_CONVERGED, name
        B = np.array(c["com_m"])
        for m in set(F) - {"method1"}:  # the conical beam's torque about the CoM
            np.testing.assert_allclose(T[m], -np.cross(B, F[m]), rtol=1e-12, atol=1e-15 * np.linalg.norm(B * F[m]))
        scale = max(np.linalg.norm(T["method3_exact"]), 1e-6 * th.total_thrust() * np.linalg.norm(B))
        assert np.abs(np.subtract(T["method1"], T["method3_exact"])).max() / scale < FORCE_REL_CONVERGED, name
        sil = study_silhouette_f(get_case(*name), th.f)
        np.testing.assert_array_equal(F["method3"], force_grid(th, [sil], 20, 40))
        if "method2" in F:  # the spherical cap, never cut: the exact integral without the cut
            assert rel_err(F["method2"], force_exact(th, [sil], cut=False)) < FORCE_REL_CONVERGED, name
    by = {(c["target"], c["case"]): c for c in cases}
    for key, (ref_cut, _ref_nocut) in REF_VALUES.items():
        for m in ("method1", "method3_exact"):
            assert rel_err(by[key]["force_N"][m], ref_cut) < FORCE_REL_CONVERGED
    # method 2 is never cut (the study's convention): it matches the no-cut reference
    assert rel_err(by[("sphere", 10)]["force_N"]["method2"], REF_VALUES[("sphere", 10)][1]) < 1e-5
    for k, fz in STUDY_GRID_FZ.items():  # our grid is the study's, within its own spread
        assert abs(by[("cylinder", k)]["force_N"]["method3"][2] - fz) < STUDY_SPREAD_FZ * fz


def test_paper_convergence_json(cli):
    code, out, _ = cli("paper", "--convergence", "--json")
    d = json.loads(out)
    assert code == 0 and d["target"] == "sphere" and d["case"] == 11
    errs = [r["rel_error"] for r in d["rows"]]
    assert errs[-1] < errs[0]


def test_paper_tables_print(cli):
    code, out, _ = cli("paper", "--convergence")
    assert code == 0 and "Tables 7, 9" in out


def test_truth_json_for_a_mesh_file(cli, tmp_path):
    import trimesh

    trimesh.creation.box([1.0, 0.8, 0.6]).export(tmp_path / "box.stl")
    code, out, _ = cli("truth", "--target", tmp_path / "box.stl", "--com", "0.1,0,5", "--angles", "10,20,30", "--json")
    d = json.loads(out)
    assert code == 0
    assert rel_err(d["force_N"]["method1"], d["force_N"]["method3_exact"]) < FORCE_REL_CONVERGED
    assert d["force_N"]["method1"][2] > 0


@pytest.mark.parametrize(
    "argv,msg",
    [
        (["paper", "--rings", "0"], "between 1 and 1000"),
        (["paper", "--set", "alpha0_deg=-3"], "alpha0_deg"),
        (["paper", "--set", "colour=3"], "NAME=VALUE"),
        (["paper", "--te", "-1", "--convergence"], "--te"),
        (["truth", "--com", "0,0,0.5"], "behind"),
        (["truth", "--com", "0,0"], "3 comma-separated"),
        (["truth", "--target", "sphere", "--case", "13"], "sphere cases 1-12"),
        (["truth", "--target", "/nonexistent/x.stl", "--com", "0,0,5"], "not found"),
        (
            ["compile", "--types", "uint8,int8"],
            "--types 'uint8,int8': 'int8' is not an image type the kernels read: choose among uint8, uint16, float32",
        ),
        (["compile", "--types", ","], "--types ',': no image type given"),
    ],
)
def test_bad_input_is_one_line_and_status_2(cli, argv, msg):
    code, out, err = cli(*argv)
    assert code == 2
    assert msg in err and len(err.strip().splitlines()) == 1 and "Traceback" not in err
    assert out == ""


def test_corrupt_mesh_file_status_2(cli, tmp_path):
    p = tmp_path / "junk.obj"
    p.write_bytes(b"\x00\x01garbage")
    code, _, err = cli("truth", "--target", p, "--com", "0,0,5")
    assert code == 2 and "cannot load" in err


@pytest.mark.slow
def test_bench_json_quick(cli):
    code, out, _ = cli("bench", "--json", "--quick")
    d = json.loads(out)
    assert code == 0
    # what the bench claims, each able to fail: the exact method 3 beats the grid, method 1
    # is converged, the stream estimated every frame, the start-up was measured
    assert d["method3_exact_over_grid_converged"] < 1  # the exact method beats the grid at equal accuracy
    assert d["method3_grid_converged_I"] > 20  # ... which the grid at I = 20 does not reach on this contour
    assert d["method1_cylinder_rel_error"] < FORCE_REL_CONVERGED
    assert d["stream_frames"] == 100 and np.isfinite(d["stream_ms_per_frame"])
    assert d["track_frames"] > 0 and 0 < d["track_ms_per_frame"] < math.inf  # the tracker ran on its frames
    assert d["startup_s"] > d["python_numpy_startup_s"]
    assert d["silhouette_90k_over_all_faces"] < 1  # the silhouette builder beats the union of every face
    import platform

    if platform.system() == "Linux" and platform.libc_ver()[0] == "glibc":  # the buffers kept between frames
        assert d["estimate_page_faults_per_frame"] < 50


def _subcommands() -> dict:
    from ibs_force.cli.main import build_parser

    ap = build_parser()
    sub = next(a for a in ap._actions if isinstance(a, argparse._SubParsersAction))
    return sub.choices


#: the defaults the help states in words or that the command resolves (the parser's default
#: None): (command, option) -> (the help's words, the test below whose call checks it). Any
#: other stated default must be the parser's own value. Options shared by several commands
#: (one function adds them) are checked through one of them.
CHECKED_BY_A_CALL = {
    ("paper", "--sectors"): ("2I", "test_paper_sectors_default_to_twice_the_rings"),
    ("truth", "--com-mesh"): ("its centre of mass", "test_the_mesh_com_defaults_to_its_centre_of_mass"),
    ("render", "--com-mesh"): ("its centre of mass", "test_the_mesh_com_defaults_to_its_centre_of_mass"),
    ("compile", "--types"): ("all three", "test_compile_defaults_to_all_three_image_types"),
    ("validate", "--size"): ("1024; 512 with --honesty", "test_honesty_size_defaults_to_512_and_validate_to_1024"),
    ("render", "--fov"): ("the cut cone with a 15 %% margin", "test_render_fov_defaults_to_the_cut_cone"),
    ("render", "--black-level"): ("max(0.02, 4 x noise)", "test_the_black_level_defaults_to_the_noise"),
    ("validate", "--black-level"): ("max(0.02, 4 x noise)", "test_the_black_level_defaults_to_the_noise"),
    ("render-board", "--black-level"): ("max(0.02, 4 x noise)", "test_the_black_level_defaults_to_the_noise"),
    ("render-sequence", "--black-level"): ("max(0.02, 4 x noise)", "test_the_black_level_defaults_to_the_noise"),
    ("estimate", "--threshold"): ("automatic", "test_estimate_threshold_and_format_defaults"),
    ("estimate", "--format"): ("JSON lines", "test_estimate_threshold_and_format_defaults"),
    ("sweep", "--workers"): ("one per core", "test_sweep_workers_and_max_tasks_defaults"),
    ("sweep", "--max-tasks"): ("10000", "test_sweep_workers_and_max_tasks_defaults"),
}


def _stated_default(a: argparse.Action) -> str | None:
    """The default an option's help states: "(default X)", ", default X", "(default: X)", or
    the choice named before "(default)"."""
    m = re.search(r"(?:\(|, )default:? (.+?)(?:\)$|\); |$)", a.help)
    if m:
        return m.group(1)
    m = re.search(r"^(.*?) ?\(default\)", a.help)
    if m:
        words = re.findall(r"[\w.-]+", m.group(1))
        return next((w for w in reversed(words) if a.choices and w in a.choices), re.split("[:;] ", m.group(1))[-1])
    return None


def test_every_default_the_help_states_is_the_default():
    """Every option explains itself; a default its help states is the parser's default, or
    listed in CHECKED_BY_A_CALL with the test that checks it by a call."""
    seen = set()
    for name, p in _subcommands().items():
        assert p.description, name
        for a in p._actions:
            if isinstance(a, argparse._HelpAction):
                continue
            opt = a.option_strings[0] if a.option_strings else a.dest
            assert a.help and a.help != argparse.SUPPRESS, (name, opt)
            stated = _stated_default(a)
            if stated is None:
                continue
            if (name, opt) in CHECKED_BY_A_CALL:
                assert stated == CHECKED_BY_A_CALL[name, opt][0], (name, opt, stated)
                seen.add((name, opt))
                continue
            value = a.type(stated) if callable(a.type) else stated
            assert value == a.default, (name, opt, f"the help says {stated}, the parser {a.default!r}")
    assert seen == set(CHECKED_BY_A_CALL)
    assert all(callable(globals().get(test)) for _, test in CHECKED_BY_A_CALL.values())


def test_paper_sectors_default_to_twice_the_rings(paper_json, th):
    """The grid of the default call is I = 20 rings by J = 2I = 40 sectors."""
    from ibs_force.estimator.method3 import force_grid
    from ibs_force.study import get_case, study_silhouette_f

    c9 = next(c for c in paper_json["cases"] if (c["target"], c["case"]) == ("cylinder", 9))
    sil = study_silhouette_f(get_case("cylinder", 9), th.f)
    assert c9["force_N"]["method3"] == force_grid(th, [sil], 20, 40).tolist()
    assert c9["force_N"]["method3"] != force_grid(th, [sil], 20, 20).tolist()


def test_the_mesh_com_defaults_to_its_centre_of_mass(cli, tmp_path):
    """A box's centre away from the file's origin: the default is that centre."""
    import trimesh

    box = trimesh.creation.box((1.0, 0.8, 0.6))
    box.apply_translation((0.3, -0.2, 0.1))
    box.export(tmp_path / "box.stl")
    pose = ["--target", tmp_path / "box.stl", "--com", "0.2,0,6", "--angles", "20,10,0", "--json"]

    def force(*opts):
        code, out, err = cli("truth", *pose, *opts)
        assert code == 0, err
        return json.loads(out)["force_N"]["method1"]

    # STL holds float32 coordinates: the centre of mass found from them differs by that rounding
    assert rel_err(force(), force("--com-mesh", "0.3,-0.2,0.1")) < 1e-6
    assert rel_err(force(), force("--com-mesh", "0,0,0")) > 1e-2


def test_render_fov_defaults_to_the_cut_cone(cli, tmp_path, th):
    """The image's width holds the cut cone (alpha0) with a 15 % margin."""
    code, _, err = cli("render", "--size", "64x48", "--out", tmp_path / "r.png", "--camera-out", tmp_path / "c.json")
    assert code == 0, err
    K = json.loads((tmp_path / "c.json").read_text())["K"]
    assert K[0][0] == pytest.approx(32 / (1.15 * math.tan(math.radians(th.alpha0_deg))), rel=1e-12)


def test_the_black_level_defaults_to_the_noise(cli, tmp_path):
    """max(0.02, 4 x noise): the same image as with that level given, another without."""

    def render(*opts):
        out = tmp_path / "b.png"
        code, _, err = cli("render", "--size", "64x64", "--seed", "3", "--out", out, "--quiet", *opts)
        assert code == 0, err
        return out.read_bytes()

    assert render("--noise", "0.01") == render("--noise", "0.01", "--black-level", "0.04")
    assert render("--noise", "0.002") == render("--noise", "0.002", "--black-level", "0.02")
    assert render("--noise", "0.002") != render("--noise", "0.002", "--black-level", "0.03")

    def sequence(*opts):  # render-sequence's frames take the same default
        out = tmp_path / f"seq{len(list(tmp_path.iterdir()))}"
        argv = ("render-sequence", "--out", out, "--frames", "1", "--size", "64x64", "--seed", "3", "--quiet")
        code, _, err = cli(*argv, *opts)
        assert code == 0, err
        return (out / "frames" / "frame_0000.png").read_bytes()

    assert sequence("--noise", "0.01") == sequence("--noise", "0.01", "--black-level", "0.04")
    assert sequence("--noise", "0.01") != sequence("--noise", "0.01", "--black-level", "0.05")


def test_estimate_threshold_and_format_defaults(cli, tmp_path):
    """--threshold automatic: a dim and a bright disc, which no one grey level separates both
    from their space, give one force; --format: JSON lines, one record per frame."""
    import cv2

    cam = tmp_path / "cam.json"
    assert cli("camera", "--size", "64x64", "--fov", "20", "-o", cam)[0] == 0
    yy, xx = np.mgrid[:64, :64]
    disc = ((xx - 30) ** 2 + (yy - 33) ** 2) < 15**2
    forces = []
    for dark, bright in ((5, 60), (150, 250)):
        cv2.imwrite(str(tmp_path / f"d{dark}.png"), np.where(disc, bright, dark).astype(np.uint8))
        code, out, err = cli("estimate", tmp_path / f"d{dark}.png", "--camera", cam, "--json")
        assert code == 0 and json.loads(out)["warnings"] == [], err
        forces.append(json.loads(out)["force_N"])
    assert rel_err(forces[0], forces[1]) < 1e-3
    stream = [tmp_path / "d5.png", tmp_path / "d150.png", "--camera", cam]
    code, out, _ = cli("estimate", *stream)
    assert code == 0 and out == cli("estimate", *stream, "--format", "jsonl")[1]
    assert [json.loads(line)["force_N"] for line in out.splitlines()] == forces


def test_compile_defaults_to_all_three_image_types(cli, monkeypatch):
    """The types the kernels read: uint8, uint16, float32 (the compilation itself not run)."""
    import ibs_force.estimator.precompile as pre

    asked = []
    monkeypatch.setattr(pre, "compile_kernels", lambda types, offset=True: asked.append(types) or {})
    assert cli("compile", "--json")[0] == 0
    assert [[np.dtype(t).name for t in types] for types in asked] == [["uint8", "uint16", "float32"]]


def test_sweep_workers_and_max_tasks_defaults(cli, tmp_path, monkeypatch):
    """--workers: one per core; --max-tasks: 10000, a larger sweep refused with that limit
    (the sweep not run, its first tasks not timed)."""
    import ibs_force.sweep as sw

    asked = []

    def no_run(tasks, parts, workers, **kw):
        asked.append((len(tasks), workers))
        raise RuntimeError("not run")

    monkeypatch.setattr(sw, "run_sweep", no_run)
    monkeypatch.setattr(sw, "timed_tasks", lambda tasks: (tasks, 1.0))
    for draws in (1, 10001):
        (tmp_path / "s.toml").write_text(f'[grid]\ncase = ["sphere:11"]\nsize = [64]\n[monte_carlo]\ndraws = {draws}\n')
        code, _, err = cli("sweep", tmp_path / "s.toml", "--out", tmp_path / "s.parquet")
        assert (code == 2) == (draws > 10000) and ("more than 10000" in err) == (draws > 10000), err
    assert asked == [(1, os.cpu_count() or 1)]


def test_mesh_in_millimetres(cli, tmp_path):
    """A box in millimetres: refused with a hint without --units, then the same force as the
    box in metres with --units mm (and --scale 0.001)."""
    import trimesh

    trimesh.creation.box((1000, 800, 600)).export(tmp_path / "mm.stl")
    trimesh.creation.box((1.0, 0.8, 0.6)).export(tmp_path / "m.stl")
    code, out, err = cli("truth", "--target", tmp_path / "mm.stl", "--com", "0.1,0,6")
    assert code == 2 and "--units mm" in err
    ref = json.loads(cli("truth", "--target", tmp_path / "m.stl", "--com", "0.1,0,6", "--json")[1])
    for opt in (["--units", "mm"], ["--scale", "0.001"]):
        d = json.loads(cli("truth", "--target", tmp_path / "mm.stl", "--com", "0.1,0,6", "--json", *opt)[1])
        # STL holds float32 coordinates (6e-8 relative): the two files differ by that rounding
        assert rel_err(d["force_N"]["method1"], ref["force_N"]["method1"]) < 1e-6


def test_honesty_size_defaults_to_512_and_validate_to_1024(cli, monkeypatch):
    """``--size`` resolves by the mode when not given (the parser's default is None)."""
    import ibs_force.cli.validate as validate
    import ibs_force.honesty.run as run

    seen = []

    def scene_row(scene, th, ss):  # a refused scene: no rendering
        seen.append(scene.size_px)
        return {"index": scene.index, "seed": scene.seed, "size_px": scene.size_px, "failed": "-", "truth_gap": 0.0}

    monkeypatch.setattr(run, "run_scene", scene_row)
    monkeypatch.setattr(validate, "validate", lambda th, sizes, *a, **kw: seen.append(sizes) or [])
    assert cli("validate", "--honesty", 1, "--json")[0] == 0
    cli("validate")  # no rows: only the size it asked for matters here
    assert seen == [512, [1024]]
