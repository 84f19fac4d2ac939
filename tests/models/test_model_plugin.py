"""A new model is one new file: written into tmp_path, loaded from there, and then run by the
pipeline, validate's report and the CLI without any edit in the package."""

from __future__ import annotations

import csv
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest

from mitsuspray import io, models, pipeline
from mitsuspray._plugins import PluginError
from mitsuspray.scene import load_scene

ROOT = Path(__file__).resolve().parents[2]
SMALL_SCENE = ROOT / "scenes" / "small_test.toml"
SAMPLE = io.sample_case_path()

#: The plugin: the raw mass image, doubled, and a report table of its own.
PLUGIN = textwrap.dedent('''
    """A toy model: twice the raw mass image (a relative image, so its boundary is raw's)."""
    from mitsuspray import models
    from mitsuspray.models.raw import raw_image

    def _run(cloud, geometry, ctx):
        return 2.0 * raw_image(cloud, geometry), None

    models.register(models.ModelSpec(
        "{name}", _run, models.RELATIVE, "shortcut", "raw, doubled", "twice the liquid mass per pixel",
        sets={{"validate"}}, color="tab:olive", marker="x", order=25))
''')


@pytest.fixture
def plugin_file(tmp_path):
    name = "raw_doubled_" + os.urandom(3).hex()  # unique: the registry is per process
    path = tmp_path / "raw_doubled.py"
    path.write_text(PLUGIN.format(name=name))
    yield name, path
    if models.is_registered(name):
        models.unregister(name)


def test_a_model_file_registers_and_the_pipeline_runs_it(plugin_file):
    name, path = plugin_file
    assert not models.is_registered(name)
    models.load_model_file(path)
    spec = models.get(name)
    assert spec.kind == models.RELATIVE and "validate" in spec.sets
    assert models.names().index(name) == models.names().index("raw") + 1  # order 25: after raw (20)
    case = io.read_case(SAMPLE)
    res = pipeline.run_snapshot(case.snapshot(case.times[0]), load_scene(SMALL_SCENE), ("raw", name),
                                save_images=False)
    raw, doubled = res.images["raw"], res.images[name]
    np.testing.assert_allclose(doubled, 2.0 * raw)  # the plugin's own definition
    # a relative image: the boundary (fraction of its maximum) is the raw image's
    assert res.row(name)["penetration_m"] == pytest.approx(res.row("raw")["penetration_m"], rel=1e-12)
    assert res.row(name)["model"] == name


def test_the_same_file_is_loaded_once(plugin_file):
    _, path = plugin_file
    first = models.load_model_file(path)
    assert models.load_model_file(path) is first  # a second load would raise "already registered"


def test_a_bad_model_file_is_one_line_naming_it(tmp_path):
    bad = tmp_path / "broken_model.py"
    bad.write_text("import mitsuspray.models\nraise RuntimeError('oops')\n")
    with pytest.raises(PluginError, match=r"broken_model\.py: RuntimeError: oops"):
        models.load_model_file(bad)
    with pytest.raises(PluginError, match=r"missing\.py: no such file"):
        models.load_model_file(tmp_path / "missing.py")
    (tmp_path / "notes.txt").write_text("x = 1\n")
    with pytest.raises(PluginError, match=r"notes\.txt: not a Python"):
        models.load_model_file(tmp_path / "notes.txt")


def test_validate_reports_a_plugin_model_named_in_the_environment(plugin_file, tmp_path):
    """A fresh process with MITSUSPRAY_PLUGINS: validate runs the model and its rows, CSV and
    report name it; the CLI's --models help lists it."""
    name, path = plugin_file
    env = dict(os.environ, MITSUSPRAY_PLUGINS=str(path))
    out = tmp_path / "v"
    cmd = [sys.executable, "-m", "mitsuspray.cli", "validate", str(SAMPLE), "--out", str(out),
           "--scene", str(SMALL_SCENE), "--models", f"raw,{name}", "--times", "0.00025",
           "--no-sensitivity"]
    proc = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr
    rows = {r["model"]: r for r in csv.DictReader((out / "results.csv").open())}
    assert set(rows) == {"raw", name}
    assert float(rows[name]["penetration_m"]) == pytest.approx(float(rows["raw"]["penetration_m"]), rel=1e-12)
    assert (out / "snapshots" / "t000250.0us" / f"{name}.npy").is_file()
    np.testing.assert_allclose(np.load(out / "snapshots" / "t000250.0us" / f"{name}.npy"),
                               2.0 * np.load(out / "snapshots" / "t000250.0us" / "raw.npy"))
    report = (out / "report.md").read_text()
    assert f"| `{name}` | twice the liquid mass per pixel |" in report  # the spec's description
    helped = subprocess.run([sys.executable, "-m", "mitsuspray.cli", "validate", "--help"], env=env,
                            capture_output=True, text=True, timeout=120)
    assert name in "".join(helped.stdout.split())  # argparse wraps the help inside the name


def test_a_bad_plugin_named_in_the_environment_is_one_line_from_the_cli(tmp_path):
    bad = tmp_path / "typo_model.py"
    bad.write_text("from mitsuspray import models\nmodels.register(models.ModelSpec('x'))\n")
    env = dict(os.environ, MITSUSPRAY_PLUGINS=str(bad))
    proc = subprocess.run([sys.executable, "-m", "mitsuspray.cli", "validate", "--help"], env=env,
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and "typo_model.py: TypeError" in lines[0] and "Traceback" not in proc.stderr


def _image(cloud, geometry):
    from mitsuspray.models.raw import raw_image

    return raw_image(cloud, geometry)


BAD_RUNS = {
    "returns None": (models.RELATIVE, lambda c, g, x: None, "returned NoneType, not (image, spp)"),
    "raises a bug": (models.RELATIVE, lambda c, g, x: 1 / 0, "failed: ZeroDivisionError: division by zero"),
    "a list image": (models.RELATIVE, lambda c, g, x: (_image(c, g).tolist(), None), "image is list"),
    "a complex image": (models.RELATIVE, lambda c, g, x: (_image(c, g).astype(complex), None), "complex128"),
    "a negative image": (models.RELATIVE, lambda c, g, x: (-_image(c, g) - 1.0, None), "negative pixel"),
    "a 3-D image": (models.RELATIVE, lambda c, g, x: (np.stack([_image(c, g)] * 3, -1), None), "image shape"),
    "a NaN image": (models.RELATIVE, lambda c, g, x: (_image(c, g) * np.nan, None), "non-finite pixel"),
    "a string spp": (models.RELATIVE, lambda c, g, x: (_image(c, g), "abc"), "spp = 'abc'"),
    "three values": (models.RELATIVE, lambda c, g, x: (_image(c, g), None, 1), "returned tuple of 3"),
    "no dict": (models.NO_IMAGE, lambda c, g, x: [1, 2], "returned list, not a dict"),
    "another model's row": (models.NO_IMAGE, lambda c, g, x: {"model": "raw", "time_s": 99.0},
                            "row keys ['model', 'time_s'] are not its to set"),
    "a negative penetration": (models.NO_IMAGE, lambda c, g, x: {"penetration_m": -1.0}, "penetration_m = -1.0"),
    "a cone of 500 deg": (models.NO_IMAGE, lambda c, g, x: {"cone_angle_deg": 500.0}, "cone_angle_deg = 500.0"),
}


@pytest.mark.parametrize("case", sorted(BAD_RUNS))
def test_what_a_model_returns_is_checked_and_its_errors_name_it(case):
    """A model (here registered in-process, as a plugin file would) that returns the wrong thing
    or raises anything is one ModelError naming it -- a row with the error under on_error="row" --
    never a traceback from deep in the pipeline or a silently wrong row."""
    kind, run, why = BAD_RUNS[case]
    name = "bad_" + os.urandom(3).hex()
    models.register(models.ModelSpec(name, run, kind, "shortcut", name, "a model that misbehaves",
                                     analysis=None if kind == models.NO_IMAGE else "mie"))
    try:
        case_ = io.read_case(SAMPLE)
        cloud, sc = case_.snapshot(case_.times[0]), load_scene(SMALL_SCENE)
        with pytest.raises(models.ModelError, match=f"model '{name}'") as err:
            pipeline.run_snapshot(cloud, sc, ("raw", name), save_images=False)
        assert why in str(err.value)
        res = pipeline.run_snapshot(cloud, sc, ("raw", name), save_images=False, on_error="row")
        assert [r["model"] for r in res.rows] == ["raw", name]  # no row but its own
        assert res.row(name)["flag"].startswith(f"error: ModelError: model '{name}'")
        assert name not in res.images
    finally:
        models.unregister(name)


def test_a_plugin_that_exits_or_is_no_file_is_a_plugin_error(tmp_path):
    quitter = tmp_path / "quitter.py"
    quitter.write_text("import sys\nsys.exit(5)\n")
    with pytest.raises(PluginError, match=r"quitter\.py: SystemExit: 5"):
        models.load_model_file(quitter)
    (tmp_path / "adir.py").mkdir()
    with pytest.raises(PluginError, match=r"adir\.py: is a folder"):
        models.load_model_file(tmp_path / "adir.py")
    for bad in (None, "", "  "):
        with pytest.raises(PluginError, match="not a file name"):
            models.load_model_file(bad)
