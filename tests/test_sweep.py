"""Sweeps: the sweep file, the tasks, serial against Dask, resuming, a worker killed mid-run,
and hostile input (each refused in one line, exit status 2, nothing written).

Every test that needs Dask starts its own ``LocalCluster`` and stops it.
"""

from __future__ import annotations

import os

os.environ.setdefault("PYOPENGL_PLATFORM", "egl")

import math
import threading
import time
from pathlib import Path

import pytest

from ibs_force import sweep

SMALL = """
seed = 5
[grid]
case = ["sphere:11", "cylinder:9"]
size = [128]
camera_offset = [[0.0, 0.0, 0.0], [0.5, 0.0, 0.0]]
[monte_carlo]
draws = {draws}
noise = {{mean = 0.0, sigma = 0.004}}
calib_c_px = {{mean = 0.0, sigma = 0.2}}
"""


def spec_of(tmp_path, text, name="s.toml"):
    p = tmp_path / name
    p.write_text(text)
    return sweep.load_sweep(p)


def comparable(row: dict) -> dict:
    """A row without its timings (the only values that differ between runs)."""
    return {k: v for k, v in row.items() if not k.endswith("_s") and k != "estimate_ms"}


def same_rows(a: list, b: list) -> bool:
    if len(a) != len(b):
        return False
    for x, y in zip(a, b):
        for k, v in comparable(x).items():
            w = y[k]
            if not (v == w or (isinstance(v, float) and math.isnan(v) and math.isnan(w))):
                return False
    return True


@pytest.mark.parametrize(
    "text, says",
    [
        ("[grid]\nspeed = [1]", "no factor 'speed'"),
        ("[grid]\npsf = [-1]", "psf must not be negative"),
        ('[grid]\ncase = ["sphere:99"]', "no study case"),
        ("[grid]\nsize = [10]", "size takes whole pixels"),
        ('[grid]\nmode = ["lidar"]', "mode is"),
        ("[grid]\ncamera_offset = [[1, 2]]", "3 numbers"),
        ("[monte_carlo]\ncase = {mean = 1, sigma = 1}", "cannot draw 'case'"),
        ("[monte_carlo]\npsf = {mean = 1}", "mean = M, sigma = S"),
        ("[monte_carlo]\npsf = {mean = 1, sigma = -1}", "sigma must be"),
        ("[surprise]\nx = 1", "unknown section"),
        ("seed = -3", "seed takes"),
        ("[grid\npsf = [1]", "not valid TOML"),
    ],
)
def test_a_bad_sweep_file_is_refused_naming_the_key(tmp_path, text, says):
    with pytest.raises(ValueError, match=says.replace("(", r"\(").replace("[", r"\[")):
        spec_of(tmp_path, text)


def test_tasks_are_the_grid_times_the_draws_and_reproducible(tmp_path):
    spec = spec_of(tmp_path, SMALL.format(draws=3))
    tasks = sweep.expand_tasks(spec)
    assert len(tasks) == 2 * 2 * 3
    assert len({t["task_id"] for t in tasks}) == len(tasks)
    again = sweep.expand_tasks(spec_of(tmp_path, SMALL.format(draws=3), "again.toml"))
    assert [t["task_id"] for t in again] == [t["task_id"] for t in tasks]
    other = sweep.expand_tasks(spec_of(tmp_path, SMALL.format(draws=3).replace("seed = 5", "seed = 6"), "o.toml"))
    assert [t["noise"] for t in other] != [t["noise"] for t in tasks]
    assert spec_of(tmp_path, '[grid]\ncase = ["all"]', "all.toml")["grid"]["case"][26] == "sphere:12"


def test_serial_and_dask_give_the_same_rows_and_a_rerun_skips_them(tmp_path):
    """A LocalCluster of 2 processes (started here, reached as --scheduler would) gives the
    serial run's rows bit for bit (timings aside); a re-run of a half-done sweep runs only
    the other half."""
    tasks = sweep.expand_tasks(spec_of(tmp_path, SMALL.format(draws=1)))
    serial = tmp_path / "serial.parts"
    info = sweep.run_sweep(tasks[:2], serial, workers=0)
    assert info == {**info, "done": 2, "skipped": 0}
    info = sweep.run_sweep(tasks, serial, workers=0)
    assert info["done"] == len(tasks) - 2 and info["skipped"] == 2
    with sweep.local_cluster(2) as cluster:
        info = sweep.run_sweep(tasks, tmp_path / "dask.parts", scheduler=cluster.scheduler_address)
    assert info["done"] == len(tasks)
    a = sweep.collect(serial, tasks).to_pylist()
    b = sweep.collect(tmp_path / "dask.parts", tasks).to_pylist()
    assert not any(r["error"] for r in a)
    assert same_rows(a, b)
    # the rows hold what a budget needs: both forces, the error and the stated error
    assert all(r["rel_error"] >= 0 and r["force_err_N"] > 0 and len(r["F_truth_N"]) == 3 for r in a)


def test_a_worker_killed_mid_run_loses_no_task(tmp_path):
    """One of two workers is killed while the sweep runs: its tasks are retried on the
    other (and on the one the nanny restarts); every row arrives, as the serial run has it."""
    from dask.distributed import Client

    tasks = sweep.expand_tasks(spec_of(tmp_path, SMALL.format(draws=4)))
    with sweep.local_cluster(2) as cluster:
        with Client(cluster) as client:
            pids = client.run(os.getpid)
        killed = []

        def kill_one():
            time.sleep(2.0)
            pid = next(iter(pids.values()))
            os.kill(pid, 9)
            killed.append(pid)

        t = threading.Thread(target=kill_one)
        t.start()
        info = sweep.run_sweep(tasks, tmp_path / "k.parts", scheduler=cluster.scheduler_address)
        t.join()
    assert killed, "no worker was killed"
    assert info["done"] == len(tasks)
    rows = sweep.collect(tmp_path / "k.parts", tasks).to_pylist()
    assert len(rows) == len(tasks)
    sweep.run_sweep(tasks[:4], tmp_path / "s.parts", workers=0)
    assert same_rows(rows[:4], sweep.collect(tmp_path / "s.parts", tasks[:4]).to_pylist())


def test_cli_sweep_writes_parquet_and_a_plot(tmp_path, capsys):
    import json

    import pyarrow.parquet as pq

    from ibs_force.cli.main import main

    (tmp_path / "s.toml").write_text(SMALL.format(draws=1))
    out, png = tmp_path / "r.parquet", tmp_path / "f.png"
    code = main(["sweep", str(tmp_path / "s.toml"), "--out", str(out), "--workers", "0", "--plot", str(png), "--json"])
    assert code == 0
    cap = capsys.readouterr()
    summary = json.loads(cap.out)
    # before the bulk, one line: the task count and an estimate of the time from a task timed here
    (line,) = cap.err.strip().splitlines()
    assert line.startswith("4 tasks, 0 already done: ") and "the other 2 about " in line and " on 1 worker(s)" in line
    assert summary["tasks"] == 4 and summary["run"] == 4 and summary["failed"] == 0
    assert pq.read_table(out).num_rows == 4
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    code = main(["sweep", str(tmp_path / "s.toml"), "--out", str(out), "--workers", "0", "--json"])
    assert code == 0 and json.loads(capsys.readouterr().out)["run"] == 0


def test_a_task_where_the_beam_misses_is_summed_up_by_its_absolute_error(tmp_path, capsys):
    """Sphere case 12 (the beam misses it: truth 0) beside sphere case 11: the relative
    errors summed up are case 11's alone, and case 12 gets its absolute error in newtons
    (its relative error, against a millionth of the thrust, is no share of its force)."""
    import json

    from ibs_force.cli.main import main

    (tmp_path / "m.toml").write_text('[grid]\ncase = ["sphere:11", "sphere:12"]\nsize = [128]\n')
    out = tmp_path / "m.parquet"
    assert main(["sweep", str(tmp_path / "m.toml"), "--out", str(out), "--workers", "0", "--json"]) == 0
    summary = json.loads(capsys.readouterr().out)
    import pyarrow.parquet as pq

    rows = pq.read_table(out).to_pylist()
    by_case = {r["case"]: r for r in rows}
    assert list(sweep.beam_misses([by_case["sphere:11"], by_case["sphere:12"]])) == [False, True]
    assert summary["rel_error"]["max"] == by_case["sphere:11"]["rel_error"]
    assert summary["beam_misses"]["tasks"] == 1
    assert summary["beam_misses"]["max_abs_error_N"] == sweep.abs_error_N(by_case["sphere:12"])


def test_calibration_std_from_a_camera_file_sets_the_draws(tmp_path):
    """``calibration_std = "cam.json"``: the file's K_std and dist_std become the sigmas of
    the calibration's errors (relative focal length, principal point px, k1)."""
    import json

    cam = {
        "image_size": [640, 480],
        "K": [[800.0, 0, 320], [0, 800.0, 240], [0, 0, 1]],
        "K_std": [[0.4, 0, 0.3], [0, 0.4, 0.5], [0, 0, 0]],
        "dist_std": [0.002, 0, 0, 0, 0],
    }
    (tmp_path / "cam.json").write_text(json.dumps(cam))
    spec = spec_of(tmp_path, 'calibration_std = "cam.json"\n[grid]\ncase = ["sphere:11"]\n[monte_carlo]\ndraws = 400\n')
    assert spec["monte_carlo"]["calib_f_rel"][:2] == ("normal", 0.0)
    assert spec["monte_carlo"]["calib_f_rel"][2] == pytest.approx(0.4 / 800.0, rel=1e-12)
    assert spec["monte_carlo"]["calib_c_px"][:2] == ("normal", 0.0)
    assert spec["monte_carlo"]["calib_c_px"][2] == pytest.approx(0.4, rel=1e-12)
    assert spec["monte_carlo"]["calib_k1"][:2] == ("normal", 0.0)
    assert spec["monte_carlo"]["calib_k1"][2] == pytest.approx(0.002, rel=1e-12)
    c = [t["calib_c_px"] for t in sweep.expand_tasks(spec)]
    assert 0.35 < float(__import__("numpy").std(c)) < 0.45  # 400 draws of sigma 0.4
    row = sweep.run_task({**sweep.expand_tasks(spec)[0], "size": 256})
    assert not row["error"] and row["force_err_calib_N"] > 0  # the drawn errors' sigmas are stated
    assert row["force_err_N"] >= row["force_err_calib_N"]
    (tmp_path / "bad.json").write_text(json.dumps({"image_size": [640, 480], "K": cam["K"]}))
    with pytest.raises(ValueError, match="K_std"):
        spec_of(tmp_path, 'calibration_std = "bad.json"\n', "b.toml")


def test_a_study_target_at_another_pose(tmp_path):
    """``angles`` and ``com`` move a study case's target; its truth is method 1 at that pose
    (the estimate agrees with it as at the study's poses)."""
    spec = spec_of(
        tmp_path,
        '[grid]\ncase = ["cylinder:9"]\nsize = [512]\nangles = [[10.0, 20.0, 30.0]]\ncom = [[0.0, 0.3, 6.0]]\n',
    )
    (task,) = sweep.expand_tasks(spec)
    row = sweep.run_task(task)
    from ibs_force.estimator.thruster import Thruster
    from ibs_force.render.targets import method1, study_target
    from ibs_force.study import Pose

    ref = method1(Thruster(), study_target("cylinder"), Pose((0.0, 0.3, 6.0), (10.0, 20.0, 30.0))).force_N
    assert row["error"] == "" and row["F_truth_N"] == ref.tolist()
    assert row["rel_error"] < 2e-4  # FORCE_REL_IMAGE_1024's goal holds at 512 px on this smooth case


@pytest.mark.slow
def test_200_tasks_survive_a_killed_worker(tmp_path):
    """The issue's check: a 200-task sweep on 2 workers, one killed during the run: all 200
    rows, each as the serial run has it (checked on every 20th)."""
    from dask.distributed import Client

    text = SMALL.format(draws=50)
    tasks = sweep.expand_tasks(spec_of(tmp_path, text))
    assert len(tasks) == 200
    with sweep.local_cluster(2) as cluster:
        with Client(cluster) as client:
            pid = next(iter(client.run(os.getpid).values()))
        t = threading.Timer(5.0, os.kill, (pid, 9))
        t.start()
        info = sweep.run_sweep(tasks, tmp_path / "k.parts", scheduler=cluster.scheduler_address)
        t.join()
    assert info["done"] == 200
    rows = sweep.collect(tmp_path / "k.parts", tasks).to_pylist()
    assert len(rows) == 200 and not any(r["error"] for r in rows)
    some = tasks[::20]
    sweep.run_sweep(some, tmp_path / "s.parts", workers=0)
    assert same_rows(rows[::20], sweep.collect(tmp_path / "s.parts", some).to_pylist())


# --- hostile input: one line, exit status 2, nothing written ----------------------------------------------------
A_TASK = '[grid]\ncase = ["sphere:11"]\nsize = [64]\n'

HOSTILE = [
    # wrong types
    ("mean a list", "[monte_carlo]\npsf = {mean = [1], sigma = 1}\n", (), "[monte_carlo] psf: mean takes"),
    ("mean a date", "[monte_carlo]\npsf = {mean = 1979-05-27, sigma = 1}\n", (), "[monte_carlo] psf: mean takes"),
    ("mean a table", "[monte_carlo]\npsf = {mean = {a = 1}, sigma = 1}\n", (), "[monte_carlo] psf: mean takes"),
    ("grid a number", "grid = 3\n", (), "grid must be a table"),
    ("grid a string", 'grid = "psf"\n', (), "grid must be a table"),
    ("grid a list", "grid = [1, 2]\n", (), "grid must be a table"),
    ("monte_carlo a number", "monte_carlo = 3\n", (), "monte_carlo must be a table"),
    ("monte_carlo a string", 'monte_carlo = "psf"\n', (), "monte_carlo must be a table"),
    ("monte_carlo a list", "monte_carlo = [1, 2]\n", (), "monte_carlo must be a table"),
    # no draws
    ("draws 0", "[monte_carlo]\ndraws = 0\npsf = {mean = 1, sigma = 0.1}\n", (), "draws takes a whole number >= 1"),
    # values that read but would fail every task
    ("com behind the apex", A_TASK + "com = [[0.0, 0.0, -5.0]]\n", (), "[grid] com = [0.0, 0.0, -5.0]: target"),
    ("com at the apex", A_TASK + "com = [[0.0, 0.0, 0.0]]\n", (), "[grid] com = [0.0, 0.0, 0.0]: target"),
    ("com_z negative", A_TASK + "com_z = [-3.0]\n", (), "[grid] com_z = -3: target lies (partly) behind"),
    ("com_z at the apex", A_TASK + "com_z = [1e-9]\n", (), "[grid] com_z = 1e-09: target lies (partly) behind"),
    (
        "com_z drawn behind the apex",
        A_TASK + "[monte_carlo]\ncom_z = {mean = 0.0, sigma = 1.0}\n",
        (),
        "[monte_carlo] com_z drew",
    ),
    ("psf 1e300", A_TASK + "psf = [1e300]\n", (), "[grid] psf = 1e+300: PSF sigma must lie in [0, 20] px"),
    ("noise 5", A_TASK + "noise = [5]\n", (), "[grid] noise = 5: noise must lie in [0, 0.5)"),
    ("background 2", A_TASK + "background = [2]\n", (), "[grid] background = 2: background and gradient"),
    ("fov 0.0001", A_TASK + "fov = [0.0001]\n", (), "[grid] fov = 0.0001: camera fx"),
    ("camera 1e6 m away", A_TASK + "camera_offset = [[1e6, 0.0, 0.0]]\n", (), "[grid] camera_offset = [1000000.0"),
    ("calib_f_rel -1", A_TASK + "calib_f_rel = [-1]\n", (), "[grid] calib_f_rel = -1: camera K must be"),
    ("k1 1e6", A_TASK + "k1 = [1e6]\n", (), "[grid] k1 = 1e+06: camera dist coefficients"),
    ("depth_noise 1000 m", A_TASK + "depth_noise = [1000]\n", (), "[grid] depth_noise = 1000: depth noise_m"),
    (
        "a missing mesh file",
        '[grid]\nsize = [64]\nmesh = ["nope.stl"]\ncom = [[0.0, 0.0, 8.0]]\n',
        (),
        "mesh file not found",
    ),
    ("a mesh without com", '[grid]\nsize = [64]\nmesh = ["box.stl"]\n', (), "box.stl: give its com = [x, y, z]"),
    # very many tasks
    ("a million tasks", A_TASK + "[monte_carlo]\ndraws = 1000000\n", (), "1000000 tasks, more than 10000"),
    ("more than --max-tasks", A_TASK + "[monte_carlo]\ndraws = 3\n", ("--max-tasks", "2"), "3 tasks, more than 2"),
]


def run_cli(capsys, sweep_file, out, *extra):
    """``ibs-force sweep`` in this process, serially: (exit status, stdout, stderr lines)."""
    from ibs_force.cli.main import main

    code = main(["sweep", str(sweep_file), "--out", str(out), "--workers", "0", *map(str, extra)])
    cap = capsys.readouterr()
    return code, cap.out, cap.err.strip().splitlines()


def box_mesh(path):
    import trimesh

    trimesh.creation.box((1.0, 1.0, 1.0)).export(path)


@pytest.mark.parametrize("name, text, extra, says", HOSTILE, ids=[c[0] for c in HOSTILE])
def test_hostile_sweep_input_is_one_line_exit_2_and_nothing_written(tmp_path, capsys, name, text, extra, says):
    box_mesh(tmp_path / "box.stl")
    (tmp_path / "s.toml").write_text(text)
    before = sorted(os.listdir(tmp_path))
    code, out, err = run_cli(capsys, tmp_path / "s.toml", tmp_path / "r.parquet", "--plot", tmp_path / "r.png", *extra)
    assert code == 2
    assert len(err) == 1 and err[0].startswith("ibs-force sweep: error: "), err
    assert says in err[0]
    assert out == ""
    assert sorted(os.listdir(tmp_path)) == before  # no Parquet, no plot, no parts folder


def test_a_mesh_path_is_looked_up_from_the_sweep_files_folder(tmp_path, capsys, monkeypatch):
    """``mesh = ["box.stl"]`` in sub/s.toml is sub/box.stl, run from tmp_path (where no
    box.stl lies); the task's id holds the path as written (the same wherever the folder is)."""
    import pyarrow.parquet as pq

    (tmp_path / "sub").mkdir()
    box_mesh(tmp_path / "sub" / "box.stl")
    text = '[grid]\nsize = [64]\nmesh = ["box.stl"]\ncom = [[0.0, 0.0, 8.0]]\n'
    (tmp_path / "sub" / "s.toml").write_text(text)
    monkeypatch.chdir(tmp_path)
    code, _, err = run_cli(capsys, "sub/s.toml", "r.parquet")
    assert code == 0, err
    (row,) = pq.read_table(tmp_path / "r.parquet").to_pylist()
    assert row["error"] == "" and row["rel_error"] < 0.05
    assert Path(row["mesh"]) == (tmp_path / "sub" / "box.stl").resolve()
    (tmp_path / "elsewhere").mkdir()
    (tmp_path / "elsewhere" / "s.toml").write_text(text)
    box_mesh(tmp_path / "elsewhere" / "box.stl")
    a = sweep.expand_tasks(sweep.load_sweep("sub/s.toml"))[0]
    b = sweep.expand_tasks(sweep.load_sweep(tmp_path / "elsewhere" / "s.toml"))[0]
    assert a["task_id"] == b["task_id"] and a["mesh"] != b["mesh"]


def silent_server():
    """A socket on 127.0.0.1 that accepts connections and never answers."""
    import socket

    srv = socket.socket()
    srv.bind(("127.0.0.1", 0))
    srv.listen()
    return srv


@pytest.mark.parametrize("kind", ["accepts and never answers", "nothing listens", "not an address"])
def test_a_scheduler_that_does_not_answer_is_one_line_and_no_parts_folder(tmp_path, capsys, kind):
    """--scheduler at a socket that never answers (or a closed port, or a malformed address):
    one line within about --connect-timeout, exit status 2, no OUT.parts folder."""
    from ibs_force.cli.main import main

    srv = silent_server()
    dead = socket_free_port()
    address = {
        "accepts and never answers": f"tcp://127.0.0.1:{srv.getsockname()[1]}",
        "nothing listens": f"tcp://127.0.0.1:{dead}",
        "not an address": "tcp://127.0.0.1",
    }[kind]
    (tmp_path / "s.toml").write_text(A_TASK)
    t0 = time.perf_counter()
    try:
        code = main(
            ["sweep", str(tmp_path / "s.toml"), "--out", str(tmp_path / "r.parquet")]
            + ["--scheduler", address, "--connect-timeout", "0.5"]
        )
    finally:
        srv.close()
    seconds = time.perf_counter() - t0
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2
    assert len(err) == 1 and f"--scheduler {address}" in err[0], err
    assert seconds < 30  # the timeout's 0.5 s and the checks before it, not Dask's own (unbounded) wait
    assert sorted(os.listdir(tmp_path)) == ["s.toml"]


def socket_free_port() -> int:
    """A port on 127.0.0.1 where nothing listens (bound, then closed)."""
    import socket

    s = socket.socket()
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()
    return port


@pytest.mark.parametrize("kind", ["another schema", "not Parquet"])
def test_a_foreign_part_under_a_tasks_id_is_run_again_with_a_warning(tmp_path, capsys, kind):
    """A file in OUT.parts named by a task's id that is no row of this schema: one warning
    line naming it, the task runs again, and OUT.parquet holds its real row."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    (tmp_path / "s.toml").write_text(A_TASK)
    out = tmp_path / "r.parquet"
    assert run_cli(capsys, tmp_path / "s.toml", out)[0] == 0
    good = pq.read_table(out).to_pylist()
    (part,) = (tmp_path / "r.parquet.parts").glob("*.parquet")
    if kind == "another schema":
        pq.write_table(pa.table({"x": [1, 2]}), part)
    else:
        part.write_bytes(b"no parquet here")
    code, stdout, err = run_cli(capsys, tmp_path / "s.toml", out, "--json")
    assert code == 0
    warnings = [e for e in err if e.startswith("warning:")]
    assert len(warnings) == 1 and part.name in warnings[0] and "run again" in warnings[0]
    import json

    assert json.loads(stdout)["run"] == 1
    assert same_rows(pq.read_table(out).to_pylist(), good)


def crafted_table(rel_errors, truth=(0.0, 0.0, 1e-3)):
    """A table of rows (schema ``sweep.schema``) with the given relative errors, over two cases."""
    import pyarrow as pa

    rows = []
    for i, e in enumerate(rel_errors):
        r = {k: (json_list(v) if isinstance(v, list) else v) for k, v in sweep.DEFAULTS.items()}
        r.update(case=["sphere:11", "cylinder:9"][i % 2], draw=0, task_id=f"{i:016x}", seed=i, error="")
        r.update(F_image_N=list(truth), F_truth_N=list(truth), rel_error=e, force_err_N=1e-6, flags="")
        rows.append(r)
    return pa.Table.from_pylist(rows, schema=sweep.schema())


def json_list(v):
    import json

    return json.dumps(v)


@pytest.mark.parametrize("errors", [[0.0] * 4, [math.nan] * 4], ids=["all zero", "all NaN"])
def test_the_plot_draws_errors_a_log_axis_cannot_hold(errors):
    """All errors zero or none finite (every task failed): still a PNG, on a linear axis
    where a log axis has nothing to show."""
    png = sweep.factors_png(crafted_table(errors), ["case"])
    assert png[:8] == b"\x89PNG\r\n\x1a\n"


def test_a_failing_plot_writes_neither_output(tmp_path, capsys, monkeypatch):
    """Every output is made before any is written: a plot that fails leaves no Parquet."""

    def boom(table, varied):
        raise ValueError("the plot cannot be drawn")

    monkeypatch.setattr(sweep, "factors_png", boom)
    (tmp_path / "s.toml").write_text(A_TASK)
    code, _, err = run_cli(capsys, tmp_path / "s.toml", tmp_path / "r.parquet", "--plot", tmp_path / "r.png")
    assert code == 2 and err[-1] == "ibs-force sweep: error: the plot cannot be drawn"
    assert not (tmp_path / "r.parquet").exists() and not (tmp_path / "r.png").exists()
