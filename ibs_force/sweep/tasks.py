"""A sweep's tasks: expanded from the spec, each checked before any runs, and one task run.

Each task is one dict of factor values with its own id (a hash of the values) and seed,
so that a re-run gives the same rows and skips the tasks already done. A task renders
through the true camera and sensor, estimates through the camera as calibrated, and
compares with method 1's mesh truth.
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
from typing import NamedTuple

import numpy as np

from ibs_force.sweep.spec import DEFAULTS, NONNEGATIVE


def task_id(params: dict) -> str:
    """A task's id: the hash of its factor values (a re-run finds its rows by it)."""
    return hashlib.sha1(json.dumps(params, sort_keys=True).encode()).hexdigest()[:16]


def _mesh_path(mesh: str, folder: str) -> str:
    """A mesh file named in the sweep file: relative paths start at the sweep file's folder."""
    return mesh if not mesh or Path(mesh).is_absolute() else str(Path(folder) / mesh)


def iter_tasks(spec: dict):
    """The tasks of a sweep one by one, in ``expand_tasks``'s order (the first without
    drawing the rest)."""
    keys = list(spec["grid"])
    rng = np.random.default_rng(spec["seed"])
    for combo in itertools.product(*(spec["grid"][k] for k in keys)):
        base = {**{k: (list(v) if isinstance(v, list) else v) for k, v in DEFAULTS.items()}, **dict(zip(keys, combo))}
        for draw in range(spec["draws"]):
            params = dict(base)
            for key, (kind, p1, p2) in spec["monte_carlo"].items():
                val = rng.normal(p1, p2) if kind == "normal" else rng.uniform(p1, p2)
                if key in NONNEGATIVE:
                    val = abs(val)
                params[key] = float(val)
            if spec.get("calibration_stated"):  # the camera estimated through states the sigmas drawn
                params["calib_sigma"] = [spec["monte_carlo"][k][2] for k in ("calib_f_rel", "calib_c_px", "calib_k1")]
            params["draw"] = draw
            params["task_id"] = task_id({**params, "sweep_seed": spec["seed"]})
            params["seed"] = int(params["task_id"][:8], 16)
            # the file as found (after the id: the id holds the path as written, wherever the sweep file lies)
            params["mesh"] = _mesh_path(params["mesh"], spec.get("folder", "."))
            yield params


def expand_tasks(spec: dict) -> list[dict]:
    """Every task of a sweep: the grid's combinations, each drawn ``draws`` times (the
    draws from the sweep's seed, so the same file gives the same tasks). Each task: its
    factor values (defaults filled in), ``draw``, ``task_id`` and ``seed``."""
    return list(iter_tasks(spec))


class Setup(NamedTuple):
    """What a task renders and estimates with (``task_setup``)."""

    target: object  # render.targets.Target
    pose: object  # study.Pose
    true_cam: object  # estimator.camera.Camera: the one the image is rendered through
    cal_cam: object  # the camera as calibrated: the one the estimator is given
    sensor: object  # render.sensor.Sensor
    depth: object  # render.sensor.DepthSensor (used with a camera away from the apex, mode "depth")


@lru_cache(maxsize=16)
def _mesh_target(path: str, units: str):
    """A mesh file's target, cached per process (the tasks of a sweep share few meshes)."""
    from ibs_force.render.targets import UNITS_M, load_target

    return load_target(path, scale=UNITS_M[units])


def _target_pose(task: dict):
    """(Target, Pose) of a task: a study case at its pose or at com/angles, or a mesh file
    at com/angles; moved to com_z (if not 0)."""
    from dataclasses import replace

    from ibs_force.render.targets import study_target
    from ibs_force.study import Pose, get_case

    if task["mesh"]:
        if not task["com"]:
            raise ValueError(f"mesh {task['mesh']}: give its com = [x, y, z] (metres in T)")
        target = _mesh_target(task["mesh"], task["units"])
        pose = Pose(tuple(task["com"]), tuple(task["angles"] or (0.0, 0.0, 0.0)))
    else:
        name, k = task["case"].split(":")
        target, pose = study_target(name), get_case(name, int(k)).pose
        if task["com"] or task["angles"]:  # the case's target at another pose
            pose = Pose(tuple(task["com"] or pose.com_T), tuple(task["angles"] or pose.angles_deg))
    if task["com_z"]:
        pose = replace(pose, com_T=(pose.com_T[0], pose.com_T[1], float(task["com_z"])))
    return target, pose


def _true_camera(task: dict, com_T, alpha0_deg: float):
    """The camera a task's image is rendered through."""
    from ibs_force.estimator.camera import Camera, camera_from_fov
    from ibs_force.study import offset_camera, validation_camera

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
    return Camera(cam.image_size, cam.K, dist, cam.R_T_from_cam, cam.t_T_cam)


def _calibrated_camera(task: dict, true):
    """The camera as calibrated (the one the estimator is given): ``true`` with the task's
    calibration errors, and the sigmas they were drawn with if it states them."""
    from ibs_force.estimator.camera import Camera

    K = true.K.copy()
    K[0, 0] *= 1 + task["calib_f_rel"]
    K[1, 1] *= 1 + task["calib_f_rel"]
    rng = np.random.default_rng(task["seed"] + 1)
    K[:2, 2] += task["calib_c_px"] * rng.choice([-1.0, 1.0], 2)  # the principal point off in a drawn direction
    dist_cal = true.dist.copy()
    dist_cal[0] += task["calib_k1"]
    cov = None
    if task.get("calib_sigma"):  # the draws' sigmas as the camera file would state them
        s_f, s_c, s_k1 = task["calib_sigma"]
        cov = np.zeros((9, 9))
        f_xy = np.array([K[0, 0], K[1, 1]])
        cov[:2, :2] = np.outer(f_xy, f_xy) * s_f**2  # one drawn error scales both focal lengths
        cov[2, 2] = cov[3, 3] = s_c**2
        cov[4, 4] = s_k1**2
    return Camera(true.image_size, K, dist_cal, true.R_T_from_cam, true.t_T_cam, intrinsics_cov=cov)


def task_setup(task: dict, alpha0_deg: float) -> Setup:
    """A task's target, pose, cameras and sensors, each built (and so checked) by the
    library's own constructors: a ``ValueError`` if one refuses its value."""
    from ibs_force.render.sensor import DepthSensor, Sensor

    target, pose = _target_pose(task)
    true_cam = _true_camera(task, pose.com_T, alpha0_deg)
    cal_cam = _calibrated_camera(task, true_cam)
    sensor = Sensor(
        psf_sigma_px=task["psf"],
        noise=task["noise"],
        background=task["background"],
        gradient=task["gradient"],
        seed=task["seed"] % (2**31),
    )
    depth = DepthSensor(noise_m=task["depth_noise"], step_m=0.0, seed=task["seed"] % (2**31) + 1)
    return Setup(target, pose, true_cam, cal_cam, sensor, depth)


def _nearest_vertex_T(target, pose, n_T: np.ndarray) -> np.ndarray:
    """The target's vertex (1, 3) placed at ``pose`` (frame T, metres) with the least
    component along ``n_T`` (3,): a set of points lies in a half-space n . p > c if and
    only if this one does."""
    i = int(np.argmin(target.V_M @ (pose.R_T_from_M.T @ n_T)))
    return pose.to_T(target.V_M[i : i + 1])


def check_task(task: dict, alpha0_deg: float, placed: dict | None = None) -> None:
    """A ``ValueError`` if the task cannot run: ``task_setup``'s checks and the target
    placed ahead of the beam's apex and of the camera (the renderer's checks, on the
    vertices nearest to failing them). ``placed``: the placements already checked (a
    sweep's tasks share few), added to (each with its target, which keeps its id its own)."""
    from ibs_force.estimator.frames import check_ahead_of_apex
    from ibs_force.render.images import check_ahead_of_camera

    s = task_setup(task, alpha0_deg)
    cam = s.true_cam
    key = (id(s.target), s.pose, cam.t_T_cam.tobytes(), cam.R_T_from_cam.tobytes())
    if placed is not None and key in placed:
        return
    check_ahead_of_apex(_nearest_vertex_T(s.target, s.pose, np.array([0.0, 0.0, 1.0])))
    check_ahead_of_camera(_nearest_vertex_T(s.target, s.pose, cam.R_T_from_cam[:, 2]), cam)
    if placed is not None:
        placed[key] = s.target


def _culprit(task: dict, spec: dict, alpha0_deg: float) -> list[str]:
    """The factors a task's failure comes from: the first one of those it sets whose default
    lets it pass, else all it sets."""
    varied = [k for k in DEFAULTS if task[k] != DEFAULTS[k] and (k in spec["grid"] or k in spec["monte_carlo"])]
    for k in varied:
        try:
            check_task({**task, k: DEFAULTS[k]}, alpha0_deg)
        except ValueError:
            continue
        return [k]
    return varied


def _where(key: str, task: dict, spec: dict) -> str:
    """Where a task's value of ``key`` comes from in the sweep file, and the value."""
    v = task[key]
    shown = json.dumps(v) if isinstance(v, (list, str)) else f"{v:.6g}" if isinstance(v, float) else str(v)
    if key in spec["grid"]:
        return f"[grid] {key} = {shown}"
    section = "calibration_std" if spec.get("calibration_stated") and key.startswith("calib_") else "[monte_carlo]"
    return f"{section} {key} drew {shown} (draw {task['draw']})"


def check_tasks(tasks: list[dict], spec: dict, alpha0_deg: float | None = None) -> None:
    """Every task through ``check_task`` before any runs: a ``ValueError`` naming the sweep
    file, the factor (its section, its value) and what refused it, at the first that fails.
    ``alpha0_deg``: the beam's divergence (default: ``Thruster()``'s)."""
    from ibs_force.estimator.thruster import Thruster

    a0 = Thruster().alpha0_deg if alpha0_deg is None else alpha0_deg
    placed: dict = {}
    for task in tasks:
        try:
            check_task(task, a0, placed)
        except ValueError as exc:
            keys = _culprit(task, spec, a0)
            where = ", ".join(_where(k, task, spec) for k in keys) or "the defaults"
            raise ValueError(f"sweep file {spec['path']}: {where}: {' '.join(str(exc).split())}") from None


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


def _empty_row(task: dict) -> dict:
    """A task's row before it runs: its inputs, the results NaN."""
    row = {k: (json.dumps(v) if isinstance(v, list) else v) for k, v in task.items()}
    nan3 = [math.nan] * 3
    row.update(
        {
            "F_image_N": nan3,
            "F_truth_N": nan3,
            "rel_error": math.nan,
            "force_err_N": math.nan,
            "err_over_stated": math.nan,
            "flags": "",
            "psf_est_px": math.nan,
            "render_s": math.nan,
            "estimate_ms": math.nan,
            "truth_s": math.nan,
            "error": "",
        }
    )
    return row


def _run(task: dict, th) -> dict:
    """Render, estimate, truth: the row's results."""
    from ibs_force.estimator.estimate import estimate
    from ibs_force.render.images import render_target
    from ibs_force.render.targets import method1
    from ibs_force.study import abs_error, rel_error

    s = task_setup(task, th.alpha0_deg)
    offset = not s.true_cam.at_apex
    t0 = time.perf_counter()
    depth = s.depth if offset and task["mode"] == "depth" else None
    out = render_target(s.target, s.pose, s.true_cam, sensor=s.sensor, depth=depth)
    img, depth_m = out if isinstance(out, tuple) else (out, None)
    t1 = time.perf_counter()
    range_m = None
    if offset and task["mode"] == "range":
        range_m = float(((np.asarray(s.pose.com_T) - s.true_cam.t_T_cam) @ s.true_cam.R_T_from_cam)[2])
    est = estimate(img, s.cal_cam, thruster=th, depth=depth_m, range_m=range_m)
    t2 = time.perf_counter()
    ref = (
        _study_truth(task["case"], float(task["com_z"]))
        if not (task["mesh"] or task["com"] or task["angles"])
        else method1(th, s.target, s.pose).force_N
    )
    t3 = time.perf_counter()
    return {
        "F_image_N": est.force_N.tolist(),
        "F_truth_N": ref.tolist(),
        "rel_error": rel_error(est.force_N, ref, th),
        "force_err_N": est.force_err_N,
        "force_err_calib_N": est.quality.force_err_calib_N,
        "err_over_stated": abs_error(est.force_N, ref) / est.force_err_N if est.force_err_N > 0 else math.inf,
        "flags": ",".join(est.quality.flags),
        "psf_est_px": est.quality.psf_sigma_px,
        "render_s": t1 - t0,
        "estimate_ms": 1e3 * (t2 - t1),
        "truth_s": t3 - t2,
    }


def run_task(task: dict) -> dict:
    """One task: render through the true camera and sensor, estimate through the camera as
    calibrated, method 1's mesh truth; a row of plain values (the inputs, the forces, the
    error, the stated error, flags, timings; ``error`` a message where the task could not
    be run)."""
    os.environ.setdefault("PYOPENGL_PLATFORM", "egl")
    from ibs_force.estimator.thruster import Thruster

    row = _empty_row(task)
    try:
        row.update(_run(task, Thruster()))
    except ValueError as exc:
        row["error"] = " ".join(str(exc).split())
    return row


#: tasks run in this process to time one: the first pays the process's start-up (imports, the
#: renderer's context, loading compiled kernels), the second takes a task's own time
TIMED_TASKS = 2


def timed_tasks(tasks: list[dict]) -> tuple[list[dict], float]:
    """The first ``TIMED_TASKS`` of ``tasks`` run in this process: (their rows, the wall time
    of the last of them in seconds, a task's time without the start-up)."""
    rows, seconds = [], 0.0
    for task in tasks[:TIMED_TASKS]:
        t0 = time.perf_counter()
        rows.append(run_task(task))
        seconds = time.perf_counter() - t0
    return rows, seconds
