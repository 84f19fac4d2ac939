"""OpenFOAM Lagrangian reader: formats as OpenFOAM writes them, barycentric positions,
decomposed cases, injector, bad input, and the bundled real sprayFoam v1912 sample."""

from __future__ import annotations

import gzip
import json
import os
import struct

import numpy as np
import pytest

from mitsuspray.io import SnapshotReadError, read_case, read_snapshot, sample_case_path, sample_dir
from mitsuspray.io.openfoam import PolyMesh, read_field, read_injector, read_positions

from foam_writers import format_field, format_positions
from mitsuspray.parcels import ParcelDataError

# A FoamFile header exactly as OpenFOAM v1912 writes it for a lagrangian field.
BANNER = """/*--------------------------------*- C++ -*----------------------------------*\\
  =========                 |
  \\\\      /  F ield         | OpenFOAM: The Open Source CFD Toolbox
   \\\\    /   O peration     | Website:  www.openfoam.com
    \\\\  /    A nd           | Version:  v1912
     \\\\/     M anipulation  |
\\*---------------------------------------------------------------------------*/
"""


def header(cls, obj, fmt="ascii"):
    arch = '    arch        "LSB;label=32;scalar=64";\n' if fmt == "binary" else ""
    return (BANNER + "FoamFile\n{\n    version     2.0;\n    format      " + fmt + ";\n" + arch
            + f"    class       {cls};\n    location    \"0.001/lagrangian/sprayCloud\";\n"
            f"    object      {obj};\n}}\n"
            "// * * * * * * * * * * * * * * * * * * * * * * * * * * * * * * * * * * * * * //\n\n")


TRAILER = "\n\n// ************************************************************************* //\n"


def ascii_scalar_file(values, obj="d"):
    body = f"\n{len(values)}\n(\n" + "\n".join(repr(float(v)) for v in values) + "\n)\n"
    return header("scalarField", obj) + body + TRAILER


def ascii_vector_file(values, obj="U"):
    body = f"\n{len(values)}\n(\n" + "\n".join("(%r %r %r)" % tuple(map(float, v)) for v in values) + "\n)\n"
    return header("vectorField", obj) + body + TRAILER


def ascii_positions(values, celli, obj="positions"):
    lines = [("(" + " ".join(repr(float(x)) for x in v) + ") " + str(c)) for v, c in zip(values, celli)]
    return header("Cloud<basicSprayParcel>", obj) + f"{len(values)}\n(\n" + "\n".join(lines) + "\n)\n" + TRAILER


def write(path, text):
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_bytes(text if isinstance(text, bytes) else text.encode())
    return path


def make_cloud_dir(case, time="0.001", n=200, seed=1, gz=False, extra=True):
    """A Cartesian-positions cloud in case/<time>/lagrangian/sprayCloud with case/system."""
    rng = np.random.default_rng(seed)
    pos = rng.normal(0, 1e-3, (n, 3))
    d = rng.uniform(5e-6, 50e-6, n)
    npart = rng.uniform(1, 500, n)
    U = rng.normal(0, 10, (n, 3))
    (case / "system").mkdir(parents=True, exist_ok=True)
    cdir = case / time / "lagrangian" / "sprayCloud"
    files = {"positions": ascii_positions(pos, np.arange(n)), "d": ascii_scalar_file(d),
             "nParticle": ascii_scalar_file(npart, "nParticle")}
    if extra:
        files["U"] = ascii_vector_file(U)
        files["T"] = header("scalarField", "T") + f"{n}{{293.15}}" + TRAILER  # compact uniform
    for name, text in files.items():
        if gz:
            write(cdir / (name + ".gz"), gzip.compress(text.encode()))
        else:
            write(cdir / name, text)
    return pos, d, npart, U


# --------------------------------------------------------------------------- field formats


def test_ascii_field_and_compact_uniform(tmp_path):
    f = write(tmp_path / "d", ascii_scalar_file([1e-5, 2.5e-5, 3.25e-4]))
    np.testing.assert_array_equal(read_field(f), [1e-5, 2.5e-5, 3.25e-4])
    u = write(tmp_path / "U0", header("vectorField", "U0") + "9882{(0 0 0)}" + TRAILER)
    assert read_field(u).shape == (9882, 3) and not read_field(u).any()
    s = write(tmp_path / "d0", header("scalarField", "d0") + "9882{0.0002}" + TRAILER)
    r = read_field(s)
    assert r.shape == (9882,) and np.all(r == 0.0002)
    lab = write(tmp_path / "active", header("labelField", "active") + "4782{1}" + TRAILER)
    assert np.all(read_field(lab) == 1)


def test_short_list_on_one_line(tmp_path):
    # OpenFOAM writes lists of <= 10 entries on one line: 3(1 2 3)
    f = write(tmp_path / "d", header("scalarField", "d") + "3(1e-05 2e-05 3e-05)" + TRAILER)
    np.testing.assert_allclose(read_field(f), [1e-5, 2e-5, 3e-5], rtol=0)


def test_binary_field_raw_doubles_and_labels(tmp_path):
    vals = np.array([1.5e-5, 2e-5, 7.25e-6])
    raw = struct.pack("<3d", *vals)  # independent of the package's writer
    f = write(tmp_path / "d", header("scalarField", "d", "binary").encode() + b"\n3\n(" + raw + b")" + TRAILER.encode())
    np.testing.assert_array_equal(read_field(f), vals)
    vec = np.arange(12, dtype=float).reshape(4, 3)
    f = write(tmp_path / "U", header("vectorField", "U", "binary").encode() + b"\n4\n(" + vec.tobytes() + b")\n")
    np.testing.assert_array_equal(read_field(f), vec)
    labs = struct.pack("<4i", 7, -1, 3, 2**31 - 1)
    f = write(tmp_path / "origId", header("labelField", "origId", "binary").encode() + b"\n4\n(" + labs + b")\n")
    np.testing.assert_array_equal(read_field(f), [7, -1, 3, 2**31 - 1])


def test_gzip_field(tmp_path):
    text = ascii_scalar_file(np.linspace(1e-6, 1e-4, 500))
    f = write(tmp_path / "d.gz", gzip.compress(text.encode()))
    np.testing.assert_allclose(read_field(f), np.linspace(1e-6, 1e-4, 500), rtol=1e-15)


def test_writer_round_trip_binary_and_ascii(tmp_path):
    rng = np.random.default_rng(3)
    v = rng.random((300, 3))
    for fmt in ("ascii", "binary"):
        f = write(tmp_path / f"U_{fmt}", format_field(v, "U", fmt=fmt, precision=17))
        np.testing.assert_array_equal(read_field(f), v)
        w = np.column_stack([v, 1 - v.sum(1)])
        f = write(tmp_path / f"coordinates_{fmt}", format_positions(w, np.arange(300), np.arange(300) * 2,
                                                                    np.ones(300, int), fmt=fmt, precision=17))
        r = read_positions(f)
        assert r.kind == "barycentric" and r.tetfacei[-1] == 598
        np.testing.assert_array_equal(r.values, w)


# --------------------------------------------------------------------------- positions


def test_cartesian_positions_esi_and_pre_v5(tmp_path):
    pos = np.array([[1e-3, -2e-3, 3e-3], [0.0, 0.5, -0.25]])
    f = write(tmp_path / "positions", ascii_positions(pos, [17753, 4]))
    r = read_positions(f)
    assert r.kind == "cartesian"
    np.testing.assert_array_equal(r.values, pos)
    np.testing.assert_array_equal(r.celli, [17753, 4])
    # pre-v5 OpenFOAM: (x y z) celli tetFacei tetPti
    text = header("Cloud<basicSprayParcel>", "positions") + "2\n(\n(1 2 3) 5 10 1\n(4 5 6) 6 11 2\n)\n"
    r = read_positions(write(tmp_path / "positions_v4", text))
    assert r.kind == "cartesian" and r.tetfacei.tolist() == [10, 11]
    np.testing.assert_array_equal(r.values, [[1, 2, 3], [4, 5, 6]])


def test_binary_positions_records(tmp_path):
    # IOPosition::writeData in binary: each record '(' + raw struct + ')' + newline
    coords = [(0.1, 0.2, 0.3, 0.4, 5, 9, 1), (0.25, 0.25, 0.25, 0.25, 6, 10, 2)]
    body = b"".join(b"(" + struct.pack("<4d3i", *c) + b")\n" for c in coords)
    f = write(tmp_path / "coordinates",
              header("Cloud<basicSprayParcel>", "coordinates", "binary").encode() + b"2\n(\n" + body + b")\n")
    r = read_positions(f)
    assert r.kind == "barycentric"
    np.testing.assert_array_equal(r.values[1], [0.25] * 4)
    assert r.celli.tolist() == [5, 6] and r.tetfacei.tolist() == [9, 10] and r.tetpti.tolist() == [1, 2]
    cart = b"".join(b"(" + struct.pack("<3di", 1.0, 2.0, 3.0, 7) + b")\n" for _ in range(3))
    f = write(tmp_path / "positions",
              header("Cloud<basicSprayParcel>", "positions", "binary").encode() + b"3\n(\n" + cart + b")\n")
    r = read_positions(f)
    assert r.kind == "cartesian" and r.values.shape == (3, 3) and r.celli.tolist() == [7, 7, 7]


# --------------------------------------------------------------------------- barycentric


def two_cube_mesh(mesh_dir):
    """Two unit hex cells along x, written as OpenFOAM polyMesh files; returns (points, faces)."""
    pts = np.array([[i, j, k] for k in (0, 1) for j in (0, 1) for i in (0, 1, 2)], float)
    pid = lambda i, j, k: i + 3 * (j + 2 * k)  # noqa: E731
    centres = [np.array([0.5, 0.5, 0.5]), np.array([1.5, 0.5, 0.5])]
    faces, owner, neighbour = [], [], []

    def oriented(f, cell_centre):
        p = pts[f]
        n = np.cross(p[1] - p[0], p[2] - p[0])
        return f if n @ (p.mean(0) - cell_centre) > 0 else [f[0]] + f[1:][::-1]

    faces.append(oriented([pid(1, 0, 0), pid(1, 1, 0), pid(1, 1, 1), pid(1, 0, 1)], centres[0]))
    owner.append(0)
    neighbour.append(1)
    for c, i0 in ((0, 0), (1, 1)):
        quads = [
            [pid(i0, 0, 0), pid(i0, 1, 0), pid(i0, 1, 1), pid(i0, 0, 1)] if c == 0 else None,
            [pid(i0 + 1, 0, 0), pid(i0 + 1, 1, 0), pid(i0 + 1, 1, 1), pid(i0 + 1, 0, 1)] if c == 1 else None,
            [pid(i0, 0, 0), pid(i0 + 1, 0, 0), pid(i0 + 1, 0, 1), pid(i0, 0, 1)],
            [pid(i0, 1, 0), pid(i0 + 1, 1, 0), pid(i0 + 1, 1, 1), pid(i0, 1, 1)],
            [pid(i0, 0, 0), pid(i0 + 1, 0, 0), pid(i0 + 1, 1, 0), pid(i0, 1, 0)],
            [pid(i0, 0, 1), pid(i0 + 1, 0, 1), pid(i0 + 1, 1, 1), pid(i0, 1, 1)],
        ]
        for q in quads:
            if q is not None:
                faces.append(oriented(q, centres[c]))
                owner.append(c)
    pts_txt = f"{len(pts)}\n(\n" + "\n".join("(%g %g %g)" % tuple(p) for p in pts) + "\n)\n"
    faces_txt = f"{len(faces)}\n(\n" + "\n".join("4(%d %d %d %d)" % tuple(f) for f in faces) + "\n)\n"
    write(mesh_dir / "points", header("vectorField", "points") + pts_txt + TRAILER)
    write(mesh_dir / "faces", header("faceList", "faces") + faces_txt + TRAILER)
    write(mesh_dir / "owner", header("labelList", "owner") + f"{len(owner)}\n(\n" + "\n".join(map(str, owner)) + "\n)\n")
    write(mesh_dir / "neighbour", header("labelList", "neighbour") + "1(1)\n")
    return pts, faces


def test_barycentric_to_cartesian_two_cubes(tmp_path):
    pts, faces = two_cube_mesh(tmp_path / "constant" / "polyMesh")
    mesh = PolyMesh.read(tmp_path / "constant" / "polyMesh")
    # cube centres are exact cell centres of OpenFOAM's pyramid decomposition
    np.testing.assert_allclose(mesh.cell_centres, [[0.5, 0.5, 0.5], [1.5, 0.5, 0.5]], atol=1e-15)
    f = faces[0]  # the internal face, owner 0, neighbour 1
    w = np.array([[0.1, 0.2, 0.3, 0.4], [0.1, 0.2, 0.3, 0.4], [1, 0, 0, 0], [0, 1, 0, 0]])
    celli, tetf, tetp = np.array([0, 1, 1, 0]), np.zeros(4, int), np.array([1, 1, 2, 2])
    got = mesh.barycentric_to_cartesian(w, celli, tetf, tetp)
    cc0, cc1 = np.array([0.5, 0.5, 0.5]), np.array([1.5, 0.5, 0.5])
    # tetIndices::faceTriIs: (base, f[tetPt], f[tetPt+1]) for the owner, swapped for the neighbour
    exp0 = 0.1 * cc0 + 0.2 * pts[f[0]] + 0.3 * pts[f[1]] + 0.4 * pts[f[2]]
    exp1 = 0.1 * cc1 + 0.2 * pts[f[0]] + 0.3 * pts[f[2]] + 0.4 * pts[f[1]]
    np.testing.assert_allclose(got, [exp0, exp1, cc1, pts[f[0]]], atol=1e-15)


def test_barycentric_of_another_mesh_is_refused(tmp_path):
    # a renumbered or foreign mesh used to give positions in the wrong place, silently
    two_cube_mesh(tmp_path / "constant" / "polyMesh")
    mesh = PolyMesh.read(tmp_path / "constant" / "polyMesh")
    w = np.array([[0.1, 0.2, 0.3, 0.4]])
    f1 = int(np.flatnonzero(mesh.owner == 1)[-1])  # a boundary face of cell 1 only
    assert f1 >= len(mesh.neighbour)
    with pytest.raises(SnapshotReadError, match=rf"tetFacei {f1} is not a face of its cell 0"):
        mesh.barycentric_to_cartesian(w, np.array([0]), np.array([f1]), np.array([1]))
    mesh.barycentric_to_cartesian(w, np.array([1]), np.array([f1]), np.array([1]))  # its own cell
    for bad in ([0.5, 0.5, 0.5, 0.5], [1.2, -0.2, 0.0, 0.0]):
        with pytest.raises(SnapshotReadError, match="are not weights"):
            mesh.barycentric_to_cartesian(np.array([bad]), np.array([0]), np.array([0]), np.array([1]))


def test_barycentric_case_and_missing_mesh(tmp_path):
    case = tmp_path / "case"
    two_cube_mesh(case / "constant" / "polyMesh")
    (case / "system").mkdir()
    cdir = case / "0.001" / "lagrangian" / "sprayCloud"
    text = header("Cloud<basicSprayParcel>", "coordinates") + "2\n(\n(0.25 0.25 0.25 0.25) 0 0 1\n(1 0 0 0) 1 0 2\n)\n"
    write(cdir / "coordinates", text)
    write(cdir / "d", header("scalarField", "d") + "2{1e-05}" + TRAILER)
    write(cdir / "nParticle", header("scalarField", "nParticle") + "2(3 4)" + TRAILER)
    cl = read_snapshot(case)
    np.testing.assert_allclose(cl.position[1], [1.5, 0.5, 0.5], atol=1e-15)
    assert cl.metadata["positions_from"] == "coordinates"
    # the same cloud without its mesh
    import shutil

    shutil.rmtree(case / "constant" / "polyMesh")
    with pytest.raises(SnapshotReadError, match="barycentric.*mesh"):
        read_snapshot(case)


# --------------------------------------------------------------------------- case reading


def test_case_times_lazy_and_gz(tmp_path):
    case = tmp_path / "case"
    pos, d, npart, U = make_cloud_dir(case, "0.0005", gz=True)
    make_cloud_dir(case, "0.001", seed=2)
    make_cloud_dir(case, "5e-05", seed=3)
    (case / "0").mkdir()  # no lagrangian: not a snapshot time
    c = read_case(case)
    assert c.times == [5e-05, 0.0005, 0.001]
    clouds = list(c)
    assert [cl.time for cl in clouds] == c.times
    cl = c.snapshot(0.0005)
    np.testing.assert_allclose(cl.position, pos, rtol=1e-15)
    np.testing.assert_allclose(cl.diameter, d, rtol=1e-15)
    np.testing.assert_allclose(cl.velocity, U, rtol=1e-15)
    assert np.all(cl.temperature == 293.15)
    assert cl.source.endswith("0.0005/lagrangian/sprayCloud")
    assert read_snapshot(case).time == 0.001  # default: latest
    assert read_snapshot(case / "0.0005").time == 0.0005  # time from the path
    assert read_snapshot(case / "0.0005" / "lagrangian" / "sprayCloud").n_parcels == 200


def test_decomposed_case(tmp_path):
    case = tmp_path / "case"
    (case / "system").mkdir(parents=True)
    p0 = make_cloud_dir(case / "processor0", seed=5)
    p1 = make_cloud_dir(case / "processor1", seed=6, n=50)
    cl = read_snapshot(case, time=0.001)
    assert cl.n_parcels == 250 and cl.metadata["decomposed"]
    np.testing.assert_allclose(cl.diameter, np.concatenate([p0[1], p1[1]]), rtol=1e-15)


def test_injector_from_cloud_properties(tmp_path):
    write(tmp_path / "constant" / "sprayCloudProperties", """
subModels
{
    injectionModels
    {
        model1
        {
            type            coneNozzleInjection;
            SOI             0;
            massTotal       1.2975e-06;
            duration        0.0005;
            position        (0 0.0995 0);  // nozzle
            direction       (0 -1 0);
        }
    }
}
""")
    inj = read_injector(tmp_path, "sprayCloud")
    assert inj["position"] == [0, 0.0995, 0] and inj["direction"] == [0, -1, 0]
    assert inj["model"] == "coneNozzleInjection" and inj["duration"] == 0.0005
    write(tmp_path / "constant" / "cloudProperties",
          "injectionModels { m { type coneInjection; positionAxis ( ((0.1 0.2 0.3) (0 0 1)) ); } }")
    inj = read_injector(tmp_path, "cloud")
    assert inj["position"] == [0.1, 0.2, 0.3] and inj["direction"] == [0, 0, 1]


def test_several_injectors_need_the_plume_to_measure(tmp_path):
    # a multi-hole case used to be measured along its first injector, without a word
    case = tmp_path / "case"
    make_cloud_dir(case)
    write(case / "constant" / "sprayCloudProperties", """
injectionModels
{
    hole1 { type coneNozzleInjection; position (0 0 0); direction (0 -1 0); }
    hole2 { type coneNozzleInjection; position (0.02 0 0); direction (1 0 0); }
}
""")
    inj = read_injector(case, "sprayCloud")
    assert [e["position"] for e in inj["injectors"]] == [[0, 0, 0], [0.02, 0, 0]]
    assert "position" not in inj
    with pytest.raises(SnapshotReadError, match=r"2 injectors .*position \[0.02, 0.0, 0.0\].*--origin"):
        read_snapshot(case)
    cl = read_snapshot(case, origin=(0.02, 0, 0), axis=(1, 0, 0))
    np.testing.assert_allclose(cl.origin, [0.02, 0, 0])


# --------------------------------------------------------------------------- bad input


def test_truncated_field(tmp_path):
    case = tmp_path / "case"
    make_cloud_dir(case)
    f = case / "0.001" / "lagrangian" / "sprayCloud" / "d"
    f.write_bytes(f.read_bytes()[:-400])
    with pytest.raises(SnapshotReadError, match=r"sprayCloud/d: field 'd'.*200 entries.*truncated"):
        read_snapshot(case)
    # a vector list cut mid-way still has inner ')' : caught by the entry count
    u = case / "0.001" / "lagrangian" / "sprayCloud" / "U"
    u.write_bytes(u.read_bytes()[:-2000])
    f.write_bytes(ascii_scalar_file(np.full(200, 1e-5)).encode())
    with pytest.raises(SnapshotReadError, match=r"sprayCloud/U: field 'U': expected 200 entries of 3"):
        read_snapshot(case)


def test_truncated_binary_and_gzip(tmp_path):
    raw = header("scalarField", "d", "binary").encode() + b"\n3\n(" + struct.pack("<2d", 1.0, 2.0)
    with pytest.raises(SnapshotReadError, match="needs 24 bytes"):
        read_field(write(tmp_path / "d", raw))
    gz = gzip.compress(ascii_scalar_file([1.0, 2.0]).encode())[:-10]
    with pytest.raises(SnapshotReadError, match="gzip"):
        read_field(write(tmp_path / "d.gz", gz))


def test_lengths_disagree(tmp_path):
    case = tmp_path / "case"
    make_cloud_dir(case)
    write(case / "0.001" / "lagrangian" / "sprayCloud" / "nParticle", ascii_scalar_file(np.ones(199), "nParticle"))
    with pytest.raises(SnapshotReadError, match=r"nParticle.*199 values.*200 particles"):
        read_snapshot(case)


def test_nan_and_negative_diameter(tmp_path):
    case = tmp_path / "case"
    make_cloud_dir(case)
    d = np.full(200, 1e-5)
    d[7] = np.nan
    f = write(case / "0.001" / "lagrangian" / "sprayCloud" / "d", ascii_scalar_file(d))
    with pytest.raises(SnapshotReadError, match=r"sprayCloud/d: field 'd' has 1 non-finite.*parcel 7"):
        read_snapshot(case)
    d[7] = -1e-6
    write(f, ascii_scalar_file(d))
    with pytest.raises(SnapshotReadError, match=r"field 'd' must be > 0; parcel 7"):
        read_snapshot(case)


def test_missing_field_and_missing_time(tmp_path):
    case = tmp_path / "case"
    make_cloud_dir(case)
    with pytest.raises(SnapshotReadError, match=r"time 0.002 s does not exist.*0.001"):
        read_snapshot(case, time=0.002)
    os.remove(case / "0.001" / "lagrangian" / "sprayCloud" / "nParticle")
    with pytest.raises(SnapshotReadError, match=r"missing field 'nParticle'"):
        read_snapshot(case)


def test_bad_header_and_unknown_format(tmp_path):
    f = write(tmp_path / "d", header("scalarField", "d").replace("ascii", "xml") + "1(1)")
    with pytest.raises(SnapshotReadError, match="format"):
        read_field(f)
    f = write(tmp_path / "d2", header("scalarField", "d") + "hello")
    with pytest.raises(SnapshotReadError, match=r"'d2'.*expected a list"):
        read_field(f)
    with pytest.raises(SnapshotReadError, match="unknown snapshot format"):
        read_snapshot(write(tmp_path / "cloud.h5", b"\x89HDF"))
    assert issubclass(SnapshotReadError, ValueError) and issubclass(SnapshotReadError, ParcelDataError)


def test_reading_writes_nothing(tmp_path):
    case = tmp_path / "case"
    make_cloud_dir(case, gz=True)
    before = sorted((str(p), p.stat().st_mtime_ns, p.stat().st_size) for p in case.rglob("*"))
    list(read_case(case))
    after = sorted((str(p), p.stat().st_mtime_ns, p.stat().st_size) for p in case.rglob("*"))
    assert before == after


# --------------------------------------------------------------------------- the bundled sample


def _manifest():
    return json.loads((sample_dir() / "manifest.json").read_text())


def test_sample_barycentric_matches_cartesian_ascii():
    """Barycentric -> Cartesian on the real v1912 run vs the Cartesian positions written
    alongside; ASCII at writePrecision 8 limits the agreement to ~1e-8 of the mesh size."""
    case = sample_case_path()
    mesh_size = 0.08  # the sample domain spans about 80 mm
    for t in read_case(case).times:
        cart = read_snapshot(case, time=t, positions="cartesian")
        bary = read_snapshot(case, time=t, positions="barycentric")
        assert bary.metadata["positions_from"].startswith("coordinates")
        dev = np.abs(cart.position - bary.position).max()
        assert dev / mesh_size < 5e-8, (t, dev)


def test_sample_barycentric_binary_exact():
    """Binary (full double precision) coordinates of the same run: our conversion equals
    OpenFOAM's own particle::position() (written as binary 'positions') to round-off."""
    base = sample_dir() / _manifest()["case"]
    t = _manifest()["binary_variant_time"]
    cdir = sample_dir() / (_manifest()["case"] + "_binary") / t / "lagrangian" / "sprayCloud"
    cart = read_positions(cdir / "positions")
    bary = read_positions(cdir / "coordinates")
    assert cart.kind == "cartesian" and bary.kind == "barycentric"
    mesh = PolyMesh.read(base / "constant" / "polyMesh")
    got = mesh.barycentric_to_cartesian(bary.values, bary.celli, bary.tetfacei, bary.tetpti)
    scale = np.abs(mesh.points).max()
    assert np.abs(got - cart.values).max() / scale < 1e-12


def test_sample_matches_openfoam_log():
    """Parcel count, liquid mass and D32 against the values sprayFoam itself printed in
    log.sprayFoam for the same time steps (manifest 'openfoam_log', 8 significant digits)."""
    man = _manifest()
    case = read_case(sample_case_path())
    assert case.info["injector"]["direction"] == man["spray_axis"]
    for entry in man["times"]:
        cl = case.snapshot(entry["time_s"])
        log = entry["openfoam_log"]
        assert cl.n_parcels == log["parcels"]
        assert cl.liquid_mass == pytest.approx(log["mass_in_system_kg"], rel=1e-7)
        assert cl.d32 == pytest.approx(log["d32_m"], rel=1e-7)
        np.testing.assert_allclose(cl.origin, man["injector_position_m"])


# --------------------------------------------------------------------------- fast parser


def test_fast_parser_is_correctly_rounded(tmp_path):
    """The numba kernel must give the same doubles as Python's float() (strtod)."""
    from mitsuspray.io.openfoam import get_fast_kernel, parse_numbers

    import numba  # noqa: F401  (a hard dependency: an ImportError here is a failure, not a skip)

    assert get_fast_kernel() is not None, "numba imports but the fast parser is unavailable (MITSUSPRAY_FAST_PARSE=0 set?)"
    rng = np.random.default_rng(7)
    vals = rng.normal(0, 1, 30000) * 10.0 ** rng.integers(-9, 5, 30000)
    for fmt in ("%.6g", "%.8g", "%.10g", "%.13g"):
        tokens = [fmt % v for v in vals.tolist()]
        tokens[5], tokens[77] = "nan", repr(0.1 + 0.2)  # slow-path tokens (float())
        text = ("\n".join(tokens)).encode()
        got = parse_numbers(text, len(tokens))
        ref = np.array([float(t) for t in tokens])
        assert got is not None
        np.testing.assert_array_equal(got.view(np.int64)[~np.isnan(ref)], ref.view(np.int64)[~np.isnan(ref)])
        assert np.isnan(got[5])
    assert parse_numbers(b"(1 2 3) 17\n(4e-05 -5.5 6) 18\n", 8).tolist() == [1, 2, 3, 17, 4e-05, -5.5, 6, 18]
    assert parse_numbers(b"1 2 3", 4) is None and parse_numbers(b"1 2 x3", 3) is None
    # a long field goes through the fast path end to end
    d = np.round(rng.uniform(5e-6, 5e-5, 50000), 12)
    np.testing.assert_array_equal(read_field(write(tmp_path / "d", ascii_scalar_file(d))), d)


def test_sample_output_properties_and_binary_variant_without_mesh():
    man = _manifest()
    cl = read_snapshot(sample_case_path(), time=0.001)
    e = next(x for x in man["times"] if x["time_s"] == 0.001)["openfoam_log"]
    assert cl.metadata["mass_injected_kg"] == pytest.approx(e["mass_introduced_kg"], rel=1e-7)
    assert cl.metadata["mass_evaporated_kg"] == pytest.approx(e["mass_evaporated_kg"], rel=1e-7)
    # binary variant: no polyMesh; Cartesian positions are read, barycentric ones cannot be
    binv = sample_dir() / (man["case"] + "_binary")
    t = float(man["binary_variant_time"])
    ref = read_snapshot(sample_case_path(), time=t)
    got = read_snapshot(binv, time=t)
    np.testing.assert_array_equal(got.diameter, ref.diameter)  # bit-identical per the README
    np.testing.assert_allclose(got.position, ref.position, rtol=0, atol=2e-9)
    with pytest.raises(SnapshotReadError, match=r"barycentric particle positions need the case mesh"):
        read_snapshot(binv, time=t, positions="barycentric")


def test_empty_cloud_time(tmp_path):
    # a time at which the cloud exists but holds no parcels: OpenFOAM writes 0() lists
    case = tmp_path / "case"
    (case / "system").mkdir(parents=True)
    cdir = case / "1e-06" / "lagrangian" / "sprayCloud"
    write(cdir / "positions", header("Cloud<basicSprayParcel>", "positions") + "0()\n")
    write(cdir / "d", header("scalarField", "d") + "0()\n")
    write(cdir / "nParticle", header("scalarField", "nParticle") + "0()\n")
    cl = read_snapshot(case)
    assert cl.n_parcels == 0 and cl.time == 1e-06


def test_skewed_mesh_barycentric_matches_openfoam():
    """Warped, graded hex mesh: OpenFOAM v1912 (foamFormatConvert) computed the binary
    'positions' from the 'coordinates' with its own particle::position(); ours must agree
    to round-off (tests/data/openfoam_skewed/README.md)."""
    from pathlib import Path

    case = Path(__file__).resolve().parents[1] / "data" / "openfoam_skewed"
    cdir = case / "0.001" / "lagrangian" / "testCloud"
    ref = read_positions(cdir / "positions")
    cl = read_snapshot(case, positions="barycentric")  # binary faceCompactList mesh, binary records
    scale = np.abs(ref.values).max()
    assert cl.n_parcels == 400
    assert np.abs(cl.position - ref.values).max() / scale < 1e-13
    # the check is sensitive: the vertex average instead of OpenFOAM's cell centre is far off
    mesh = PolyMesh.read(case / "constant" / "polyMesh")
    naive = np.array([mesh.points[np.unique(mesh.face_labels[np.concatenate(
        [np.arange(mesh.face_offsets[f], mesh.face_offsets[f + 1])
         for f in np.nonzero((mesh.owner == c) | np.pad(mesh.neighbour == c, (0, mesh.n_faces - len(mesh.neighbour))))[0]])])].mean(0)
        for c in range(mesh.n_cells)])
    assert np.abs(naive - mesh.cell_centres).max() / scale > 1e-4


def test_decomposed_barycentric_uses_each_processor_mesh(tmp_path):
    case = tmp_path / "case"
    (case / "system").mkdir(parents=True)
    for proc, shift in ((0, 0.0), (1, 10.0)):
        pdir = case / f"processor{proc}"
        two_cube_mesh(pdir / "constant" / "polyMesh")
        if shift:  # processor1's mesh lies 10 m further along x
            pts_file = pdir / "constant" / "polyMesh" / "points"
            pts = read_field(pts_file, "points", 3) + [shift, 0, 0]
            write(pts_file, header("vectorField", "points") + f"{len(pts)}\n(\n"
                  + "\n".join("(%r %r %r)" % tuple(p) for p in pts.tolist()) + "\n)\n")
        cdir = pdir / "0.001" / "lagrangian" / "sprayCloud"
        write(cdir / "coordinates", header("Cloud<basicSprayParcel>", "coordinates") + "1((1 0 0 0) 1 0 1)\n")
        write(cdir / "d", header("scalarField", "d") + "1(1e-05)\n")
        write(cdir / "nParticle", header("scalarField", "nParticle") + "1(2)\n")
    cl = read_snapshot(case)
    np.testing.assert_allclose(cl.position, [[1.5, 0.5, 0.5], [11.5, 0.5, 0.5]], atol=1e-14)


def test_missing_numba_is_an_error_and_the_switch_parses_without_it(monkeypatch):
    # numba is a hard dependency: a missing numba fails loudly (naming the switch) instead of
    # silently using the slower parsers; MITSUSPRAY_FAST_PARSE=0 is the explicit way to
    # parse without it, and gives Python's float() values.
    import sys

    from mitsuspray.io.openfoam import numparse

    monkeypatch.setitem(sys.modules, "numba", None)  # "import numba" raises ImportError
    monkeypatch.setattr(numparse, "_fast_kernel", None)
    monkeypatch.delenv("MITSUSPRAY_FAST_PARSE", raising=False)
    with pytest.raises(ImportError, match="numba.*MITSUSPRAY_FAST_PARSE=0"):
        numparse.parse_numbers(b"1 2 3", 3)
    monkeypatch.setenv("MITSUSPRAY_FAST_PARSE", "0")
    assert numparse.parse_numbers(b"1 2 3", 3) is None  # switched off: the caller parses
    rows = [f"({i * 0.1!r} {i * 1e-5!r} {-i * 3.3!r})" for i in range(30000)]
    ref = np.array([[i * 0.1, i * 1e-5, -i * 3.3] for i in range(30000)])
    got = numparse.parse_ascii_table("\n".join(rows).encode(), 3, "U", "U", 30000)
    np.testing.assert_array_equal(got, ref)


def test_only_pyarrow_parse_errors_fall_back_to_split(monkeypatch):
    # Irregular spacing is a pyarrow parse error: the str.split path reads it (float() values);
    # any other error inside the pyarrow path is a bug and surfaces.
    import pyarrow.csv as pacsv

    from mitsuspray.io.openfoam import numparse

    monkeypatch.setenv("MITSUSPRAY_FAST_PARSE", "0")
    monkeypatch.setattr(numparse, "_fast_kernel", None)
    text = "\n".join(f"{i}  {i + 0.5!r}" if i % 7 else f"{i}\t{i + 0.5!r}" for i in range(200)).encode()
    ref = np.array([[i, i + 0.5] for i in range(200)], dtype=float)
    np.testing.assert_array_equal(numparse.parse_ascii_table(text, 2, "f", "d", 200), ref)

    def broken(*a, **k):
        raise TypeError("a bug in the call")

    monkeypatch.setattr(pacsv, "read_csv", broken)
    with pytest.raises(TypeError, match="a bug in the call"):
        numparse.parse_ascii_table(b"\n".join(b"1 2" for _ in range(100)), 2, "f", "d", 100)


def test_sample_manifest_decides_the_sample_case(tmp_path, monkeypatch):
    # The manifest names the sample case; a manifest that names a missing folder or cannot be
    # read is an error naming it, not a silent pick of another folder.
    import mitsuspray.io as msio

    for name in ("a_case", "b_case"):
        (tmp_path / name / "constant" / "polyMesh").mkdir(parents=True)
    monkeypatch.setattr(msio, "sample_dir", lambda: tmp_path)
    assert msio.sample_case_path() == tmp_path / "a_case"  # no manifest: the first case folder
    man = tmp_path / "manifest.json"
    man.write_text(json.dumps({"case": "b_case"}))
    assert msio.sample_case_path() == tmp_path / "b_case"
    man.write_text(json.dumps({"case": "renamed_case"}))
    with pytest.raises(FileNotFoundError, match=r"manifest\.json.*renamed_case"):
        msio.sample_case_path()
    man.write_text('{"case": ')
    with pytest.raises(ValueError, match=r"manifest\.json: no readable 'case'"):
        msio.sample_case_path()


def test_a_corrupt_cloud_properties_file_is_an_error_not_a_missing_injector(tmp_path):
    # A cloudProperties / OutputProperties file that is there but corrupt must not read as
    # "no injector" / "no mass data" (the case would then silently use another origin).
    from mitsuspray.io.openfoam import read_cloud_output_properties

    (tmp_path / "constant").mkdir()
    (tmp_path / "constant" / "sprayCloudProperties").write_bytes(b"\x1f\x8b" + b"\x00garbled" * 8)
    with pytest.raises(SnapshotReadError, match=r"sprayCloudProperties.*gzip"):
        read_injector(tmp_path, "sprayCloud")
    assert read_injector(tmp_path, "otherCloud") == {}  # absent: nothing to report
    uni = tmp_path / "0.001" / "uniform" / "lagrangian" / "sprayCloud"
    uni.mkdir(parents=True)
    (uni / "sprayCloudOutputProperties").write_bytes(b"\x1f\x8b" + b"\x00garbled" * 8)
    with pytest.raises(SnapshotReadError, match=r"sprayCloudOutputProperties.*gzip"):
        read_cloud_output_properties(uni, "sprayCloud")
