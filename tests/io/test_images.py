"""EXR images without Mitsuba: round trip, Mitsuba's own Bitmap as the peer reader/writer,
bad files named, and analysing a camera image never imports Dr.Jit."""

from __future__ import annotations

import json
import subprocess
import sys
import textwrap

import numpy as np
import pytest

from mitsuspray import analysis
from mitsuspray.io.images import ImageFileError, read_exr, tone_map, write_exr


def _image(rows=48, cols=40):
    rng = np.random.default_rng(7)
    return rng.random((rows, cols)) * 3.2e-4  # radiance-like magnitudes


def test_round_trip_is_exact_in_float32(tmp_path):
    img = _image()
    path = write_exr(tmp_path / "a.exr", img)
    back = read_exr(path)
    assert back.dtype == np.float64 and back.shape == img.shape
    np.testing.assert_array_equal(back, img.astype(np.float32))
    assert not list(tmp_path.glob(".*.tmp"))


def test_mitsuba_reads_ours_and_we_read_mitsubas(tmp_path):
    """Mitsuba's Bitmap (an independent EXR implementation in the same process) as the peer."""
    from mitsuspray._llvm import import_mitsuba

    mi = import_mitsuba()
    img = _image(17, 23)
    write_exr(tmp_path / "ours.exr", img)
    theirs = np.array(mi.Bitmap(str(tmp_path / "ours.exr")), dtype=np.float64)
    np.testing.assert_array_equal(np.squeeze(theirs), img.astype(np.float32))
    bmp = mi.Bitmap(np.ascontiguousarray(img.astype(np.float32)[..., None]),
                    pixel_format=mi.Bitmap.PixelFormat.Y)
    bmp.write(str(tmp_path / "mitsuba.exr"), mi.Bitmap.FileFormat.OpenEXR)
    np.testing.assert_array_equal(read_exr(tmp_path / "mitsuba.exr"), img.astype(np.float32))
    rgb = np.stack([img, 2 * img, 3 * img], axis=-1).astype(np.float32)
    mi.Bitmap(np.ascontiguousarray(rgb), pixel_format=mi.Bitmap.PixelFormat.RGB).write(
        str(tmp_path / "rgb.exr"), mi.Bitmap.FileFormat.OpenEXR)
    np.testing.assert_allclose(read_exr(tmp_path / "rgb.exr"), rgb.astype(np.float64).mean(-1),
                               rtol=1e-7)  # a colour camera image: mean of R, G, B


def test_bad_files_and_images_are_named(tmp_path):
    with pytest.raises(FileNotFoundError, match="nope.exr"):
        read_exr(tmp_path / "nope.exr")
    junk = tmp_path / "junk.exr"
    junk.write_bytes(b"not an exr at all")
    with pytest.raises(ImageFileError, match="junk.exr: cannot read as EXR"):
        read_exr(junk)
    with pytest.raises(analysis.ImageAnalysisError, match="junk.exr"):
        analysis.read_image(junk)
    with pytest.raises(ImageFileError, match="must end in .exr"):
        write_exr(tmp_path / "a.png", _image())
    with pytest.raises(ImageFileError, match="2-D"):
        write_exr(tmp_path / "a.exr", np.zeros((2, 3, 4)))
    bad = _image()
    bad[3, 4] = np.nan
    with pytest.raises(ImageFileError, match="1 non-finite"):
        write_exr(tmp_path / "a.exr", bad)
    assert not (tmp_path / "a.exr").exists()


def test_tone_map_white_point():
    img = np.linspace(0.0, 1.0, 1001)[None, :]
    png, white = tone_map(img)
    assert white == pytest.approx(0.995)  # the 99.5th percentile of 0..1 (linear interpolation)
    assert png.max() == 255 and png.min() == 0
    assert png[0, 500] == round(255 * (0.5 / 0.995) ** (1 / 2.2))
    sparse = np.zeros((40, 50))
    sparse[2, 3] = 4.0  # 0.05 % of the pixels lit: the percentile is 0, the maximum is white
    assert tone_map(sparse)[1] == 4.0 and tone_map(np.zeros((3, 3)))[1] == 1.0


def test_analysing_a_camera_image_never_starts_drjit(tmp_path):
    """A fresh interpreter reads an EXR (written by save_render) and analyses it; neither
    Mitsuba nor Dr.Jit may be imported."""
    from mitsuspray import engine as render

    img = np.zeros((80, 60))
    img[10:60, 25:35] = 1e-4  # a bright column below the injector
    paths = render.save_render(render.RenderResult(image=img, seconds=0.0, spp=1, seed=0,
                                                   metadata={}), tmp_path / "shot.exr")
    code = textwrap.dedent(f"""
        import json, sys
        from mitsuspray.analysis import ImageFrame, analyse_image, read_image
        img = read_image({paths["exr"]!r})
        frame = ImageFrame(pixel_size_m=1e-4, injector_px=(10.0, 30.0), axis_px=(1.0, 0.0))
        m = analyse_image(img, frame)
        heavy = sorted(n for n in sys.modules if n.split(".")[0] in ("drjit", "mitsuba"))
        print(json.dumps({{"heavy": heavy, "pen": m.penetration_m, "shape": img.shape}}))
    """)
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    res = json.loads(out.stdout.strip().splitlines()[-1])
    assert res["heavy"] == []
    assert res["shape"] == [80, 60]
    assert res["pen"] == pytest.approx(50 * 1e-4, abs=1.5e-4)  # the column ends 50 px below
