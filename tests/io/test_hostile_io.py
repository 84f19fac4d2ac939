"""Hostile input to the readers (mitsuspray.io): decomposed cases with a time missing, tables in
the wrong units or with renamed or duplicated columns, stray parcels and huge droplets,
corrupt list sizes, devices, zero-droplet parcels and two names for one time or field.

One test per hostile case; the promises they check are listed in tests/hostile_input.py.
"""

from __future__ import annotations

import csv
import json

import numpy as np
import pytest

from mitsuspray.io import SnapshotReadError, read_case, read_snapshot, sample_case_path

from hostile_input import SAMPLE_CSV, run, scaled_csv  # tests/hostile_input.py
from test_openfoam import ascii_scalar_file, header, make_cloud_dir, write  # tests/io/test_openfoam.py


def test_decomposed_case_with_a_time_missing_on_one_processor(tmp_path, capsys):
    case = tmp_path / "case"
    (case / "system").mkdir(parents=True)
    make_cloud_dir(case / "processor0", seed=5)
    make_cloud_dir(case / "processor1", seed=6, n=50)
    make_cloud_dir(case / "processor1", time="0.002", seed=7, n=40)  # only on processor1
    import shutil

    shutil.rmtree(case / "processor1" / "0.001")
    with pytest.raises(SnapshotReadError, match=r"time 0.001: processor1 has no 0.001/ directory"):
        read_snapshot(case, time=0.001)
    # a time held only by processor1 is listed (not invisible) and refused, naming processor0
    assert read_case(case).times == [0.001, 0.002]
    with pytest.raises(SnapshotReadError, match=r"processor0 has no 0.002/ directory"):
        read_snapshot(case, time=0.002)
    rc, out, err = run(capsys, "info", case, "--time", "0.001")
    assert rc == 2 and "processor1 has no 0.001/" in err and "n_parcels" not in out
    # a processor that holds the time but no parcels then (no lagrangian/) is fine
    (case / "processor0" / "0.002").mkdir()
    assert read_snapshot(case, time=0.002).n_parcels == 40


def test_table_in_micrometres_is_refused_with_a_units_hint(tmp_path, capsys):
    um = scaled_csv(tmp_path / "um.csv", {3: 1e6})  # d in um
    rc, out, err = run(capsys, "info", um)
    assert rc == 2 and "field 'd' (diameter)" in err and "--units d=um" in err
    assert "--allow-implausible" in err
    # read with the right units: the same D32 as the SI export of the same parcels
    rc, out, err = run(capsys, "info", um, "--units", "d=um", "--json")
    assert rc == 0
    d32 = json.loads(out)["d32_m"]
    assert d32 == pytest.approx(read_snapshot(SAMPLE_CSV).d32, rel=1e-12)
    assert 1e-6 < d32 < 1e-4


def test_table_in_millimetres_and_renamed_columns(tmp_path, capsys):
    mm = scaled_csv(tmp_path / "mm.csv", {0: 1e3, 1: 1e3, 2: 1e3}, rename={3: "diameter_m"})
    rc, _, err = run(capsys, "info", mm, "--columns", "d=diameter_m")
    assert rc == 2 and "field 'position'" in err and "--units length=mm" in err
    rc, out, err = run(capsys, "info", mm, "--columns", "d=diameter_m", "--units", "length=mm", "--json")
    assert rc == 0, err
    # its values are the file's (this test wrote it): every row, D32 = sum n d^3 / sum n d^2 of the
    # renamed column, and the positions in mm read as metres / 1000
    rows = list(csv.DictReader(open(mm)))
    d = np.array([float(r["diameter_m"]) for r in rows])
    n = np.array([float(r["nParticle"]) for r in rows])
    info = json.loads(out)
    assert info["n_parcels"] == len(rows)
    assert info["d32_m"] == pytest.approx((n * d**3).sum() / (n * d**2).sum(), rel=1e-12)
    assert info["d_max_m"] == d.max()
    xyz_mm = np.array([[float(r[k]) for k in "xyz"] for r in rows])
    cloud = read_snapshot(mm, columns={"d": "diameter_m"}, units={"length": "mm"})
    np.testing.assert_allclose(cloud.position, xyz_mm * 1e-3, rtol=1e-12, atol=0)
    # a missing mapping names the column and how to map it
    rc, _, err = run(capsys, "info", mm, "--units", "length=mm")
    assert rc == 2 and "missing column 'd'" in err
    # --units on data that is SI by definition is refused, not ignored
    rc, _, err = run(capsys, "info", sample_case_path(), "--units", "d=um")
    assert rc == 2 and "apply to CSV/Parquet tables only" in err


def test_stray_parcel_far_away_refused_unless_allowed(tmp_path):
    p = scaled_csv(tmp_path / "stray.csv", {}, extra_rows=[[0.0, -100.0, 0.0, 2e-5, 1.0, 0, 0, 0, 300, 700]])
    kw = dict(origin=(0, 0, 0), axis=(0, -1, 0))
    with pytest.raises(SnapshotReadError, match=r"parcel 5000 lies 100 m from the injector.*"
                                                r"1 of 5001 parcels lie that far \(stray parcels\?\)"):
        read_snapshot(p, **kw)
    assert len(read_snapshot(p, allow_implausible=True, **kw)) == 5001


def test_half_metre_droplet_refused_unless_allowed(tmp_path):
    p = scaled_csv(tmp_path / "big.csv", {}, extra_rows=[[0.0, -0.01, 0.0, 0.5, 1.0, 0, 0, 0, 300, 700]])
    with pytest.raises(SnapshotReadError, match=r"largest value 0.5 m is above the plausible 5 mm"):
        read_snapshot(p)
    assert read_snapshot(p, allow_implausible=True).diameter.max() == 0.5
    with pytest.raises(SnapshotReadError, match=r"plausible 5 mm"):
        read_case(p).snapshot()


@pytest.mark.parametrize("fmt", ["ascii", "binary"])
def test_corrupt_list_size_is_refused_before_allocating(tmp_path, fmt):
    f = write(tmp_path / "d", header("scalarField", "d", fmt) + "50000000000\n(\n1e-05\n2e-05\n)\n")
    from mitsuspray.io.openfoam import read_field

    with pytest.raises(SnapshotReadError, match=r"header says 50000000000 values, the file holds at most \d+"):
        read_field(f)


def test_duplicate_csv_column_is_named(tmp_path, capsys):
    p = tmp_path / "dup.csv"
    p.write_text("x,y,z,d,d,nParticle\n0,0,0,1e-5,2e-5,10\n")
    rc, _, err = run(capsys, "info", p)
    assert rc == 2 and "column 'd' appears 2 times" in err and "Traceback" not in err


def test_device_is_not_called_a_directory(capsys):
    rc, _, err = run(capsys, "info", "/dev/null")
    assert rc == 2 and "is neither a regular file nor a directory" in err


def test_zero_droplet_parcels_refused_by_every_reader(tmp_path):
    # rule: nParticle must be > 0 (a parcel of no droplets), in tables and OpenFOAM alike
    p = tmp_path / "zero.csv"
    p.write_text("x,y,z,d,nParticle\n0,0,0,1e-5,0\n")
    with pytest.raises(SnapshotReadError, match=r"'nParticle' \(nParticle\) must be > 0; data row 1"):
        read_snapshot(p)
    case = tmp_path / "case"
    make_cloud_dir(case, n=5)
    nfile = write(case / "0.001" / "lagrangian" / "sprayCloud" / "nParticle",
                  ascii_scalar_file([1.0, 0.0, 2.0, 3.0, 4.0], "nParticle"))
    with pytest.raises(SnapshotReadError, match=rf"{nfile}: field 'nParticle' must be > 0; parcel 1"):
        read_snapshot(case)


def test_two_names_for_one_time_or_field_are_refused(tmp_path):
    case = tmp_path / "case"
    make_cloud_dir(case, time="0.001", n=5)
    make_cloud_dir(case, time="0.0010", n=6, seed=2)
    with pytest.raises(SnapshotReadError, match=r"several directory names \['0.001', '0.0010'\]"):
        read_snapshot(case, time=0.001)
    case2 = tmp_path / "case2"
    make_cloud_dir(case2, n=5)
    cdir = case2 / "0.001" / "lagrangian" / "sprayCloud"
    import gzip

    (cdir / "d.gz").write_bytes(gzip.compress((cdir / "d").read_bytes()))
    with pytest.raises(SnapshotReadError, match=r"both 'd' and 'd.gz' exist"):
        read_snapshot(case2)


def test_what_a_reader_gives_is_checked():
    """A reader (a plugin's, say) that gives bad times, no loader, something else than a
    ParcelCloud, or a snapshot of another time is one SnapshotReadError naming the path and the
    reader, not a traceback deep in the pipeline or a snapshot filed under the wrong time."""
    import numpy as np
    import pytest

    from mitsuspray.io.common import Case, SnapshotReadError
    from mitsuspray.parcels import ParcelCloud

    def cloud(t):
        return ParcelCloud(position=np.zeros((2, 3)), diameter=np.full(2, 1e-5), count=np.ones(2), time=t)

    for times, match in (([float("nan"), 1e-3], "non-finite snapshot times"), ([1e-3, 1e-3], "1e-3|0.001 s twice"),
                         (["x"], "not numbers")):
        with pytest.raises(SnapshotReadError, match=rf"run\.spr: the spr reader gave .*({match})"):
            Case("run.spr", "spr", times, cloud)
    with pytest.raises(SnapshotReadError, match="gave no snapshot loader"):
        Case("run.spr", "spr", [1e-3], None)
    with pytest.raises(SnapshotReadError, match="gave NoneType for the snapshot at 0.001 s, not a ParcelCloud"):
        Case("run.spr", "spr", [1e-3], lambda t: None).snapshot(1e-3)
    with pytest.raises(SnapshotReadError, match="gave a snapshot of time 5 s when asked for 0.001 s"):
        Case("run.spr", "spr", [1e-3, 2e-3], lambda t: cloud(5.0)).snapshot(1e-3)
    case = Case("run.spr", "spr", [2e-3, 1e-3], cloud)
    assert case.times == [1e-3, 2e-3] and [c.time for c in case] == [1e-3, 2e-3]
