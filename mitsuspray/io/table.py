"""Parcel tables: CSV (optionally gzip) and Parquet, read with pyarrow.

Default columns (SI units): ``x, y, z`` (m), ``d`` (m), ``nParticle`` (droplets per
parcel) and optionally ``Ux, Uy, Uz`` (m/s), ``T`` (K), ``rho`` (kg/m^3). ParaView's
"Save Data" names (``Points:0``, ``Points:1``, ``Points:2``, ``U:0`` ...) are recognised
as well.

Other exports: map names and units explicitly, e.g. a CONVERGE/EnSight table with
positions in millimetres and diameters in micrometres::

    read_table("parcels.csv",
               columns={"x": "X_mm", "y": "Y_mm", "z": "Z_mm", "d": "diameter_um",
                        "nParticle": "count"},
               units={"length": "mm", "d": "um"})

``units`` keys: ``length`` (x, y, z), ``d``, ``velocity`` (Ux, Uy, Uz), ``T``, ``rho``;
values: length ``m, cm, mm, um`` (or ``µm``); velocity ``m/s, mm/s, mm/ms``
(= m/s); temperature ``K, C`` (degC); density ``kg/m3, g/cm3``.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from mitsuspray import _lazy
from mitsuspray.parcels import ParcelCloud
from mitsuspray.io.common import Case, SnapshotReadError
from mitsuspray.io.registry import ReaderSpec, register_reader
from mitsuspray.io.times import same_time

pa = _lazy.load("pyarrow")
pacsv = _lazy.load("pyarrow.csv")
pc = _lazy.load("pyarrow.compute")
pq = _lazy.load("pyarrow.parquet")

__all__ = ["read_table", "table_times", "CANONICAL", "REQUIRED", "ALIASES", "SUFFIXES"]

#: Column names read as the snapshot time, s (ParaView's "Add Time" writes ``Time``).
TIME_ALIASES = ("time", "Time", "TIME", "time_s", "Time_s", "t_s")
CANONICAL = ("x", "y", "z", "d", "nParticle", "Ux", "Uy", "Uz", "T", "rho")
REQUIRED = ("x", "y", "z", "d", "nParticle")

#: names tried, in order, when ``columns`` does not say (ParaView CSV export names included)
ALIASES = {
    "x": ("x", "Points:0", "Points_0", "X"),
    "y": ("y", "Points:1", "Points_1", "Y"),
    "z": ("z", "Points:2", "Points_2", "Z"),
    "d": ("d", "diameter", "D"),
    "nParticle": ("nParticle", "count", "n_particle", "nparticle"),
    "Ux": ("Ux", "U:0", "U_0", "u"),
    "Uy": ("Uy", "U:1", "U_1", "v"),
    "Uz": ("Uz", "U:2", "U_2", "w"),
    "T": ("T", "temperature"),
    "rho": ("rho", "density"),
}

_LENGTH = {"m": 1.0, "cm": 1e-2, "mm": 1e-3, "um": 1e-6, "µm": 1e-6, "micron": 1e-6}
_VELOCITY = {"m/s": 1.0, "mm/s": 1e-3, "mm/ms": 1.0, "cm/s": 1e-2}
_DENSITY = {"kg/m3": 1.0, "kg/m^3": 1.0, "g/cm3": 1e3, "g/cm^3": 1e3}
_UNIT_GROUP = {"length": ("x", "y", "z"), "d": ("d",), "velocity": ("Ux", "Uy", "Uz"),
               "T": ("T",), "rho": ("rho",)}


def _scale(key: str, unit: str, path) -> tuple[float, float]:
    """(factor, offset) turning the table's values into SI."""
    u = str(unit).strip()
    table = {"length": _LENGTH, "d": _LENGTH, "velocity": _VELOCITY, "rho": _DENSITY}.get(key)
    if key == "T":
        if u in ("K", "kelvin"):
            return 1.0, 0.0
        if u in ("C", "degC", "°C", "celsius"):
            return 1.0, 273.15
        raise SnapshotReadError(f"{path}: units['T']={unit!r}: expected 'K' or 'C'")
    if table is None:
        raise SnapshotReadError(
            f"{path}: units key {key!r} unknown; expected one of {sorted(_UNIT_GROUP)}")
    if u not in table:
        raise SnapshotReadError(f"{path}: units[{key!r}]={unit!r}: expected one of {sorted(table)}")
    return table[u], 0.0


def _load(path: Path, delimiter: str | None, only: str | None = None, names_only: bool = False):
    """The table (or only its column ``only``, or with ``names_only`` its column names)."""
    name = path.name.lower()
    try:
        if name.endswith((".parquet", ".pq")):
            if names_only:
                return pq.read_schema(path).names
            return pq.read_table(path, columns=None if only is None else [only])
        if delimiter is None and name.endswith((".tsv", ".txt")):
            delimiter = "\t" if name.endswith(".tsv") else " "
        parse = pacsv.ParseOptions(delimiter=delimiter or ",")
        if names_only:  # the header, from the first block of a streaming read
            with pacsv.open_csv(pa.input_stream(path, compression="detect"), parse_options=parse) as rd:
                return rd.schema.names
        conv = pacsv.ConvertOptions(include_columns=None if only is None else [only])
        return pacsv.read_csv(path, parse_options=parse, convert_options=conv)
    except (pa.ArrowInvalid, OSError) as exc:
        raise SnapshotReadError(f"{path}: cannot read as a table ({exc})") from None


def read_table(path, columns: dict | None = None, units: dict | None = None, time: float | None = None,
               origin=None, axis=None, liquid_density: float | None = None, delimiter: str | None = None,
               ) -> ParcelCloud:
    """Read a CSV/Parquet parcel table into a :class:`ParcelCloud`.

    Parameters
    ----------
    columns : {canonical name: column name in the file}, for names not in :data:`ALIASES`.
    units : {group: unit}; groups ``length``, ``d``, ``velocity``, ``T``, ``rho`` (see module doc).
    time : snapshot time, s. If the table has a time column (a name of :data:`TIME_ALIASES`,
        or ``columns={"time": name}``), the rows of that time are selected (a time it does
        not hold is an error); otherwise it is just recorded.
    origin, axis : injector position (m, in the table's length unit converted to m) and
        direction, if known.
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no such file")
    columns = dict(columns or {})
    units = dict(units or {})
    for key in columns:
        if key not in CANONICAL and key != "time":
            raise SnapshotReadError(f"{path}: columns key {key!r} unknown; expected one of "
                                    f"{CANONICAL + ('time',)}")
    tab = _load(path, delimiter)
    names = tab.column_names
    seen: dict[str, int] = {}
    for n in names:
        seen[n.strip()] = seen.get(n.strip(), 0) + 1
    dup = [n for n, k in seen.items() if k > 1]
    if dup:
        raise SnapshotReadError(
            f"{path}: column {dup[0]!r} appears {seen[dup[0]]} times in the header; column names "
            "must be unique")
    stripped = {n.strip(): n for n in names}

    def column(key: str) -> str | None:
        if key in columns:
            want = columns[key]
            if want not in names and want not in stripped:
                raise SnapshotReadError(
                    f"{path}: column {want!r} (given for {key!r}) not found; the table has {names}")
            return stripped.get(want, want)
        for alias in ALIASES[key]:
            if alias in stripped:
                return stripped[alias]
        return None

    mask = None
    tcol = _time_column(path, names, stripped, columns.get("time"))
    if tcol is not None:
        tvals = _numeric(tab, tcol, path)
        if time is None:
            if np.unique(tvals).size > 1:
                raise SnapshotReadError(
                    f"{path}: column {tcol!r} holds {np.unique(tvals).size} times; pass time=")
            time = float(tvals[0]) if len(tvals) else 0.0
        else:
            mask = same_time(tvals, time)
            if not mask.any():
                raise SnapshotReadError(
                    f"{path}: time {time:g} s not in column {tcol!r} (holds {np.unique(tvals)[:10]})")
    data: dict[str, np.ndarray] = {}
    for key in CANONICAL:
        col = column(key)
        if col is None:
            if key in REQUIRED:
                raise SnapshotReadError(
                    f"{path}: missing column {key!r} (tried {list(ALIASES[key])}); the table has "
                    f"{names}; map it with columns={{{key!r}: 'your_name'}}")
            continue
        vals = _numeric(tab, col, path)
        if mask is not None:
            vals = vals[mask]
        bad = ~np.isfinite(vals)
        if bad.any():
            raise SnapshotReadError(
                f"{path}: column {col!r} ({key}) has {int(bad.sum())} missing/non-finite value(s), "
                f"first at {_data_row(int(np.argmax(bad)), mask)}; expected finite numbers")
        data[key] = vals
    for group, keys in _UNIT_GROUP.items():
        if group in units:
            f, off = _scale(group, units[group], path)
            for k in keys:
                if k in data:
                    data[k] = data[k] * f + off
    for key in units:
        if key not in _UNIT_GROUP:
            raise SnapshotReadError(f"{path}: units key {key!r} unknown; expected one of {sorted(_UNIT_GROUP)}")
    for key in ("d", "nParticle", "T", "rho"):
        if key in data and len(data[key]) and (data[key] <= 0).any():
            i = int(np.argmax(data[key] <= 0))
            raise SnapshotReadError(
                f"{path}: column {column(key)!r} ({key}) must be > 0; {_data_row(i, mask)} has "
                f"{float(data[key][i])!r}")
    vel = None
    if all(k in data for k in ("Ux", "Uy", "Uz")):
        vel = np.column_stack([data["Ux"], data["Uy"], data["Uz"]])
    if origin is not None and "length" in units:
        origin = np.asarray(origin, float) * _scale("length", units["length"], path)[0]
    kw = {} if liquid_density is None else {"liquid_density": liquid_density}
    return ParcelCloud(
        position=np.column_stack([data["x"], data["y"], data["z"]]), diameter=data["d"],
        count=data["nParticle"], velocity=vel, temperature=data.get("T"), density=data.get("rho"),
        time=float(time or 0.0), source=str(path), origin=origin, axis=axis,
        metadata={"format": "table", "columns": {k: column(k) for k in data}, "units": units}, **kw,
    )


def _numeric(tab, col: str, path) -> np.ndarray:
    arr = tab.column(col)
    if not (pa.types.is_integer(arr.type) or pa.types.is_floating(arr.type) or pa.types.is_null(arr.type)):
        raise SnapshotReadError(f"{path}: column {col!r} is not numeric (type {arr.type})")
    arr = pc.cast(arr, pa.float64())
    return arr.to_numpy(zero_copy_only=False).astype(np.float64)


def _data_row(i: int, mask) -> str:
    """Row ``i`` of the (time-selected) columns as the table's data row, counted from 1 after
    the header, so that it can be found in the file."""
    j = int(np.flatnonzero(mask)[i]) if mask is not None else int(i)
    return f"data row {j + 1} (counting from 1 after the header)"


def _time_column(path: Path, names, stripped: dict, want: str | None) -> str | None:
    """The table's time column: ``want`` (``columns={"time": want}``) or a
    :data:`TIME_ALIASES` name; None without one."""
    if want is not None:
        if want not in names and want not in stripped:
            raise SnapshotReadError(
                f"{path}: column {want!r} (given for 'time') not found; the table has {names}")
        return stripped.get(want, want)
    tcol = next((stripped[a] for a in TIME_ALIASES if a in stripped), None)
    if tcol is None and "t" in stripped:  # a time or something else: the user says which
        raise SnapshotReadError(
            f"{path}: column 't' may hold times (then each time is a snapshot) or another "
            "quantity; name it: columns={'time': 't'} (CLI: --columns time=t), or rename it")
    return tcol


def table_times(path, columns: dict | None = None, delimiter: str | None = None,
                **_reader_options) -> list[float]:
    """The snapshot times of a table's time column, s, ascending; times that are the same
    by :func:`mitsuspray.io.times.same_time` (float noise) count once; [] without a time
    column."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no such file")
    names = _load(path, delimiter, names_only=True)  # the header only: most tables have no time
    tcol = _time_column(path, names, {n.strip(): n for n in names}, dict(columns or {}).get("time"))
    if tcol is None:
        return []
    vals = np.unique(_numeric(_load(path, delimiter, only=tcol), tcol, path))
    vals = vals[np.isfinite(vals)]
    out: list[float] = []
    for v in vals:  # ascending: a time joins the previous one when they are the same time
        if not out or not same_time(v, out[-1]):
            out.append(float(v))
    return out


# --------------------------------------------------------------------------- registry

#: File-name endings read as tables.
SUFFIXES = (".csv", ".csv.gz", ".parquet", ".pq", ".tsv", ".txt")


def _open_case(path, cloud: str | None = None, **options) -> Case:
    times = table_times(path, **options)
    if times:  # each time of the time column is a snapshot (no time asked: the latest)
        return Case(path, "table", times,
                    lambda t: read_table(path, **{**options, "time": times[-1] if t is None else t}))
    cl = read_table(path, **options)
    # a table without a 'time' column takes the time it is asked for (it is only recorded)
    return Case(path, "table", [cl.time], lambda t: cl if t is None else read_table(path, time=t, **options))


def _read_snapshot(path, time: float | None = None, cloud: str | None = None, **options) -> ParcelCloud:
    if time is not None:
        options["time"] = time
    return read_table(path, **options)


register_reader(ReaderSpec(
    name="table", order=40,
    description=".csv/.csv.gz/.tsv/.txt/.parquet/.pq parcel table",
    suffixes=SUFFIXES, open_case=_open_case, read_snapshot=_read_snapshot,
    own_options=("columns", "units", "delimiter"), own_options_label="CSV/Parquet tables"))
