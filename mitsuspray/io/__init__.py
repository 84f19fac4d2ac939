"""Read Lagrangian spray snapshots into :class:`mitsuspray.parcels.ParcelCloud`.

One entry point picks the format from the path:

===========================================  =================================================
path                                         reader
===========================================  =================================================
OpenFOAM case dir, ``<case>/<time>``,        :mod:`mitsuspray.io.openfoam` (ASCII/binary, .gz,
``<case>/<time>/lagrangian/<cloud>``         Cartesian or barycentric positions, processor*/)
``*.vtp``, ``*.vtu``, ``*.vtk``, ``.series``  :mod:`mitsuspray.io.vtk` (foamToVTK output)
``*.case`` (or a dir holding one)            :mod:`mitsuspray.io.ensight` (foamToEnsight output)
``*.csv``, ``*.csv.gz``, ``*.parquet``       :mod:`mitsuspray.io.table`
===========================================  =================================================

>>> from mitsuspray.io import read_snapshot, read_case
>>> cloud = read_snapshot("myCase", time=0.0005)          # doctest: +SKIP
>>> for cloud in read_case("myCase"): ...                  # doctest: +SKIP

Times are seconds (OpenFOAM time directory names). Every reader sets ``cloud.source``
to the file or directory read and raises :class:`SnapshotReadError` (a ``ValueError``)
naming the file, the field and what was expected. Nothing is ever written into the
directories read.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Callable, Iterator

import numpy as np

from ..parcels import ParcelCloud
from . import openfoam
from .common import FIELD_MAP, REQUIRED_FIELDS, SnapshotReadError
from .ensight import ensight_case
from .openfoam import OpenFOAMCase
from .table import read_table, table_times
from .vtk import read_vtk, vtk_case

FORMATS = ("openfoam", "vtk", "ensight", "table")
_TABLE_SUFFIXES = (".csv", ".csv.gz", ".parquet", ".pq", ".tsv", ".txt")


def detect_format(path) -> str:
    """Name of the reader for ``path``: 'openfoam', 'vtk', 'ensight' or 'table'."""
    p = Path(path)
    name = p.name.lower()
    if not p.exists():
        raise FileNotFoundError(f"{p}: no such file or directory")
    if p.is_file():
        if name.endswith((".vtp", ".vtu", ".vtk", ".vtp.series", ".vtu.series", ".vtk.series")):
            return "vtk"
        if name.endswith(".case"):
            return "ensight"
        if name.endswith(_TABLE_SUFFIXES):
            return "table"
        raise SnapshotReadError(
            f"{p}: unknown snapshot format (suffix {''.join(p.suffixes) or 'none'!r}); expected an "
            "OpenFOAM case directory, .vtp/.vtk/.vtp.series (foamToVTK), .case (EnSight Gold), "
            ".csv or .parquet")
    if not p.is_dir():
        raise SnapshotReadError(f"{p}: is neither a regular file nor a directory (a device, socket "
                                "or pipe); expected a snapshot file or a case directory")
    root, _, _ = openfoam.locate_case_root(p)
    if openfoam.is_openfoam_case(root):
        return "openfoam"
    if any(p.glob("*.case")):
        return "ensight"
    if any(p.glob("*.vtp.series")) or any(p.glob("*.vtp")) or any(p.glob("*.vtu")) or any(p.glob("*.vtk")):
        return "vtk"
    # foamToVTK's VTK/ folder: VTK/lagrangian/<cloud>/<cloud>.vtp.series
    if any(p.glob("*/*.vtp.series")) or any(p.glob("*/*/*.vtp.series")):
        return "vtk"
    raise SnapshotReadError(
        f"{p}: directory is neither an OpenFOAM case (no system/, constant/ or processor*/), "
        "nor holds a .case (EnSight) or .vtp/.vtp.series (VTK) file")


class Case:
    """A time series of snapshots read lazily, in time order.

    Attributes
    ----------
    path : Path read.
    format : reader name.
    times : ascending list of snapshot times, s.
    """

    def __init__(self, path, fmt: str, times: list[float], loader: Callable[[float | None], ParcelCloud],
                 info: dict | None = None):
        self.path = Path(path)
        self.format = fmt
        self.times = sorted(float(t) for t in times)
        self._loader = loader
        self.info = dict(info or {})

    def snapshot(self, time: float | None = None) -> ParcelCloud:
        """The snapshot at ``time`` (s); the latest when None."""
        return self._loader(time)

    def __iter__(self) -> Iterator[ParcelCloud]:
        for t in self.times:
            yield self._loader(t)

    def __len__(self) -> int:
        return len(self.times)

    def __repr__(self) -> str:
        span = f"{self.times[0]:g}..{self.times[-1]:g} s" if self.times else "no times"
        return f"Case({self.format}, {len(self.times)} times, {span}, path={str(self.path)!r})"


#: Largest droplet diameter taken as plausible, m (spray droplets are far below a millimetre;
#: diameters in um or mm read as metres land far above).
PLAUSIBLE_DIAMETER_M = 5e-3
#: Largest distance of a parcel from the injector (or, if unknown, from the cloud's median
#: position) taken as plausible, m (positions in mm read as metres land far beyond).
PLAUSIBLE_DISTANCE_M = 10.0


def check_plausible(cloud: ParcelCloud, fmt: str = "table") -> ParcelCloud:
    """Refuse a snapshot whose diameters or positions look like a unit mistake.

    Raises :class:`SnapshotReadError` naming the source, the field, the largest value and a
    hint (``--units`` / ``units=`` for tables) when a diameter exceeds
    :data:`PLAUSIBLE_DIAMETER_M` or a parcel lies farther than :data:`PLAUSIBLE_DISTANCE_M`
    from the injector. Readers call it unless ``allow_implausible=True``.
    """
    if not len(cloud):
        return cloud
    table = fmt == "table"
    override = "pass --allow-implausible (API: allow_implausible=True) if the values are right"
    dmax = float(cloud.diameter.max())
    if dmax > PLAUSIBLE_DIAMETER_M:
        hint = ("looks like um or mm, not m: pass --units d=um (or d=mm; API: units={'d': 'um'})"
                if table else "check the diameter field's units")
        raise SnapshotReadError(
            f"{cloud.source}: field 'd' (diameter): largest value {dmax:g} m is above the plausible "
            f"{PLAUSIBLE_DIAMETER_M * 1e3:g} mm for a spray droplet; {hint}; or {override}")
    centre = cloud.origin if cloud.origin is not None else np.median(cloud.position, axis=0)
    dist = np.linalg.norm(cloud.position - centre, axis=1)
    far = float(dist.max())
    if far > PLAUSIBLE_DISTANCE_M:
        i = int(np.argmax(dist))
        where = "the injector" if cloud.origin is not None else "the cloud's median position"
        n_far = int((dist > PLAUSIBLE_DISTANCE_M).sum())
        if n_far < 0.01 * len(cloud):
            hint = f"{n_far} of {len(cloud)} parcels lie that far (stray parcels?)"
        elif table:
            hint = "looks like mm, not m: pass --units length=mm (API: units={'length': 'mm'})"
        else:
            hint = "check the positions' units"
        raise SnapshotReadError(
            f"{cloud.source}: field 'position': parcel {i} lies {far:g} m from {where}, farther than "
            f"the plausible {PLAUSIBLE_DISTANCE_M:g} m; {hint}; or {override}")
    return cloud


def read_case(path, cloud: str | None = None, allow_implausible: bool = False, **options) -> Case:
    """List the snapshot times of ``path`` and read them lazily in time order.

    ``path``: OpenFOAM case (decomposed or not), ``.vtp.series`` or a directory of
    ``.vtp``, EnSight ``.case``, or a single file (a one-time case). ``options`` go to
    the reader (see :func:`read_snapshot`). Every snapshot read is checked by
    :func:`check_plausible` unless ``allow_implausible``.
    """
    case = _read_case(path, cloud, **options)
    if not allow_implausible:
        loader, fmt = case._loader, case.format
        case._loader = lambda t: check_plausible(loader(t), fmt)
    return case


def _read_case(path, cloud: str | None = None, **options) -> Case:
    fmt = detect_format(path)
    if fmt in ("openfoam", "vtk", "ensight"):
        bad = sorted(set(options) & {"columns", "units", "delimiter"})
        if bad:
            raise SnapshotReadError(f"{path}: {', '.join(bad)} apply to CSV/Parquet tables only, "
                                    f"not to {fmt} data (which is in SI units)")
    if fmt == "openfoam":
        positions = options.pop("positions", "auto")
        case = OpenFOAMCase(path, cloud=cloud, positions=positions)
        return Case(case.path, fmt, case.times, lambda t: case.snapshot(t, **options),
                    info={"cloud": case.cloud, "injector": case.injector})
    if fmt == "vtk":
        times, loader = vtk_case(path, **options)
        return Case(path, fmt, times, loader)
    if fmt == "ensight":
        times, loader = ensight_case(path, cloud=cloud, **options)
        return Case(path, fmt, times, loader)
    times = table_times(path, **options)
    if times:  # each time of the time column is a snapshot (no time asked: the latest)
        return Case(path, fmt, times, lambda t: read_table(path, **{**options, "time": times[-1] if t is None else t}))
    cl = read_table(path, **options)
    # a table without a 'time' column takes the time it is asked for (it is only recorded)
    return Case(path, fmt, [cl.time], lambda t: cl if t is None else read_table(path, time=t, **options))


def read_snapshot(path, time: float | None = None, cloud: str | None = None,
                  allow_implausible: bool = False, **table_options) -> ParcelCloud:
    """Read one snapshot from any supported format into a :class:`ParcelCloud`.

    Parameters
    ----------
    path : OpenFOAM case directory (or ``<case>/<time>[/lagrangian/<cloud>]``),
        ``.vtp``/``.vtk``/``.vtp.series``, EnSight ``.case``, ``.csv``/``.parquet``.
    time : snapshot time, s (OpenFOAM time directory value). None: the time in the
        path if it names one, else the latest. A time that does not exist is an error.
    cloud : OpenFOAM/EnSight cloud name (needed only when a case holds several).
    **table_options : reader options. All formats: ``origin=(x,y,z)`` m and
        ``axis=(ax,ay,az)`` of the injector (OpenFOAM reads them from
        ``constant/<cloud>Properties``), ``liquid_density`` kg/m^3.
        OpenFOAM: ``positions="auto"|"cartesian"|"barycentric"``.
        Tables: ``columns=``, ``units=``, ``time=`` (see :func:`mitsuspray.io.table.read_table`).
    allow_implausible : skip :func:`check_plausible` (diameters above 5 mm, parcels more than
        10 m from the injector are refused as likely unit mistakes).
    """
    fmt = detect_format(path)
    if fmt == "table":
        if time is not None:
            table_options["time"] = time
        cl = read_table(path, **table_options)
    elif fmt == "vtk" and Path(path).is_file() and not str(path).endswith(".series"):
        cl = read_vtk(path, time=time, **table_options)
    else:
        return read_case(path, cloud=cloud, allow_implausible=allow_implausible,
                         **table_options).snapshot(time)
    return cl if allow_implausible else check_plausible(cl, fmt)


# --------------------------------------------------------------------------- bundled data


def sample_dir() -> Path:
    """Folder of the bundled sample data (``mitsuspray/data/sample``, see its README)."""
    return Path(__file__).resolve().parent.parent / "data" / "sample"


def sample_case_path() -> Path:
    """Path of the bundled OpenFOAM v1912 sprayFoam sample case (named in the sample's
    ``manifest.json``; ASCII, gzip, Cartesian + barycentric positions, mesh included).

    Without a manifest, the first sub-folder holding ``constant/polyMesh``; a manifest that
    cannot be read or names no such folder is an error naming it.
    """
    base = sample_dir()
    man = base / "manifest.json"
    if man.is_file():
        try:
            name = json.loads(man.read_text())["case"]
        except (ValueError, KeyError, TypeError) as exc:
            raise ValueError(f"{man}: no readable 'case' entry ({type(exc).__name__}: {exc})") from None
        cand = base / str(name)
        if not (cand / "constant" / "polyMesh").is_dir():
            raise FileNotFoundError(f"{man}: 'case' = {name!r}, but {cand} holds no constant/polyMesh")
        return cand
    cands = sorted(p for p in base.iterdir() if p.is_dir()) if base.is_dir() else []
    for cand in cands:
        if cand.is_dir() and (cand / "constant" / "polyMesh").is_dir():
            return cand
    raise FileNotFoundError(f"{base}: the bundled sample case is missing (see its README)")


def sample_snapshot(time: float | None = None, **options) -> ParcelCloud:
    """A snapshot of the bundled sample case; default: the time closest to 1 ms."""
    case = read_case(sample_case_path(), **options)
    if time is None:
        time = min(case.times, key=lambda t: abs(t - 1e-3))
    return case.snapshot(time)


__all__ = [
    "SnapshotReadError", "Case", "read_snapshot", "read_case", "detect_format", "check_plausible",
    "sample_case_path", "sample_snapshot", "sample_dir", "FORMATS", "FIELD_MAP", "REQUIRED_FIELDS",
]
