"""VTK readers: XML .vtp in every encoding VTK/OpenFOAM write, legacy .vtk, .series,
bad input, and the bundled foamToVTK export of the real sample."""

from __future__ import annotations

import base64
import json
import struct
import zlib

import numpy as np
import pytest

from mitsuspray.io import SnapshotReadError, read_case, read_snapshot, sample_case_path, sample_dir
from mitsuspray.io.vtk import read_legacy_vtk, read_vtp

RNG = np.random.default_rng(11)
N = 7
PTS = RNG.normal(0, 1e-3, (N, 3))
D = RNG.uniform(5e-6, 40e-6, N)
NP = RNG.uniform(1, 100, N)
U = RNG.normal(0, 20, (N, 3))
ARRAYS = [("d", D, 1), ("nParticle", NP, 1), ("U", U, 3)]


def b64(b: bytes) -> bytes:
    return base64.b64encode(b)


def encode(arr: np.ndarray, mode: str) -> tuple[str, bytes]:
    """(format attribute, element content or appended block) per the VTK XML spec."""
    raw = np.ascontiguousarray(arr, "<f8").tobytes()
    if mode == "ascii":
        return "ascii", " ".join(repr(float(v)) for v in np.ravel(arr)).encode()
    if mode == "binary32_separate":  # VTK: UInt32 header and data as two base64 streams
        return "binary", b64(struct.pack("<I", len(raw))) + b64(raw)
    if mode == "binary64_joined":  # OpenFOAM foamVtkBase64Layer: one stream
        return "binary", b64(struct.pack("<Q", len(raw)) + raw)
    if mode == "zlib":  # compressed, 2 blocks, header then blocks as separate base64
        bs = max(8, (len(raw) // 2 + 7) // 8 * 8)
        blocks = [raw[i:i + bs] for i in range(0, len(raw), bs)]
        comp = [zlib.compress(b) for b in blocks]
        hdr = struct.pack(f"<{3 + len(comp)}I", len(blocks), bs, len(blocks[-1]), *map(len, comp))
        return "binary", b64(hdr) + b64(b"".join(comp))
    if mode == "raw":
        return "appended", struct.pack("<I", len(raw)) + raw
    raise ValueError(mode)


def vtp(mode: str, compressor: bool = False, appended_encoding: str | None = None) -> bytes:
    header_type = "UInt64" if mode == "binary64_joined" else "UInt32"
    comp = ' compressor="vtkZLibDataCompressor"' if compressor else ""
    parts, blobs, offset = [], [], 0

    def da(name, arr, ncomp):
        nonlocal offset
        if appended_encoding:
            fmt, blob = encode(arr, "raw")
            if appended_encoding == "base64":
                blob = b64(blob)
            s = (f'<DataArray type="Float64" Name="{name}" NumberOfComponents="{ncomp}" '
                 f'format="appended" offset="{offset}"/>')
            offset += len(blob)
            blobs.append(blob)
            return s.encode()
        fmt, content = encode(arr, mode)
        return (f'<DataArray type="Float64" Name="{name}" NumberOfComponents="{ncomp}" format="{fmt}">\n'
                .encode() + content + b"\n</DataArray>")

    parts.append(b'<?xml version="1.0"?>\n<VTKFile type="PolyData" version="1.0" byte_order="LittleEndian" '
                 + f'header_type="{header_type}"{comp}>\n<PolyData>\n'.encode())
    parts.append(b'<FieldData>' + da("TimeValue", np.array([0.00075]), 1) + b"</FieldData>\n")
    parts.append(f'<Piece NumberOfPoints="{N}" NumberOfVerts="0">\n<Points>'.encode() + da("Points", PTS, 3)
                 + b"</Points>\n<PointData>")
    for name, arr, nc in ARRAYS:
        parts.append(da(name, arr, nc))
    parts.append(b"</PointData>\n</Piece>\n</PolyData>\n")
    if appended_encoding:
        parts.append(f'<AppendedData encoding="{appended_encoding}">\n_'.encode() + b"".join(blobs)
                     + b"\n</AppendedData>\n")
    parts.append(b"</VTKFile>\n")
    return b"".join(parts)


@pytest.mark.parametrize("mode,compressor,appended", [
    ("ascii", False, None), ("binary32_separate", False, None), ("binary64_joined", False, None),
    ("zlib", True, None), ("raw", False, "raw"), ("raw", False, "base64"),
])
def test_vtp_encodings(tmp_path, mode, compressor, appended):
    f = tmp_path / "cloud_0.vtp"
    f.write_bytes(vtp(mode, compressor, appended))
    cl = read_snapshot(f)
    rtol = 1e-15
    np.testing.assert_allclose(cl.position, PTS, rtol=rtol)
    np.testing.assert_allclose(cl.diameter, D, rtol=rtol)
    np.testing.assert_allclose(cl.count, NP, rtol=rtol)
    np.testing.assert_allclose(cl.velocity, U, rtol=rtol)
    assert cl.time == 0.00075 and cl.source == str(f)


def legacy(binary: bool) -> bytes:
    head = b"# vtk DataFile Version 4.2\nparcels\n" + (b"BINARY\n" if binary else b"ASCII\n") + b"DATASET POLYDATA\n"

    def nums(arr, dt):
        if binary:  # legacy binary is big-endian
            return np.ascontiguousarray(arr, ">" + dt).tobytes() + b"\n"
        return (" ".join(repr(float(v)) if dt[0] == "f" else str(int(v)) for v in np.ravel(arr)) + "\n").encode()

    out = head + f"POINTS {N} double\n".encode() + nums(PTS, "f8")
    out += f"VERTICES {N} {2 * N}\n".encode() + nums(np.column_stack([np.ones(N), np.arange(N)]), "i4")
    out += f"POINT_DATA {N}\nSCALARS d double 1\nLOOKUP_TABLE default\n".encode() + nums(D, "f8")
    out += f"VECTORS U float\n".encode() + nums(U, "f4")
    out += f"FIELD attributes 1\nnParticle 1 {N} double\n".encode() + nums(NP, "f8")
    return out


@pytest.mark.parametrize("binary", [False, True])
def test_legacy_vtk(tmp_path, binary):
    f = tmp_path / "cloud.vtk"
    f.write_bytes(legacy(binary))
    pts, arrays = read_legacy_vtk(f)
    np.testing.assert_allclose(pts, PTS, rtol=1e-15)
    cl = read_snapshot(f, time=1e-3)
    np.testing.assert_allclose(cl.diameter, D, rtol=1e-15)
    np.testing.assert_allclose(cl.count, NP, rtol=1e-15)
    np.testing.assert_allclose(cl.velocity, U, rtol=1e-6)  # float32 on disk
    assert cl.time == 1e-3


def test_series_and_missing_time(tmp_path):
    for i, t in enumerate((0.00025, 0.0005)):
        (tmp_path / f"c_{i}.vtp").write_bytes(vtp("ascii"))
    (tmp_path / "c.vtp.series").write_text(json.dumps(
        {"file-series-version": "1.0", "files": [{"name": "c_1.vtp", "time": 0.0005}, {"name": "c_0.vtp", "time": 0.00025}]}))
    case = read_case(tmp_path / "c.vtp.series")
    assert case.times == [0.00025, 0.0005]
    assert [c.time for c in case] == [0.00025, 0.0005]  # the series time wins over TimeValue
    with pytest.raises(SnapshotReadError, match=r"time 0.001 s does not exist"):
        case.snapshot(0.001)


def test_folder_of_files_at_one_time_is_refused(tmp_path):
    # files without distinct times (no series): the "latest" used to be the last name in
    # text order (spray_9 before spray_10), silently
    for name in ("spray_9.vtp", "spray_10.vtp"):
        (tmp_path / name).write_bytes(vtp("ascii"))
    with pytest.raises(SnapshotReadError, match=r"2 files at time 0.00075 s \(spray_10.vtp, spray_9.vtp"):
        read_case(tmp_path)


def test_vtp_bad_input(tmp_path):
    good = vtp("binary32_separate")
    f = tmp_path / "t.vtp"
    f.write_bytes(good[: len(good) // 2])
    with pytest.raises(SnapshotReadError, match="t.vtp"):
        read_vtp(f)
    f.write_bytes(good.replace(b'Name="nParticle"', b'Name="count_"'))
    with pytest.raises(SnapshotReadError, match=r"missing field 'nParticle'"):
        read_snapshot(f)
    bad = vtp("ascii").replace(repr(float(D[2])).encode(), b"-1e-06", 1)
    f.write_bytes(bad)
    with pytest.raises(SnapshotReadError, match=r"field 'd' must be > 0; parcel 2"):
        read_snapshot(f)
    f.write_bytes(vtp("ascii").replace(repr(float(NP[0])).encode(), b"", 1))
    with pytest.raises(SnapshotReadError, match=r"field 'nParticle' has 6 values, Points has 7"):
        read_snapshot(f)
    (tmp_path / "x.vtp.series").write_text("{not json")
    with pytest.raises(SnapshotReadError, match="series"):
        read_case(tmp_path / "x.vtp.series")


def test_legacy_truncated(tmp_path):
    f = tmp_path / "c.vtk"
    f.write_bytes(legacy(True)[:-30])
    with pytest.raises(SnapshotReadError, match=r"c.vtk: field 'nParticle'.*truncated"):
        read_snapshot(f)


def test_sample_foamToVTK_matches_openfoam():
    """foamToVTK (v1912, binary XML, Float32) export vs the OpenFOAM fields it came from."""
    vdir = sample_dir() / "VTK"
    case = read_case(vdir)
    of = read_case(sample_case_path())
    assert case.times == of.times
    for t in case.times[-2:]:
        a, b = case.snapshot(t), of.snapshot(t)
        assert a.n_parcels == b.n_parcels
        np.testing.assert_allclose(a.position, b.position, rtol=0, atol=1e-7 * 0.08)  # float32
        np.testing.assert_allclose(a.diameter, b.diameter, rtol=1e-7)
        np.testing.assert_allclose(a.count, b.count, rtol=1e-7)
        np.testing.assert_allclose(a.velocity, b.velocity, rtol=1e-6, atol=1e-5)


@pytest.mark.parametrize("name", ["legacy_ascii.vtk", "legacy_binary.vtk", "xml_ascii.vtu", "xml_raw.vtu",
                                  "xml_zlib.vtu"])
def test_files_written_by_meshio(name):
    """Files from a peer writer (meshio 5.3.5; tests/data/vtk_meshio/README.md)."""
    from pathlib import Path

    base = Path(__file__).resolve().parents[1] / "data" / "vtk_meshio"
    ref = json.loads((base / "reference.json").read_text())
    cl = read_snapshot(base / name, time=1e-3)
    rtol = 1e-11 if name == "xml_ascii.vtu" else 0  # meshio's VTU ASCII keeps 12 digits
    np.testing.assert_allclose(cl.position, ref["points"], rtol=rtol, atol=0)
    np.testing.assert_allclose(cl.diameter, ref["d"], rtol=rtol, atol=0)
    np.testing.assert_allclose(cl.count, ref["nParticle"], rtol=rtol, atol=0)
    np.testing.assert_allclose(cl.velocity, ref["U"], rtol=rtol, atol=0)
