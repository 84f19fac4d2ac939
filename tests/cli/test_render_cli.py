"""``mitsuspray render``: EXR + PNG + JSON sidecar, fixed seed reproduces, bad input -> exit 2."""

from __future__ import annotations

import json

import numpy as np
import pytest

from mitsuspray import cli
from mitsuspray.engine import read_exr

SCENE_TOML = """
name = "cli_test"
[camera]
resolution = [32, 32]
field_of_view_mm = 76.8
[grid]
n_size_bins = 3
[optics]
n_mu = 2001
sub_diameters = 2
[integrator]
spp = 4
seed = 5
"""


@pytest.fixture(scope="module")
def snapshot(tmp_path_factory):
    """The bundled OpenFOAM sample case at 1 ms (the reader states the injector)."""
    from mitsuspray.io import sample_case_path

    return str(sample_case_path()), 0.001  # the sample is bundled: missing is a failure


@pytest.fixture(scope="module")
def scene_file(tmp_path_factory):
    p = tmp_path_factory.mktemp("scene") / "cli_test.toml"
    p.write_text(SCENE_TOML)
    return str(p)


def test_render_writes_exr_png_sidecar_and_reproduces(tmp_path, snapshot, scene_file):
    case, t = snapshot
    out1 = tmp_path / "a" / "img.exr"
    out2 = tmp_path / "b" / "img.exr"
    for out in (out1, out2):
        rc = cli.main(["render", case, "--time", str(t), "--scene", scene_file, "--out", str(out),
                       "--spp", "4", "--seed", "9", "--no-progress"])
        assert rc == 0
    img1, img2 = read_exr(out1), read_exr(out2)
    assert img1.shape == (32, 32)
    assert np.isfinite(img1).all() and img1.max() > 0
    assert np.array_equal(img1, img2)  # fixed seed -> identical image
    def refuse(name):  # a strict parser's view: NaN / Infinity are not JSON
        raise ValueError(f"the sidecar holds {name}")

    side = json.loads(out1.with_suffix(".json").read_text(), parse_constant=refuse)
    assert side["spp"] == 4 and side["seed"] == 9
    assert side["units"].startswith("W m^-2 sr^-1")
    assert "99.5th percentile" in side["png_tone_map"]
    assert side["versions"]["mitsuba"] == "3.9.1"
    assert side["scene"]["name"] == "cli_test"
    assert side["snapshot"]["time_s"] == pytest.approx(t)
    assert side["seconds"]["render"] > 0
    png = out1.with_suffix(".png")
    assert png.stat().st_size > 100
    import matplotlib.image as mpimg

    arr = mpimg.imread(png)
    assert arr.shape[:2] == (32, 32) and arr.max() > 0
    # no temporary files left behind
    assert sorted(p.name for p in out1.parent.iterdir()) == ["img.exr", "img.json", "img.png"]


def test_render_bad_inputs_exit_2(tmp_path, snapshot, scene_file, capsys):
    case, t = snapshot
    out = tmp_path / "x.exr"
    assert cli.main(["render", case, "--time", str(t), "--scene", scene_file,
                     "--out", str(tmp_path / "x.png")]) == 2
    assert "must end in .exr" in capsys.readouterr().err
    assert cli.main(["render", case, "--time", str(t), "--scene", scene_file, "--out", str(out),
                     "--spp", "0"]) == 2
    assert "--spp" in capsys.readouterr().err
    bad = tmp_path / "bad.toml"
    bad.write_text(SCENE_TOML + "\n[camera2]\nfoo = 1\n")
    assert cli.main(["render", case, "--scene", str(bad), "--out", str(out)]) == 2
    assert "camera2" in capsys.readouterr().err
    assert cli.main(["render", str(tmp_path / "missing"), "--scene", scene_file, "--out", str(out)]) == 2
    assert not out.exists()


@pytest.mark.parametrize("frames_dir", ["afile/sub", "x.exr"])
def test_a_bad_frames_dir_is_refused_before_the_render(tmp_path, snapshot, scene_file, capsys,
                                                       frames_dir):
    # used to write the EXR, PNG and JSON and then fail: a traceback (a file among the
    # folder's parents) or a late error (the folder named like the EXR)
    case, t = snapshot
    (tmp_path / "afile").write_text("not a folder")
    out = tmp_path / "x.exr"
    assert cli.main(["render", case, "--time", str(t), "--scene", scene_file, "--out", str(out),
                     "--frames", "2", "--frames-dir", str(tmp_path / frames_dir),
                     "--no-progress"]) == 2
    assert "--frames-dir" in capsys.readouterr().err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["afile"]


def test_render_without_usable_libllvm_is_a_clear_error(tmp_path, snapshot, scene_file):
    """A libLLVM Dr.Jit cannot use (here: a path that does not load) -> exit 2 with the
    install hint, before anything is rendered or written (fresh process: Dr.Jit not loaded)."""
    import os
    import subprocess
    import sys

    case, t = snapshot
    out = tmp_path / "x.exr"
    env = dict(os.environ, DRJIT_LIBLLVM_PATH=str(tmp_path / "libLLVM-missing.so"))
    proc = subprocess.run([sys.executable, "-m", "mitsuspray.cli", "render", case, "--time", str(t),
                           "--scene", scene_file, "--out", str(out), "--no-progress"],
                          env=env, capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2, proc.stderr
    assert "libLLVM" in proc.stderr and "cannot be loaded" in proc.stderr
    assert not out.exists()


def test_render_table_without_injector_needs_origin_and_axis(tmp_path, scene_file, capsys):
    # A CSV export states no injector: a clear error first, then --origin/--axis place it.
    csv = tmp_path / "export.csv"
    csv.write_text("x,y,z,d,nParticle\n0,0,0.002,2e-5,50\n0.0002,0,0.004,1.5e-5,80\n")
    out = tmp_path / "t.exr"
    assert cli.main(["render", str(csv), "--scene", scene_file, "--out", str(out)]) == 2
    assert "origin" in capsys.readouterr().err and not out.exists()
    assert cli.main(["render", str(csv), "--scene", scene_file, "--out", str(out),
                     "--origin", "0,0,0", "--axis", "0,0,1", "--no-progress"]) == 0
    assert read_exr(out).max() > 0
    assert cli.main(["render", str(csv), "--scene", scene_file, "--out", str(out),
                     "--origin", "0,0", "--axis", "0,0,1"]) == 2
    assert "--origin: expected 3" in capsys.readouterr().err


def _no_render(monkeypatch):
    from mitsuspray import engine as render

    monkeypatch.setattr(render, "render_snapshot", lambda *a, **k: pytest.fail("rendered first"))


@pytest.mark.parametrize("n", ["99999999999999999999", "10001", "0", "2.5"])
def test_frames_beyond_the_bound_are_refused_when_parsed(tmp_path, snapshot, scene_file, capsys,
                                                         monkeypatch, n):
    # 99999999999999999999 was accepted, rendered and written, then numpy's "Maximum allowed
    # dimension exceeded"
    _no_render(monkeypatch)
    case, t = snapshot
    assert cli.main(["render", case, "--time", str(t), "--scene", scene_file,
                     "--out", str(tmp_path / "x.exr"), "--frames", n, "--no-progress"]) == 2
    err = capsys.readouterr().err
    assert f"argument --frames: expected an integer in [1, 10000], got '{n}'" in err
    assert list(tmp_path.iterdir()) == []


def test_frames_past_the_memory_limit_are_refused_before_the_render(tmp_path, snapshot, capsys,
                                                                    monkeypatch):
    _no_render(monkeypatch)
    case, t = snapshot
    sc = tmp_path / "s.toml"
    sc.write_text(SCENE_TOML.replace("[grid]\n", "[grid]\nmemory_limit_MB = 1\n"))
    assert cli.main(["render", case, "--time", str(t), "--scene", str(sc),
                     "--out", str(tmp_path / "x.exr"), "--frames", "10000", "--no-progress"]) == 2
    err = capsys.readouterr().err
    # 10000 x 32 x 32 x 2 B + the working images = 19.6 MiB
    assert "--frames 10000: 10000 frames of 32x32 px need about 19.6 MiB, above " \
           "grid.memory_limit_MB = 1" in err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["s.toml"]


def test_out_of_memory_is_one_line_naming_the_limit(tmp_path, snapshot, capsys, monkeypatch):
    # a raised grid.memory_limit_MB with a 5000^2 camera: a MemoryError traceback after 27 s
    from mitsuspray import engine as render

    def oom(*a, **k):
        raise MemoryError()

    monkeypatch.setattr(render, "render_snapshot", oom)
    case, t = snapshot
    sc = tmp_path / "s.toml"
    sc.write_text(SCENE_TOML.replace("[grid]\n", "[grid]\nmemory_limit_MB = 30000\n"))
    assert cli.main(["render", case, "--time", str(t), "--scene", str(sc),
                     "--out", str(tmp_path / "x.exr"), "--no-progress"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "Traceback" not in err
    assert err.startswith(f"mitsuspray render: error: {sc}: out of memory in the render (32x32 px "
                          "camera): grid.memory_limit_MB = 30000 is more than this machine")
    assert "lower grid.memory_limit_MB" in err


@pytest.mark.parametrize("sensor, message", [
    ("gain_e_per_count = 1e300", "sensor.gain_e_per_count = 1e+300 e/count with sensor.full_well_e "
                                 "= 16000: a full pixel is 1.6e-296 counts above the dark level"),
    ("bit_depth = 16\ndark_level_counts = 65534", "sensor.dark_level_counts = 65534 leaves 1 "
                                                  "count(s) below the ADC top 65535 of the 16-bit"),
])
def test_a_sensor_that_cannot_record_an_image_is_refused_before_the_render(
        tmp_path, snapshot, capsys, monkeypatch, sensor, message):
    # wrote frames that compare refuses ("every pixel holds 100 / 65534")
    _no_render(monkeypatch)
    case, t = snapshot
    sc = tmp_path / "s.toml"
    sc.write_text(SCENE_TOML + f"[sensor]\n{sensor}\n")
    assert cli.main(["render", case, "--time", str(t), "--scene", str(sc),
                     "--out", str(tmp_path / "x.exr"), "--frames", "2", "--no-progress"]) == 2
    err = capsys.readouterr().err
    assert message in err and "compare" in err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["s.toml"]


def test_warnings_print_as_one_clean_line(tmp_path, snapshot, capsys):
    # "…/render/inputs.py:135: UserWarning: … only 2.6 % …" and then the source line
    # "geometry = scene_mod.place(scene, cloud)"
    case, t = snapshot
    sc = tmp_path / "s.toml"
    sc.write_text(SCENE_TOML.replace("76.8", "40"))
    assert cli.main(["render", case, "--time", str(t), "--scene", str(sc),
                     "--out", str(tmp_path / "x.exr"), "--no-progress"]) == 0
    err = capsys.readouterr().err.splitlines()
    assert len(err) == 1, err
    assert err[0].startswith(f"mitsuspray: warning: {case}") and "only 2.6 % of the droplets'" in err[0]
    assert "UserWarning" not in err[0]
