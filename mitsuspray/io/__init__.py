"""Read Lagrangian spray snapshots into :class:`mitsuspray.parcels.ParcelCloud`.

One entry point picks the format from the path, asking the readers of the registry
(:mod:`mitsuspray.io.registry`) in their detection order. The built-in readers:

===========================================  =================================================
path                                         reader
===========================================  =================================================
OpenFOAM case dir, ``<case>/<time>``,        :mod:`mitsuspray.io.openfoam` (ASCII/binary, .gz,
``<case>/<time>/lagrangian/<cloud>``         Cartesian or barycentric positions, processor*/)
``*.vtp``, ``*.vtu``, ``*.vtk``, ``.series``  :mod:`mitsuspray.io.vtk` (foamToVTK output)
``*.case`` (or a dir holding one)            :mod:`mitsuspray.io.ensight` (foamToEnsight output)
``*.csv``, ``*.csv.gz``, ``*.parquet``       :mod:`mitsuspray.io.table`
===========================================  =================================================

A new format is one file that registers a :class:`ReaderSpec` (``docs/adding_a_reader.md``):
a module here, or a plugin file named in ``MITSUSPRAY_PLUGINS`` or loaded with
:func:`load_reader_file`.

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

import numpy as np

from mitsuspray.parcels import ParcelCloud
from mitsuspray.io import ensight, openfoam, table, vtk  # noqa: F401  (each registers its reader)
from mitsuspray.io.common import FIELD_MAP, REQUIRED_FIELDS, Case, SnapshotReadError
from mitsuspray.io.registry import (ReaderSpec, check_options, describe_formats, formats, get_reader, input_files,
                       load_reader_file, reader_for, readers, register_reader, unregister_reader)


def __getattr__(name: str):
    # FORMATS follows the registry: readers of plugin files loaded later are in it too
    if name == "FORMATS":
        return formats()
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def detect_format(path) -> str:
    """Name of the reader for ``path``: the first of :func:`formats` (detection order) whose
    reader recognises it ('openfoam', 'ensight', 'vtk', 'table' or a plugin's)."""
    return reader_for(path).name


#: Largest droplet diameter taken as plausible, m (spray droplets are far below a millimetre;
#: diameters in um or mm read as metres land far above).
PLAUSIBLE_DIAMETER_M = 5e-3
#: Largest distance of a parcel from the injector (or, if unknown, from the cloud's median
#: position) taken as plausible, m (positions in mm read as metres land far beyond).
PLAUSIBLE_DISTANCE_M = 10.0


def check_plausible(cloud: ParcelCloud, fmt: str = "table") -> ParcelCloud:
    """Refuse a snapshot whose diameters or positions look like a unit mistake.

    Raises :class:`SnapshotReadError` naming the source, the field, the largest value and a
    hint (``--units`` / ``units=`` for a format whose reader takes ``units``) when a diameter exceeds
    :data:`PLAUSIBLE_DIAMETER_M` or a parcel lies farther than :data:`PLAUSIBLE_DISTANCE_M`
    from the injector. Readers call it unless ``allow_implausible=True``.
    """
    if not len(cloud):
        return cloud
    spec = next((s for s in readers() if s.name == fmt), None)
    takes_units = spec is not None and "units" in spec.own_options  # its reader takes units= (--units)
    override = "pass --allow-implausible (API: allow_implausible=True) if the values are right"
    dmax = float(cloud.diameter.max())
    if dmax > PLAUSIBLE_DIAMETER_M:
        hint = ("looks like um or mm, not m: pass --units d=um (or d=mm; API: units={'d': 'um'})"
                if takes_units else "check the diameter field's units")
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
        elif takes_units:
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
    ``.vtp``, EnSight ``.case``, or a single file (a one-time case) -- anything a registered
    reader recognises. ``options`` go to the reader (see :func:`read_snapshot`). Every
    snapshot read is checked by :func:`check_plausible` unless ``allow_implausible``.
    """
    spec = reader_for(path)
    check_options(spec, path, options)
    case = spec.open_case(path, cloud=cloud, **options)
    if not allow_implausible:
        loader, fmt = case._loader, case.format
        case._loader = lambda t: check_plausible(loader(t), fmt)
    return case


def read_snapshot(path, time: float | None = None, cloud: str | None = None,
                  allow_implausible: bool = False, **table_options) -> ParcelCloud:
    """Read one snapshot from any supported format into a :class:`ParcelCloud`.

    Parameters
    ----------
    path : OpenFOAM case directory (or ``<case>/<time>[/lagrangian/<cloud>]``),
        ``.vtp``/``.vtk``/``.vtp.series``, EnSight ``.case``, ``.csv``/``.parquet``, or a
        path a plugin's reader recognises.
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
    spec = reader_for(path)
    if spec.read_snapshot is None:
        return read_case(path, cloud=cloud, allow_implausible=allow_implausible,
                         **table_options).snapshot(time)
    check_options(spec, path, table_options)
    cl = spec.read_snapshot(path, time, cloud=cloud, **table_options)
    return cl if allow_implausible else check_plausible(cl, spec.name)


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
    "ReaderSpec", "register_reader", "unregister_reader", "readers", "formats", "get_reader",
    "reader_for", "describe_formats", "input_files", "load_reader_file",
]
