"""Hostile input: what mitsuspray promises when the input or the arguments are wrong.

The promises (README, "Reading your data"):

* every bad input gets a non-zero exit (CLI) or a ``ValueError`` (API) whose message names
  the file, the field, the scene key or the command-line argument -- never a traceback and
  never a silently wrong or stale number;
* nothing is written into an input folder;
* no output is left half-written (a render's EXR, PNG and JSON appear together or not at all).

Each test below is one hostile case, with the input as a fixture and the message fragment or
behaviour it must produce.
"""

from __future__ import annotations

import csv
import logging
import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import numpy as np
import pytest

from mitsuspray import _checks, batch, cli
from mitsuspray.optics import cache
from mitsuspray._files import atomic_paths
from mitsuspray.analysis.cfd import projected_liquid_volume
from mitsuspray.io import SnapshotReadError, read_case, read_snapshot, sample_case_path, sample_dir
from mitsuspray.parcels import ParcelCloud

from test_openfoam import ascii_scalar_file, header, make_cloud_dir, write  # tests/io/test_openfoam.py

SAMPLE_CSV = sample_dir() / "sprayCloud_0.001.csv"

SMALL_SCENE = """
name = "hostile"
[camera]
resolution = [32, 32]
field_of_view_mm = 76.8
[grid]
n_size_bins = 3
[optics]
n_mu = 2001
sub_diameters = 2
[integrator]
spp = 2
seed = 5
"""


def run(capsys, *argv):
    rc = cli.main([str(a) for a in argv])
    out, err = capsys.readouterr()
    return rc, out, err


def _scaled_csv(path: Path, columns: dict[int, float], rename: dict[int, str] | None = None,
                extra_rows: list[list[float]] | None = None) -> Path:
    """The bundled sample CSV with columns multiplied (unit mistakes) or renamed."""
    rows = list(csv.reader(open(SAMPLE_CSV)))
    head = rows[0]
    for i, name in (rename or {}).items():
        head[i] = name
    with open(path, "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(head)
        for r in rows[1:]:
            w.writerow([float(v) * columns.get(i, 1.0) for i, v in enumerate(r)])
        for r in extra_rows or []:
            w.writerow(r)
    return path


@pytest.fixture
def scene_file(tmp_path):
    p = tmp_path / "hostile.toml"
    p.write_text(SMALL_SCENE)
    return p


# ============================================================ 1-3: silent wrong or stale results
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


def test_batch_rerun_recomputes_a_snapshot_whose_input_changed(tmp_path, capsys):
    from test_batch import fake_pipeline, write_case

    case = write_case(tmp_path / "spray", times=(0.0005, 0.001))
    out = tmp_path / "out"
    kw = dict(models=["raw"], task_fn=fake_pipeline, processes=False, n_workers=1, progress=False)
    first = batch.run_batch([case], out, **kw)
    assert len(first.computed) == 2
    # rewrite the 1 ms snapshot's diameters (a rerun of the CFD, say): other sizes, masses
    dfile = case / "0.001" / "lagrangian" / "sprayCloud" / "d"
    d = read_snapshot(case, time=0.001).diameter
    rng = np.random.default_rng(3)
    import foam_writers as of

    dfile.write_bytes(of.format_field(d * rng.uniform(0.2, 3.0, d.size), "d"))
    again = batch.run_batch([case], out, **kw)
    assert [k for k in again.skipped] == ["spray/t0.0005/raw"]
    assert [k for k in again.computed] == ["spray/t0.001/raw"]
    row = next(r for r in batch.read_table(out) if r["time_s"] == 0.001)
    expected = fake_pipeline(read_snapshot(case, time=0.001), None, models=("raw",))["rows"][0]
    assert row["penetration_m"] == expected["penetration_m"]
    # reader options given on the command line are part of the fingerprint, stably
    names = {batch.plan.fn_name(cli.batch.case_opener({"units": {"d": "um"}})) for _ in range(2)}
    assert len(names) == 1
    name = names.pop()
    assert "'units'" in name and " at 0x" not in name
    # the rule is stated in --help
    rc, text, _ = run(capsys, "batch", "--help")
    assert rc == 0 and "size and modification time of every input file" in " ".join(text.split())


def test_table_in_micrometres_is_refused_with_a_units_hint(tmp_path, capsys):
    um = _scaled_csv(tmp_path / "um.csv", {3: 1e6})  # d in um
    rc, out, err = run(capsys, "info", um)
    assert rc == 2 and "field 'd' (diameter)" in err and "--units d=um" in err
    assert "--allow-implausible" in err
    # read with the right units: the same D32 as the SI export of the same parcels
    rc, out, err = run(capsys, "info", um, "--units", "d=um", "--json")
    assert rc == 0
    import json

    d32 = json.loads(out)["d32_m"]
    assert d32 == pytest.approx(read_snapshot(SAMPLE_CSV).d32, rel=1e-12)
    assert 1e-6 < d32 < 1e-4


def test_table_in_millimetres_and_renamed_columns(tmp_path, capsys):
    mm = _scaled_csv(tmp_path / "mm.csv", {0: 1e3, 1: 1e3, 2: 1e3}, rename={3: "diameter_m"})
    rc, _, err = run(capsys, "info", mm, "--columns", "d=diameter_m")
    assert rc == 2 and "field 'position'" in err and "--units length=mm" in err
    rc, out, err = run(capsys, "info", mm, "--columns", "d=diameter_m", "--units", "length=mm")
    assert rc == 0, err
    # a missing mapping names the column and how to map it
    rc, _, err = run(capsys, "info", mm, "--units", "length=mm")
    assert rc == 2 and "missing column 'd'" in err
    # --units on data that is SI by definition is refused, not ignored
    rc, _, err = run(capsys, "info", sample_case_path(), "--units", "d=um")
    assert rc == 2 and "apply to CSV/Parquet tables only" in err


def test_stray_parcel_far_away_refused_unless_allowed(tmp_path):
    p = _scaled_csv(tmp_path / "stray.csv", {}, extra_rows=[[0.0, -100.0, 0.0, 2e-5, 1.0, 0, 0, 0, 300, 700]])
    kw = dict(origin=(0, 0, 0), axis=(0, -1, 0))
    with pytest.raises(SnapshotReadError, match=r"parcel 5000 lies 100 m from the injector.*"
                                                r"1 of 5001 parcels lie that far \(stray parcels\?\)"):
        read_snapshot(p, **kw)
    assert len(read_snapshot(p, allow_implausible=True, **kw)) == 5001


def test_half_metre_droplet_refused_unless_allowed(tmp_path):
    p = _scaled_csv(tmp_path / "big.csv", {}, extra_rows=[[0.0, -0.01, 0.0, 0.5, 1.0, 0, 0, 0, 300, 700]])
    with pytest.raises(SnapshotReadError, match=r"largest value 0.5 m is above the plausible 5 mm"):
        read_snapshot(p)
    assert read_snapshot(p, allow_implausible=True).diameter.max() == 0.5
    with pytest.raises(SnapshotReadError, match=r"plausible 5 mm"):
        read_case(p).snapshot()


# ================================================================= 4-11: crashes with a traceback
def test_any_32_bit_seed_gives_valid_pass_seeds():
    top = 2**32 - 1
    seeds = [_checks.pass_seed(s, i) for s in (0, 4295, 123456789, top) for i in range(16)]
    assert all(0 <= v < 2**32 for v in seeds)
    assert len(set(seeds)) == len(seeds)  # distinct passes, distinct seeds
    assert _checks.pass_seed(7, 2) == 7 * 1000003 + 2  # small seeds render as before
    for bad in (-1, 2**32, 1.5):
        with pytest.raises(_checks.ArgumentError, match=r"seed must be"):
            _checks.check_seed(bad)


def test_render_with_a_large_seed_and_negative_seed_rejected(tmp_path, capsys, scene_file):
    out = tmp_path / "r.exr"
    rc, text, err = run(capsys, "render", sample_case_path(), "--time", "0.001", "--scene",
                        scene_file, "--out", out, "--seed", 2**32 - 1, "--no-progress")
    assert rc == 0, err
    assert f"seed {2**32 - 1}" in text and out.exists()
    for bad in ("-1", "4294967296"):
        rc, _, err = run(capsys, "render", sample_case_path(), "--scene", scene_file, "--out", out,
                         "--seed", bad)
        assert rc == 2 and "argument --seed" in err and "[0, 2**32)" in err
    rc, _, err = run(capsys, "validate", sample_case_path(), "--out", tmp_path / "v", "--seed", "-1")
    assert rc == 2 and "argument --seed" in err
    (tmp_path / "neg.toml").write_text(SMALL_SCENE.replace("seed = 5", "seed = -1"))
    rc, _, err = run(capsys, "render", sample_case_path(), "--scene", tmp_path / "neg.toml",
                     "--out", out)
    assert rc == 2 and "integrator" in err and "seed" in err


def test_stray_parcel_does_not_size_the_plv_image():
    cloud = read_snapshot(sample_case_path(), time=0.001)
    base = projected_liquid_volume(cloud)
    shapes = set()
    for far in (1.0, 100.0, 1e4):
        stray = ParcelCloud(
            position=np.vstack([cloud.position, cloud.origin + far * cloud.axis]),
            diameter=np.append(cloud.diameter, 20e-6), count=np.append(cloud.count, 1.0),
            origin=cloud.origin, axis=cloud.axis, source="stray")
        res = projected_liquid_volume(stray)
        shapes.add(res.image.shape)
        assert res.image.size < 2 * base.image.size  # not 1e4 m / 0.1 mm rows
        assert res.penetration_m == base.penetration_m  # the stray is left out
    assert len(shapes) == 1  # the cost does not depend on how far the stray is
    with pytest.raises(ValueError, match=r"exceeds 40000000 pixels; use a larger pixel_size_m"):
        projected_liquid_volume(cloud, pixel_size_m=1e-6)


def test_unusable_cache_warns_once_and_computes(tmp_path, caplog):
    blocker = tmp_path / "not_a_folder"
    blocker.write_text("a file where the cache folder should be")
    calls = []

    def compute():
        calls.append(1)
        return {"v": np.arange(3.0)}

    with cache.settings(enabled=True, root=blocker / "cache"), caplog.at_level(logging.WARNING):
        cache.clear_memory()
        a = cache.cached_arrays("hostile", {"k": 1}, compute)
        b = cache.cached_arrays("hostile", {"k": 2}, compute)
    np.testing.assert_array_equal(a["v"], [0, 1, 2])
    np.testing.assert_array_equal(b["v"], [0, 1, 2])
    assert len(calls) == 2
    warnings = [r for r in caplog.records if "computing without caching" in r.getMessage()]
    assert len(warnings) == 1 and str(blocker / "cache") in warnings[0].getMessage()


def test_unwritable_output_is_refused_before_any_work(tmp_path, capsys, scene_file, monkeypatch):
    blocker = tmp_path / "file"
    blocker.write_text("x")
    from mitsuspray import report
    from mitsuspray import engine as render

    def must_not_run(*a, **k):
        raise AssertionError("work started before the output was checked")

    monkeypatch.setattr(render, "render_snapshot", must_not_run)
    monkeypatch.setattr(report.validation, "_open_case", must_not_run)
    rc, _, err = run(capsys, "render", sample_case_path(), "--scene", scene_file,
                     "--out", blocker / "r.exr")
    assert rc == 2 and f"--out {blocker / 'r.exr'}: cannot write there, {blocker} is a file" in err
    rc, _, err = run(capsys, "validate", sample_case_path(), "--out", blocker / "v")
    assert rc == 2 and "--out" in err and "is a file" in err
    rc, _, err = run(capsys, "validate", sample_case_path(), "--out", "/dev/null")
    assert rc == 2 and "is not a regular file or directory" in err and "directory," not in err
    rc, _, err = run(capsys, "batch", sample_case_path(), "--out", blocker, "--no-progress")
    assert rc == 2 and "is a file, expected an output folder" in err
    with pytest.raises(_checks.OutputPathError, match=r"out_dir .*cannot create the folder, .* is a file"):
        batch.run_batch([sample_case_path()], blocker / "out", models=["raw"], progress=False)


@pytest.mark.skipif(not os.path.isdir("/proc/self"), reason="needs Linux /proc")
def test_output_on_a_file_system_that_refuses_writes_is_refused_before_any_work(capsys, scene_file,
                                                                                 monkeypatch):
    """/proc passes os.access for root (CI runs as root) but no folder can be made there: the
    check tries for real, so the render never starts."""
    from mitsuspray import report
    from mitsuspray import engine as render

    def must_not_run(*a, **k):
        raise AssertionError("work started before the output was checked")

    monkeypatch.setattr(render, "render_snapshot", must_not_run)
    monkeypatch.setattr(report.validation, "_open_case", must_not_run)
    rc, _, err = run(capsys, "render", sample_case_path(), "--scene", scene_file,
                     "--out", "/proc/mitsuspray-no/r.exr")
    assert rc == 2 and "--out /proc/mitsuspray-no/r.exr: cannot write there, /proc is not writable" in err
    rc, _, err = run(capsys, "validate", sample_case_path(), "--out", "/proc/mitsuspray-no")
    assert rc == 2 and "cannot create the folder, /proc is not writable" in err


def test_render_outputs_all_or_none(tmp_path, capsys, scene_file):
    target = tmp_path / "x.exr"
    target.mkdir()  # --out names a folder
    rc, _, err = run(capsys, "render", sample_case_path(), "--scene", scene_file, "--out", target)
    assert rc == 2 and "is a directory, expected a file" in err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["hostile.toml", "x.exr"]


def test_atomic_paths_rolls_back_when_a_rename_fails(tmp_path, monkeypatch):
    a, b = tmp_path / "a.exr", tmp_path / "a.json"
    real = os.replace

    def second_fails(src, dst):
        if str(dst) == str(b):
            raise OSError("disk full")
        return real(src, dst)

    monkeypatch.setattr(os, "replace", second_fails)
    with pytest.raises(OSError, match="disk full"):
        with atomic_paths(a, b) as (ta, tb):
            ta.write_text("exr")
            tb.write_text("json")
    assert list(tmp_path.iterdir()) == []  # neither file, no temporary left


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


def test_film_memory_checked_before_rendering(tmp_path, monkeypatch):
    from mitsuspray import engine as render
    from mitsuspray.scene import load_scene, with_overrides

    sc = with_overrides(load_scene(Path(__file__).parents[1] / "scenes" / "small_test.toml"),
                        {"camera.resolution": [16384, 16384]})
    monkeypatch.setattr(render.driver, "prepare", lambda *a, **k: pytest.fail("optics/voxels built first"))
    with pytest.raises(render.RenderError, match=r"16384x16384 pixel film needs about 16384 MiB.*"
                                                  r"grid.memory_limit_MB = 2048"):
        render.render_snapshot(read_snapshot(sample_case_path(), time=0.001), sc)


# ============================================================ 12-13: accepted nonsense, messages
@pytest.mark.parametrize("argv, fragment", [
    (["validate", "CASE", "--out", "OUT", "--spp", "0"], "argument --spp: expected an integer >= 1"),
    (["validate", "CASE", "--out", "OUT", "--quick-spp", "-3"], "argument --quick-spp"),
    (["validate", "CASE", "--out", "OUT", "--threshold", "-1"], "--threshold -1: an absolute threshold must be"),
    (["validate", "CASE", "--out", "OUT", "--threshold", "median"], "unknown threshold rule 'median'"),
    (["validate", "CASE", "--out", "OUT", "--fraction", "2"], "argument --fraction"),
    (["validate", "CASE", "--out", "OUT", "--smooth-px", "nan"], "argument --smooth-px"),
    # a 60 GiB allocation traceback once: bounded by the camera's image
    (["validate", "CASE", "--out", "OUT", "--smooth-px", "1e9"],
     "--smooth-px = 1e+09 px is a blur wider than the scene camera's image"),
    (["mie", "--m", "1.33", "--diameter-um", "2", "--angles-deg", ","], "argument --angles-deg"),
    (["mie", "--m", "1.33", "--diameter-um", "1e8"], "--diameter-um 1e+08 with --wavelength-nm 650"),
    (["render", "CASE", "--out", "OUT.exr", "--spp", "0"], "argument --spp"),
    (["batch", "CASE", "--out", "OUT", "--workers", "0"], "argument --workers"),
    (["penetration", "CASE", "--fraction", "0"], "argument --fraction"),
])
def test_nonsense_arguments_are_refused_up_front(tmp_path, capsys, argv, fragment):
    argv = [str(sample_case_path()) if a == "CASE" else str(tmp_path / "o") if a == "OUT"
            else str(tmp_path / "o.exr") if a == "OUT.exr" else a for a in argv]
    rc, out, err = run(capsys, *argv)
    assert rc == 2 and fragment in err and "done" not in out
    assert not (tmp_path / "o").exists()  # nothing was started


def test_api_refuses_bad_counts_rather_than_flagging_rows(tmp_path):
    from mitsuspray.pipeline import run_snapshot
    from mitsuspray.report import validate

    cloud = read_snapshot(sample_case_path(), time=0.001)
    with pytest.raises(ValueError, match=r"spp must be an integer >= 1, got 0"):
        run_snapshot(cloud, models=["raw"], spp=0, on_error="row")
    with pytest.raises(ValueError, match=r"quick_spp must be an integer >= 1, got -3"):
        validate(sample_case_path(), tmp_path / "v", quick_spp=-3)
    with pytest.raises(ValueError, match=r"absolute threshold must be a finite intensity > 0"):
        run_snapshot(cloud, models=["raw"], threshold=-1.0, on_error="row")
    assert not (tmp_path / "v").exists()


def test_garbage_scene_file_is_named(tmp_path, capsys):
    bad = tmp_path / "garbage.toml"
    bad.write_bytes(bytes(range(128, 256)) * 8)
    rc, _, err = run(capsys, "render", sample_case_path(), "--scene", bad, "--out", tmp_path / "r.exr")
    assert rc == 2 and f"{bad}: not a text file in UTF-8" in err


def test_size_parameter_error_names_the_data(tmp_path, capsys, scene_file):
    um = _scaled_csv(tmp_path / "um.csv", {3: 1e6})
    rc, _, err = run(capsys, "render", um, "--allow-implausible", "--scene", scene_file,
                     "--out", tmp_path / "r.exr", "--origin", "0,0,0", "--axis", "0,-1,0")
    assert rc == 2 and f"{um}: field 'd' (diameter)" in err and "size parameter" in err
    assert "um or mm read as m" in err


def test_cli_messages_name_options_not_api_keywords(tmp_path, capsys):
    p = tmp_path / "no_injector.csv"
    p.write_text("x,y,z,d,nParticle\n0,0,0.001,1e-5,10\n0,0,0.002,1e-5,10\n")
    rc, _, err = run(capsys, "penetration", p)
    assert rc == 2 and "--origin x,y,z" in err and "origin=(" not in err


def test_device_is_not_called_a_directory(capsys):
    rc, _, err = run(capsys, "info", "/dev/null")
    assert rc == 2 and "is neither a regular file nor a directory" in err


def test_sweep_collision_names_the_sweep(tmp_path):
    from test_batch import fake_pipeline, write_case

    case = write_case(tmp_path / "spray", times=(0.0005,))
    with pytest.raises(batch.BatchError, match=r"sweep points give the same label"):
        batch.run_batch([case], tmp_path / "out", models=["raw"], task_fn=fake_pipeline,
                        sweep={"threshold": [0.5, 0.5000000001]}, processes=False, n_workers=1,
                        progress=False)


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


def test_interrupted_batch_table_includes_every_done_marker(tmp_path):
    from test_batch import fake_pipeline, write_case

    case = write_case(tmp_path / "spray", times=(0.0005, 0.001))
    out = tmp_path / "out"
    kw = dict(models=["raw"], task_fn=fake_pipeline, processes=False, n_workers=1, progress=False)
    batch.run_batch([case], out, **kw)
    # a second batch is interrupted after the workers finished, before the client collected
    orig = batch.driver._run_pending

    def interrupted(client, pending, config, records, *a):
        for task in pending:
            batch.execute_task(task, config)  # the worker writes the done-marker
        raise KeyboardInterrupt

    import mitsuspray.batch.driver as mb

    (out / "tasks").rename(tmp_path / "old_tasks")  # forget the first run's markers
    mb._run_pending = interrupted
    try:
        with pytest.raises(KeyboardInterrupt):
            batch.run_batch([case], out, **kw)
    finally:
        mb._run_pending = orig
    rows = batch.read_table(out)
    assert sorted(r["time_s"] for r in rows) == [0.0005, 0.001]


CTRL_C_SCRIPT = textwrap.dedent("""
    import sys, time
    from pathlib import Path
    from mitsuspray import batch
    sys.path.insert(0, sys.argv[3])
    from test_batch import write_case
    case = write_case(Path(sys.argv[1]) / "spray", times=(0.0005,))
    batch.run_batch([case], Path(sys.argv[1]) / "out", models=["raw"],
                    task_fn="test_hostile:_slow_task", n_workers=1, progress=False)
""")


def _slow_task(cloud, scene, models=()):
    Path(cloud.source).parents[3].joinpath("started").write_text("1")
    time.sleep(60)
    return {"rows": []}


def _sigint_ignored() -> bool:
    return signal.getsignal(signal.SIGINT) == signal.SIG_IGN


def test_local_workers_leave_ctrl_c_to_the_client():
    # A terminal's Ctrl-C reaches the whole process group; workers that took it printed
    # tracebacks (while starting, or mid-task) before the client's clean "interrupted".
    before = signal.getsignal(signal.SIGINT)
    with batch.dask_client(n_workers=1) as client:
        assert signal.getsignal(signal.SIGINT) is before  # this process still takes Ctrl-C
        assert list(client.run(_sigint_ignored).values()) == [True]


@pytest.mark.slow
def test_ctrl_c_stops_a_batch_without_worker_tracebacks(tmp_path):
    env = dict(os.environ, PYTHONPATH=str(Path(__file__).parent))
    proc = subprocess.Popen([sys.executable, "-c", CTRL_C_SCRIPT, str(tmp_path), "", str(Path(__file__).parent)],
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                            start_new_session=True, env=env)
    try:
        t0 = time.monotonic()
        while not (tmp_path / "started").exists():
            assert proc.poll() is None, proc.communicate()[0]
            assert time.monotonic() - t0 < 120, "the task never started"
            time.sleep(0.2)
        os.killpg(proc.pid, signal.SIGINT)  # as a terminal's Ctrl-C: the whole process group
        out, _ = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
    assert "Dask Worker process" not in out and "nanny.py" not in out, out
    assert "batch interrupted" in out


def test_frames_temporary_of_a_killed_render_is_removed_by_the_next_run(tmp_path):
    # A SIGKILL during `render --frames` left a hidden .<dir>.<pid>.<hex>.tmp folder (38 MB)
    # beside the frames folder that later runs never removed.
    script = textwrap.dedent(f"""
        import sys, time
        import numpy as np
        from mitsuspray import scene as S
        from mitsuspray import engine as render
        from mitsuspray.instrument import sensor as Z
        sc = S.load_scene(S.scenes_dir() / "small_test.toml")
        geom = S.place(sc, None, origin=(0, 0, 0), axis=(0, -1, 0))
        img = np.zeros(geom.image_shape)
        img[10:30, 30:34] = 5e-4
        res = render.RenderResult(image=img, seconds=0, spp=1, seed=0,
                                  metadata={{"snapshot": {{"time_s": 0.0005}}}}, geometry=geom)
        real = Z.write_tiff_frames
        def slow(path, *a, **k):
            real(path, *a, **k)
            print("wrote", path, flush=True)
            time.sleep(120)  # killed here, with frame_0000.tif in the temporary folder
        Z.write_tiff_frames = slow
        Z.write_camera_frames(res, sc, {str(tmp_path / "shot_frames")!r}, 3)
    """)
    proc = subprocess.Popen([sys.executable, "-c", script], stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, text=True)
    try:
        line = proc.stdout.readline()
        assert line.startswith("wrote"), line + proc.stdout.read()[-2000:]
    finally:
        proc.kill()
        proc.wait()
    (stale,) = [p for p in tmp_path.iterdir() if p.name.startswith(".shot_frames.")]
    assert stale.name == f".shot_frames.{proc.pid}.{stale.name.split('.')[-2]}.tmp"
    assert (stale / "frame_0000.tif").is_file()
    running = tmp_path / f".shot_frames.{os.getpid()}.0123abcd.tmp"  # a run still writing
    running.mkdir()
    other = tmp_path / f".other_frames.{proc.pid}.0123abcd.tmp"  # not this folder's
    other.mkdir()

    from mitsuspray import engine as render
    from mitsuspray.instrument import sensor
    from mitsuspray import scene as S

    sc = S.load_scene(S.scenes_dir() / "small_test.toml")
    geom = S.place(sc, None, origin=(0, 0, 0), axis=(0, -1, 0))
    img = np.zeros(geom.image_shape)
    img[10:30, 30:34] = 5e-4
    res = render.RenderResult(image=img, seconds=0, spp=1, seed=0,
                              metadata={"snapshot": {"time_s": 0.0005}}, geometry=geom)
    sensor.write_camera_frames(res, sc, tmp_path / "shot_frames", 2)
    assert not stale.exists()
    assert running.is_dir() and other.is_dir()
    assert sorted(p.name for p in (tmp_path / "shot_frames").glob("frame_*.tif")) == [
        "frame_0000.tif", "frame_0001.tif"]


def test_outputs_inside_an_input_case_are_refused(tmp_path, capsys):
    # README: "Nothing is ever written into an input folder"; `validate --out case/0.002`
    # created a folder that looks like a time step, render and compare wrote there too.
    import shutil

    case = tmp_path / "case"
    shutil.copytree(sample_case_path(), case)
    frames = tmp_path / "shots"
    frames.mkdir()
    before = sorted(str(p.relative_to(case)) for p in case.rglob("*"))
    runs = [
        (["validate", str(case), "--out", str(case / "0.002"), "--models", "raw"], "--out", case / "0.002"),
        (["validate", str(case / "0.0005"), "--out", str(case / "0.0005" / "v"), "--models", "raw"],
         "--out", case / "0.0005" / "v"),
        (["render", str(case), "--time", "0.0005", "--out", str(case / "r.exr")], "--out", case / "r.exr"),
        (["render", str(case / "0.0005"), "--out", str(tmp_path / "r.exr"), "--frames", "2",
          "--frames-dir", str(case / "frames")], "--frames-dir", case / "frames"),
        (["compare", str(case), "--images", str(frames / "s_<time_us>us.tif"), "--pixel-size-mm", "0.1",
          "--injector-px", "0,32", "--out", str(case / "constant" / "cmp")], "--out", case / "constant" / "cmp"),
    ]
    for argv, option, target in runs:
        assert cli.main(argv) == 2, argv
        err = capsys.readouterr().err.strip().splitlines()
        assert err == [f"mitsuspray {argv[0]}: error: {option} {target}: is inside the input case "
                       f"{case}; nothing is written into an input folder, choose a place outside it"], argv
    assert sorted(str(p.relative_to(case)) for p in case.rglob("*")) == before
    assert not (tmp_path / "r.exr").exists()


def test_compare_bad_models_exit_cleanly_under_an_address_space_limit(tmp_path):
    # `compare --models nonexistent` under `ulimit -v` printed the right error, then aborted in
    # 3 of 32 runs ("terminate called without an active exception", rc 134): the model names
    # were checked only after the frames and a snapshot had been read, so the snapshot
    # reader's native (Arrow) threads were still starting at exit. Now a bad argument exits
    # before anything is read: even an all-dark shot, which reading would refuse, is not read.
    import resource

    from mitsuspray.instrument.frames import write_tiff_frames

    shot = tmp_path / "dark_0500us.tif"
    write_tiff_frames(shot, np.full((1, 64, 64), 20, np.uint16), bit_depth=12)

    def limit():
        resource.setrlimit(resource.RLIMIT_AS, (3 * 2**30, 3 * 2**30))

    argv = [sys.executable, "-m", "mitsuspray.cli", "compare", str(sample_case_path()),
            "--images", str(shot), "--time", "0.0005", "--pixel-size-mm", "0.1",
            "--injector-px", "0,32", "--out", str(tmp_path / "out"), "--models", "raw,nonexistent"]
    env = dict(os.environ, PYTHONPATH=os.pathsep.join(
        [str(Path(__file__).resolve().parents[1]), os.environ.get("PYTHONPATH", "")]))
    for _ in range(6):
        p = subprocess.run(argv, capture_output=True, text=True, preexec_fn=limit, env=env, timeout=120)
        assert (p.returncode, p.stdout) == (2, ""), p.stderr[-2000:]
        assert p.stderr.splitlines() == [
            "mitsuspray compare: error: --models: unknown model(s) ['nonexistent']; choose from "
            + repr(tuple(_models_names()))], p.stderr[-2000:]
    assert not (tmp_path / "out").exists()


def _models_names():
    from mitsuspray import models

    return models.names()
