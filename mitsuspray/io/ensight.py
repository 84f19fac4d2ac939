"""EnSight Gold measured (particle) data, as written by OpenFOAM's ``foamToEnsight``.

The ``.case`` file names the measured geometry (``measured: <ts> data/****/lagrangian/
<cloud>/positions``) and per-variable files (``scalar per measured node: <ts> <desc>
<file>``, ``vector per measured node: ...``); ``*`` in file names is the zero-padded
step number from the ``TIME`` section.

File layouts (EnSight Gold User Manual, "Measured/Particle Files"; checked against
``foamToEnsight`` v1912 output):

* C binary geometry: ``"C Binary"``, description, ``"particle coordinates"`` (80-byte
  strings), int32 N, N int32 ids, 3N float32 coordinates interleaved (x1 y1 z1 x2 ...).
* C binary variable: 80-byte description, N float32 (scalar) or 3N float32 interleaved
  (vector).
* ASCII: the same in text; numbers in fixed ``%12.5e`` fields that may touch
  (``-1.60163e-03-3.35864e-02``), ids ``%8d``, six values per line in variable files.

Big-endian C binary is detected from the point count. Fortran binary is not supported.
"""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np

from mitsuspray.parcels import ParcelCloud
from mitsuspray.io.common import FIELD_MAP, REQUIRED_FIELDS, Case, SnapshotReadError
from mitsuspray.io.openfoam import read_injector
from mitsuspray.io.openfoam.injector import several_injectors_error
from mitsuspray.io.checks import check_values
from mitsuspray.io.registry import ReaderSpec, register_reader
from mitsuspray.io.times import nearest_time_index

__all__ = ["EnsightCase", "ensight_case", "read_measured_geometry", "read_measured_variable", "injector_near"]

# coordinates: numbers with a decimal point or an exponent (the %8d particle ids have neither)
_FLOAT = re.compile(rb"[-+]?(?:\d+\.\d*|\.\d+)(?:[eE][-+]?\d+)?|[-+]?\d+[eE][-+]?\d+|[-+]?(?:nan|inf)",
                    re.I)
# variable files hold values only: every number counts ("3", "2e-05", "1.5")
_NUMBER = re.compile(rb"[-+]?(?:\d+\.?\d*|\.\d+)(?:[eE][-+]?\d+)?|[-+]?(?:nan|inf)", re.I)


def injector_near(path: Path) -> tuple[list | None, list | None]:
    """Injector position/direction from an OpenFOAM case that holds this export
    (foamToVTK/foamToEnsight write inside the case), if any."""
    p = Path(path).resolve()
    cloud = None
    parts = p.parts
    if "lagrangian" in parts:
        i = len(parts) - 1 - parts[::-1].index("lagrangian")
        if i + 1 < len(parts):
            cloud = parts[i + 1]
    for up in list(p.parents)[:6]:
        if (up / "constant").is_dir() and (up / "system").is_dir():
            names = [cloud] if cloud else [f.name[: -len("Properties")]
                                           for f in (up / "constant").glob("*CloudProperties")]
            for c in names:
                inj = read_injector(up, c)
                if inj.get("injectors"):
                    raise SnapshotReadError(several_injectors_error(inj))
                if inj.get("position") is not None:
                    return inj["position"], inj.get("direction")
            break
    return None, None


class EnsightCase:
    """Parsed ``.case`` file (measured geometry, measured variables, time set)."""

    def __init__(self, path, cloud: str | None = None):
        path = Path(path)
        if path.is_dir():
            cases = sorted(path.glob("*.case"))
            if len(cases) != 1:
                raise SnapshotReadError(f"{path}: expected one EnSight .case file, found {len(cases)}")
            path = cases[0]
        self.path = path
        self.dir = path.parent
        text = path.read_text(errors="replace")
        if not re.search(r"type:\s*ensight\s+gold", text, re.I):
            raise SnapshotReadError(f"{path}: FORMAT is not 'type: ensight gold'")
        m = re.search(r"^\s*measured:\s*(.*)$", text, re.M)
        if m is None:
            raise SnapshotReadError(f"{path}: no 'measured:' geometry (the case holds no particle data)")
        toks = m.group(1).split()
        self.geo_ts = int(toks[0]) if len(toks) > 1 and toks[0].isdigit() else None
        self.geo_file = toks[-1]
        self.variables: dict[str, tuple[str, str]] = {}  # name -> (kind, file)
        for vm in re.finditer(r"^\s*(scalar|vector)\s+per\s+measured\s+node:\s*(.*)$", text, re.M):
            toks = vm.group(2).split()
            if toks and toks[0].isdigit():
                toks = toks[1:]
            if toks and toks[0].isdigit():  # file set number
                toks = toks[1:]
            if len(toks) < 2:
                continue
            desc, fname = toks[0], toks[-1]
            if cloud and f"/lagrangian/{cloud}/" not in "/" + fname:
                continue
            field = Path(fname).name
            self.variables.setdefault(field, (vm.group(1), fname))
            self.variables.setdefault(re.sub(r"^c\d+", "", desc), (vm.group(1), fname))
        self.times, self.numbers = self._time_set(text)

    def _time_set(self, text: str) -> tuple[list[float], list[int]]:
        m = re.search(r"^TIME\b(.*?)(?=^[A-Z]+\s*$|\Z)", text, re.M | re.S)
        if m is None:
            return [0.0], [0]
        sec = m.group(1)

        def num(key, default=None):
            mm = re.search(key + r"\s*:\s*([-+0-9.eE]+)", sec)
            return default if mm is None else mm.group(1)

        nsteps = int(float(num(r"number of steps", "1")))
        tv = re.search(r"time values\s*:\s*(.*?)(?=\n\s*[a-z][a-z ]*:|\Z)", sec, re.S)
        if tv is None:
            raise SnapshotReadError(f"{self.path}: TIME section without 'time values:'")
        times = [float(v) for v in tv.group(1).split()[:nsteps]]
        if len(times) != nsteps:
            raise SnapshotReadError(f"{self.path}: 'number of steps' is {nsteps}, {len(times)} time values given")
        fn = re.search(r"filename numbers\s*:\s*(.*?)(?=\n\s*[a-z][a-z ]*:|\Z)", sec, re.S)
        if fn:
            numbers = [int(v) for v in fn.group(1).split()[:nsteps]]
        else:
            start = int(float(num(r"filename start number", "0")))
            inc = int(float(num(r"filename increment", "1")))
            numbers = [start + i * inc for i in range(nsteps)]
        return times, numbers

    def file_for(self, pattern: str, step: int) -> Path:
        stars = pattern.count("*")
        name = re.sub(r"\*+", f"{self.numbers[step]:0{stars}d}", pattern) if stars else pattern
        return self.dir / name

    def step_of(self, time: float | None) -> int:
        if time is None:
            return int(np.argmax(self.times))
        i = nearest_time_index(self.times, time)
        if i is None:
            raise SnapshotReadError(f"{self.path}: time {time:g} s does not exist; times: {self.times}")
        return i


def _is_binary(raw: bytes) -> bool:
    head = raw[:80]
    if head[:4] in (b"\x50\x00\x00\x00", b"\x00\x00\x00\x50"):
        raise SnapshotReadError("Fortran binary EnSight files are not supported (write C Binary or ASCII)")
    return head.lower().startswith(b"c binary")


def read_measured_geometry(path) -> np.ndarray:
    """(N, 3) particle coordinates from an EnSight Gold measured geometry file."""
    return _read_geometry(path)[0]


def _read_geometry(path) -> tuple[np.ndarray, bool]:
    path = Path(path)
    if not path.is_file():
        raise SnapshotReadError(f"{path}: measured geometry file not found")
    raw = path.read_bytes()
    try:
        binary = _is_binary(raw)
    except SnapshotReadError as exc:
        raise SnapshotReadError(f"{path}: {exc}") from None
    if binary:
        if len(raw) < 244:
            raise SnapshotReadError(f"{path}: binary measured geometry shorter than its header (truncated?)")
        if b"particle coordinates" not in raw[160:240]:
            raise SnapshotReadError(f"{path}: third header line is not 'particle coordinates'")
        for e in ("<", ">"):
            n = int(np.frombuffer(raw, e + "i4", 1, 240)[0])
            if n >= 0 and len(raw) == 244 + 16 * n:
                xyz = np.frombuffer(raw, e + "f4", 3 * n, 244 + 4 * n).astype(np.float64)
                return xyz.reshape(n, 3), True
        n = int(np.frombuffer(raw, "<i4", 1, 240)[0])
        raise SnapshotReadError(
            f"{path}: field 'positions': {n} particles need {244 + 16 * n} bytes (ids + xyz float32), "
            f"file has {len(raw)} (truncated?)")
    lines = raw.split(b"\n")
    if len(lines) < 3 or b"particle coordinates" not in lines[1]:
        raise SnapshotReadError(f"{path}: second line is not 'particle coordinates'")
    try:
        n = int(lines[2])
    except ValueError:
        raise SnapshotReadError(f"{path}: third line {lines[2][:20]!r} is not the particle count") from None
    body = b"\n".join(lines[3:3 + n])
    # drop the %8d ids (no decimal point), keep the e-format numbers
    vals = np.array(_FLOAT.findall(body), dtype=np.float64)
    if vals.size != 3 * n:
        raise SnapshotReadError(
            f"{path}: field 'positions': expected {n} particles x 3 coordinates, found {vals.size} numbers "
            "(truncated?)")
    return vals.reshape(n, 3), False


def read_measured_variable(path, n: int, ncomp: int, binary: bool | None = None) -> np.ndarray:
    """Values of one measured variable file: (n,) scalars or (n, 3) vectors.

    ``binary``: the case's format (EnSight writes all files of a case alike; the
    geometry file says which); None guesses from the file (text after the description).
    """
    path = Path(path)
    if not path.is_file():
        raise SnapshotReadError(f"{path}: variable file not found")
    raw = path.read_bytes()
    if binary is None:
        nl = raw.find(b"\n")
        text = 0 <= nl <= 80 and b"\0" not in raw[:nl] and \
            re.fullmatch(rb"[0-9eE+\-. \t\r\nainfAINF]*", raw[nl + 1:nl + 4096]) is not None
        binary = not text
    if binary:
        if len(raw) != 80 + 4 * n * ncomp:
            raise SnapshotReadError(
                f"{path}: field {path.name!r}: expected 80 + {4 * n * ncomp} bytes ({n} x {ncomp} float32), "
                f"file has {len(raw)} (truncated or lengths disagree?)")
        vals = np.frombuffer(raw, "<f4", n * ncomp, 80).astype(np.float64)
        if n and not np.all(np.isfinite(vals)) or (n and np.abs(vals).max(initial=0) > 1e30):
            vb = np.frombuffer(raw, ">f4", n * ncomp, 80).astype(np.float64)
            if np.all(np.isfinite(vb)) and np.abs(vb).max(initial=0) < 1e30:
                vals = vb
    else:
        nl = raw.find(b"\n")
        vals = np.array(_NUMBER.findall(raw[nl + 1:]), dtype=np.float64)
        if vals.size != n * ncomp:
            raise SnapshotReadError(
                f"{path}: field {path.name!r}: expected {n} x {ncomp} values, found {vals.size} "
                "(truncated or lengths disagree?)")
    return vals.reshape(n, ncomp) if ncomp > 1 else vals


def ensight_case(path, cloud: str | None = None, origin=None, axis=None, **kw):
    """(times, loader) for an EnSight Gold case with measured particle data."""
    ec = EnsightCase(path, cloud=cloud)
    if origin is None or axis is None:
        o, a = injector_near(ec.path)
        origin = o if origin is None else origin
        axis = a if axis is None else axis

    def load(time):
        step = ec.step_of(time)
        geo = ec.file_for(ec.geo_file, step)
        pos, binary = _read_geometry(geo)
        n = len(pos)
        out = {}
        for k, attr in FIELD_MAP.items():
            if k not in ec.variables:
                if k in REQUIRED_FIELDS:
                    raise SnapshotReadError(
                        f"{ec.path}: missing field {k!r} (parcel {attr}); measured variables: "
                        f"{sorted(set(ec.variables))}")
                continue
            kind, pattern = ec.variables[k]
            f = ec.file_for(pattern, step)
            v = read_measured_variable(f, n, 3 if kind == "vector" else 1, binary)
            check_values(v, f, k, positive=attr in ("diameter", "count", "temperature", "density"))
            out[attr] = v
        check_values(pos, geo, "positions")
        return ParcelCloud(position=pos, time=float(ec.times[step]), source=str(geo), origin=origin, axis=axis,
                           metadata={"format": "ensight", "case": str(ec.path)}, **out, **kw)

    return list(ec.times), load


# --------------------------------------------------------------------------- registry


def _open_case(path, cloud: str | None = None, **options) -> Case:
    times, loader = ensight_case(path, cloud=cloud, **options)
    return Case(path, "ensight", times, loader)


register_reader(ReaderSpec(
    name="ensight", order=20,
    description=".case file or a folder holding one (EnSight Gold, foamToEnsight)",
    suffixes=(".case",), folder=lambda path: any(path.glob("*.case")), open_case=_open_case,
    index_suffixes=(".case",)))
