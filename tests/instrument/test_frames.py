"""Reading camera frames: formats, bit depths, stacks, and sets that are not one measurement."""

import json

import numpy as np
import pytest
import tifffile

from mitsuspray.instrument import frames as F


def spot(shape=(40, 30), peak=1000.0):
    r, c = np.mgrid[: shape[0], : shape[1]]
    return peak * np.exp(-((r - 15.0) ** 2 + (c - 12.0) ** 2) / 30.0) + 10.0


def test_formats_and_bit_depths(tmp_path):
    import imageio.v3 as iio

    img = spot()
    u8 = np.rint(img * 0.2).astype(np.uint8)
    u16 = np.rint(img * 40).astype(np.uint16)
    iio.imwrite(tmp_path / "a8.png", u8)
    iio.imwrite(tmp_path / "a16.png", u16)
    tifffile.imwrite(tmp_path / "a16.tif", u16)
    u12 = np.rint(img * 4).astype(np.uint16)  # 12-bit data in a 16-bit container
    F.write_tiff_frames(tmp_path / "a12.tif", u12, bit_depth=12)
    np.save(tmp_path / "a.npy", img)
    cases = {"a8.png": (u8, 8, 255), "a16.png": (u16, 16, 65535), "a16.tif": (u16, 16, 65535),
             "a12.tif": (u12, 12, 4095), "a.npy": (img, None, None)}
    for name, (ref, bits, sat) in cases.items():
        st = F.read_frames(tmp_path / name)
        assert len(st) == 1 and st.bit_depth == bits and st.saturation == sat, name
        np.testing.assert_array_equal(st.frames[0], ref.astype(float))
    # the bit depth can be stated; counts above it are an error naming the file
    assert F.read_frames(tmp_path / "a16.tif", bit_depth=16).saturation == 65535
    with pytest.raises(F.FrameError, match="a16.tif.*12-bit"):
        F.read_frames(tmp_path / "a16.tif", bit_depth=12)


def test_multipage_tiff_and_npy_stacks(tmp_path):
    stack = np.stack([np.rint(spot(peak=p)).astype(np.uint16) for p in (500, 700, 900)])
    F.write_tiff_frames(tmp_path / "stack.tif", stack, bit_depth=12)
    np.save(tmp_path / "stack.npy", stack.astype(np.float32))
    for name in ("stack.tif", "stack.npy"):
        st = F.read_frames(tmp_path / name)
        assert st.frames.shape == (3, 40, 30)
        np.testing.assert_array_equal(st.frames, stack.astype(float))
    shots = F.read_shot_set(tmp_path / "stack.tif")
    assert len(shots) == 3 and shots.sources[1].endswith("stack.tif#1")
    assert json.loads(tifffile.TiffFile(tmp_path / "stack.tif").pages[0].description)["bit_depth"] == 12


def test_tiff_written_page_by_page_is_a_stack(tmp_path):
    # each appending imwrite makes its own TIFF series: every page of every series is a shot
    stack = np.stack([np.rint(spot(peak=p)).astype(np.uint16) for p in (300, 500, 700, 900, 1100)])
    for fr in stack:
        tifffile.imwrite(tmp_path / "pages.tif", fr, append=True, description='{"bit_depth": 12}')
    assert len(tifffile.TiffFile(tmp_path / "pages.tif").series) == 5
    st = F.read_frames(tmp_path / "pages.tif")
    assert st.frames.shape == (5, 40, 30) and st.bit_depth == 12 and st.saturation == 4095
    np.testing.assert_array_equal(st.frames, stack.astype(float))
    assert F.declared_shape(tmp_path / "pages.tif") == (5, 40, 30)
    shots = F.read_shot_set([tmp_path / "pages.tif"])
    assert len(shots) == 5 and shots.sources[4].endswith("pages.tif#4")
    # a single image and one multi-page series read as before
    tifffile.imwrite(tmp_path / "one.tif", stack[0])
    assert F.read_frames(tmp_path / "one.tif").frames.shape == (1, 40, 30)
    tifffile.imwrite(tmp_path / "series.tif", stack)
    assert F.read_frames(tmp_path / "series.tif").frames.shape == (5, 40, 30)
    assert F.declared_shape(tmp_path / "series.tif") == (5, 40, 30)
    # pages that are not frames of one camera: an error naming the file
    tifffile.imwrite(tmp_path / "shape.tif", stack[0], append=True)
    tifffile.imwrite(tmp_path / "shape.tif", stack[1, :-2], append=True)
    with pytest.raises(F.FrameError, match=r"shape\.tif: TIFF series 1 has frame shape \(38, 30\)"):
        F.read_frames(tmp_path / "shape.tif")
    assert F.declared_shape(tmp_path / "shape.tif") is None
    tifffile.imwrite(tmp_path / "type.tif", stack[0], append=True)
    tifffile.imwrite(tmp_path / "type.tif", stack[1].astype(np.float32), append=True)
    with pytest.raises(F.FrameError, match=r"type\.tif: TIFF series 1 has type float32"):
        F.read_frames(tmp_path / "type.tif")


def test_exr_frame(tmp_path):
    from mitsuspray import engine as render

    img = spot() * 1e-6
    paths = render.save_render(render.RenderResult(image=img, seconds=0, spp=1, seed=0), tmp_path / "r.exr")
    st = F.read_frames(paths["exr"])
    assert st.bit_depth is None and st.saturation is None
    np.testing.assert_allclose(st.frames[0], img.astype(np.float32), rtol=0, atol=0)


def test_sets_that_are_not_one_measurement(tmp_path):
    import imageio.v3 as iio

    ok = np.rint(spot()).astype(np.uint16)
    (tmp_path / "size").mkdir()
    tifffile.imwrite(tmp_path / "size" / "s0.tif", ok)
    tifffile.imwrite(tmp_path / "size" / "s1.tif", ok[:-2])
    with pytest.raises(F.FrameError, match="s1.tif.*differs from.*s0.tif"):
        F.read_shot_set(str(tmp_path / "size" / "*.tif"))
    (tmp_path / "bits").mkdir()
    tifffile.imwrite(tmp_path / "bits" / "b0.tif", ok)
    iio.imwrite(tmp_path / "bits" / "b1.png", np.rint(spot() * 0.2).astype(np.uint8))
    with pytest.raises(F.FrameError, match="b1.png: bit depth 8 differs.*b0.tif"):
        F.read_shot_set(tmp_path / "bits")
    (tmp_path / "dark").mkdir()
    tifffile.imwrite(tmp_path / "dark" / "d0.tif", ok)
    tifffile.imwrite(tmp_path / "dark" / "d1.tif", np.zeros_like(ok))
    with pytest.raises(F.FrameError, match="d1.tif: every pixel holds 0"):
        F.read_shot_set(tmp_path / "dark")
    (tmp_path / "empty").mkdir()
    with pytest.raises(F.FrameError, match="empty.*no image files"):
        F.read_shot_set(tmp_path / "empty")
    with pytest.raises(F.FrameError, match="empty is empty"):
        F.read_shot_set(str(tmp_path / "empty" / "*.tif"))
    (tmp_path / "junk.tif").write_bytes(b"II*\x00garbage")
    with pytest.raises(F.FrameError, match="junk.tif"):
        F.read_frames(tmp_path / "junk.tif")
    with pytest.raises(FileNotFoundError, match="nope.tif"):
        F.read_frames(tmp_path / "nope.tif")
    np.save(tmp_path / "nan.npy", np.full((4, 4), np.nan))
    with pytest.raises(F.FrameError, match="nan.npy.*non-finite"):
        F.read_frames(tmp_path / "nan.npy")


def test_saturated_pixels_counted_per_shot(tmp_path):
    a = np.rint(spot()).astype(np.uint16)
    b = a.copy()
    b[10:12, 10:15] = 4095
    F.write_tiff_frames(tmp_path / "s0.tif", a, bit_depth=12)
    F.write_tiff_frames(tmp_path / "s1.tif", b, bit_depth=12)
    shots = F.read_shot_set(str(tmp_path / "s*.tif"))
    assert shots.saturation == 4095 and list(shots.saturated_px) == [0, 10]


@pytest.mark.parametrize("bits", [10, 12, 14])
def test_a_pile_up_at_a_smaller_adc_top_in_a_plain_16_bit_file_is_saturation(tmp_path, bits):
    # a 12-bit camera saved as a plain uint16 TIFF: its clipped core at 4095 passed as unsaturated 16-bit
    top = 2 ** bits - 1
    clipped = np.clip(np.rint(spot(peak=4.0 * top)), 0, top).astype(np.uint16)
    n_top = int((clipped == top).sum())
    below = np.rint(spot(peak=0.5 * top)).astype(np.uint16)  # a shot that does not saturate
    tifffile.imwrite(tmp_path / "s0.tif", clipped)
    tifffile.imwrite(tmp_path / "s1.tif", below)
    shots = F.read_shot_set(str(tmp_path / "s*.tif"))
    assert n_top >= F.PILEUP_MIN_PX
    assert (shots.bit_depth, shots.saturation, shots.bit_depth_from) == (bits, top, "pile-up")
    assert list(shots.saturated_px) == [n_top, 0]
    # the stated bit depth wins: --bit-depth 16 keeps the 16-bit range
    kept = F.read_shot_set(str(tmp_path / "s*.tif"), bit_depth=16)
    assert (kept.bit_depth, kept.saturation, list(kept.saturated_px)) == (16, 65535, [0, 0])


def test_a_peak_that_only_touches_a_smaller_adc_top_is_no_pile_up(tmp_path):
    # a smooth 16-bit peak whose brightest pixels happen to be 4095 is not clipping
    img = np.rint(spot(peak=4085.0)).astype(np.uint16)  # max 4095 on a handful of pixels
    assert img.max() == 4095
    tifffile.imwrite(tmp_path / "a.tif", img)
    shots = F.read_shot_set([tmp_path / "a.tif"])
    assert (shots.bit_depth, shots.bit_depth_from, list(shots.saturated_px)) == (16, "container", [0])
    few = np.rint(spot(peak=3000.0)).astype(np.uint16)
    few[0, :F.PILEUP_MIN_PX - 1] = 4095  # too few pixels on the top
    assert F.pile_up_bit_depth(few) is None
    few[0, :F.PILEUP_MIN_PX] = 4095
    assert F.pile_up_bit_depth(few) == (12, F.PILEUP_MIN_PX)


def test_a_missing_image_library_is_not_reported_as_an_unreadable_file(tmp_path, monkeypatch):
    # A PNG that imageio reads fine; without imageio the error is the missing module, not
    # "cannot read as an image" (which would send the user looking at a good file).
    import sys

    import imageio.v3 as iio

    iio.imwrite(tmp_path / "a.png", spot().astype(np.uint8))
    assert F.read_frames(tmp_path / "a.png").frames.shape[0] == 1
    monkeypatch.setitem(sys.modules, "imageio.v3", None)
    with pytest.raises(ModuleNotFoundError, match="imageio"):
        F.read_frames(tmp_path / "a.png")


def test_bit_depth_argument_does_not_override_what_the_file_says(tmp_path):
    # --bit-depth 12 made a uint8 background a 12-bit one (and a file declaring 16 bits, too):
    # the argument is for files that do not say ("when the files do not say")
    import imageio.v3 as iio

    img = spot()
    iio.imwrite(tmp_path / "a8.png", np.rint(img * 0.2).astype(np.uint8))
    F.write_tiff_frames(tmp_path / "d16.tif", np.rint(img * 4).astype(np.uint16), bit_depth=16)
    tifffile.imwrite(tmp_path / "plain.tif", np.rint(img * 4).astype(np.uint16))
    assert F.read_frames(tmp_path / "a8.png", bit_depth=12).bit_depth == 8
    assert F.read_frames(tmp_path / "a8.png", bit_depth=12).saturation == 255
    assert F.read_frames(tmp_path / "d16.tif", bit_depth=12).bit_depth == 16
    assert F.read_frames(tmp_path / "plain.tif", bit_depth=12).bit_depth == 12  # says nothing


@pytest.mark.parametrize("header", ["true", "too few", "too many", "unknown"])
def test_a_shot_set_is_every_frame_in_file_order_whatever_the_headers_declare(tmp_path, monkeypatch, header):
    """read_shot_set fills one stack from the frame counts the headers declare (no list of
    frames plus a stacked copy); the stack is the frames of each file, in order, also when a
    header tells fewer, more or nothing (the frames written here are the expectation)."""
    rng = np.random.default_rng(4)
    pages = rng.integers(1, 4000, (3, 6, 5)).astype(np.uint16)
    single = rng.integers(1, 4000, (6, 5)).astype(np.uint16)
    F.write_tiff_frames(tmp_path / "a.tif", pages, bit_depth=12)
    F.write_tiff_frames(tmp_path / "b.tif", single, bit_depth=12)
    true = F.declared_shape
    fake = {"true": true, "too few": lambda p: (1, 6, 5), "too many": lambda p: (5, 6, 5),
            "unknown": lambda p: None}[header]
    monkeypatch.setattr(F, "declared_shape", fake)
    got = F.read_shot_set([tmp_path / "a.tif", tmp_path / "b.tif"])
    np.testing.assert_array_equal(got.shots, np.concatenate([pages, single[None]]).astype(np.float64))
    assert got.sources == [f"{tmp_path / 'a.tif'}#{k}" for k in range(3)] + [str(tmp_path / "b.tif")]
    assert got.shots.dtype == np.float64 and list(got.saturated_px) == [0, 0, 0, 0]
