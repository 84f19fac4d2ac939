"""`mitsuspray info` and `mitsuspray penetration` on the bundled sample."""

from __future__ import annotations

import json

import pytest

from mitsuspray.cli import main
from mitsuspray.io import sample_case_path, sample_dir


def run(capsys, *argv):
    rc = main(list(argv))
    out = capsys.readouterr()
    return rc, out.out, out.err


def test_info_json(capsys):
    rc, out, _ = run(capsys, "info", str(sample_case_path()), "--json", "--time", "0.0005")
    assert rc == 0
    info = json.loads(out)
    man = json.loads((sample_dir() / "manifest.json").read_text())
    ref = next(e for e in man["times"] if e["time_s"] == 0.0005)
    assert info["format"] == "openfoam" and info["time_s"] == 0.0005
    assert info["n_parcels"] == ref["parcels"]
    assert info["d32_m"] == pytest.approx(ref["openfoam_log"]["d32_m"], rel=1e-7)
    assert info["pen99_m"] == pytest.approx(ref["pen99_axial_m"], rel=1e-7)
    assert info["spray_axis"] == [0.0, -1.0, 0.0]


def test_info_text_and_vtk(capsys):
    rc, out, _ = run(capsys, "info", str(sample_dir() / "VTK"))
    assert rc == 0 and "vtk" in out and "d32_m" in out
    # the foamToVTK export of the sample's latest time against the sample's manifest (sprayFoam's
    # log): the parcel count exactly, D32 to the 6 digits printed
    shown = {k.strip(): v.strip() for k, v in (line.split(":", 1) for line in out.splitlines())}
    ref = max(json.loads((sample_dir() / "manifest.json").read_text())["times"], key=lambda e: e["time_s"])
    assert shown["times"].startswith("3 ") and shown["snapshot"].startswith(f"t = {ref['time_s']:g} s")
    assert int(shown["n_parcels"]) == ref["parcels"]
    assert float(shown["d32_m"]) == pytest.approx(ref["openfoam_log"]["d32_m"], rel=1e-5)


def test_penetration_rows(capsys):
    rc, out, _ = run(capsys, "penetration", str(sample_case_path()), "--json", "--fraction", "0.95")
    assert rc == 0
    rows = json.loads(out)
    man = json.loads((sample_dir() / "manifest.json").read_text())
    assert [r["time_s"] for r in rows] == [e["time_s"] for e in man["times"]]
    for r, e in zip(rows, man["times"]):
        assert r["pen95_m"] == pytest.approx(e["pen95_axial_m"], rel=1e-7)
        assert {"plv_pen_0.0002_m", "plv_pen_0.002_m", "liquid_mass_kg", "n_parcels"} <= set(r)
    rc, out, _ = run(capsys, "penetration", str(sample_case_path()))
    assert rc == 0 and "pen99_m" in out.splitlines()[0] and len(out.splitlines()) == 1 + len(rows)


def test_errors_exit_2(capsys, tmp_path):
    rc, _, err = run(capsys, "info", str(tmp_path / "nope"))
    assert rc == 2 and "no such file" in err
    rc, _, err = run(capsys, "penetration", str(sample_case_path()), "--fraction", "1.5")
    assert rc == 2 and "fraction" in err
    rc, _, err = run(capsys, "info", str(sample_case_path()), "--time", "0.123")
    assert rc == 2 and "does not exist" in err
    # an infinite time used to name a snapshot's field as 'not finite'
    rc, _, err = run(capsys, "info", str(sample_case_path()), "--time", "inf")
    assert rc == 2 and "argument --time" in err and "finite number >= 0" in err


def test_penetration_label_keeps_the_fraction(capsys):
    # 0.999999999 used to be labelled pen100_m, like --fraction 1
    rc, out, _ = run(capsys, "penetration", str(sample_case_path()), "--json", "--fraction", "0.999999999")
    assert rc == 0 and "pen99p9999999_m" in json.loads(out)[0]
    # its value lies between the 99 % penetration and the farthest parcel of the sample's manifest
    man = json.loads((sample_dir() / "manifest.json").read_text())["times"]
    for r, e in zip(json.loads(out), man, strict=True):
        assert e["pen99_axial_m"] < r["pen99p9999999_m"] <= e["max_axial_m"] * (1 + 1e-9), r


def _strict(text):
    """json.loads that refuses NaN / Infinity (what jq or JavaScript's JSON.parse do)."""
    def refuse(name):
        raise ValueError(f"not standard JSON: {name}")

    return json.loads(text, parse_constant=refuse)


def test_json_output_is_standard_json_without_nan(capsys, tmp_path):
    # a header-only CSV used to give "d32_m": NaN; a threshold the spray never reaches "NaN"
    empty = tmp_path / "empty.csv"
    empty.write_text("x,y,z,d,nParticle\n")
    rc, out, _ = run(capsys, "info", str(empty), "--json")
    assert rc == 0
    info = _strict(out)
    assert info["n_parcels"] == 0 and info["d32_m"] is None and info["d_max_m"] is None
    rc, out, _ = run(capsys, "penetration", str(empty), "--json")
    assert rc == 0 and _strict(out)[0]["pen99_m"] is None
    one = tmp_path / "one.csv"  # a single 10 um parcel: far below either PLV threshold
    one.write_text("x,y,z,d,nParticle\n0,0,0.001,1e-5,1\n")
    rc, out, _ = run(capsys, "penetration", str(one), "--json", "--origin", "0,0,0", "--axis", "0,0,1")
    assert rc == 0
    row = _strict(out)[0]
    assert row["pen99_m"] == pytest.approx(0.001)
    assert row["plv_pen_0.0002_m"] is None and row["plv_pen_0.002_m"] is None
