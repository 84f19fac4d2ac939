"""`mitsuspray validate` / `demo`: the study's files from one command, bad input refused."""

import csv
import json
import os
from pathlib import Path

import pytest


from mitsuspray.cli import main  # noqa: E402
from mitsuspray.io import sample_dir


def _small_scene_path():
    from mitsuspray import scene

    return str(scene.scenes_dir() / "small_test.toml")


def test_validate_on_bundled_sample(tmp_path, capsys):
    from mitsuspray.io import sample_case_path

    out = tmp_path / "val"
    rc = main(["validate", str(sample_case_path()), "--out", str(out), "--scene", _small_scene_path(),
               "--times", "0.00025,0.0005", "--spp", "4", "--quick-spp", "2",
               "--set", "camera.field_of_view_mm=96"])
    assert rc == 0
    for name in ("report.md", "results.csv", "regions.csv", "penetration.png", "images.png",
                 "pareto.png", "headline.png"):
        assert (out / name).stat().st_size > 0, name
    rows = list(csv.DictReader((out / "results.csv").open()))
    models = ["raw_mass99", "raw", "eq12", "incoherent", "incoherent_fwd", "incoherent_ms", "render_ss",
              "render_quick", "render", "eq12_n", "dbi", "raw_plv"]
    assert [r["model"] for r in rows] == models * 2
    assert {"time_s", "model", "penetration_m", "cone_angle_deg", "seconds"} <= set(rows[0])
    assert sorted({float(r["time_s"]) for r in rows}) == [0.00025, 0.0005]
    # References: the sample's manifest (its helper script / sprayFoam): the raw-CFD 99 % mass
    # penetration exactly, and no image tip beyond the farthest parcel by more than the
    # 1 px splat + 4.9 px blur to 5 % + 0.5 px crossing (pixels of 96 mm / 64 = 1.5 mm here).
    man = {e["time_s"]: e for e in json.loads((sample_dir() / "manifest.json").read_text())["times"]}
    for r in rows:
        t, pen = float(r["time_s"]), float(r["penetration_m"])
        if r["model"] == "raw_mass99":
            assert pen == pytest.approx(man[t]["pen99_axial_m"], rel=1e-7)
        else:
            assert 0 < pen <= man[t]["max_axial_m"] + 6.4 * 1.5e-3, r["model"]
    # Every model's deviation is against the render of the same snapshot, recomputed here
    # from the CSV's own penetration columns.
    for t in {r["time_s"] for r in rows}:
        at_t = {r["model"]: float(r["penetration_m"]) for r in rows if r["time_s"] == t}
        for r in (r for r in rows if r["time_s"] == t):
            want = (at_t[r["model"]] - at_t["render"]) / at_t["render"]
            assert float(r["penetration_dev"]) == pytest.approx(want, rel=1e-9, abs=1e-12), r["model"]
    # DBI (small_test's [backlight]): the liquid lengths per snapshot in dbi.csv and the report,
    # the raw-CFD PLV one equal to the raw_plv row (same render_dbi call); the liquid lengths
    # are not ranked against the render and not in the speed/error table.
    dbi_rows = list(csv.DictReader((out / "dbi.csv").open()))
    assert [float(r["time_s"]) for r in dbi_rows] == [0.00025, 0.0005]
    for d in dbi_rows:
        at = {r["model"]: float(r["penetration_m"]) for r in rows if float(r["time_s"]) == float(d["time_s"])}
        assert float(d["raw_plv_ll_0.0002_mm"]) == pytest.approx(at["raw_plv"] * 1e3, rel=1e-9)
        assert float(d["dbi_ll_0.0002_mm"]) == pytest.approx(at["dbi"] * 1e3, rel=1e-9)
        assert float(d["mie_penetration_mm"]) == pytest.approx(at["render"] * 1e3, rel=1e-9)
        assert float(d["dbi_ll_0.002_mm"]) <= float(d["dbi_ll_0.0002_mm"])  # the higher threshold is reached sooner
    text = (out / "report.md").read_text()
    assert "## ECN liquid length from the back-lit (DBI) view" in text and "![dbi](dbi.png)" in text
    assert (out / "dbi.png").stat().st_size > 0
    speed = text.split("## Speed against error")[1].split("##")[0]
    ranking = text.split("**Penetration:**")[1].split("\n")[0]
    assert "`dbi`" not in speed and "`raw_plv`" not in speed and "`raw_plv`" not in ranking
    assert "## Findings" in text and "closest to the converged render" in text
    assert "images.png" in text and "pareto.png" in text
    assert "mitsuspray validate " in text and "--spp 4 --quick-spp 2" in text  # reproducible command
    printed = capsys.readouterr().out
    assert "report:" in printed and "reference seed-to-seed: NRMSE" in printed
    assert not list(out.glob(".*.tmp"))


def test_validate_bad_input(tmp_path, capsys):
    empty = tmp_path / "empty_case"
    empty.mkdir()
    assert main(["validate", str(empty), "--out", str(tmp_path / "o")]) == 2
    assert "error" in capsys.readouterr().err
    from mitsuspray.io import sample_case_path

    assert main(["validate", str(sample_case_path()), "--out", str(tmp_path / "o2"),
                 "--set", "no_equals_sign"]) == 2
    assert "KEY=VALUE" in capsys.readouterr().err
    assert main(["validate", str(sample_case_path()), "--out", str(tmp_path / "o3"),
                 "--times", "0.0123", "--models", "raw"]) == 2
    assert "no snapshot at t = 0.0123" in capsys.readouterr().err
    assert main(["validate", str(sample_case_path()), "--out", str(tmp_path / "o4"),
                 "--models", "raw,mie"]) == 2
    assert "unknown model" in capsys.readouterr().err


def test_validate_case_without_snapshots_is_an_error(tmp_path):
    from mitsuspray.report import ValidationError, validate

    class NoTimes:
        times = []
        path = "no-times-case"

        def snapshot(self, t):
            raise AssertionError("never called")

    with pytest.raises(ValidationError, match="no snapshots"):
        validate(NoTimes(), tmp_path / "x")


def test_batch_takes_render_ss_and_refuses_the_removed_render_ms(tmp_path):
    """batch's planner accepts the single-scattering render; the removed opt-in name is an
    error naming it (validate and run_snapshot: tests/test_pipeline.py)."""
    from mitsuspray import batch
    from mitsuspray.io import sample_case_path

    tasks, errors = batch.plan_tasks([sample_case_path()], models=["render_ss"], times=[0.0005])
    assert not errors and [t.models for t in tasks] == [("render_ss",)]
    with pytest.raises(batch.BatchError, match="render_ms"):
        batch.plan_tasks([sample_case_path()], models=["render_ms"], times=[0.0005])


def test_validate_rerun_into_the_same_folder_leaves_no_file_of_the_earlier_run(tmp_path):
    # a rerun with other models and times used to keep the first run's regions.csv,
    # pareto.png and snapshot images next to the new report, which still pointed to them
    from mitsuspray.io import sample_case_path

    out = tmp_path / "val"
    common = [str(sample_case_path()), "--out", str(out), "--scene", _small_scene_path(),
              "--spp", "2", "--quick-spp", "2", "--no-sensitivity"]
    assert main(["validate", *common, "--models", "raw,render", "--times", "0.0005"]) == 0
    assert (out / "regions.csv").is_file() and (out / "pareto.png").is_file()
    assert (out / "snapshots" / "t000500.0us" / "render.npy").is_file()
    (out / "notes.txt").write_text("the user's own file")
    assert main(["validate", *common, "--models", "eq12", "--times", "0.00025"]) == 0
    assert not (out / "regions.csv").exists() and not (out / "pareto.png").exists()
    assert sorted(p.name for p in (out / "snapshots").iterdir()) == ["t000250.0us"]
    assert (out / "notes.txt").read_text() == "the user's own file"
    rows = list(csv.DictReader((out / "results.csv").open()))
    assert [(r["model"], float(r["time_s"])) for r in rows] == [("eq12", 0.00025)]


def _failing_model(name):
    """A model whose run raises a ValueError (the pipeline turns it into an error row), as
    the DBI row does for a scene with the diffuser inside the grid."""
    from mitsuspray import models

    def run(cloud, geometry, ctx):
        raise ValueError(f"{name}: the back-light diffuser lies inside the voxel grid\n(test)")

    return models.register(models.ModelSpec(name, run, models.RELATIVE, "shortcut", name,
                                            "always fails (test model)"))


@pytest.fixture
def failing_models():
    from mitsuspray import models

    names = ("fails_a", "fails_b")
    for n in names:
        _failing_model(n)
    try:
        yield names
    finally:
        for n in names:
            models.unregister(n)


def _results(out):
    return [(r["model"], r["flag"][:6]) for r in csv.DictReader((out / "results.csv").open())]


def test_failed_models_are_reported_and_all_failed_is_an_error(tmp_path, capsys, failing_models):
    # every requested model failing used to exit 0 with nothing on stderr
    from mitsuspray.io import sample_case_path

    out = tmp_path / "val"
    common = [str(sample_case_path()), "--out", str(out), "--scene", _small_scene_path(),
              "--times", "0.00025,0.0005", "--no-sensitivity"]
    assert main(["validate", *common, "--models", "raw,fails_a"]) == 0
    err = capsys.readouterr().err.strip().splitlines()
    assert err == ["mitsuspray validate: warning: model fails_a failed on 2 of 2 snapshot(s) (its row "
                   "in results.csv is empty): t = 0.00025 s: ValueError: fails_a: the back-light "
                   "diffuser lies inside the voxel grid (test)"]
    first = _results(out)
    assert first == [("raw", ""), ("fails_a", "error:")] * 2
    report_text = (out / "report.md").read_text()
    rc = main(["validate", *common, "--models", "fails_a,fails_b"])
    cap = capsys.readouterr()
    assert rc == 2
    lines = cap.err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith(
        "mitsuspray validate: error: every model failed (fails_a, fails_b); fails_a at t = 0.00025 s: "
        "ValueError: fails_a: the back-light diffuser"), lines
    assert f"{out} is left as it was" in lines[0]
    # ... and the earlier run's report is still there, unchanged
    assert _results(out) == first and (out / "report.md").read_text() == report_text
    assert not list(out.glob(".*.tmp"))


def test_a_failing_rerun_keeps_the_earlier_outputs(tmp_path, monkeypatch):
    # validate used to delete the previous report first, then fail: --out was left empty
    from mitsuspray import report
    from mitsuspray.io import sample_case_path

    out = tmp_path / "val"
    kw = {"times": [0.0005], "sensitivity_study": False}
    report.validate(sample_case_path(), out, _small_scene_path(), ("raw", "eq12"), **kw)
    before = {p.relative_to(out): p.read_bytes() for p in out.rglob("*") if p.is_file()}
    assert Path("results.csv") in before and Path("snapshots/t000500.0us/raw.npy") in before

    def crash(*a, **k):
        raise RuntimeError("disk full while drawing the figure")

    monkeypatch.setattr(report.validation, "figure_penetration", crash)
    with pytest.raises(RuntimeError, match="disk full"):
        report.validate(sample_case_path(), out, _small_scene_path(), ("raw",),
                        times=[0.00025], sensitivity_study=False)
    after = {p.relative_to(out): p.read_bytes() for p in out.rglob("*") if p.is_file()}
    assert after == before  # nothing removed, nothing of the failed run mixed in
    monkeypatch.undo()
    # a successful rerun replaces them (the files of the earlier run are gone), and the
    # report's paths point into --out, not into the staging folder
    rep = report.validate(sample_case_path(), out, _small_scene_path(), ("raw",),
                          times=[0.00025], sensitivity_study=False)
    assert rep.out_dir == out and rep.files["results"] == out / "results.csv"
    assert [r["model"] for r in csv.DictReader((out / "results.csv").open())] == ["raw"]
    assert sorted(p.name for p in (out / "snapshots").iterdir()) == ["t000250.0us"]
    assert not list(out.glob(".*"))


def test_a_killed_runs_staging_folder_is_removed_by_the_next_run(tmp_path):
    import subprocess
    import sys

    from mitsuspray import report
    from mitsuspray.io import sample_case_path

    out = tmp_path / "val"
    out.mkdir()
    dead = subprocess.Popen([sys.executable, "-c", "pass"])
    dead.wait()  # a pid that no longer runs
    stale = out / f".validate.{dead.pid}.0123abcd.tmp"
    (stale / "snapshots").mkdir(parents=True)
    (stale / "results.csv").write_text("half written")
    alive = out / f".validate.{os.getpid()}.89abcdef.tmp"  # a run still going on
    alive.mkdir()
    report.validate(sample_case_path(), out, _small_scene_path(), ("raw",), times=[0.0005],
                    sensitivity_study=False)
    assert not stale.exists() and alive.is_dir()


def test_validate_runs_a_model_that_needs_its_own_scene_alone(tmp_path, capsys):
    """--models dbi (it renders in a back-lit scene of its own, no side-scatter model beside it)
    was refused as "no models given"; alone it gives the same row as beside raw_plv."""
    from mitsuspray.io import sample_case_path

    rows = {}
    for name, models in (("alone", "dbi"), ("beside", "raw_plv,dbi")):
        out = tmp_path / name
        rc = main(["validate", str(sample_case_path()), "--out", str(out), "--scene", _small_scene_path(),
                   "--times", "0.00025", "--no-sensitivity", "--models", models, "--spp", "2"])
        assert rc == 0, capsys.readouterr().err
        rows[name] = {r["model"]: r for r in csv.DictReader((out / "results.csv").open())}
    assert list(rows["alone"]) == ["dbi"]
    assert rows["alone"]["dbi"]["penetration_m"] == rows["beside"]["dbi"]["penetration_m"]
    assert float(rows["alone"]["dbi"]["penetration_m"]) > 0 and rows["alone"]["dbi"]["spp"] == "2"


def test_validate_states_the_reference_seed_to_seed_floor(tmp_path, monkeypatch):
    """The reference is rendered a second time with another seed (same settings); the two are
    compared as every model is compared with the reference, and the report states the result."""
    import numpy as np

    from mitsuspray import analysis, engine, report, scene
    from mitsuspray.io import read_case, sample_case_path

    calls = []
    real = report.validation._pipeline.run_snapshot

    def spy(cloud, sc, models, **kw):
        calls.append((tuple(models), kw.get("seed"), kw.get("spp")))
        return real(cloud, sc, models, **kw)

    monkeypatch.setattr(report.validation._pipeline, "run_snapshot", spy)
    out = tmp_path / "val"
    report.validate(sample_case_path(), out, _small_scene_path(), ("raw", "render"), times=[0.0005],
                    spp=4, seed=7, sensitivity_study=False)
    second = 7 + 2**31
    assert calls == [(("raw", "render"), 7, 4), (("render",), second, 4)]  # one extra render, another seed
    rows = {r["model"]: r for r in csv.DictReader((out / "results.csv").open())}
    ref = rows["render"]
    assert int(ref["seed_to_seed_second_seed"]) == second
    assert rows["raw"]["seed_to_seed_nrmse"] == ""  # the floor is the reference's only
    # The reference compared with itself (what a model identical to it gets) is 0 / 1; the floor
    # is not: the second render's noise differs.
    assert float(ref["nrmse"]) == 0.0 and float(ref["ssim"]) == 1.0
    nrmse, ssim = float(ref["seed_to_seed_nrmse"]), float(ref["seed_to_seed_ssim"])
    noise = float(ref["seed_to_seed_pixel_noise_frac"])
    assert 0 < nrmse < 1 and 0 < ssim < 1 and 0 < noise < 1
    # ... and it is the first render (saved by the run) against the render with the second
    # seed and the same settings, made here directly by the engine
    first = np.load(out / "snapshots" / "t000500.0us" / "render.npy")
    cloud = read_case(sample_case_path()).snapshot(0.0005)
    other = engine.render_snapshot(cloud, scene.as_scene(_small_scene_path()), spp=4, seed=second).image
    assert not np.array_equal(first, other)
    errs = analysis.image_errors(other, first)
    assert nrmse == pytest.approx(errs["nrmse"], rel=1e-9) and ssim == pytest.approx(errs["ssim"], rel=1e-9)
    assert noise == pytest.approx(analysis.pixel_noise(first, other), rel=1e-9)
    text = (out / "report.md").read_text()
    line = next(x for x in text.splitlines() if x.startswith("**Reference seed-to-seed**"))
    assert f"NRMSE {nrmse:.3g}, SSIM {ssim:.4f}, per-pixel noise {100 * noise:.1f} %" in line
    assert "indistinguishable from the reference" in text.split("Columns:")[1]


def test_validate_without_the_reference_noise_renders_the_reference_once(tmp_path, monkeypatch, capsys):
    from mitsuspray import report
    from mitsuspray._checks import ArgumentError
    from mitsuspray.io import sample_case_path

    with pytest.raises(ArgumentError, match="reference_noise"):
        report.validate(sample_case_path(), tmp_path / "bad", reference_noise="no")
    calls = []
    real = report.validation._pipeline.run_snapshot

    def spy(cloud, sc, models, **kw):
        calls.append(tuple(models))
        return real(cloud, sc, models, **kw)

    monkeypatch.setattr(report.validation._pipeline, "run_snapshot", spy)
    out = tmp_path / "val"
    assert main(["validate", str(sample_case_path()), "--out", str(out), "--scene", _small_scene_path(),
                 "--models", "raw,render", "--times", "0.0005", "--spp", "2", "--no-sensitivity",
                 "--no-reference-noise"]) == 0
    assert calls == [("raw", "render")]
    rows = list(csv.DictReader((out / "results.csv").open()))
    assert not any(k.startswith("seed_to_seed") for k in rows[0])
    text = (out / "report.md").read_text()
    assert "**Reference seed-to-seed:** not measured in this run" in text
    assert "--no-reference-noise" in text.split("Generated by")[1].split("\n")[0]  # the command line
    assert "reference seed-to-seed" not in capsys.readouterr().out
