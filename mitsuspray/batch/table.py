"""The results table of a batch: ``results.parquet`` and ``results.csv``, one tidy row per
task and model."""

from __future__ import annotations

import csv
import io as _io
import os
from pathlib import Path
from typing import Any, Mapping, Sequence

from mitsuspray import _lazy
from mitsuspray._files import atomic_path
from mitsuspray.batch.plan import LEADING_COLUMNS, TRAILING_COLUMNS, atomic_write_text

pa = _lazy.load("pyarrow")
pq = _lazy.load("pyarrow.parquet")

__all__ = ["write_table", "read_table"]


# ====================================================================== results table
def _columns(rows: Sequence[Mapping[str, Any]], sweep_names: Sequence[str]) -> list[str]:
    cols = list(LEADING_COLUMNS)
    for row in rows:
        for k in row:
            if k not in cols and k not in TRAILING_COLUMNS and k not in sweep_names:
                cols.append(k)
    cols += [n for n in sweep_names if n not in cols]
    cols += list(TRAILING_COLUMNS)
    return cols


def _column_values(rows: Sequence[Mapping[str, Any]], col: str) -> list[Any]:
    values = [row.get(col) for row in rows]
    kinds = {type(v) for v in values if v is not None}
    if kinds and not kinds <= {int, float, bool} and not kinds <= {str}:
        values = [None if v is None else str(v) for v in values]  # mixed: text
    elif kinds == {int, float} or kinds == {int, float, bool}:
        values = [None if v is None else float(v) for v in values]
    return values


def write_table(rows: Sequence[Mapping[str, Any]], out_dir: str | os.PathLike,
                sweep_names: Sequence[str] = ()) -> dict[str, Path]:
    """Write ``results.parquet`` and ``results.csv`` atomically; return their paths."""
    out = Path(out_dir)
    cols = _columns(rows, sweep_names)
    data = {c: _column_values(rows, c) for c in cols}
    arrays = {}
    for c, values in data.items():
        try:
            arrays[c] = pa.array(values)
        except (pa.ArrowInvalid, pa.ArrowTypeError):
            arrays[c] = pa.array([None if v is None else str(v) for v in values])
        if pa.types.is_null(arrays[c].type):  # an all-empty column: give it a type
            arrays[c] = pa.array(values, type=pa.string() if c in ("error", "image", "case", "model")
                                 else pa.float64())
    table = pa.table(arrays)
    parquet = out / "results.parquet"
    with atomic_path(parquet) as tmp:
        pq.write_table(table, tmp)
    buf = _io.StringIO()
    writer = csv.writer(buf, lineterminator="\n")
    writer.writerow(cols)
    for i in range(len(rows)):
        writer.writerow(["" if data[c][i] is None else
                         (repr(data[c][i]) if isinstance(data[c][i], float) else data[c][i])
                         for c in cols])
    csv_path = out / "results.csv"
    atomic_write_text(csv_path, buf.getvalue())
    return {"parquet": parquet, "csv": csv_path}


def read_table(out_dir: str | os.PathLike) -> list[dict[str, Any]]:
    """The rows of a batch's ``results.parquet`` as dicts."""
    return pq.read_table(Path(out_dir) / "results.parquet").to_pylist()
