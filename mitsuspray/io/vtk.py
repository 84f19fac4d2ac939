"""VTK parcel files as written by OpenFOAM's ``foamToVTK`` (and ParaView).

One file: the XML and legacy VTK layouts share the array decoding (encodings, compression, byte
order), which is most of the length.

* XML PolyData ``.vtp`` (``foamToVTK`` writes ``VTK/lagrangian/<cloud>/<cloud>_<i>.vtp``):
  ``format='ascii'``, ``'binary'`` (inline base64, one stream of header + data, as
  OpenFOAM and VTK write uncompressed arrays; header ``UInt32`` or ``UInt64``),
  ``'appended'`` with ``<AppendedData encoding='raw'|'base64'>``, and
  ``compressor='vtkZLibDataCompressor'`` block-compressed arrays; little or big endian.
* ``.vtp.series`` JSON time index (``{"files": [{"name": ..., "time": ...}]}``).
* legacy ``.vtk`` POLYDATA (or UNSTRUCTURED_GRID of vertices), ASCII or BINARY
  (big-endian), file format 2.x-4.x and 5.x (``OFFSETS``/``CONNECTIVITY``), with
  ``POINT_DATA`` as ``SCALARS``/``VECTORS``/``FIELD`` arrays.
* XML UnstructuredGrid ``.vtu`` of vertex cells (same encodings as ``.vtp``).

Parcel fields are taken from the point (or, failing that, cell) arrays named
``d``, ``nParticle``, ``U``, ``T``, ``rho`` (OpenFOAM's names). Specification: "VTK File
Formats", VTK User's Guide 11th ed., Kitware; https://docs.vtk.org/en/latest/design_documents/VTKFileFormats.html
"""

from __future__ import annotations

import base64
import json
import re
import zlib
from pathlib import Path

import numpy as np

from mitsuspray.parcels import ParcelCloud
from mitsuspray.io.common import FIELD_MAP, REQUIRED_FIELDS, Case, SnapshotReadError, check_single_time
from mitsuspray.io.ensight import injector_near
from mitsuspray.io.checks import check_values
from mitsuspray.io.registry import ReaderSpec, register_reader
from mitsuspray.io.times import nearest_time_index

__all__ = ["read_vtk", "read_vtp", "read_legacy_vtk", "read_series", "vtk_case"]

_VTK_TYPES = {
    "Int8": "i1", "UInt8": "u1", "Int16": "i2", "UInt16": "u2", "Int32": "i4", "UInt32": "u4",
    "Int64": "i8", "UInt64": "u8", "Float32": "f4", "Float64": "f8",
    # legacy names
    "char": "i1", "unsigned_char": "u1", "short": "i2", "unsigned_short": "u2", "int": "i4",
    "unsigned_int": "u4", "long": "i8", "unsigned_long": "u8", "vtktypeint64": "i8",
    "float": "f4", "double": "f8",
}

_ATTR = re.compile(r"""([A-Za-z_:]+)\s*=\s*(?:"([^"]*)"|'([^']*)')""")


def _attrs(tag: str) -> dict:
    return {m.group(1): m.group(2) if m.group(2) is not None else m.group(3) for m in _ATTR.finditer(tag)}


# --------------------------------------------------------------------------- XML .vtp


class _XML:
    def __init__(self, path: Path, raw: bytes):
        self.path = path
        self.raw = raw
        i = raw.find(b"<AppendedData")
        self.head = raw if i < 0 else raw[:i]
        m = re.search(rb"<VTKFile\b[^>]*>", self.head)
        if m is None:
            raise SnapshotReadError(f"{path}: not a VTK XML file (no <VTKFile> element)")
        a = _attrs(m.group().decode("latin-1"))
        if a.get("type") not in ("PolyData", "UnstructuredGrid"):
            raise SnapshotReadError(f"{path}: VTKFile type {a.get('type')!r}; expected 'PolyData'")
        self.endian = ">" if a.get("byte_order") == "BigEndian" else "<"
        self.header_dtype = np.dtype(self.endian + ("u8" if a.get("header_type") == "UInt64" else "u4"))
        self.compressor = a.get("compressor")
        if self.compressor not in (None, "vtkZLibDataCompressor"):
            raise SnapshotReadError(f"{path}: compressor {self.compressor!r} unsupported (only vtkZLibDataCompressor)")
        self.appended = b""
        self.appended_encoding = "raw"
        if i >= 0:
            m2 = re.match(rb"<AppendedData[^>]*>", raw[i:])
            self.appended_encoding = _attrs(m2.group().decode("latin-1")).get("encoding", "raw")
            start = raw.find(b"_", i + m2.end()) + 1
            if start <= 0:
                raise SnapshotReadError(f"{path}: <AppendedData> has no '_' data marker (truncated?)")
            self.appended = raw[start:]

    def _decode(self, data: bytes, b64: bool, what: str) -> bytes:
        """Payload of one binary array: header then data (uncompressed), or header
        [nblocks, block size, last block size, compressed sizes...] then zlib blocks.
        In base64 the header may be its own stream (VTK) or share one with the data
        (OpenFOAM's foamVtkBase64Layer); both are accepted. ``data`` may run on past the
        array (appended data)."""
        H = self.header_dtype.itemsize
        hd = self.header_dtype

        def b64_prefix(hlen: int, total: int) -> tuple[bytes, bytes]:
            henc = 4 * ((hlen + 2) // 3)
            separate = hlen % 3 != 0 and data[henc - 1:henc] == b"="
            if separate:
                hdr = base64.b64decode(data[:henc])[:hlen]
                body = base64.b64decode(data[henc:henc + 4 * ((total + 2) // 3)])[:total]
            else:
                blob = base64.b64decode(data[: 4 * ((hlen + total + 2) // 3)])
                hdr, body = blob[:hlen], blob[hlen:hlen + total]
            return hdr, body

        try:
            if b64:
                data = re.sub(rb"\s+", b"", data)
                first = base64.b64decode(data[: 4 * ((H + 2) // 3)] if H % 3 else data[: 4 * (H // 3)])
                n0 = int(np.frombuffer(first[:H], hd, 1)[0])
            else:
                if len(data) < H:
                    raise SnapshotReadError(f"{self.path}: array {what!r}: binary data truncated")
                n0 = int(np.frombuffer(data, hd, 1, 0)[0])
            if not self.compressor:
                if b64:
                    _, payload = b64_prefix(H, n0)
                else:
                    payload = data[H:H + n0]
                if len(payload) != n0:
                    raise SnapshotReadError(
                        f"{self.path}: array {what!r}: header says {n0} bytes, found {len(payload)} (truncated?)")
                return payload
            hlen = (3 + n0) * H
            if b64:
                hdr = base64.b64decode(data[: 4 * ((hlen + 2) // 3)])[:hlen]
            else:
                hdr = data[:hlen]
            if len(hdr) < hlen:
                raise SnapshotReadError(f"{self.path}: array {what!r}: compression header truncated")
            sizes = np.frombuffer(hdr, hd, 3 + n0, 0).astype(np.int64)[3:]
            total = int(sizes.sum())
            body = b64_prefix(hlen, total)[1] if b64 else data[hlen:hlen + total]
            if len(body) != total:
                raise SnapshotReadError(
                    f"{self.path}: array {what!r}: {total} compressed bytes expected, found {len(body)} (truncated?)")
            out, pos = [], 0
            for cs in sizes:
                out.append(zlib.decompress(body[pos:pos + int(cs)]))
                pos += int(cs)
            return b"".join(out)
        except SnapshotReadError:
            raise
        except (ValueError, zlib.error) as exc:
            raise SnapshotReadError(f"{self.path}: array {what!r}: corrupt binary data ({exc})") from None

    def array(self, tag: str, content: bytes) -> tuple[str, np.ndarray]:
        a = _attrs(tag)
        name = a.get("Name", "")
        vtype = a.get("type", "Float32")
        if vtype not in _VTK_TYPES:
            raise SnapshotReadError(f"{self.path}: array {name!r}: type {vtype!r} unsupported")
        dt = np.dtype(self.endian + _VTK_TYPES[vtype])
        ncomp = int(a.get("NumberOfComponents", "1"))
        fmt = a.get("format", "ascii")
        if fmt == "ascii":
            try:
                vals = np.array(content.split(), dtype=np.float64)
            except ValueError:
                raise SnapshotReadError(f"{self.path}: array {name!r}: non-numeric ASCII data") from None
        elif fmt == "binary":
            vals = np.frombuffer(self._decode(content.strip(), True, name), dt).astype(np.float64)
        elif fmt == "appended":
            off = int(a.get("offset", "0"))
            b64 = self.appended_encoding == "base64"
            vals = np.frombuffer(self._decode(self.appended[off:], b64, name), dt).astype(np.float64)
        else:
            raise SnapshotReadError(f"{self.path}: array {name!r}: format {fmt!r} unknown")
        if ncomp > 1:
            if vals.size % ncomp:
                raise SnapshotReadError(
                    f"{self.path}: array {name!r}: {vals.size} values is not a multiple of {ncomp} components")
            vals = vals.reshape(-1, ncomp)
        return name, vals


_DA = re.compile(rb"<DataArray\b([^>]*?)(/>|>(.*?)</DataArray\s*>)", re.S)


def _xml_arrays(x: _XML, section: bytes) -> dict:
    out = {}
    for m in _DA.finditer(section):
        name, vals = x.array(m.group(1).decode("latin-1"), m.group(3) or b"")
        out[name] = vals
    return out


def _section(head: bytes, tag: bytes) -> bytes | None:
    m = re.search(rb"<" + tag + rb"\b[^>]*?(?:/>|>(.*?)</" + tag + rb"\s*>)", head, re.S)
    if m is None:
        return None
    return m.group(1) or b""


def read_vtp(path) -> tuple[np.ndarray, dict, dict]:
    """(points (N,3), point arrays, field arrays) of an XML PolyData file."""
    path = Path(path)
    raw = path.read_bytes()
    x = _XML(path, raw)
    if b"</VTKFile" not in raw[-256:] and b"</VTKFile" not in raw:
        raise SnapshotReadError(f"{path}: no closing </VTKFile> tag (truncated file?)")
    pieces = re.findall(rb"<Piece\b([^>]*)>(.*?)</Piece\s*>", x.head, re.S)
    if not pieces:
        raise SnapshotReadError(f"{path}: no <Piece> element (truncated file?)")
    pts_all, pdata_all, fields = [], [], {}
    fd = _section(x.head, b"FieldData")
    if fd:
        fields = _xml_arrays(x, fd)
    for pattrs, body in pieces:
        n = int(_attrs(pattrs.decode("latin-1")).get("NumberOfPoints", "0"))
        psec = _section(body, b"Points")
        if psec is None:
            if n == 0:
                pts_all.append(np.zeros((0, 3)))
                pdata_all.append({})
                continue
            raise SnapshotReadError(f"{path}: <Piece> has {n} points but no <Points> array")
        arrs = list(_xml_arrays(x, psec).values())
        pts = arrs[0].reshape(-1, 3) if arrs else np.zeros((0, 3))
        if len(pts) != n:
            raise SnapshotReadError(f"{path}: field 'Points' has {len(pts)} points, NumberOfPoints is {n}")
        data = {}
        for tag in (b"CellData", b"PointData"):  # point data wins
            sec = _section(body, tag)
            if sec:
                data.update(_xml_arrays(x, sec))  # lengths are checked in _cloud
        pts_all.append(pts)
        pdata_all.append(data)
    keys = set(pdata_all[0]) if pdata_all else set()
    for d in pdata_all[1:]:
        keys &= set(d)
    points = np.concatenate(pts_all)
    data = {k: np.concatenate([d[k] for d in pdata_all]) for k in keys}
    return points, data, fields


# --------------------------------------------------------------------------- legacy .vtk


class _Legacy:
    def __init__(self, path: Path, raw: bytes):
        self.path, self.raw = path, raw
        lines = raw.split(b"\n", 4)
        if len(lines) < 4 or not lines[0].startswith(b"# vtk DataFile"):
            raise SnapshotReadError(f"{path}: not a legacy VTK file (first line '# vtk DataFile Version ...')")
        mode = lines[2].strip().upper()
        if mode not in (b"ASCII", b"BINARY"):
            raise SnapshotReadError(f"{path}: legacy VTK mode {mode!r}; expected ASCII or BINARY")
        self.binary = mode == b"BINARY"
        self.pos = len(lines[0]) + len(lines[1]) + len(lines[2]) + 3

    def token(self) -> str | None:
        m = re.compile(rb"\s*(\S+)").match(self.raw, self.pos)
        if m is None:
            return None
        self.pos = m.end()
        return m.group(1).decode("latin-1")

    def line(self) -> str:
        end = self.raw.find(b"\n", self.pos)
        end = len(self.raw) if end < 0 else end
        s = self.raw[self.pos:end].decode("latin-1")
        self.pos = end + 1
        return s

    def numbers(self, count: int, vtype: str, what: str) -> np.ndarray:
        if self.binary:
            dt = np.dtype(">" + _VTK_TYPES.get(vtype, "f4"))
            # exactly one newline after the keyword line
            if self.raw[self.pos:self.pos + 1] == b"\n":
                self.pos += 1
            nb = count * dt.itemsize
            if len(self.raw) < self.pos + nb:
                raise SnapshotReadError(
                    f"{self.path}: field {what!r}: needs {nb} bytes of binary {vtype}, file ends after "
                    f"{len(self.raw) - self.pos} (truncated?)")
            out = np.frombuffer(self.raw, dt, count, self.pos).astype(np.float64)
            self.pos += nb
            return out
        pat = re.compile(rb"\s*(\S+)")
        vals = []
        # fast path: take the next chunk of whitespace-separated tokens
        chunk_end = self.pos
        toks: list[bytes] = []
        while len(toks) < count:
            m = pat.match(self.raw, chunk_end)
            if m is None:
                break
            nxt = self.raw.find(b"\n", m.end())
            nxt = len(self.raw) if nxt < 0 else nxt
            toks.extend(self.raw[m.start():nxt].split())
            chunk_end = nxt
        if len(toks) < count:
            raise SnapshotReadError(
                f"{self.path}: field {what!r}: expected {count} numbers, found {len(toks)} (truncated?)")
        extra = toks[count:]
        if extra:
            raise SnapshotReadError(f"{self.path}: field {what!r}: a line holds more than {count} numbers")
        try:
            vals = np.array(toks[:count], dtype=np.float64)
        except ValueError:
            raise SnapshotReadError(f"{self.path}: field {what!r}: non-numeric data") from None
        self.pos = chunk_end
        return vals


def read_legacy_vtk(path) -> tuple[np.ndarray, dict]:
    """(points, point arrays) of a legacy POLYDATA ``.vtk`` file (ASCII or BINARY)."""
    path = Path(path)
    lg = _Legacy(path, path.read_bytes())
    points = None
    data: dict = {}
    section = None
    npts = 0
    while True:
        tok = lg.token()
        if tok is None:
            break
        key = tok.upper()
        if key == "DATASET":
            kind = lg.token()
            if kind is None or kind.upper() not in ("POLYDATA", "UNSTRUCTURED_GRID"):
                raise SnapshotReadError(f"{path}: DATASET {kind!r}; expected POLYDATA")
        elif key == "POINTS":
            npts, vtype = int(lg.token()), lg.token()
            lg.line()
            points = lg.numbers(3 * npts, vtype, "POINTS").reshape(npts, 3)
        elif key in ("VERTICES", "LINES", "POLYGONS", "TRIANGLE_STRIPS", "CELLS"):
            n, size = int(lg.token()), int(lg.token())
            lg.line()
            save = lg.pos
            if (lg.token() or "").upper() == "OFFSETS":  # file format 5.x: OFFSETS + CONNECTIVITY
                vt = lg.token()
                lg.line()
                lg.numbers(n, vt, key + " OFFSETS")
                if (lg.token() or "").upper() != "CONNECTIVITY":
                    raise SnapshotReadError(f"{path}: {key}: OFFSETS not followed by CONNECTIVITY")
                vt = lg.token()
                lg.line()
                lg.numbers(size, vt, key + " CONNECTIVITY")
            else:
                lg.pos = save
                lg.numbers(size, "int", key)
        elif key == "CELL_TYPES":
            n = int(lg.token())
            lg.line()
            lg.numbers(n, "int", key)
        elif key in ("POINT_DATA", "CELL_DATA"):
            section = key
            count = int(lg.token())
            if key == "POINT_DATA":
                npts = count
        elif key in ("SCALARS", "VECTORS", "NORMALS"):
            name, vtype = lg.token(), lg.token()
            rest = lg.line().split()
            ncomp = 3 if key != "SCALARS" else (int(rest[0]) if rest else 1)
            if key == "SCALARS":
                save = lg.pos
                t = lg.token()
                if t and t.upper() == "LOOKUP_TABLE":
                    lg.line()
                else:
                    lg.pos = save
            vals = lg.numbers(ncomp * npts, vtype, name)
            _store(data, section, name, vals, ncomp)
        elif key == "FIELD":
            lg.token()
            narr = int(lg.token())
            lg.line()
            for _ in range(narr):
                name = lg.token()
                ncomp, ntup, vtype = int(lg.token()), int(lg.token()), lg.token()
                lg.line()
                vals = lg.numbers(ncomp * ntup, vtype, name)
                _store(data, section, name, vals, ncomp)
        elif key == "METADATA":
            # skip to the blank line that ends the block
            end = lg.raw.find(b"\n\n", lg.pos)
            lg.pos = len(lg.raw) if end < 0 else end + 2
        else:
            raise SnapshotReadError(f"{path}: unexpected legacy VTK keyword {tok!r}")
    if points is None:
        raise SnapshotReadError(f"{path}: no POINTS section")
    n = len(points)
    return points, {k: v for (sec, k), v in data.items() if len(v) == n and sec == "POINT_DATA"} | \
        {k: v for (sec, k), v in data.items() if len(v) == n and sec == "CELL_DATA" and ("POINT_DATA", k) not in data}


def _store(data, section, name, vals, ncomp):
    data[(section or "POINT_DATA", name)] = vals.reshape(-1, ncomp) if ncomp > 1 else vals


# --------------------------------------------------------------------------- to ParcelCloud


def _cloud(path, points, arrays, time, origin=None, axis=None, **kw) -> ParcelCloud:
    n = len(points)
    out = {}
    for k, attr in FIELD_MAP.items():
        if k not in arrays:
            if k in REQUIRED_FIELDS:
                raise SnapshotReadError(
                    f"{path}: missing field {k!r} (parcel {attr}); arrays present: {sorted(arrays)}")
            continue
        v = arrays[k]
        if attr == "velocity" and (v.ndim != 2 or v.shape[1] != 3):
            raise SnapshotReadError(f"{path}: field 'U' has shape {v.shape}, expected (N, 3)")
        if len(v) != n:
            raise SnapshotReadError(f"{path}: field {k!r} has {len(v)} values, Points has {n}")
        check_values(v, path, k, positive=attr in ("diameter", "count", "temperature", "density"))
        out[attr] = v
    check_values(points, path, "Points")
    if origin is None or axis is None:
        o, a = injector_near(Path(path))
        origin = o if origin is None else origin
        axis = a if axis is None else axis
    return ParcelCloud(position=points, time=float(time), source=str(path), origin=origin, axis=axis,
                       metadata={"format": "vtk", "fields": sorted(arrays)}, **out, **kw)


def read_vtk(path, time: float | None = None, origin=None, axis=None, **kw) -> ParcelCloud:
    """One ``.vtp`` or legacy ``.vtk`` parcel file -> ParcelCloud.

    ``time``: s; default the file's ``TimeValue`` field (foamToVTK writes it) or 0.
    """
    path = Path(path)
    with open(path, "rb") as fh:
        head = fh.read(64)
    if head.startswith(b"# vtk DataFile"):
        points, arrays = read_legacy_vtk(path)
        fields = {}
    else:
        points, arrays, fields = read_vtp(path)
    if time is None:
        tv = fields.get("TimeValue")
        time = float(np.ravel(tv)[0]) if tv is not None and np.size(tv) else 0.0
    return _cloud(path, points, arrays, time, origin, axis, **kw)


def read_series(path) -> list[tuple[float, Path]]:
    """Entries of a ``.vtp.series`` JSON file, sorted by time."""
    path = Path(path)
    try:
        doc = json.loads(path.read_text())
        files = [(float(e["time"]), path.parent / e["name"]) for e in doc["files"]]
    except (ValueError, KeyError, TypeError) as exc:
        raise SnapshotReadError(
            f"{path}: not a VTK .series file ({exc}); expected JSON {{'files': [{{'name', 'time'}}]}}") from None
    return sorted(files)


def vtk_case(path, **options):
    """(times, loader) for a ``.vtp.series``, a directory of them, or a single file."""
    path = Path(path)
    if path.is_dir():
        series = sorted(path.rglob("*.vtp.series"))
        if len(series) > 1:
            raise SnapshotReadError(f"{path}: several .vtp.series files {[str(s) for s in series]}; pick one")
        if series:
            path = series[0]
        else:
            files = sorted(path.glob("*.vtp")) + sorted(path.glob("*.vtu")) + sorted(path.glob("*.vtk"))
            entries = [(read_vtk(f).time, f) for f in files]
            return _series_loader(path, sorted(entries), options)
    if path.name.endswith(".series"):
        return _series_loader(path, read_series(path), options)
    cl = read_vtk(path, **options)
    return [cl.time], lambda t: check_single_time(cl, t)


def _series_loader(path, entries, options):
    times = [t for t, _ in entries]
    dup = sorted({t for t in times if times.count(t) > 1})
    if dup:  # files without a TimeValue all read as t = 0: which is "latest" would be chance
        names = [f.name for t, f in entries if t == dup[0]]
        raise SnapshotReadError(
            f"{path}: {len(names)} files at time {dup[0]:g} s ({', '.join(names[:6])}"
            f"{', ...' if len(names) > 6 else ''}): which is which time is unknown (a file "
            "without a TimeValue field reads as t = 0); give a .vtp.series file with their "
            "times, or read one file at a time")

    def load(t):
        if not entries:
            raise SnapshotReadError(f"{path}: the series holds no files")
        if t is None:
            tt, f = entries[-1]
        else:
            i = nearest_time_index(times, t)
            if i is None:
                raise SnapshotReadError(f"{path}: time {t:g} s does not exist; times: {times}")
            tt, f = entries[i]
        return read_vtk(f, time=tt, **options)

    return times, load


# --------------------------------------------------------------------------- registry

_SUFFIXES = (".vtp", ".vtu", ".vtk", ".vtp.series", ".vtu.series", ".vtk.series")


def _is_vtk_folder(path: Path) -> bool:
    if any(path.glob("*.vtp.series")) or any(path.glob("*.vtp")) or any(path.glob("*.vtu")) or any(path.glob("*.vtk")):
        return True
    # foamToVTK's VTK/ folder: VTK/lagrangian/<cloud>/<cloud>.vtp.series
    return any(path.glob("*/*.vtp.series")) or any(path.glob("*/*/*.vtp.series"))


def _open_case(path, cloud: str | None = None, **options) -> Case:
    times, loader = vtk_case(path, **options)
    return Case(path, "vtk", times, loader)


def _read_snapshot(path, time: float | None = None, cloud: str | None = None, **options) -> ParcelCloud:
    if Path(path).is_file() and not str(path).endswith(".series"):
        return read_vtk(path, time=time, **options)
    return vtk_case(path, **options)[1](time)


register_reader(ReaderSpec(
    name="vtk", order=30,
    description=".vtp/.vtu/.vtk/.vtp.series file or a folder of them (foamToVTK)",
    suffixes=_SUFFIXES, folder=_is_vtk_folder, open_case=_open_case, read_snapshot=_read_snapshot,
    index_suffixes=(".series",)))
