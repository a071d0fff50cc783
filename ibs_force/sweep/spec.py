"""The sweep file (TOML), read and checked: seed, ``[grid]``, ``[monte_carlo]``, ``calibration_std``.

Every error is a ``ValueError`` naming the file, the section and the key. This module
checks the file's shape and each value's type and range; ``tasks.check_tasks`` then puts
every task through the checks its run makes (the sensor's, the cameras', the target's
placement), so that a sweep that reads is one whose tasks can all run.
"""

from __future__ import annotations

import math
from pathlib import Path

DEFAULTS = {
    "case": "sphere:11",
    "mesh": "",
    "com": [],
    "angles": [],
    "units": "m",
    "com_z": 0.0,
    "size": 512,
    "fov": 0.0,
    "k1": 0.0,
    "camera_offset": [0.0, 0.0, 0.0],
    "mode": "depth",
    "depth_noise": 0.0,
    "calib_f_rel": 0.0,
    "calib_c_px": 0.0,
    "calib_k1": 0.0,
    "psf": 0.0,
    "noise": 0.0,
    "background": 0.0,
    "gradient": 0.0,
}
#: factors a Monte Carlo draw may vary (numbers)
NUMERIC = (
    "com_z",
    "fov",
    "k1",
    "depth_noise",
    "calib_f_rel",
    "calib_c_px",
    "calib_k1",
    "psf",
    "noise",
    "background",
    "gradient",
)
#: factors that are magnitudes: a value below 0 is refused, a draw below 0 is mirrored
NONNEGATIVE = ("psf", "noise", "background", "gradient", "depth_noise")
#: the most tasks a sweep file may hold: the tasks are expanded in memory before any runs
MAX_TASKS = 1_000_000
#: the top-level keys and sections of a sweep file
SECTIONS = ("seed", "calibration_std", "grid", "monte_carlo")
#: a study target's size, whole pixels (each side of a square image)
SIZE_PX = (32, 4096)


def _is_number(v) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)


def _check_triple(key: str, v, where: str) -> list:
    if not (isinstance(v, list) and len(v) == 3 and all(_is_number(x) for x in v)):
        raise ValueError(f"{where}: {key} takes 3 numbers [x, y, z], got {v!r}")
    return [float(x) for x in v]


def _check_string(key: str, v, where: str) -> str:
    from ibs_force.render.targets import UNITS_M

    if not isinstance(v, str):
        raise ValueError(f"{where}: {key} takes a string, got {v!r}")
    if key == "units" and v not in UNITS_M:
        raise ValueError(f"{where}: units is one of {', '.join(UNITS_M)}, got {v!r}")
    if key == "mode" and v not in ("depth", "range"):
        raise ValueError(f'{where}: mode is "depth" or "range", got {v!r}')
    return v


def _check_number(key: str, v, where: str):
    if not _is_number(v):
        raise ValueError(f"{where}: {key} takes a finite number, got {v!r}")
    if key == "size":
        lo, hi = SIZE_PX
        if int(v) != v or not lo <= v <= hi:
            raise ValueError(f"{where}: size takes whole pixels between {lo} and {hi}, got {v!r}")
        return int(v)
    if key in NONNEGATIVE and v < 0:
        raise ValueError(f"{where}: {key} must not be negative, got {v!r}")
    if key == "fov" and v < 0:  # its range is the camera's own check (each task's camera is built on read)
        raise ValueError(f"{where}: fov takes degrees, or 0 for the validation camera's, got {v!r}")
    return float(v)


def check_value(key: str, v, where: str):
    """One factor's value, its type and range checked (a ``ValueError`` naming the key);
    the value as a task holds it."""
    d = DEFAULTS[key]
    if isinstance(d, list):
        return _check_triple(key, v, where)
    if isinstance(d, str):
        return _check_string(key, v, where)
    return _check_number(key, v, where)


def _read_toml(p: Path) -> dict:
    try:
        import tomllib
    except ModuleNotFoundError:  # Python 3.10
        import tomli as tomllib

    try:
        return tomllib.loads(p.read_text())
    except UnicodeDecodeError:
        raise ValueError(f"sweep file {p} is not text (TOML)") from None
    except tomllib.TOMLDecodeError as exc:
        raise ValueError(f"sweep file {p} is not valid TOML: {exc}") from None


def _table(d: dict, name: str, p: Path) -> dict:
    """The section ``[name]`` as a dict (empty when absent): a ValueError if it is a number,
    a string or a list."""
    t = d.get(name, {})
    if not isinstance(t, dict):
        raise ValueError(f"sweep file {p}: {name} must be a table [{name}] of key = value lines, got {t!r}")
    return t


def _read_grid(d: dict, p: Path) -> dict:
    """The ``[grid]``: {factor: [values]} in the file's order, a single value as a list of one."""
    grid = {}
    for key, vals in _table(d, "grid", p).items():
        if key not in DEFAULTS:
            raise ValueError(f"sweep file {p}: [grid] has no factor {key!r} (known: {', '.join(DEFAULTS)})")
        listed = isinstance(vals, list) and not (
            isinstance(DEFAULTS[key], list) and vals and not isinstance(vals[0], list)
        )
        vals = vals if listed else [vals]
        if not vals:
            raise ValueError(f"sweep file {p}: [grid] {key} is an empty list")
        grid[key] = [check_value(key, v, f"sweep file {p}: [grid]") for v in vals]
    if "all" in grid.get("case", []):
        from ibs_force.study import CASES

        grid["case"] = [c for c in grid["case"] if c != "all"] + [f"{c.target}:{c.case}" for c in CASES]
    for c in grid.get("case", []):
        _check_case(c, f"sweep file {p}: [grid] case")
    return grid


def _read_distribution(key: str, spec, where: str) -> tuple:
    """A factor's draw: ("normal", mean, sigma) or ("uniform", low, high)."""
    if key not in NUMERIC:
        raise ValueError(f"{where} cannot draw {key!r} (it draws: {', '.join(NUMERIC)})")
    kinds = {("mean", "sigma"): "normal", ("high", "low"): "uniform"}
    kind = kinds.get(tuple(sorted(spec))) if isinstance(spec, dict) else None
    if kind is None:
        raise ValueError(f"{where} {key} takes {{mean = M, sigma = S}} or {{low = L, high = H}}, got {spec!r}")
    names = ("mean", "sigma") if kind == "normal" else ("low", "high")
    for name in names:
        if not _is_number(spec[name]):
            raise ValueError(f"{where} {key}: {name} takes a finite number, got {spec[name]!r}")
    a, b = (float(spec[n]) for n in names)
    if b < (0 if kind == "normal" else a):
        raise ValueError(f"{where} {key}: sigma must be >= 0 (or high >= low), finite")
    return (kind, a, b)


def _read_monte_carlo(d: dict, p: Path) -> tuple[int, dict]:
    """(draws per grid point, {factor: distribution}) of ``[monte_carlo]`` (1 draw, none drawn
    when it is absent)."""
    mc = dict(_table(d, "monte_carlo", p))
    draws = mc.pop("draws", 1)
    if isinstance(draws, bool) or not isinstance(draws, int) or draws < 1:
        raise ValueError(
            f"sweep file {p}: [monte_carlo] draws takes a whole number >= 1 (the draws per grid point), got {draws!r}"
        )
    where = f"sweep file {p}: [monte_carlo]"
    return draws, {key: _read_distribution(key, spec, where) for key, spec in mc.items()}


def _read_seed(d: dict, p: Path) -> int:
    seed = d.get("seed", 0)
    if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
        raise ValueError(f"sweep file {p}: seed takes a whole number >= 0, got {seed!r}")
    return seed


def load_sweep(path: str | Path) -> dict:
    """The sweep file, read and checked.

    Returns
    -------
    dict
        ``seed``; ``grid``: {factor: [values]}; ``draws``: draws per grid point (>= 1);
        ``monte_carlo``: {factor: ("normal", mean, sigma) | ("uniform", low, high)};
        ``path``: the file; ``folder``: its folder, absolute (relative mesh paths start there);
        ``calibration_stated``: the draws of the calibration's errors come from a camera
        file's stated uncertainties. A ``ValueError`` naming the file and the key otherwise.
    """
    from ibs_force.estimator.io import check_input_path

    p = check_input_path(path, "sweep file")
    d = _read_toml(p)
    unknown = set(d) - set(SECTIONS)
    if unknown:
        raise ValueError(
            f"sweep file {p}: unknown section or key {sorted(unknown)[0]!r} (seed, calibration_std, "
            "[grid], [monte_carlo])"
        )
    seed = _read_seed(d, p)
    grid = _read_grid(d, p)
    draws, dists = _read_monte_carlo(d, p)
    if "calibration_std" in d:  # a calibrated camera file's uncertainties: draws of the calibration's errors
        for key, dist in _calibration_std(d["calibration_std"], p).items():
            if key in dists:
                raise ValueError(f"sweep file {p}: [monte_carlo] {key} and calibration_std both draw it: give one")
            dists[key] = dist
    spec = {
        "seed": seed,
        "grid": grid,
        "draws": draws,
        "monte_carlo": dists,
        "path": str(p),
        "folder": str(p.resolve().parent),
        "calibration_stated": "calibration_std" in d,
    }
    n = task_count(spec)
    if n > MAX_TASKS:
        raise ValueError(f"sweep file {p}: {n} tasks, more than {MAX_TASKS}")
    return spec


def task_count(spec: dict) -> int:
    """The number of tasks of a sweep (its grid's combinations times the draws), without
    expanding them."""
    return math.prod(len(v) for v in spec["grid"].values()) * spec["draws"]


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
    return {
        "calib_f_rel": ("normal", 0.0, float(K_std[0, 0] / K[0, 0])),
        "calib_c_px": ("normal", 0.0, float(0.5 * (K_std[0, 2] + K_std[1, 2]))),
        "calib_k1": ("normal", 0.0, float(abs(dist_std[0]))),
    }


def _check_case(c: str, where: str) -> None:
    from ibs_force.study import get_case

    try:
        target, k = c.split(":")
        get_case(target, int(k))
    except ValueError as exc:
        raise ValueError(f'{where}: {c!r} is no study case ({exc}); write "sphere:11" or "all"') from None
