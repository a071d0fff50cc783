"""A sweep's rows: one Parquet file per finished task in ``OUT.parts``, found again on a
re-run, collected into one table, and summed up.

A part is a finished task's row only if it reads as one: a Parquet file of one row in this
module's schema. Anything else under a task's id (an unreadable file, a file of another
schema) is not done: its task runs again and the file is replaced.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from ibs_force.sweep.spec import DEFAULTS


def schema():
    """The rows' pyarrow schema: the factors, ``draw``, ``task_id``, ``seed``, the results."""
    import pyarrow as pa

    fields = []
    for k, v in DEFAULTS.items():
        fields.append((k, pa.string() if isinstance(v, (str, list)) else pa.int64() if k == "size" else pa.float64()))
    fields += [
        ("draw", pa.int64()),
        ("task_id", pa.string()),
        ("seed", pa.int64()),
        ("F_image_N", pa.list_(pa.float64())),
        ("F_truth_N", pa.list_(pa.float64())),
        ("rel_error", pa.float64()),
        ("force_err_N", pa.float64()),
        ("force_err_calib_N", pa.float64()),
        ("err_over_stated", pa.float64()),
        ("flags", pa.string()),
        ("psf_est_px", pa.float64()),
        ("render_s", pa.float64()),
        ("estimate_ms", pa.float64()),
        ("truth_s", pa.float64()),
        ("error", pa.string()),
    ]
    return pa.schema(fields)


def write_part(parts: Path, row: dict) -> None:
    """One finished task's row, as its own Parquet file (written whole, then renamed: a
    crash leaves no half row)."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    table = pa.Table.from_pylist([row], schema=schema())
    tmp = parts / f".{row['task_id']}.tmp"
    pq.write_table(table, tmp)
    os.replace(tmp, parts / f"{row['task_id']}.parquet")


def _is_row(path: Path, want) -> bool:
    """Whether ``path`` reads as one row of the schema ``want`` (its footer only)."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    try:
        f = pq.ParquetFile(path)
        return f.metadata.num_rows == 1 and f.schema_arrow.equals(want, check_metadata=False)
    except (OSError, ValueError, pa.ArrowException):  # empty, truncated, not Parquet
        return False


def scan_parts(parts: Path) -> tuple[set, list[Path]]:
    """(the task ids whose rows are written, the files under ``parts`` named like a row that
    are none: unreadable or of another schema)."""
    if not parts.is_dir():
        return set(), []
    want = schema()
    done, foreign = set(), []
    for p in sorted(parts.glob("*.parquet")):
        if _is_row(p, want):
            done.add(p.stem)
        else:
            foreign.append(p)
    return done, foreign


def done_ids(parts: Path) -> set:
    """The task ids whose rows are already written (``scan_parts``)."""
    return scan_parts(parts)[0]


def collect(parts: Path, tasks: list[dict]):
    """The rows of ``tasks`` from ``parts``, in the tasks' order: a pyarrow Table (the
    tasks without a row left out)."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    have = done_ids(parts)
    tables = [pq.read_table(parts / f"{t['task_id']}.parquet", schema=schema()) for t in tasks if t["task_id"] in have]
    return pa.concat_tables(tables) if tables else schema().empty_table()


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


def summarise(table) -> dict:
    """A sweep's rows summed up: ``rel_error`` {median, p95, max} over the rows where the beam
    hits the target (None without any), ``beam_misses`` {tasks, max_abs_error_N} (newtons),
    ``failed`` (rows with an ``error``)."""
    rows = table.select(["rel_error", "F_image_N", "F_truth_N"]).to_pylist()
    missed = beam_misses(rows)  # their error is absolute: summed up apart
    err = np.array([r["rel_error"] for r, m in zip(rows, missed) if not m and r["rel_error"] == r["rel_error"]])
    missed_abs = [abs_error_N(r) for r, m in zip(rows, missed) if m]
    stats = {"median": None, "p95": None, "max": None}
    if err.size:
        stats = {"median": float(np.median(err)), "p95": float(np.percentile(err, 95)), "max": float(err.max())}
    return {
        "rel_error": stats,
        "beam_misses": {"tasks": len(missed_abs), "max_abs_error_N": max(missed_abs) if missed_abs else None},
        "failed": sum(1 for e in table.column("error").to_pylist() if e),
    }


def table_bytes(table) -> bytes:
    """A table as a Parquet file's bytes (written whole by ``outputs.write_all``)."""
    import io

    import pyarrow.parquet as pq

    buf = io.BytesIO()
    pq.write_table(table, buf)
    return buf.getvalue()
