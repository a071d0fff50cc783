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
  ``mesh`` a mesh file (with ``com``, ``angles``, ``units``; a relative path starts at the
  sweep file's folder) instead;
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

Modules: ``spec`` (the file, read and checked), ``tasks`` (expanding, checking and running
tasks), ``store`` (the Parquet parts, resuming, collecting, summing up), ``cluster`` (serial,
``LocalCluster`` or a scheduler), ``plot`` (the figure). Names are imported when first
used, so ``import ibs_force.sweep`` (the command line's parser does) costs nothing.
"""

from __future__ import annotations

from ibs_force._lazy import lazy_names

_NAMES = {
    "ibs_force.sweep.cluster": ("CONNECT_TIMEOUT_S", "WORKER_ENV", "check_scheduler", "local_cluster", "run_sweep"),
    "ibs_force.sweep.plot": ("factors_png",),
    "ibs_force.sweep.spec": ("DEFAULTS", "MAX_TASKS", "NUMERIC", "load_sweep", "task_count"),
    "ibs_force.sweep.store": (
        "abs_error_N",
        "beam_misses",
        "collect",
        "done_ids",
        "scan_parts",
        "schema",
        "summarise",
        "table_bytes",
        "write_part",
    ),
    "ibs_force.sweep.tasks": (
        "TIMED_TASKS",
        "check_tasks",
        "expand_tasks",
        "iter_tasks",
        "run_task",
        "task_id",
        "timed_tasks",
    ),
}
_API = {name: module for module, names in _NAMES.items() for name in names}

__all__ = sorted(_API)


__getattr__, __dir__ = lazy_names("ibs_force.sweep", globals(), _API)
