"""The model registry: one `register` call makes a model known to pipeline, validate, batch,
report and the CLI; bad declarations are refused."""

from __future__ import annotations

import csv

import numpy as np
import pytest
from scipy.ndimage import gaussian_filter

from mitsuspray import analysis, batch, models, pipeline, report
from mitsuspray.models import raw as RAW
from mitsuspray.cli import build_parser
from mitsuspray.io import read_case, sample_case_path
from mitsuspray.scene import load_scene, place, scenes_dir

TOY = "raw_blur"
BLUR_PX = 3.0


def _run_toy(cloud, geometry, ctx):
    """A toy model: the raw mass image blurred by a 3 px Gaussian (wider than the analysis
    blur, so its boundary differs from ``raw``'s)."""
    return gaussian_filter(RAW.raw_image(cloud, geometry), BLUR_PX), None


@pytest.fixture
def toy_model():
    spec = models.register(models.ModelSpec(
        TOY, _run_toy, models.RELATIVE, "shortcut", "raw, blurred 3 px",
        "the raw mass image blurred by a 3 px Gaussian (test model)",
        sets={"validate", "batch"}, color="tab:olive", marker="x", linestyle="-."))
    try:
        yield spec
    finally:
        models.unregister(TOY)


def _scene():
    return load_scene(scenes_dir() / "small_test.toml",
                      overrides={"camera.field_of_view_mm": 96})


def test_builtin_registry_matches_the_published_defaults():
    # The lists README and the CLI documented before the registry existed.
    assert models.names("pipeline") == ("raw_mass99", "raw", "eq12", "incoherent", "incoherent_fwd",
                                        "incoherent_ms", "render_ss", "render_quick", "render")
    assert models.names("validate") == models.names("pipeline") + ("eq12_n", "dbi", "raw_plv")
    assert models.names("demo") == models.names("validate")
    assert models.names("batch") == ("raw_mass99", "raw", "eq12", "incoherent", "incoherent_fwd", "incoherent_ms")
    assert models.reference() == "render"
    assert models.names(kind=models.ABSOLUTE) == ("incoherent", "incoherent_fwd", "incoherent_ms", "render_ss",
                                                  "render_quick", "render", "render_unbiased")
    assert models.names(kind=models.NO_IMAGE) == ("raw_mass99", "dbi", "raw_plv")
    assert set(models.names()) - set(models.names("pipeline")) == {"eq12_n", "dbi", "raw_plv", "render_unbiased"}


def test_bad_declarations_are_refused():
    run = _run_toy
    with pytest.raises(models.ModelError, match="already registered"):
        models.register(models.ModelSpec("raw", run, models.RELATIVE, "shortcut", "x", "x"))
    with pytest.raises(models.ModelError, match="already the reference"):
        models.register(models.ModelSpec("ref2", run, models.ABSOLUTE, "render", "x", "x",
                                         reference=True))
    with pytest.raises(models.ModelError, match="a replacement must be the reference too"):
        models.register(models.ModelSpec("render", run, models.ABSOLUTE, "render", "x", "x"), replace=True)
    assert models.reference() == "render" and models.get("render").run is not run
    with pytest.raises(models.ModelError, match="kind"):
        models.ModelSpec("k", run, "radiance", "shortcut", "x", "x")
    with pytest.raises(models.ModelError, match="family"):
        models.ModelSpec("k", run, models.RELATIVE, "magic", "x", "x")
    for bad in ("a,b", "a\nb", "..", "-x", "x" * 65, "a/b", " raw", ""):  # names files and CSV rows
        with pytest.raises(models.ModelError, match="name"):
            models.ModelSpec(bad, run, models.RELATIVE, "shortcut", "x", "x")
    with pytest.raises(models.ModelError, match="sets must be a set of set names"):
        models.ModelSpec("k", run, models.RELATIVE, "shortcut", "x", "x", sets="validate")  # not 8 letters
    with pytest.raises(models.ModelError, match=r"unknown default set\(s\) \['validte'\]"):
        models.ModelSpec("k", run, models.RELATIVE, "shortcut", "x", "x", sets={"validte"})
    with pytest.raises(models.ModelError, match="analysis"):
        models.ModelSpec("k", run, models.NO_IMAGE, "cfd", "x", "x")  # no image, but "mie"
    with pytest.raises(models.ModelError, match="callable"):
        models.ModelSpec("k", None, models.RELATIVE, "shortcut", "x", "x")
    with pytest.raises(models.ModelError, match="unknown model 'mie'.*raw_mass99"):
        models.get("mie")
    with pytest.raises(models.ModelError, match="not registered"):
        models.unregister("mie")
    assert "ref2" not in models.names() and "k" not in models.names()


def test_an_analysis_nobody_declared_is_refused(toy_model):
    from dataclasses import replace

    models.register(replace(toy_model, analysis="dbi_extinction"), replace=True)
    cloud = read_case(sample_case_path()).snapshot(0.0005)
    with pytest.raises(pipeline.PipelineError, match="dbi_extinction"):
        pipeline.run_snapshot(cloud, _scene(), ("raw", TOY))


def test_a_registered_model_reaches_validate_batch_report_and_cli(toy_model, tmp_path, monkeypatch):
    case = sample_case_path()
    t = 0.0005
    sc = _scene()

    # The CLI's defaults come from the registry.
    args = build_parser().parse_args(["validate", str(case), "--out", str(tmp_path / "x")])
    assert TOY in args.models.split(",")
    args = build_parser().parse_args(["batch", str(case), "--out", str(tmp_path / "x")])
    assert args.models.split(",") == list(models.names("batch")) and TOY in args.models

    # validate: its row in results.csv, its line in the report's tables and figure legends.
    legends = []
    real_savefig = report.figures._savefig

    def savefig_and_keep_legends(fig, path):
        legends.extend(t.get_text() for ax in fig.axes if ax.get_legend()
                       for t in ax.get_legend().get_texts())
        return real_savefig(fig, path)

    monkeypatch.setattr(report.figures, "_savefig", savefig_and_keep_legends)
    out = tmp_path / "val"
    report.validate(case, out, sc, ("raw", TOY, "render"), times=[t], spp=4,
                          sensitivity_study=False)
    rows = {r["model"]: r for r in csv.DictReader((out / "results.csv").open())}
    assert list(rows) == ["raw", TOY, "render"]
    # Its number is the analysis of its own image (computed here from the model's definition),
    # and differs from raw's, so a row mixed up with raw's would be caught.
    cloud = read_case(case).snapshot(t)
    geometry = place(sc, cloud)
    img = gaussian_filter(RAW.raw_image(cloud, geometry), BLUR_PX)
    m = analysis.analyse_image(img, analysis.ImageFrame.from_geometry(geometry),
                               smooth_px=analysis.DEFAULT_SMOOTH_PX)
    assert float(rows[TOY]["penetration_m"]) == pytest.approx(m.penetration_m, rel=1e-12)
    assert float(rows[TOY]["penetration_m"]) != float(rows["raw"]["penetration_m"])
    assert np.isfinite(float(rows[TOY]["nrmse"])) and rows[TOY]["nrmse_abs"] == "nan"  # relative
    text = (out / "report.md").read_text()
    assert f"| `{TOY}` | {toy_model.description} | all |" in text  # the model table
    assert f"| `{TOY}` |" in text.split("## Speed against error")[1]  # the summary table
    assert f"`{TOY}`" in text.split("## Findings")[1].split("##")[0]  # ranked in the findings
    assert toy_model.label in legends  # penetration/headline/pareto legends

    # batch: the default model list (the "batch" set) includes it; one row in the table.
    from distributed import Client

    with Client(processes=False, n_workers=1, threads_per_worker=1, dashboard_address=":0") as client:
        brep = batch.run_batch([case], tmp_path / "batch", scene=sc, times=[t], client=client,
                               progress=False)
    assert brep.ok, brep.rows
    brows = {r["model"]: r for r in brep.rows}
    assert set(brows) == set(models.names("batch"))
    assert brows[TOY]["penetration_m"] == pytest.approx(m.penetration_m, rel=1e-12)
    table = list(csv.DictReader((tmp_path / "batch" / "results.csv").open()))
    assert TOY in {r["model"] for r in table}


def test_unregistered_model_is_gone(toy_model):
    models.unregister(TOY)
    try:
        assert TOY not in models.names() and TOY not in models.names("validate")
        cloud = read_case(sample_case_path()).snapshot(0.0005)
        with pytest.raises(pipeline.PipelineError, match="unknown model"):
            pipeline.run_snapshot(cloud, _scene(), (TOY,))
        with pytest.raises(batch.BatchError, match="unknown model"):
            batch.plan_tasks([sample_case_path()], models=[TOY])
    finally:
        models.register(toy_model)  # the fixture unregisters it
