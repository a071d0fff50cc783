"""Tables of named columns written as CSV or Parquet (the suffix says which)."""

from __future__ import annotations

import csv
import io
from pathlib import Path

import numpy as np

TABLE_SUFFIXES = (".csv", ".parquet")


def check_table_path(path) -> None:
    """ValueError unless ``path`` ends in .csv or .parquet."""
    if not str(path).lower().endswith(TABLE_SUFFIXES):
        raise ValueError(f"{path}: a table is .csv or .parquet")


def table_bytes(columns: dict, path) -> bytes:
    """The bytes of a table of ``columns`` (name -> 1-D sequence, all one length) in the
    format of ``path``'s suffix: CSV (floats in full precision) or Parquet (pyarrow)."""
    check_table_path(path)
    names = list(columns)
    cols = [list(columns[k]) for k in names]
    if len({len(c) for c in cols}) > 1:
        raise ValueError("the table's columns differ in length")
    if str(path).lower().endswith(".parquet"):
        import pyarrow as pa
        import pyarrow.parquet as pq

        buf = io.BytesIO()
        pq.write_table(pa.table({k: c for k, c in zip(names, cols)}), buf)
        return buf.getvalue()
    out = io.StringIO()
    w = csv.writer(out, lineterminator="\n")
    w.writerow(names)
    for row in zip(*cols):
        w.writerow([repr(float(v)) if isinstance(v, (float, np.floating)) else v for v in row])
    return out.getvalue().encode()


def read_table(path) -> dict:
    """A table written by ``table_bytes``: name -> ndarray (numbers) or list (text)."""
    p = Path(path)
    check_table_path(p)
    if p.suffix.lower() == ".parquet":
        import pyarrow.parquet as pq

        t = pq.read_table(p)
        return {k: np.asarray(t.column(k).to_pylist()) for k in t.column_names}
    with p.open(newline="") as fh:
        rows = list(csv.reader(fh))
    out = {}
    for j, name in enumerate(rows[0]):
        vals = [r[j] for r in rows[1:]]
        try:
            out[name] = np.array([float(v) for v in vals])
        except ValueError:
            out[name] = vals
    return out
