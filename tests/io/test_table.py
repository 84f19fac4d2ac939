"""CSV / Parquet parcel tables: default columns, ParaView names, column mapping and
units, time selection, bad input, and the bundled CSV of the real sample."""

from __future__ import annotations

import json

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from mitsuspray.io import SnapshotReadError, read_snapshot, sample_case_path, sample_dir
from mitsuspray.io.table import read_table

RNG = np.random.default_rng(2)
N = 40
POS = RNG.normal(0, 1e-3, (N, 3))
D = RNG.uniform(5e-6, 40e-6, N)
NP = RNG.uniform(1, 100, N)


def write_csv(path, header, rows):
    path.write_text(",".join(header) + "\n" + "\n".join(",".join(repr(float(v)) for v in r) for r in rows) + "\n")
    return path


def test_csv_default_columns(tmp_path):
    U = RNG.normal(0, 10, (N, 3))
    f = write_csv(tmp_path / "c.csv", ["x", "y", "z", "d", "nParticle", "Ux", "Uy", "Uz", "T", "rho"],
                  np.column_stack([POS, D, NP, U, np.full(N, 300.0), np.full(N, 690.0)]))
    cl = read_snapshot(f, time=5e-4)
    np.testing.assert_array_equal(cl.position, POS)
    np.testing.assert_array_equal(cl.diameter, D)
    np.testing.assert_array_equal(cl.velocity, U)
    assert cl.time == 5e-4 and cl.source == str(f) and cl.density[0] == 690.0


def test_paraview_names_and_parquet(tmp_path):
    f = write_csv(tmp_path / "pv.csv", ["d", "nParticle", "Points:0", "Points:1", "Points:2"],
                  np.column_stack([D, NP, POS]))
    np.testing.assert_array_equal(read_snapshot(f).position, POS)
    tab = pa.table({"x": POS[:, 0], "y": POS[:, 1], "z": POS[:, 2], "d": D, "nParticle": NP})
    pq.write_table(tab, tmp_path / "c.parquet")
    cl = read_snapshot(tmp_path / "c.parquet")
    np.testing.assert_array_equal(cl.count, NP)


def test_column_mapping_and_units(tmp_path):
    f = write_csv(tmp_path / "converge.csv", ["X_mm", "Y_mm", "Z_mm", "diameter_um", "count", "temp_C"],
                  np.column_stack([POS * 1e3, D * 1e6, NP, np.full(N, 20.0)]))
    cl = read_table(f, columns={"x": "X_mm", "y": "Y_mm", "z": "Z_mm", "d": "diameter_um", "T": "temp_C"},
                    units={"length": "mm", "d": "um", "T": "C"}, origin=(0, 0, 1), axis=(0, 0, 1))
    np.testing.assert_allclose(cl.position, POS, rtol=1e-14)
    np.testing.assert_allclose(cl.diameter, D, rtol=1e-14)
    np.testing.assert_allclose(cl.temperature, 293.15)
    np.testing.assert_allclose(cl.origin, [0, 0, 1e-3])  # origin given in the table's length unit


def test_time_column(tmp_path):
    rows = np.column_stack([np.r_[np.full(N, 1e-4), np.full(N, 2e-4)], np.r_[POS, POS], np.r_[D, D], np.r_[NP, NP]])
    f = write_csv(tmp_path / "t.csv", ["time", "x", "y", "z", "d", "nParticle"], rows)
    assert read_snapshot(f, time=2e-4).n_parcels == N
    with pytest.raises(SnapshotReadError, match=r"time 0.0003 s not in column 'time'"):
        read_snapshot(f, time=3e-4)
    with pytest.raises(SnapshotReadError, match=r"holds 2 times; pass time="):
        read_snapshot(f)


def test_table_bad_input(tmp_path):
    f = write_csv(tmp_path / "m.csv", ["x", "y", "z", "d"], np.column_stack([POS, D]))
    with pytest.raises(SnapshotReadError, match=r"m.csv: missing column 'nParticle'"):
        read_snapshot(f)
    d = D.copy()
    d[4] = np.nan
    f = write_csv(tmp_path / "n.csv", ["x", "y", "z", "d", "nParticle"], np.column_stack([POS, d, NP]))
    with pytest.raises(SnapshotReadError,
                       match=r"n.csv: column 'd' \(d\) has 1 missing/non-finite.*data row 5 \(counting from 1"):
        read_snapshot(f)
    d[4] = -1e-6
    f = write_csv(tmp_path / "neg.csv", ["x", "y", "z", "d", "nParticle"], np.column_stack([POS, d, NP]))
    with pytest.raises(SnapshotReadError, match=r"neg.csv: column 'd' \(d\) must be > 0; data row 5 \(counting from 1"):
        read_snapshot(f)
    f = write_csv(tmp_path / "ok.csv", ["x", "y", "z", "d", "nParticle"], np.column_stack([POS, D, NP]))
    with pytest.raises(SnapshotReadError, match=r"units\['length'\]='inch'"):
        read_table(f, units={"length": "inch"})
    with pytest.raises(SnapshotReadError, match=r"column 'dia' \(given for 'd'\) not found"):
        read_table(f, columns={"d": "dia"})
    (tmp_path / "s.csv").write_text("x,y,z,d,nParticle\n0,0,0,abc,1\n")
    with pytest.raises(SnapshotReadError, match="not numeric"):
        read_snapshot(tmp_path / "s.csv")


def test_sample_csv_matches_openfoam():
    man = json.loads((sample_dir() / "manifest.json").read_text())
    t = float(man["csv_time"])
    csv = next(sample_dir().glob("*.csv"))
    a = read_snapshot(csv, time=t)
    b = read_snapshot(sample_case_path(), time=t)
    assert a.n_parcels == b.n_parcels
    np.testing.assert_allclose(a.position, b.position, rtol=1e-12)
    np.testing.assert_allclose(a.diameter, b.diameter, rtol=1e-12)
    np.testing.assert_allclose(a.count, b.count, rtol=1e-12)


def test_bad_value_names_the_files_data_row_also_when_a_time_is_selected(tmp_path):
    # rows of other times come first in the file: the message counts the file's data rows
    p = tmp_path / "two_times.csv"
    p.write_text("time,x,y,z,d,nParticle\n"
                 "1e-3,0,0,0,1e-5,3\n1e-3,0,0,1e-3,1e-5,3\n"
                 "2e-3,0,0,0,1e-5,3\n2e-3,0,0,1e-3,-1e-5,3\n")
    with pytest.raises(SnapshotReadError, match=r"must be > 0; data row 4 \(counting from 1"):
        read_snapshot(p, time=2e-3)


@pytest.mark.parametrize("name", ["Time", "time_s"])
def test_time_column_under_other_names_selects_the_snapshot(tmp_path, name):
    # ParaView's "Add Time" writes "Time": it used to be ignored, every time merged into one cloud
    p = tmp_path / "t.csv"
    p.write_text(f"{name},x,y,z,d,nParticle\n"
                 "1e-3,0,0,0,1e-5,3\n2e-3,0,0,1e-3,2e-5,4\n2e-3,0,0,2e-3,3e-5,5\n")
    cl = read_snapshot(p, time=2e-3)
    np.testing.assert_allclose(cl.diameter, [2e-5, 3e-5])
    with pytest.raises(SnapshotReadError, match=rf"column '{name}' holds 2 times"):
        read_snapshot(p)


def test_a_column_named_t_must_be_named(tmp_path):
    p = tmp_path / "t.csv"
    p.write_text("t,x,y,z,d,nParticle\n1e-3,0,0,0,1e-5,3\n2e-3,0,0,1e-3,2e-5,4\n")
    with pytest.raises(SnapshotReadError, match=r"column 't' may hold times.*columns=\{'time': 't'\}"):
        read_snapshot(p)
    cl = read_snapshot(p, time=1e-3, columns={"time": "t"})
    np.testing.assert_allclose(cl.diameter, [1e-5])


def test_a_table_with_a_time_column_is_a_case_of_those_times(tmp_path):
    # the CLI reads through read_case: a multi-time table used to say "pass --time" even
    # when --time was passed, and float noise in the column made every row its own time
    from mitsuspray.io import read_case

    p = tmp_path / "times.csv"
    p.write_text("time,x,y,z,d,nParticle\n"
                 "1e-3,0,0,0,1e-5,3\n1.0000000000004e-3,0,0,1e-3,1e-5,3\n"
                 "2e-3,0,0,0,2e-5,4\n2.0000000000007e-3,0,0,1e-3,2e-5,4\n2e-3,0,0,2e-3,2e-5,4\n")
    case = read_case(p)
    assert case.times == pytest.approx([1e-3, 2e-3], rel=1e-12)
    assert len(case.snapshot(1e-3)) == 2 and len(case.snapshot(2e-3)) == 3
    assert len(case.snapshot(None)) == 3  # no time asked: the latest, as for the other formats
