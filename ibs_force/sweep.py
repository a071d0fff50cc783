"""Error budgets at scale: a sweep file (TOML) -> tasks -> render, estimate, truth -> Parquet.

A sweep is a grid (every combination of the ``[grid]`` lists) and, optionally, Monte Carlo
draws around each grid point (``[monte_carlo]``: ``draws`` and, per factor, a normal
``{mean, sigma}`` or a uniform ``{low, high}``). Each task is one dict of factor values
with its own id (a hash of the values) and seed, so that a re-run gives the same rows and
skips the tasks already done. Tasks run serially or on Dask (``run_sweep``); each task is
independent (render through the true camera, estimate through the camera as calibrated,
mesh truth by method 1). Outside the onboard path, like the study.

Factors (defaults in ``DEFAULTS``):

* ``case``: a study case ``"sphere:11"``, ``"cylinder:9"``, or ``"all"`` (the 27), at its
  own pose or at ``com`` ``[x, y, z]`` (metres in T) and ``angles`` (Krylov, degrees);
  ``mesh`` a mesh file (with ``com``, ``angles``, ``units``) instead;
* ``com_z``: the target moved to that distance along z_T (metres; 0 keeps the pose);
* camera: ``size`` (px), ``fov`` (degrees, 0: the validation camera's), ``k1`` (its radial
  distortion), ``camera_offset`` ``[x, y, z]`` (metres in T) with ``mode`` ``"depth"`` or
  ``"range"`` and ``depth_noise`` (metres);
* calibration error, the camera the estimator is given: ``calib_f_rel`` (fx, fy scaled by
  1 + it), ``calib_c_px`` (cx, cy moved by it), ``calib_k1`` (added to k1); or drawn from
  a calibrated camera file's ``K_std`` and ``dist_std`` (top-level ``calibration_std``;
  then the camera estimated through states those sigmas, as the file does, and each row's
  stated error includes ``force_err_calib_N``);
* sensor: ``psf``, ``noise``, ``background``, ``gradient`` (``render.sensor.Sensor``).
"""
from __future__ import annotations

import hashlib
import itertools
import json
import math
import os
import time
from functools import lru_cache
from pathlib import Path

import numpy as np

DEFAULTS = {
    "case": "sphere:11", "mesh": "", "com": [], "angles": [], "units": "m",
    "com_z": 0.0, "size": 512, "fov": 0.0, "k1": 0.0, "camera_offset": [0.0, 0.0, 0.0], "mode": "depth",
    "depth_noise": 0.0, "calib_f_rel": 0.0, "calib_c_px": 0.0, "calib_k1": 0.0,
    "psf": 0.0, "noise": 0.0, "background": 0.0, "gradient": 0.0,
}
#: factors a Monte Carlo draw may vary (numbers)
NUMERIC = ("com_z", "fov", "k1", "depth_noise", "calib_f_rel", "calib_c_px", "calib_k1", "psf", "noise",
           "background", "gradient")
MAX_TASKS = 1_000_000


def _check_value(key: str, v, where: str):
    """One factor's value, checked: ValueError naming the key."""
    d = DEFAULTS[key]
    if isinstance(d, list):
        if not (isinstance(v, list) and len(v) == 3 and all(isinstance(x, (int, float)) and not isinstance(x, bool)
                                                         for x in v) and all(math.isfinite(x) for x in v)):
            raise ValueError(f"{where}: {key} takes 3 numbers [x, y, z], got {v!r}")
        return [float(x) for x in v]
    if key == "units":
        from ibs_force.render.targets import UNITS_M

        if v not in UNITS_M:
            raise ValueError(f"{where}: units is one of {', '.join(UNITS_M)}, got {v!r}")
        return v
    if isinstance(d, str):
        if not isinstance(v, str):
            raise ValueError(f"{where}: {key} takes a string, got {v!r}")
        if key == "mode" and v not in ("depth", "range"):
            raise ValueError(f"{where}: mode is \"depth\" or \"range\", got {v!r}")
        return v
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
        raise ValueError(f"{where}: {key} takes a finite number, got {v!r}")
    if key == "size":
        if int(v) != v or not 32 <= v <= 4096:
            raise ValueError(f"{where}: size takes whole pixels between 32 and 4096, got {v!r}")
        return int(v)
    if key in ("psf", "noise", "background", "gradient", "depth_noise") and v < 0:
        raise ValueError(f"{where}: {key} must not be negative, got {v!r}")
    if key == "fov" and not (v == 0 or 0 < v < 179):
        raise ValueError(f"{where}: fov takes degrees in (0, 179), or 0 for the validation camera's, got {v!r}")
    return float(v)


def load_sweep(path: str | Path) -> dict:
    """The sweep file, checked: {"seed", "grid": {key: [values]}, "draws", "monte_carlo":
    {key: ("normal", mean, sigma) | ("uniform", low, high)}}. ValueError naming the file
    and the key otherwise."""
    try:
        import tomllib
    except ModuleNotFoundError:  # Python 3.10
        import tomli as tomllib

    from ibs_force.estimator.io import check_input_path

    p = check_input_path(path, "sweep file")
    try:
        d = tomllib.loads(p.read_text())
    except UnicodeDecodeError:
        raise ValueError(f"sweep file {p} is not text (TOML)") from None
    except tomllib.TOMLDecodeError as exc:
        raise ValueError(f"sweep file {p} is not valid TOML: {exc}") from None
    unknown = set(d) - {"seed", "grid", "monte_carlo", "calibration_std"}
    if unknown:
        raise ValueError(f"sweep file {p}: unknown section or key {sorted(unknown)[0]!r} (seed, calibration_std, "
                         "[grid], [monte_carlo])")
    seed = d.get("seed", 0)
    if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
        raise ValueError(f"sweep file {p}: seed takes a whole number >= 0, got {seed!r}")
    grid = {}
    for key, vals in (d.get("grid") or {}).items():
        if key not in DEFAULTS:
            raise ValueError(f"sweep file {p}: [grid] has no factor {key!r} (known: {', '.join(DEFAULTS)})")
        vals = vals if isinstance(vals, list) and not (isinstance(DEFAULTS[key], list) and vals
                                                        and not isinstance(vals[0], list)) else [vals]
        if not vals:
            raise ValueError(f"sweep file {p}: [grid] {key} is an empty list")
        grid[key] = [_check_value(key, v, f"sweep file {p}: [grid]") for v in vals]
    if "case" in grid and "all" in grid["case"]:
        from ibs_force.study import CASES

        grid["case"] = [c for c in grid["case"] if c != "all"] + [f"{c.target}:{c.case}" for c in CASES]
    for c in grid.get("case", []):
        _check_case(c, f"sweep file {p}: [grid] case")
    mc = dict(d.get("monte_carlo") or {})
    draws = mc.pop("draws", 1 if mc else 0)
    if isinstance(draws, bool) or not isinstance(draws, int) or draws < 0:
        raise ValueError(f"sweep file {p}: [monte_carlo] draws takes a whole number >= 0, got {draws!r}")
    dists = {}
    for key, spec in mc.items():
        if key not in NUMERIC:
            raise ValueError(f"sweep file {p}: [monte_carlo] cannot draw {key!r} (it draws: {', '.join(NUMERIC)})")
        if isinstance(spec, dict) and set(spec) == {"mean", "sigma"}:
            dists[key] = ("normal", float(spec["mean"]), float(spec["sigma"]))
        elif isinstance(spec, dict) and set(spec) == {"low", "high"}:
            dists[key] = ("uniform", float(spec["low"]), float(spec["high"]))
        else:
            raise ValueError(f"sweep file {p}: [monte_carlo] {key} takes {{mean = M, sigma = S}} or "
                             f"{{low = L, high = H}}, got {spec!r}")
        if not all(math.isfinite(v) for v in dists[key][1:]) or dists[key][2] < (0 if dists[key][0] == "normal"
                                                                                 else dists[key][1]):
            raise ValueError(f"sweep file {p}: [monte_carlo] {key}: sigma must be >= 0 (or high >= low), finite")
    if "calibration_std" in d:  # a calibrated camera file's uncertainties: draws of the calibration's errors
        for key, spec in _calibration_std(d["calibration_std"], p).items():
            if key in dists:
                raise ValueError(f"sweep file {p}: [monte_carlo] {key} and calibration_std both draw it: give one")
            dists[key] = spec
        draws = max(draws, 1)
    stated = "calibration_std" in d
    n = math.prod(len(v) for v in grid.values()) * max(draws, 1)
    if n > MAX_TASKS:
        raise ValueError(f"sweep file {p}: {n} tasks, more than {MAX_TASKS}")
    return {"seed": seed, "grid": grid, "draws": draws, "monte_carlo": dists, "path": str(p),
            "calibration_stated": stated}


def _calibration_std(path, sweep_path) -> dict:
    """The draws a camera file's optional ``K_std`` (3 x 3) and ``dist_std`` (5) imply:
    calib_f_rel ~ N(0, K_std fx / fx), calib_c_px ~ N(0, the mean of the cx, cy sigmas),
    calib_k1 ~ N(0, dist_std k1)."""
    where = f"sweep file {sweep_path}: calibration_std"
    if not isinstance(path, str):
        raise ValueError(f"{where} takes a camera file's path, got {path!r}")
    f = Path(path) if Path(path).is_absolute() else Path(sweep_path).parent / path
    from ibs_force.estimator.camera import load_camera

    try:
        cam = load_camera(f)
    except ValueError as exc:
        raise ValueError(f"{where}: {exc}") from None
    if cam.intrinsics_cov is None:
        raise ValueError(f"{where}: {f} states no uncertainty (K_std and dist_std, as calibrate writes them)")
    K, K_std, dist_std = cam.K, cam.K_std, cam.dist_std
    return {"calib_f_rel": ("normal", 0.0, float(K_std[0, 0] / K[0, 0])),
            "calib_c_px": ("normal", 0.0, float(0.5 * (K_std[0, 2] + K_std[1, 2]))),
            "calib_k1": ("normal", 0.0, float(abs(dist_std[0])))}


def _check_case(c: str, where: str) -> None:
    from ibs_force.study import get_case

    try:
        target, k = c.split(":")
        get_case(target, int(k))
    except ValueError as exc:
        raise ValueError(f"{where}: {c!r} is no study case ({exc}); write \"sphere:11\" or \"all\"") from None


def task_id(params: dict) -> str:
    """A task's id: the hash of its factor values (a re-run finds its rows by it)."""
    return hashlib.sha1(json.dumps(params, sort_keys=True).encode()).hexdigest()[:16]


def expand_tasks(spec: dict) -> list[dict]:
    """Every task of a sweep: the grid's combinations, each drawn ``draws`` times (the
    draws from the sweep's seed, so the same file gives the same tasks). Each task: its
    factor values (defaults filled in), ``draw``, ``task_id`` and ``seed``."""
    keys = list(spec["grid"])
    rng = np.random.default_rng(spec["seed"])
    tasks = []
    for combo in itertools.product(*(spec["grid"][k] for k in keys)):
        base = {**{k: (list(v) if isinstance(v, list) else v) for k, v in DEFAULTS.items()}, **dict(zip(keys, combo))}
        for draw in range(max(spec["draws"], 1)):
            params = dict(base)
            for key, (kind, p1, p2) in spec["monte_carlo"].items():
                val = rng.normal(p1, p2) if kind == "normal" else rng.uniform(p1, p2)
                if key in ("psf", "noise", "background", "gradient", "depth_noise"):
                    val = abs(val)
                params[key] = float(val)
            if spec.get("calibration_stated"):  # the camera estimated through states the sigmas drawn
                params["calib_sigma"] = [spec["monte_carlo"][k][2] for k in ("calib_f_rel", "calib_c_px", "calib_k1")]
            params["draw"] = draw
            params["task_id"] = task_id({**params, "sweep_seed": spec["seed"]})
            params["seed"] = int(params["task_id"][:8], 16)
            tasks.append(params)
    return tasks


def _cameras(task: dict, com_T, alpha0_deg: float):
    """(the true camera, the camera as calibrated) of a task."""

    from ibs_force.estimator.camera import Camera, camera_from_fov, offset_camera, validation_camera

    size = int(task["size"])
    c_T = np.asarray(task["camera_offset"], float)
    if np.any(c_T != 0):
        cam = offset_camera(size, alpha0_deg, c_T, com_T)
        if task["fov"]:
            cam = camera_from_fov(size, size, task["fov"], R_T_from_cam=cam.R_T_from_cam, t_T_cam=cam.t_T_cam)
    else:
        cam = camera_from_fov(size, size, task["fov"]) if task["fov"] else validation_camera(size, alpha0_deg)
    dist = np.zeros(5)
    dist[0] = task["k1"]
    true = Camera(cam.image_size, cam.K, dist, cam.R_T_from_cam, cam.t_T_cam)
    K = cam.K.copy()
    K[0, 0] *= 1 + task["calib_f_rel"]
    K[1, 1] *= 1 + task["calib_f_rel"]
    rng = np.random.default_rng(task["seed"] + 1)
    K[:2, 2] += task["calib_c_px"] * rng.choice([-1.0, 1.0], 2)  # the principal point off in a drawn direction
    dist_cal = dist.copy()
    dist_cal[0] += task["calib_k1"]
    cov = None
    if task.get("calib_sigma"):  # the draws' sigmas as the camera file would state them
        s_f, s_c, s_k1 = task["calib_sigma"]
        cov = np.zeros((9, 9))
        f_xy = np.array([K[0, 0], K[1, 1]])
        cov[:2, :2] = np.outer(f_xy, f_xy) * s_f**2  # one drawn error scales both focal lengths
        cov[2, 2] = cov[3, 3] = s_c**2
        cov[4, 4] = s_k1**2
    return true, Camera(cam.image_size, K, dist_cal, cam.R_T_from_cam, cam.t_T_cam, intrinsics_cov=cov)


@lru_cache(maxsize=128)
def _study_truth(case: str, com_z: float) -> np.ndarray:
    """Method 1's force on a study case (moved to com_z if not 0), cached per process: the
    tasks of a sweep share few targets."""
    from dataclasses import replace

    from ibs_force.estimator.thruster import Thruster
    from ibs_force.render.targets import method1, study_target
    from ibs_force.study import get_case

    name, k = case.split(":")
    pose = get_case(name, int(k)).pose
    if com_z:
        pose = replace(pose, com_T=(pose.com_T[0], pose.com_T[1], com_z))
    return method1(Thruster(), study_target(name), pose).force_N


def run_task(task: dict) -> dict:
    """One task: render through the true camera and sensor, estimate through the camera as
    calibrated, method 1's mesh truth; a row of plain values (the inputs, the forces, the
    error, the stated error, flags, timings; ``error`` a message where the task could not
    be run)."""
    os.environ.setdefault("PYOPENGL_PLATFORM", "egl")
    from dataclasses import replace

    from ibs_force.estimator.estimate import estimate_force
    from ibs_force.estimator.thruster import Thruster
    from ibs_force.render.images import render_target
    from ibs_force.render.sensor import DepthSensor, Sensor
    from ibs_force.render.targets import load_target, method1, study_target
    from ibs_force.study import Pose, abs_error, get_case, rel_error

    th = Thruster()
    row = {k: (json.dumps(v) if isinstance(v, list) else v) for k, v in task.items()}
    nan3 = [math.nan] * 3
    row.update({"F_image_N": nan3, "F_truth_N": nan3, "rel_error": math.nan, "force_err_N": math.nan,
                "err_over_stated": math.nan, "flags": "", "psf_est_px": math.nan, "render_s": math.nan,
                "estimate_ms": math.nan, "truth_s": math.nan, "error": ""})
    try:
        if task["mesh"]:
            from ibs_force.render.targets import UNITS_M

            if not task["com"]:
                raise ValueError(f"mesh {task['mesh']}: give its com = [x, y, z] (metres in T)")
            target = load_target(task["mesh"], scale=UNITS_M[task["units"]])
            pose = Pose(tuple(task["com"]), tuple(task["angles"] or (0.0, 0.0, 0.0)))
        else:
            name, k = task["case"].split(":")
            target, pose = study_target(name), get_case(name, int(k)).pose
            if task["com"] or task["angles"]:  # the case's target at another pose
                pose = Pose(tuple(task["com"] or pose.com_T), tuple(task["angles"] or pose.angles_deg))
        if task["com_z"]:
            pose = replace(pose, com_T=(pose.com_T[0], pose.com_T[1], float(task["com_z"])))
        true_cam, cal_cam = _cameras(task, pose.com_T, th.alpha0_deg)
        sensor = Sensor(psf_sigma_px=task["psf"], noise=task["noise"], background=task["background"],
                        gradient=task["gradient"], seed=task["seed"] % (2**31))
        offset = not true_cam.at_apex
        t0 = time.perf_counter()
        out = render_target(target, pose, true_cam, sensor=sensor,
                            depth=DepthSensor(noise_m=task["depth_noise"], step_m=0.0, seed=task["seed"] % (2**31) + 1)
                            if offset and task["mode"] == "depth" else None)
        img, depth_m = out if isinstance(out, tuple) else (out, None)
        t1 = time.perf_counter()
        range_m = None
        if offset and task["mode"] == "range":
            range_m = float(((np.asarray(pose.com_T) - true_cam.t_T_cam) @ true_cam.R_T_from_cam)[2])
        est = estimate_force(img, cal_cam, th, depth_m=depth_m, range_m=range_m)
        t2 = time.perf_counter()
        ref = (_study_truth(task["case"], float(task["com_z"])) if not (task["mesh"] or task["com"] or task["angles"])
               else method1(th, target, pose).force_N)
        t3 = time.perf_counter()
        err = rel_error(est.force_N, ref, th)
        row.update({"F_image_N": est.force_N.tolist(), "F_truth_N": ref.tolist(), "rel_error": err,
                    "force_err_N": est.force_err_N, "force_err_calib_N": est.quality.force_err_calib_N,
                    "err_over_stated": abs_error(est.force_N, ref) / est.force_err_N
                    if est.force_err_N > 0 else math.inf,
                    "flags": ",".join(est.quality.flags), "psf_est_px": est.quality.psf_sigma_px,
                    "render_s": t1 - t0, "estimate_ms": 1e3 * (t2 - t1), "truth_s": t3 - t2})
    except ValueError as exc:
        row["error"] = " ".join(str(exc).split())
    return row


def _schema():
    import pyarrow as pa

    fields = []
    for k, v in DEFAULTS.items():
        fields.append((k, pa.string() if isinstance(v, (str, list)) else pa.int64() if k == "size" else pa.float64()))
    fields += [("draw", pa.int64()), ("task_id", pa.string()), ("seed", pa.int64()),
               ("F_image_N", pa.list_(pa.float64())), ("F_truth_N", pa.list_(pa.float64())),
               ("rel_error", pa.float64()), ("force_err_N", pa.float64()),
               ("force_err_calib_N", pa.float64()), ("err_over_stated", pa.float64()),
               ("flags", pa.string()), ("psf_est_px", pa.float64()), ("render_s", pa.float64()),
               ("estimate_ms", pa.float64()), ("truth_s", pa.float64()), ("error", pa.string())]
    return pa.schema(fields)


def _write_part(parts: Path, row: dict) -> None:
    """One finished task's row, as its own Parquet file (written whole, then renamed: a
    crash leaves no half row)."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    table = pa.Table.from_pylist([row], schema=_schema())
    tmp = parts / f".{row['task_id']}.tmp"
    pq.write_table(table, tmp)
    os.replace(tmp, parts / f"{row['task_id']}.parquet")


def done_ids(parts: Path) -> set:
    """The task ids whose rows are already written."""
    return {p.stem for p in parts.glob("*.parquet")} if parts.is_dir() else set()


#: each worker of a local cluster renders on one core: Mesa's llvmpipe would otherwise start
#: a thread per core in every worker (a single process does render faster with them)
WORKER_ENV = {"PYOPENGL_PLATFORM": "egl", "LP_NUM_THREADS": "1", "OMP_NUM_THREADS": "1",
              "OPENBLAS_NUM_THREADS": "1", "NUMBA_NUM_THREADS": "1"}


def local_cluster(workers: int):
    """A Dask ``LocalCluster`` of ``workers`` processes, one thread each, with
    ``WORKER_ENV`` (set around their start: they inherit it)."""
    from dask.distributed import LocalCluster

    saved = {k: os.environ.get(k) for k in WORKER_ENV}
    os.environ.update(WORKER_ENV)
    try:
        return LocalCluster(n_workers=workers, threads_per_worker=1, processes=True, dashboard_address=":0",
                            silence_logs=40)
    finally:
        for k, v in saved.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v


def run_sweep(tasks: list[dict], parts: Path, workers: int = 0, scheduler: str | None = None,
              progress=None, retries: int = 3) -> dict:
    """Run the tasks not yet in ``parts`` (a folder of one Parquet file per task):
    serially (``workers`` 0), on a ``LocalCluster`` of ``workers`` processes, or on the
    Dask scheduler at ``scheduler``. A task lost with its worker is retried (``retries``).
    Returns {"done": n, "skipped": n, "seconds": s}."""
    parts.mkdir(parents=True, exist_ok=True)
    have = done_ids(parts)
    todo = [t for t in tasks if t["task_id"] not in have]
    t0 = time.perf_counter()
    if not todo:
        return {"done": 0, "skipped": len(tasks), "seconds": 0.0}
    if workers == 0 and scheduler is None:
        for t in todo:
            _write_part(parts, run_task(t))
            if progress:
                progress()
    else:
        from dask.distributed import Client, as_completed

        cluster = local_cluster(workers) if scheduler is None else None
        client = Client(scheduler if scheduler else cluster)
        try:
            futures = client.map(run_task, todo, key=[f"ibs-task-{t['task_id']}" for t in todo], retries=retries,
                                 pure=False)
            for fut in as_completed(futures):
                _write_part(parts, fut.result())
                if progress:
                    progress()
        finally:
            client.close()
            if cluster is not None:
                cluster.close()
    return {"done": len(todo), "skipped": len(tasks) - len(todo), "seconds": time.perf_counter() - t0}


def collect(parts: Path, tasks: list[dict]):
    """The rows of ``tasks`` from ``parts``, in the tasks' order: a pyarrow Table."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    tables = [pq.read_table(parts / f"{t['task_id']}.parquet", schema=_schema()) for t in tasks
              if (parts / f"{t['task_id']}.parquet").exists()]
    return pa.concat_tables(tables) if tables else _schema().empty_table()


def beam_misses(rows: list[dict]) -> np.ndarray:
    """Per row (n,) bool: the truth's force is below ``study.force_floor_N`` (the beam
    misses the target), where a relative error compares against that floor, not |F|
    (``study.rel_error``); such rows are summed up apart, by their absolute error."""
    from ibs_force.estimator.thruster import Thruster
    from ibs_force.study import force_floor_N

    floor = force_floor_N(Thruster())
    return np.array([bool(np.linalg.norm(r["F_truth_N"]) < floor) for r in rows], dtype=bool)


def abs_error_N(row: dict) -> float:
    """A row's largest component error, newtons (``study.abs_error``)."""
    from ibs_force.study import abs_error

    return abs_error(row["F_image_N"], row["F_truth_N"])


def factors_png(table, varied: list[str]) -> bytes:
    """The error's distribution against each factor that varies (a strip of points per
    value, the median marked), log scale: a PNG's bytes. Rows where the beam misses the
    target (``beam_misses``) are left out and counted in the title."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from ibs_force.estimator.io import figure_png

    rows = table.to_pylist()
    missed = beam_misses(rows)
    missed_note = ""
    if missed.any():
        worst = max(abs_error_N(r) for r, m in zip(rows, missed) if m)
        missed_note = f"; {int(missed.sum())} where the beam misses the target left out (worst |error| {worst:.1e} N)"
    n_all = len(rows)
    rows = [r for r, m in zip(rows, missed) if not m]
    n = max(1, len(varied))
    cols = min(3, n)
    fig, axes = plt.subplots((n + cols - 1) // cols, cols, figsize=(4.5 * cols, 3.6 * ((n + cols - 1) // cols)),
                             dpi=110, squeeze=False)
    floor = 1e-9
    for ax, key in zip(axes.ravel(), varied or ["case"]):
        vals = [r[key] for r in rows]
        numeric = all(isinstance(v, (int, float)) for v in vals)
        errs = np.array([max(r["rel_error"], floor) if r["rel_error"] == r["rel_error"] else np.nan for r in rows])
        if numeric and len(set(vals)) > 8:  # a drawn factor: a scatter
            ax.scatter(vals, errs, s=6, alpha=0.6)
            ax.set_xlabel(key)
        else:
            import re

            labels = sorted(set(map(str, vals)), key=lambda v: [int(t) if t.isdigit() else t
                                                                 for t in re.split(r"(\d+)", v)])
            for i, lab in enumerate(labels):
                e = errs[[str(v) == lab for v in vals]]
                ax.scatter(np.full(len(e), i) + np.random.default_rng(i).uniform(-0.15, 0.15, len(e)), e, s=6, alpha=0.6)
                if np.any(np.isfinite(e)):
                    ax.plot([i - 0.3, i + 0.3], [np.nanmedian(e)] * 2, "k-", lw=1.5)
            ax.set_xticks(range(len(labels)), labels, rotation=90 if len(labels) > 8 else 30 if len(labels) > 4 else 0,
                          fontsize=6 if len(labels) > 8 else 7)
            ax.set_xlabel(key)
        ax.set_yscale("log")
        ax.set_ylabel("|F_image - F_truth|_max / |F|")
        ax.grid(True, which="both", alpha=0.3)
    for ax in axes.ravel()[len(varied or ["case"]):]:
        ax.axis("off")
    fig.suptitle(f"Sweep: {n_all} tasks, error against each factor (median: black; below {floor:g} drawn at it"
                 f"{missed_note})", fontsize=10)
    fig.tight_layout()
    return figure_png(fig)
