"""``compare`` on synthetic measurements: frames drawn by the sensor model from a render of the
bundled sample (so the truth is known) go through the same path as real camera frames.

The truth is the noise-free render analysed on the measurement's frame; the measurement is 20
noisy 12-bit frames per time and a 20-frame background stack, written as TIFFs and read back.
"""

import csv

import numpy as np
import pytest

from mitsuspray import analysis, compare, io, pipeline, scene
from mitsuspray.instrument import frames
from mitsuspray.instrument import sensor

TIMES = (0.00025, 0.0005)  # the 1 ms tip leaves the small scene's frame
N_SHOTS = 20
LOW_LIGHT = {"sensor.laser_power_W": 7.4e-5}  # peak ~1000 e- (multiple scattering): single shots are noise-limited


@pytest.fixture(scope="module")
def case():
    return io.read_case(io.sample_case_path())


@pytest.fixture(scope="module")
def small_scene():
    return scene.load_scene(scene.scenes_dir() / "small_test.toml")


@pytest.fixture(scope="module")
def renders(case, small_scene):
    """The render of each snapshot on the small scene's camera (64 spp: at 8 spp the multiply
    scattered halo's noise biases the registration scale by ~8 %) and its geometry: as compare
    renders it, the average of two independent 32-spp halves (seeds 0 and 0 + 2^31)."""
    out = {}
    for t in TIMES:
        halves = [pipeline.run_snapshot(case.snapshot(t), small_scene, ("render",), spp=32, seed=s)
                  for s in (0, compare.uncertainty.NOISE_SEED_OFFSET)]
        out[t] = 0.5 * (halves[0].images["render"] + halves[1].images["render"])
        geom = halves[0].geometry
    return out, geom


def _write_measurement(root, renders, sc, *, seed=0, transform=None):
    """20 shots per time under root/<t_us>us/ and a 20-frame background stack root/bg.tif."""
    imgs, _ = renders
    for t, img in imgs.items():
        fr = sensor.draw_frames(img, sc, N_SHOTS, seed=seed)
        for k in range(N_SHOTS):
            f = fr.frames[k] if transform is None else transform(fr.frames[k])
            frames.write_tiff_frames(root / f"{t * 1e6:g}us" / f"shot_{k:02d}.tif", f, bit_depth=12)
    bg = sensor.draw_frames(np.zeros_like(img), sc, N_SHOTS, seed=seed + 1000).frames
    if transform is not None:
        bg = np.stack([transform(b) for b in bg])
    frames.write_tiff_frames(root / "bg.tif", bg, bit_depth=12)
    return str(root / "<time_us>us" / "*.tif"), root / "bg.tif"


@pytest.fixture(scope="module")
def low_light(tmp_path_factory, renders, small_scene):
    root = tmp_path_factory.mktemp("low_light")
    return _write_measurement(root, renders, scene.with_overrides(small_scene, LOW_LIGHT), seed=3)


def _truth(renders, t):
    imgs, geom = renders
    return analysis.analyse_image(imgs[t], analysis.ImageFrame.from_geometry(geom), smooth_px=2.0)


def _run(case, sc, pattern, bg, cal, out=None, models=("raw_mass99", "eq12", "render")):
    m = compare.measurement_from_pattern(pattern, cal, background=bg)
    return compare.compare(case, m, out, scene=sc, models=models, spp=64)


def test_twenty_noisy_frames_recover_the_render(case, small_scene, renders, low_light, tmp_path):
    _, geom = renders
    cal = compare.Calibration(geom.pixel_size_m, geom.injector_px, (1.0, 0.0))
    res = _run(case, small_scene, *low_light, cal, out=tmp_path)
    px = geom.pixel_size_m
    for t in TIMES:
        row = res.row(t, "measurement")
        truth = _truth(renders, t)
        assert row["n_shots"] == N_SHOTS and row["saturated_shots"] == 0
        # the noise matters: single shots scatter by more than a tenth of a pixel
        assert row["penetration_shot_std_m"] > 0.1 * px
        # recovered within the reported uncertainty (2u, ~95 % coverage); u stays below 0.4 px
        assert abs(row["penetration_m"] - truth.penetration_m) <= 2 * row["penetration_u_m"]
        assert row["penetration_u_m"] < 0.4 * px
        assert abs(row["cone_angle_deg"] - truth.cone_angle_deg) <= 2 * row["cone_angle_u_deg"]
        # the render on the calibration's camera is the same image: no deviation beyond u
        assert abs(res.row(t, "render")["penetration_z"]) < 2
    chk = res.calibration_check
    assert not chk["suspect"], chk["message"]
    assert chk["scale"] == pytest.approx(1.0, abs=0.01)
    assert np.hypot(*chk["shift_px"]) < 0.5
    # outputs: one CSV row per time and source, shots.csv per shot, figures, report
    with open(res.files["csv"]) as fh:
        rows = list(csv.DictReader(fh))
    assert len(rows) == len(TIMES) * 4
    assert {r["source"] for r in rows} == {"measurement", "raw_mass99", "eq12", "render"}
    with open(res.files["shots_csv"]) as fh:
        assert len(list(csv.DictReader(fh))) == len(TIMES) * N_SHOTS
    for k in ("images_png", "penetration_png", "report", "json"):
        assert (tmp_path / res.files[k].split("/")[-1]).stat().st_size > 0
    assert "calibration check passed" in (tmp_path / "report.md").read_text()


def test_pixel_size_off_by_8_percent_is_reported(case, small_scene, renders, low_light):
    _, geom = renders
    # 8 %: with the multiply scattered halo at the frame edge the fit recovers only ~40 % of a
    # pixel-size error on this 64 px frame, so a 5 % error lands at the 2 % tolerance itself
    cal = compare.Calibration(1.08 * geom.pixel_size_m, geom.injector_px,
                              names={"pixel_size_m": "--pixel-size-mm", "injector_px": "--injector-px",
                                     "axis_px": "--axis-px"})
    res = _run(case, small_scene, *low_light, cal, models=("render",))
    chk = res.calibration_check
    assert chk["suspect"] and chk["scale_suspect"] and not chk["shift_suspect"]
    assert 1.02 < chk["scale"] < 1.12
    assert "--pixel-size-mm" in chk["message"] and chk["message"] in res.flags
    # the suggestion moves toward the true pixel size
    err_stated = abs(cal.pixel_size_m - geom.pixel_size_m)
    assert abs(chk["suggested_pixel_size_m"] - geom.pixel_size_m) < 0.75 * err_stated
    # and the mismatch is visible in the numbers, not absorbed: the render is now "too short";
    # z is not given (the deviation holds the calibration's error), the rows say so
    for t in TIMES:
        row, meas = res.row(t, "render"), res.row(t, "measurement")
        assert row["penetration_dev_m"] < -2 * np.hypot(meas["penetration_u_m"], row["model_penetration_u_m"])
        assert row["calibration_failed"] and np.isnan(row["penetration_z"])


def test_injector_off_by_10_px_is_reported(case, small_scene, renders, low_light):
    _, geom = renders
    r0, c0 = geom.injector_px
    cal = compare.Calibration(geom.pixel_size_m, (r0, c0 + 10.0))
    res = _run(case, small_scene, *low_light, cal, models=("render",))
    chk = res.calibration_check
    # The multiply scattered halo of the render reaches the frame edge, so the shifted render
    # loses part of it and the fitted scale moves too (0.966 measured); the shift is what
    # identifies the error: found to 0.1 px, and the suggested injector is the true one.
    assert chk["suspect"] and chk["shift_suspect"]
    assert chk["scale"] == pytest.approx(1.0, abs=0.05)
    assert chk["shift_px"][1] == pytest.approx(-10.0, abs=1.0)
    assert chk["suggested_injector_px"][1] == pytest.approx(c0, abs=1.0)
    assert "injector_px" in chk["message"]


def test_saturated_frames_are_flagged(case, small_scene, renders, tmp_path):
    bright = scene.with_overrides(small_scene, {"sensor.laser_power_W": 0.061})  # 125x LOW_LIGHT: the core saturates
    pattern, bg = _write_measurement(tmp_path, renders, bright, seed=9)
    _, geom = renders
    res = _run(case, small_scene, pattern, bg, compare.Calibration(geom.pixel_size_m, geom.injector_px),
               models=("eq12",))
    for t in TIMES:
        row = res.row(t, "measurement")
        assert row["saturated_shots"] == N_SHOTS
        assert "saturated" in row["flag"]
    assert any("saturated" in f for f in res.flags)
    shots = [r for r in res.shot_rows if r["time_s"] == TIMES[0]]
    assert all(r["saturated_px"] > 0 and r["flag"].startswith("saturated") for r in shots)


def test_rotated_measurement_and_axis(case, small_scene, renders, tmp_path):
    """Frames turned 90 deg clockwise (spray pointing left): with the matching calibration the
    render on the measurement grid is the same image and nothing is flagged."""
    imgs, geom = renders
    rows, cols = geom.image_shape
    pattern, bg = _write_measurement(tmp_path, renders, scene.with_overrides(small_scene, LOW_LIGHT),
                                     seed=5, transform=lambda f: np.rot90(f, k=-1))
    r0, c0 = geom.injector_px
    # clockwise: old (r, c) -> new (c, rows - r); the axis +row -> -col
    cal = compare.Calibration(geom.pixel_size_m, (c0, rows - r0), (0.0, -1.0))
    res = _run(case, small_scene, pattern, bg, cal, models=("render",))
    for t in TIMES:
        np.testing.assert_allclose(res.images[t]["render"], np.rot90(imgs[t], k=-1), rtol=1e-9, atol=1e-12)
        assert abs(res.row(t, "measurement")["penetration_m"] - _truth(renders, t).penetration_m) \
            <= 2 * res.row(t, "measurement")["penetration_u_m"]
    assert not res.calibration_check["suspect"]


def test_calibration_and_set_errors_name_the_argument(case, small_scene, low_light, tmp_path):
    pattern, bg = low_light
    with pytest.raises(compare.CompareError, match="--injector-px.*outside"):
        _run(case, small_scene, pattern, bg, compare.Calibration(
            1.2e-3, (2.5, 70.0), names={"pixel_size_m": "p", "injector_px": "--injector-px", "axis_px": "a"}))
    with pytest.raises(compare.CompareError, match="pixel_size_m"):
        compare.Calibration(-1.0, (1.0, 1.0))
    with pytest.raises(compare.CompareError, match="axis_px"):
        compare.Calibration(1e-3, (1.0, 1.0), (0.0, 0.0))
    with pytest.raises(compare.CompareError, match="no CFD snapshot"):
        m = compare.measurement_from_pattern(pattern.replace("<time_us>us", "<time_ms>us"),
                                             compare.Calibration(1.2e-3, (2.5, 32.0)), background=bg)
        compare.compare(case, m, None, scene=small_scene, models=("eq12",))
    small_bg = tmp_path / "small_bg.tif"
    frames.write_tiff_frames(small_bg, np.full((10, 10), 100, np.uint16) + np.eye(10, dtype=np.uint16),
                             bit_depth=12)
    with pytest.raises(compare.CompareError, match="small_bg.tif: background"):
        _run(case, small_scene, pattern, small_bg, compare.Calibration(1.2e-3, (2.5, 32.0)), models=("eq12",))
    # a background of another ADC range used to be subtracted as it was (tip at the frame edge)
    shape = frames.read_frames(bg).frames.shape[1:]
    bg16 = tmp_path / "bg16.tif"
    frames.write_tiff_frames(bg16, np.full(shape, 100, np.uint16) + np.eye(*shape, dtype=np.uint16),
                             bit_depth=16)
    with pytest.raises(compare.CompareError, match="bg16.tif: bit depth 16 differs from the shots' 12"):
        _run(case, small_scene, pattern, bg16, compare.Calibration(1.2e-3, (2.5, 32.0)), models=("eq12",))
    with pytest.raises(compare.CompareError, match="no image files"):
        compare.measurement_from_pattern(str(tmp_path / "none" / "<time>" / "*.tif"),
                                         compare.Calibration(1.2e-3, (2.5, 32.0)))


def test_measurement_toml(case, small_scene, low_light, renders, tmp_path):
    pattern, bg = low_light
    _, geom = renders
    root = bg.parent
    f = root / "measurement.toml"
    f.write_text(f'background = "bg.tif"\nimages = "<time_us>us/*.tif"\n\n[calibration]\n'
                 f"pixel_size_mm = {geom.pixel_size_m * 1e3!r}\n"
                 f"injector_px = [{geom.injector_px[0]!r}, {geom.injector_px[1]!r}]\n")
    m = compare.load_measurement(f)
    assert m.times_s == TIMES and len(m.shots[0]) == N_SHOTS and m.background == bg
    bad = tmp_path / "bad.toml"
    bad.write_text('images = "x/<time>/*.tif"\n[calibration]\npixel_size_mm = 1.2\ninjector_px = [1, 2]\nzoom = 2\n')
    with pytest.raises(compare.CompareError, match="bad.toml: unknown measurement key 'calibration.zoom'"):
        compare.load_measurement(bad)
    # two [[time]] entries of one snapshot time used to become two rows for one CFD snapshot
    twice = root / "twice.toml"
    twice.write_text(f"[calibration]\npixel_size_mm = 1.2\ninjector_px = [1, 2]\n"
                     f"[[time]]\ntime_s = {TIMES[0]!r}\nimages = \"{int(TIMES[0] * 1e6)}us/*.tif\"\n"
                     f"[[time]]\ntime_s = {TIMES[0] * (1 + 1e-7)!r}\nimages = \"{int(TIMES[0] * 1e6)}us/*.tif\"\n")
    with pytest.raises(compare.CompareError, match=r"time\[0\] and time\[1\] .* are the same snapshot time"):
        compare.load_measurement(twice)


def test_cli_render_frames_then_compare(tmp_path, capsys):
    from mitsuspray.cli import main

    sample = str(io.sample_case_path())
    small = str(scene.scenes_dir() / "small_test.toml")
    rc = main(["render", sample, "--time", "0.0005", "--scene", small, "--spp", "32", "--no-progress",
               "--out", str(tmp_path / "r.exr"), "--frames", "3"])
    assert rc == 0
    fdir = tmp_path / "r_frames"
    assert sorted(p.name for p in fdir.glob("*.tif")) == [
        "background.tif", "frame_0000.tif", "frame_0001.tif", "frame_0002.tif"]
    st = frames.read_frames(fdir / "frame_0001.tif")
    assert st.dtype == "uint16" and st.bit_depth == 12 and st.frames.max() <= 4095
    out = tmp_path / "cmp"
    rc = main(["compare", sample, "--measurement", str(fdir / "measurement.toml"), "--scene", small,
               "--models", "raw,eq12,render", "--spp", "32", "--out", str(out)])
    text = capsys.readouterr().out
    assert rc == 0, text
    assert "calibration check passed" in text
    with open(out / "compare.csv") as fh:
        assert [r["source"] for r in csv.DictReader(fh)] == ["measurement", "raw", "eq12", "render"]
    # bad calibration or missing shots: exit 2, one line naming the argument, nothing written
    rc = main(["compare", sample, "--measurement", str(fdir / "measurement.toml"), "--scene", small,
               "--injector-px", "2,99", "--out", str(tmp_path / "bad1")])
    err = capsys.readouterr().err
    assert rc == 2 and "--injector-px" in err and "outside" in err and not (tmp_path / "bad1").exists()
    rc = main(["compare", sample, "--images", str(tmp_path / "none" / "<time>" / "*.tif"),
               "--pixel-size-mm", "1.2", "--injector-px", "2,32", "--out", str(tmp_path / "bad2")])
    err = capsys.readouterr().err
    assert rc == 2 and "no image files" in err and "none" in err
    rc = main(["compare", sample, "--images", str(fdir / "frame_*.tif"), "--time", "0.0005",
               "--out", str(tmp_path / "bad3")])
    err = capsys.readouterr().err
    assert rc == 2 and "--pixel-size-mm" in err and "--injector-px" in err


def _plume(shape, inj, axis, length_px=40.0, width_px=3.0, side=1.0):
    """An analytic plume: Gaussian across the axis, brighter on the +lateral side (where the
    sheet enters), smooth error-function ends at the nozzle and at the tip (length_px)."""
    from scipy.special import erfc

    r, c = np.mgrid[: shape[0], : shape[1]] + 0.5
    d = np.stack([r - inj[0], c - inj[1]], axis=-1)
    s = d @ np.asarray(axis)
    lat = side * (d @ np.array([-axis[1], axis[0]]))
    w = width_px + 0.1 * np.clip(s, 0, None)
    return (np.exp(-0.5 * (lat / w) ** 2) * (1.0 + 0.5 * np.tanh(lat / w))
            * 0.25 * erfc((s - length_px) / 2.0) * erfc(-s / 2.0))


def test_register_recovers_a_known_magnification_and_shift():
    inj = (4.3, 40.0)
    meas = _plume((96, 80), inj, (1.0, 0.0))
    model = compare.registration.warp(meas, inj, 1 / 1.05, (0.0, 0.0))  # the measured spray 1.05 x the model's
    model = np.roll(model, (3, -2), axis=(0, 1))  # and displaced by (+3, -2) px
    reg = compare.register(meas, model, inj)
    assert reg["scale"] == pytest.approx(1.05, abs=2e-3)
    # the model's plume starts at inj + (3, -2); magnified by 1.05 about inj it starts at
    # inj + 1.05 (3, -2), so the measurement is it shifted by 1.05 (-3, 2) px
    assert reg["shift_px"] == pytest.approx([-3 * 1.05, 2 * 1.05], abs=0.1)
    assert reg["nrmse_after"] < 0.1 * reg["nrmse_before"]


def test_tilted_axis_maps_the_scene_camera_onto_the_measurement_grid(small_scene):
    """A 30-degree axis: the scene camera is sized to cover the tilted frame, and an analytic
    plume drawn on it (axis down) lands on the measurement grid along the tilted axis."""
    ang = np.radians(30.0)
    axis = (float(np.cos(ang)), float(np.sin(ang)))
    shape = (70, 90)
    cal = compare.Calibration(1.0e-3, (6.2, 20.7), axis)
    sc, gm = compare.scene_for_calibration(small_scene, cal, shape)
    assert sc.camera.image_shape == (gm.rows, gm.cols)
    assert sc.camera.pixel_size_m == pytest.approx(1.0e-3)
    geom = scene.place(sc, None, origin=(0, 0, 0), axis=(0, -1, 0))
    assert geom.injector_px == pytest.approx((gm.r0, gm.c0))
    canonical = _plume((gm.rows, gm.cols), geom.injector_px, (1.0, 0.0))
    on_grid = compare.to_measurement_grid(canonical, cal, gm, shape)
    expected = _plume(shape, cal.injector_px, axis)
    assert np.abs(on_grid - expected).max() < 0.05 * expected.max()  # bilinear re-gridding
    m = analysis.analyse_image(on_grid, cal.frame(shape))
    m0 = analysis.analyse_image(expected, cal.frame(shape))
    assert m.penetration_m == pytest.approx(m0.penetration_m, abs=0.3e-3)


def test_a_dark_noise_shot_is_refused_by_name(case, small_scene, renders, low_light, tmp_path):
    """A shot with sensor noise but no spray (missed trigger) among real ones."""
    import shutil

    pattern, bg = low_light
    imgs, geom = renders
    src = bg.parent / "250us"
    dst = tmp_path / "250us"
    shutil.copytree(src, dst)
    dark = sensor.draw_frames(np.zeros_like(imgs[TIMES[0]]), scene.with_overrides(small_scene, LOW_LIGHT), 1, seed=77)
    frames.write_tiff_frames(dst / "shot_07.tif", dark.frames[0], bit_depth=12)
    m = compare.measurement_from_pattern(str(tmp_path / "<time_us>us" / "*.tif"),
                                         compare.Calibration(geom.pixel_size_m, geom.injector_px), background=bg)
    with pytest.raises(compare.CompareError, match="shot_07.tif: no spray above the noise"):
        compare.compare(case, m, None, scene=small_scene, models=("eq12",))


def test_mirrored_sheet_flips_the_lateral_direction(small_scene):
    shape = (60, 50)
    inj = (3.4, 21.0)
    for mirrored in (False, True):
        cal = compare.Calibration(1.0e-3, inj, (1.0, 0.0), mirrored=mirrored)
        sc, gm = compare.scene_for_calibration(small_scene, cal, shape)
        geom = scene.place(sc, None, origin=(0, 0, 0), axis=(0, -1, 0))
        on_grid = compare.to_measurement_grid(_plume((gm.rows, gm.cols), geom.injector_px, (1.0, 0.0)),
                                              cal, gm, shape)
        # canonical: brighter toward +col (the sheet enters there); mirrored: toward -col
        expected = _plume(shape, inj, (1.0, 0.0), side=-1.0 if mirrored else 1.0)
        np.testing.assert_allclose(on_grid, expected, atol=1e-9)


def test_match_time_uses_the_readers_nearest_time_rule():
    # Case times as an EnSight case file prints them (6 significant digits): a measurement time
    # given to more digits matches the printed one (2.7e-6 relative apart, inside half a unit
    # in the 6th digit, 5e-6), and the nearest one of several is returned.
    from mitsuspray.compare.run import match_time

    case_times = [0.000123457, 0.000246914, 0.0005]
    assert match_time(0.0001234567, case_times) == 0.000123457
    assert match_time(0.0005, case_times) == 0.0005
    assert match_time(500 * 1e-6, case_times) == 0.0005  # "<time_us>" = 500
    # 0.08 % off is another time (snapshots 0.4 us apart at 0.5 ms are distinct CFD states),
    # which the readers refuse too: no snapshot rather than the neighbouring one.
    with pytest.raises(compare.CompareError, match=r"0\.0005004 s has no CFD snapshot.*0\.0005 s"):
        match_time(0.0005004, case_times)
    with pytest.raises(compare.CompareError, match="no snapshots"):
        match_time(0.0005, [])


def test_register_names_images_it_cannot_compare():
    # Mismatched shapes and NaN pixels are input errors: a clear error, not a silent start from
    # no shift followed by a broadcasting error (or NaN results) deep in the optimiser.
    inj = (4.3, 40.0)
    meas = _plume((96, 80), inj, (1.0, 0.0))
    with pytest.raises(ValueError, match=r"\(96, 80\).*\(90, 80\).*same shape"):
        compare.register(meas, meas[:90], inj)
    bad = meas.copy()
    bad[10, 10] = np.nan
    with pytest.raises(ValueError, match="model image holds 1 non-finite"):
        compare.register(meas, bad, inj)


def test_a_registration_scale_the_tips_do_not_share_is_no_calibration_claim():
    # a measurement that differs from the model only in brightness (gamma 0.5 of the model's
    # own image) registered at scale 1.28 with a -12 px shift, and was reported as a wrong
    # pixel size and injector; a wrong pixel size moves the tip by the same factor
    from mitsuspray.compare.check import calibration_check

    cal = compare.Calibration(1.5e-3, (4.0, 24.0))
    row = {"time_s": 1e-3, "scale": 1.28, "shift_px": [-12.2, 0.0], "nrmse_before": 0.3, "nrmse_after": 0.1}
    brightness = calibration_check([{**row, "tip_ratio": 1.02}], cal, "raw")
    assert not brightness["suspect"] and brightness["scale_unsupported_by_tip"]
    assert "no calibration error" in brightness["message"]
    size = calibration_check([{**row, "tip_ratio": 1.27}], cal, "raw")
    assert size["scale_suspect"] and "check pixel_size_m" in size["message"]


# ------------------------------------------------------------ frames made with numpy (fast)
PLUME_SHAPE = (64, 64)
PLUME_INJ = (2.5, 32.0)
PLUME_T = 0.0005


def _plume_frames(root, *, shape=PLUME_SHAPE, inj=PLUME_INJ, axis=(1.0, 0.0), n=5, peak=3000.0,
                  level=100.0, bg_level=None, bits=12, image=None, seed=0, name="shots"):
    """n noisy 12-bit shots of an analytic plume (or of ``image``, 0..1) under root/<name>/ and a
    5-frame background stack root/bg.tif; returns (pattern, background path)."""
    rng = np.random.default_rng(seed)
    img = _plume(shape, inj, axis) if image is None else image
    img = img / img.max() if img.max() > 0 else img
    top = 2 ** bits - 1
    for k in range(n):
        f = level + peak * img * (1 + 0.03 * rng.standard_normal()) + rng.normal(0, 5, shape)
        frames.write_tiff_frames(root / name / f"shot_{k}.tif", np.clip(f, 0, top), bit_depth=bits)
    bg = (level if bg_level is None else bg_level) + rng.normal(0, 5, (5,) + shape)
    frames.write_tiff_frames(root / "bg.tif", np.clip(bg, 0, top), bit_depth=bits)
    return str(root / name / "*.tif"), root / "bg.tif"


def _plume_compare(case, small_scene, pattern, bg, cal, **kw):
    m = compare.measurement_from_pattern(pattern, cal, background=bg, time_s=PLUME_T)
    kw.setdefault("models", ("eq12",))
    return compare.compare(case, m, None, scene=small_scene, **kw)


def test_a_blur_wider_than_the_frames_is_refused_by_name(case, small_scene, tmp_path, capsys):
    # --smooth-px 1e9 went on to a 60 GiB allocation traceback in the blur
    from mitsuspray.cli import main

    pattern, bg = _plume_frames(tmp_path)
    with pytest.raises(compare.CompareError, match=r"smooth_px = 1e\+09 px is a blur wider than the frames "
                                                   r"of .*shot_0.tif \(64x64 px\): at most 16 px"):
        _plume_compare(case, small_scene, pattern, bg, compare.Calibration(1.5e-4, PLUME_INJ), smooth_px=1e9)
    rc = main(["compare", str(io.sample_case_path()), "--images", pattern, "--time", "0.0005",
               "--background", str(bg), "--pixel-size-mm", "0.15", "--injector-px", "2.5,32",
               "--smooth-px", "1e9", "--models", "eq12", "--out", str(tmp_path / "o")])
    err = capsys.readouterr().err
    assert rc == 2 and "--smooth-px = 1e+09 px is a blur wider" in err and not (tmp_path / "o").exists()


def test_time_with_a_placeholder_pattern_is_refused(tmp_path, capsys, monkeypatch):
    # --time with 'ph/<time_us>us/*.tif' was ignored: the folder names' 0.25 and 0.5 ms were compared
    from mitsuspray.cli import main

    for t in ("250", "500"):
        _plume_frames(tmp_path, name=f"ph/{t}us")
    pattern = str(tmp_path / "ph" / "<time_us>us" / "*.tif")
    cal = compare.Calibration(1.5e-4, PLUME_INJ)
    with pytest.raises(compare.CompareError, match=r"<time_us>us/\*\.tif'.*<time_us> gives the times"):
        compare.measurement_from_pattern(pattern, cal, time_s=0.001)
    assert compare.measurement_from_pattern(pattern, cal).times_s == (0.00025, 0.0005)

    def no_read(*a, **k):
        raise AssertionError("a frame was read")

    monkeypatch.setattr(frames, "read_frames", no_read)
    monkeypatch.setattr(frames, "declared_shape", no_read)
    rc = main(["compare", str(io.sample_case_path()), "--images", pattern, "--time", "0.001",
               "--pixel-size-mm", "0.15", "--injector-px", "2.5,32", "--models", "eq12",
               "--out", str(tmp_path / "o")])
    err = capsys.readouterr().err
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert rc == 2 and len(lines) == 1 and "--time 0.001" in err and "--images" in err and "<time_us>" in err
    assert not (tmp_path / "o").exists()
    # a measurement TOML gives its own times too
    toml = tmp_path / "m.toml"
    toml.write_text(f'images = "{pattern}"\n[calibration]\npixel_size_mm = 0.15\ninjector_px = [2.5, 32]\n')
    rc = main(["compare", str(io.sample_case_path()), "--measurement", str(toml), "--time", "0.001",
               "--models", "eq12", "--out", str(tmp_path / "o")])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1 and "--time 0.001 with --measurement" in err[0], err
    assert not (tmp_path / "o").exists()


def test_one_shot_listed_for_two_times_is_refused(tmp_path):
    # the same files for 0.5 and 0.25 ms were compared, and the check then blamed the pixel size
    pattern, bg = _plume_frames(tmp_path)
    toml = tmp_path / "m.toml"
    toml.write_text(f'background = "{bg}"\n[[time]]\ntime_s = 0.0005\nimages = "{pattern}"\n'
                    f'[[time]]\ntime_s = 0.00025\nimages = "{pattern}"\n'
                    '[calibration]\npixel_size_mm = 0.15\ninjector_px = [2.5, 32]\n')
    with pytest.raises(compare.CompareError, match=r"is listed for time\[0\] \(0.0005 s\) and for time\[1\] "
                                                   r"\(0.00025 s\); each shot belongs to one time"):
        compare.load_measurement(toml)


def test_pixel_size_messages_speak_millimetres_and_stay_short(tmp_path, capsys):
    # "-1.2" in an mm option was reported as "got -0.0012" (metres); 1e300 printed 300 digits
    from mitsuspray.cli import main

    pattern, bg = _plume_frames(tmp_path)
    base = ["compare", str(io.sample_case_path()), "--images", pattern, "--time", "0.0005",
            "--background", str(bg), "--injector-px", "2.5,32", "--models", "eq12",
            "--scene", str(scene.scenes_dir() / "small_test.toml"), "--out", str(tmp_path / "o")]
    rc = main(base + ["--pixel-size-mm", "-1.2"])
    err = capsys.readouterr().err
    assert rc == 2 and "--pixel-size-mm: expected a finite number > 0, got '-1.2'" in err and "0.0012" not in err
    rc = main(base + ["--pixel-size-mm", "1e300"])
    err = capsys.readouterr().err
    assert rc == 2 and "light sheet" in err and "1e+300 mm" in err and "check --pixel-size-mm" in err
    assert max(len(line) for line in err.splitlines()) < 400


def test_frames_without_spray_near_the_injector_are_an_error(case, small_scene, tmp_path):
    # sparse low-count noise (a dark camera) passed every single-shot check and was compared
    # ("calibration check passed"); a 10-px blob in a corner gave a 26-px shift that "passed"
    cal = compare.Calibration(1.5e-4, PLUME_INJ, names={"pixel_size_m": "--pixel-size-mm",
                                                        "injector_px": "--injector-px", "axis_px": "--axis-px"})
    rng = np.random.default_rng(4)
    for k in range(5):
        frames.write_tiff_frames(tmp_path / "dark" / f"shot_{k}.tif", rng.poisson(0.05, PLUME_SHAPE), bit_depth=12)
    m = compare.measurement_from_pattern(str(tmp_path / "dark" / "*.tif"), cal, time_s=PLUME_T)
    with pytest.raises(compare.CompareError, match=r"t = 0.0005 s \(.*dark/shot_0.tif and 4 more\): no spray "
                                                   r"above the noise in the average of the shots.*20 x is needed"):
        compare.compare(case, m, None, scene=small_scene, models=("eq12",))
    r, c = np.mgrid[: PLUME_SHAPE[0], : PLUME_SHAPE[1]] + 0.5
    blob = np.exp(-((r - 55.0) ** 2 + (c - 6.0) ** 2) / (2 * 3.0 ** 2))
    pattern, bg = _plume_frames(tmp_path, image=blob, name="blob")
    with pytest.raises(compare.CompareError, match=r"--injector-px: no spray near the stated injector at \(row 2.5, "
                                                   r"col 32\) in t = 0.0005 s .*comes no closer than 5\d px"):
        _plume_compare(case, small_scene, pattern, bg, cal)
    # the plume itself, and the same plume detached from the nozzle (after the end of injection)
    pattern, bg = _plume_frames(tmp_path, name="plume")
    assert _plume_compare(case, small_scene, pattern, bg, cal).row(PLUME_T, "measurement")["boundary_found"]
    detached = _plume(PLUME_SHAPE, PLUME_INJ, (1.0, 0.0)) * (r > 18.0)
    pattern, bg = _plume_frames(tmp_path, image=detached, name="detached")
    row = _plume_compare(case, small_scene, pattern, bg, cal).row(PLUME_T, "measurement")
    assert "detached" in row["flag"]


def test_a_background_of_another_range_is_named(case, small_scene, tmp_path):
    # 16-bit shots with a 12-bit background, both uint16 and undeclared: the whole frame became
    # "spray" (tip at the frame edge), no flag
    import tifffile

    cal = compare.Calibration(1.5e-4, PLUME_INJ)
    rng = np.random.default_rng(5)
    img = _plume(PLUME_SHAPE, PLUME_INJ, (1.0, 0.0))
    level16 = 1600.0
    (tmp_path / "s16").mkdir()
    for k in range(5):
        f = level16 + 40000.0 * img / img.max() + rng.normal(0, 40, PLUME_SHAPE)
        tifffile.imwrite(tmp_path / "s16" / f"shot_{k}.tif", np.rint(f).astype(np.uint16))
    bg12 = tmp_path / "bg12.tif"
    tifffile.imwrite(bg12, np.rint(level16 / 16 + rng.normal(0, 3, (5,) + PLUME_SHAPE)).astype(np.uint16))
    m = compare.measurement_from_pattern(str(tmp_path / "s16" / "*.tif"), cal, background=bg12, time_s=PLUME_T)
    with pytest.raises(compare.CompareError, match=r"bg12.tif: after subtracting it the spray-free border of "
                                                   r"t = 0.0005 s .* sits at \+1[45]\d\d counts, 0\.\d+ x the "
                                                   r"threshold.*does not match the shots"):
        compare.compare(case, m, None, scene=small_scene, models=("eq12",))
    # a background brighter than the shots (another gain) used to be blamed on the shot ("no
    # light above the background ... an all-dark shot")
    bg_hi = tmp_path / "bg_hi.tif"
    tifffile.imwrite(bg_hi, np.rint(level16 * 40 + rng.normal(0, 40, (5,) + PLUME_SHAPE)).astype(np.uint16))
    m = compare.measurement_from_pattern(str(tmp_path / "s16" / "*.tif"), cal, background=bg_hi, time_s=PLUME_T)
    with pytest.raises(compare.CompareError, match=r"bg_hi.tif: after subtracting it the spray-free border of "
                                                   r".*shot_0.tif sits at -6\.\d+e\+04 counts \(\S+ x its noise"):
        compare.compare(case, m, None, scene=small_scene, models=("eq12",))
    # the matching background passes
    bg16 = tmp_path / "bg16.tif"
    tifffile.imwrite(bg16, np.rint(level16 + rng.normal(0, 40, (5,) + PLUME_SHAPE)).astype(np.uint16))
    m = compare.measurement_from_pattern(str(tmp_path / "s16" / "*.tif"), cal, background=bg16, time_s=PLUME_T)
    row = compare.compare(case, m, None, scene=small_scene, models=("eq12",)).row(PLUME_T, "measurement")
    assert row["boundary_found"] and "edge" not in row["flag"]


def test_12_bit_frames_in_plain_16_bit_tiffs_are_flagged_saturated(case, small_scene, tmp_path):
    # a 12-bit camera saved as plain uint16 TIFFs (no bit-depth tag): a core clipped at 4095
    # passed as unsaturated 16-bit counts
    import tifffile

    cal = compare.Calibration(1.5e-4, PLUME_INJ)
    rng = np.random.default_rng(7)
    img = _plume(PLUME_SHAPE, PLUME_INJ, (1.0, 0.0))
    (tmp_path / "s").mkdir()
    for k in range(5):
        f = 100.0 + 8000.0 * img / img.max() + rng.normal(0, 5, PLUME_SHAPE)
        tifffile.imwrite(tmp_path / "s" / f"shot_{k}.tif", np.clip(np.rint(f), 0, 4095).astype(np.uint16))
    bg = tmp_path / "bg.tif"
    tifffile.imwrite(bg, np.rint(100.0 + rng.normal(0, 5, (5,) + PLUME_SHAPE)).astype(np.uint16))
    pattern = str(tmp_path / "s" / "*.tif")
    m = compare.measurement_from_pattern(pattern, cal, background=bg, time_s=PLUME_T)
    res = compare.compare(case, m, None, scene=small_scene, models=("eq12",))
    row = res.row(PLUME_T, "measurement")
    assert row["saturated_shots"] == 5 and "5 of 5 shots saturated" in row["flag"]
    assert all(r["saturated_px"] > 0 and r["flag"].startswith("saturated") for r in res.shot_rows)
    assert any("bit depth 12 inferred" in f and "4095 = 2**12 - 1" in f and "bit_depth" in f for f in res.flags)
    # the declared bit depth overrides the inference
    m16 = compare.measurement_from_pattern(pattern, cal, background=bg, time_s=PLUME_T, bit_depth=16)
    res16 = compare.compare(case, m16, None, scene=small_scene, models=("eq12",))
    assert res16.row(PLUME_T, "measurement")["saturated_shots"] == 0
    assert not any("inferred" in f for f in res16.flags)


def test_the_sample_at_1_ms_detached_after_the_end_of_injection_is_compared(case, tmp_path):
    # render --frames of the sample at 1 ms (0.5 ms after the end of injection): its liquid
    # starts 35 mm downstream, and compare refused the frames as "no spray near the stated
    # injector ... comes no closer than 143 px and reaches 247 px"
    sc = scene.default_scene()
    geom = scene.place(sc, case.snapshot(0.001))
    cal = compare.Calibration(geom.pixel_size_m, geom.injector_px)
    res = pipeline.run_snapshot(case.snapshot(0.001), sc, ("eq12",))
    r, c = np.mgrid[: geom.image_shape[0], : geom.image_shape[1]] + 0.5
    # the render's frames start 143 px down (its dilute upstream droplets lie below the
    # threshold); eq12's own image starts at 118 px
    image = res.images["eq12"] * (r >= geom.injector_px[0] + 143.0)
    pattern, bg = _plume_frames(tmp_path, shape=geom.image_shape, image=image, name="t1ms")
    m = compare.measurement_from_pattern(pattern, cal, background=bg, time_s=0.001)
    out = compare.compare(case, m, None, scene=sc, models=("eq12",))
    row = out.row(0.001, "measurement")
    assert row["boundary_found"] and "spray detached from the injector" in row["flag"]
    assert abs(out.row(0.001, "eq12")["penetration_dev_rel"]) < 0.02
    # a spot where no CFD liquid is, at a detached time, is still no spray of that injector
    spot = np.exp(-((r - 300.0) ** 2 + (c - 20.0) ** 2) / (2 * 3.0 ** 2))
    pattern, bg = _plume_frames(tmp_path, shape=geom.image_shape, image=spot, name="spot")
    m = compare.measurement_from_pattern(pattern, cal, background=bg, time_s=0.001)
    with pytest.raises(compare.CompareError, match=r"injector_px: no spray near the stated injector .* comes no "
                                                   r"closer than 29\d px .*; the CFD's liquid starts 11\d px "
                                                   r"\(3\d.\d mm\) from the injector"):
        compare.compare(case, m, None, scene=sc, models=("eq12",))


def _model_frames(root, case, small_scene, cal, shape, name, model="eq12"):
    """Frames of ``model``'s own image of the sample at PLUME_T on the calibration's grid."""
    sc, gm = compare.scene_for_calibration(small_scene, cal, shape)
    res = pipeline.run_snapshot(case.snapshot(PLUME_T), sc, (model,))
    img = compare.to_measurement_grid(res.images[model], cal, gm, shape)
    return _plume_frames(root, shape=shape, image=img, name=name)


def test_a_wrong_spray_axis_is_named_not_blamed_on_pixel_size_or_injector(case, small_scene, tmp_path):
    # spray along +columns given --axis-px 1,0 used to be reported as a pixel size and injector
    # error with "values that would fit", never the axis
    px = scene.place(small_scene, case.snapshot(PLUME_T)).pixel_size_m
    shape, inj = (64, 64), (32.0, 2.5)
    names = {"pixel_size_m": "--pixel-size-mm", "injector_px": "--injector-px", "axis_px": "--axis-px"}
    pattern, bg = _model_frames(tmp_path, case, small_scene, compare.Calibration(px, inj, (0.0, 1.0)), shape, "cols")
    res = _plume_compare(case, small_scene, pattern, bg, compare.Calibration(px, inj, (1.0, 0.0), names=names))
    chk = res.calibration_check
    assert chk["status"] == "axis" and chk["suspect"], chk["message"]
    assert chk["suggested_axis_px"] == pytest.approx([0.0, 1.0], abs=0.05)
    assert chk["axis_nrmse"] <= compare.check.REG_MAX_NRMSE < chk["stated_axis_nrmse"]
    assert "check --axis-px" in chk["message"] and "would be" not in chk["message"]
    assert "suggested_pixel_size_m" not in chk and chk["message"] in res.flags
    # the right axis passes
    ok = _plume_compare(case, small_scene, pattern, bg, compare.Calibration(px, inj, (0.0, 1.0))).calibration_check
    assert ok["status"] == "passed" and not ok["suspect"], ok["message"]


def test_a_registration_that_explains_nothing_is_not_usable():
    # uniform noise "passed, scale 16.5, shift (-575, -19) px"; a 50-px square in a 4096^2 frame
    # "passed, scale 1.000, shift 0" because the optimiser never moved
    from mitsuspray.compare.check import calibration_check

    cal = compare.Calibration(1.5e-4, (4.0, 24.0))
    far = {"time_s": 1e-3, "scale": 16.5, "shift_px": [-575.0, -19.0], "nrmse_before": 0.45, "nrmse_after": 0.3}
    chk = calibration_check([far], cal, "render", (512, 512))
    assert chk["status"] == "not usable" and not chk["usable"] and not chk["suspect"]
    assert "calibration check not usable" in chk["message"] and "scale 16.5 lies outside" in chk["message"]
    out = {**far, "scale": 1.2, "shift_px": [-575.0, -19.0]}
    assert "injector (row -571.0, col 5.0) lies outside the 512x512" in calibration_check([out], cal, "r", (512, 512))[
        "message"]
    still = {"time_s": 1e-3, "scale": 1.0, "shift_px": [0.0, 0.0], "nrmse_before": 1.0, "nrmse_after": 1.0}
    assert "NRMSE 1.00" in calibration_check([still], cal, "render", (4096, 4096))["message"]
    moved = {"time_s": 1e-3, "scale": 1.1, "shift_px": [5.0, 0.0], "nrmse_before": 0.4, "nrmse_after": 0.38}
    assert "no better than none" in calibration_check([moved], cal, "render", (512, 512))["message"]
    good = {"time_s": 1e-3, "scale": 1.0, "shift_px": [0.1, 0.0], "nrmse_before": 0.05, "nrmse_after": 0.05}
    assert calibration_check([good], cal, "render", (512, 512))["status"] == "passed"
    # without an image model nothing is checked: not "passed"
    none = calibration_check([], cal, "render", (512, 512))
    assert none["status"] == "not checked" and "calibration not checked" in none["message"]


def test_the_tip_of_a_time_that_did_not_register_does_not_excuse_the_others_scale():
    # two times with their labels swapped: only one registered (scale 1.86, tip 1.64); the other's
    # tip (0.61) made the median 1.12, read as "the images differ in brightness, not in size", and
    # the check "passed"
    from mitsuspray.compare.check import calibration_check

    cal = compare.Calibration(1.2e-3, (2.0, 32.0))
    big = {"time_s": 2.5e-4, "scale": 1.863, "shift_px": [0.5, 0.0], "nrmse_before": 0.4, "nrmse_after": 0.08,
           "tip_ratio": 1.64}
    lost = {"time_s": 5e-4, "scale": 0.3, "shift_px": [0.0, 0.0], "nrmse_before": 0.5, "nrmse_after": 0.4,
            "tip_ratio": 0.61}
    chk = calibration_check([big, lost], cal, "render", (64, 64))
    assert chk["status"] == "suspect" and chk["scale_suspect"], chk["message"]
    assert chk["tip_ratio"] == pytest.approx(1.64) and "registration not usable at t = 0.0005 s" in chk["message"]


def test_frames_too_large_for_the_memory_limit_are_refused_before_decoding(case, small_scene, tmp_path,
                                                                           monkeypatch):
    # an 825 KB zlib TIFF declaring 20480^2 px reached 7 GB before a traceback
    import tifffile

    (tmp_path / "big").mkdir()
    tifffile.imwrite(tmp_path / "big" / "shot_0.tif", np.zeros((4096, 4096), np.uint16), compression="zlib")
    np.save(tmp_path / "big" / "shot_1.npy", np.zeros((2, 8, 8)))
    assert (tmp_path / "big" / "shot_0.tif").stat().st_size < 100_000
    assert frames.declared_shape(tmp_path / "big" / "shot_0.tif") == (1, 4096, 4096)
    assert frames.declared_shape(tmp_path / "big" / "shot_1.npy") == (2, 8, 8)
    monkeypatch.setattr(frames, "read_frames", lambda *a, **k: pytest.fail("a frame was decoded"))
    m = compare.measurement_from_pattern(str(tmp_path / "big" / "shot_0.tif"), compare.Calibration(1.5e-4, (2.5, 32.0)),
                                         time_s=PLUME_T)
    sc = scene.with_overrides(small_scene, {"grid.memory_limit_MB": 1000})
    with pytest.raises(compare.CompareError, match=r"shot_0.tif: declares 4096x4096 px frames \(1 at this time\); "
                                                   r"comparing them needs about 3328 MiB, above "
                                                   r"grid.memory_limit_MB of .*small_test.toml = 1000 MiB"):
        compare.compare(case, m, None, scene=sc, models=("eq12",))


def test_z_counts_the_model_side_and_gives_none_when_the_calibration_fails(case, small_scene, tmp_path, capsys):
    # z counted only the measurement's uncertainty; with a calibration error flagged the model
    # rows still read as model error
    import json

    from mitsuspray.cli import main

    px = scene.place(small_scene, case.snapshot(PLUME_T)).pixel_size_m
    shape, inj = (64, 64), (32.0, 2.5)
    pattern, bg = _model_frames(tmp_path, case, small_scene, compare.Calibration(px, inj, (0.0, 1.0)), shape, "cols")
    res = _plume_compare(case, small_scene, pattern, bg, compare.Calibration(px, inj, (0.0, 1.0)),
                         cfd_penetration_u_m=0.2e-3, cfd_cone_u_deg=1.5)
    row, meas = res.row(PLUME_T, "eq12"), res.row(PLUME_T, "measurement")
    u_model = np.hypot(px / np.sqrt(12), 0.2e-3)  # a deterministic model: no noise of its own
    assert row["model_penetration_u_res_m"] == pytest.approx(px / np.sqrt(12))
    assert row["model_penetration_u_noise_m"] == 0.0 and row["model_cone_angle_u_noise_deg"] == 0.0
    assert row["model_penetration_u_cfd_m"] == 0.2e-3 and row["model_cone_angle_u_cfd_deg"] == 1.5
    assert row["model_penetration_u_m"] == pytest.approx(u_model)
    assert row["model_cone_angle_u_deg"] == pytest.approx(np.hypot(row["model_cone_angle_u_res_deg"], 1.5))
    assert row["penetration_z"] == pytest.approx(row["penetration_dev_m"] / np.hypot(meas["penetration_u_m"], u_model))
    assert row["cone_angle_z"] == pytest.approx(row["cone_angle_dev_deg"] / np.hypot(
        meas["cone_angle_u_deg"], row["model_cone_angle_u_deg"]))
    assert "calibration check" not in row["flag"] and not row["calibration_failed"]
    wrong = _plume_compare(case, small_scene, pattern, bg, compare.Calibration(px, inj, (1.0, 0.0)))
    assert wrong.calibration_check["status"] == "axis"
    w = wrong.row(PLUME_T, "eq12")
    assert w["flag"].startswith("calibration check axis: z not given (calibration failed)")
    assert w["calibration_failed"] and np.isnan(w["penetration_z"]) and np.isnan(w["cone_angle_z"])
    assert np.isfinite(w["penetration_dev_m"])  # the deviation stays, flagged
    assert "calibration check" not in wrong.row(PLUME_T, "measurement")["flag"]
    # the command line: z printed as n/a, null in compare.json, a flag per row
    out = tmp_path / "cli"
    rc = main(["compare", str(io.sample_case_path()), "--images", pattern, "--background", str(bg),
               "--time", str(PLUME_T), "--pixel-size-mm", str(px * 1e3), "--injector-px", "32,2.5",
               "--axis-px", "1,0", "--models", "eq12", "--cfd-u-mm", "0.2", "--cfd-u-deg", "1.5",
               "--scene", str(scene.scenes_dir() / "small_test.toml"), "--out", str(out),
               "--set", "integrator.seed=5", "--set", "render.quick_spp=2", "--seed", "3"])
    text = capsys.readouterr().out
    assert rc == 0, text
    line = next(x for x in text.splitlines() if " eq12 " in x)
    assert line.endswith("n/a (calibration failed)") and "0.200" in line, text
    data = json.loads((out / "compare.json").read_text(), parse_constant=lambda c: pytest.fail(f"JSON holds {c}"))
    # the scene keys the command line replaced: --seed over --set integrator.seed
    assert data["cli_overrides"] == {"integrator.seed": 3, "render.quick_spp": 2}
    jrow = next(r for r in data["rows"] if r["source"] == "eq12")
    assert jrow["calibration_failed"] is True and jrow["penetration_z"] is None and jrow["cone_angle_z"] is None
    assert jrow["model_penetration_u_cfd_m"] == pytest.approx(0.2e-3) and jrow["model_cone_angle_u_cfd_deg"] == 1.5
    assert "n/a (calibration failed)" in (out / "report.md").read_text()
    with pytest.raises(compare.CompareError, match=r"cfd_cone_u_deg: must be an uncertainty >= 0, got -1"):
        _plume_compare(case, small_scene, pattern, bg, compare.Calibration(px, inj, (0.0, 1.0)), cfd_cone_u_deg=-1)


def test_a_pixel_size_off_by_2x_gives_no_z_and_names_the_pixel_size(case, small_scene, tmp_path):
    # half the true pixel size: "not usable", "neither the pixel size nor the injector is
    # checked", and a z of 57 printed as if the model were that far off (a "not usable" check
    # whose lengths agree keeps z: test_a_render_counts_its_own_noise_from_two_independent_halves)
    px = scene.place(small_scene, case.snapshot(PLUME_T)).pixel_size_m
    names = {"pixel_size_m": "--pixel-size-mm", "injector_px": "--injector-px", "axis_px": "--axis-px"}
    pattern, bg = _model_frames(tmp_path, case, small_scene, compare.Calibration(px, PLUME_INJ), PLUME_SHAPE, "m")
    m = compare.measurement_from_pattern(pattern, compare.Calibration(0.5 * px, PLUME_INJ, names=names),
                                         background=bg, time_s=PLUME_T)
    res = compare.compare(case, m, tmp_path / "out", scene=small_scene, models=("eq12",), figures=False)
    chk = res.calibration_check
    assert chk["status"] == "not usable", chk["message"]
    assert "the pixel size is the likely cause" in chk["message"] and "check --pixel-size-mm" in chk["message"]
    assert chk["suggested_pixel_size_m"] > 0.8 * px
    row = res.row(PLUME_T, "eq12")
    assert np.isnan(row["penetration_z"]) and np.isnan(row["cone_angle_z"]) and row["calibration_failed"]
    assert row["flag"].startswith("calibration check not usable (the tip lengths point at the pixel size): "
                                  "z not given (calibration failed)")
    assert np.isfinite(row["penetration_dev_m"])  # the deviation stays, flagged
    assert "n/a (calibration failed)" in (tmp_path / "out" / "report.md").read_text()


@pytest.mark.parametrize("factor", [1e-3, 1e3])
def test_a_pixel_size_orders_of_magnitude_off_is_named_not_the_scene(case, small_scene, tmp_path, factor):
    # 1000x too small: "check [placement] / camera.injector_in_frame in small_test.toml", a key
    # compare sets itself from the calibration; 1000x too large blamed the scene's [sheet]
    px = scene.place(small_scene, case.snapshot(PLUME_T)).pixel_size_m
    names = {"pixel_size_m": "--pixel-size-mm", "injector_px": "--injector-px", "axis_px": "--axis-px"}
    pattern, bg = _model_frames(tmp_path, case, small_scene, compare.Calibration(px, PLUME_INJ), PLUME_SHAPE, "m")
    m = compare.measurement_from_pattern(pattern, compare.Calibration(factor * px, PLUME_INJ, names=names),
                                         background=bg, time_s=PLUME_T)
    with pytest.raises(compare.CompareError, match=r"the calibration's camera .* sees none of the CFD "
                                                   r"spray .* the pixel size is the likely cause .*check "
                                                   r"--pixel-size-mm$") as err:
        compare.compare(case, m, None, scene=small_scene, models=("eq12",))
    assert "injector_in_frame" not in str(err.value) and "[sheet]" not in str(err.value)


def test_a_not_usable_check_names_the_pixel_size_only_when_the_lengths_say_so():
    from mitsuspray.compare.check import calibration_check

    cal = compare.Calibration(1.5e-4, (4.0, 24.0))
    lost = {"time_s": 1e-3, "scale": 1.0, "shift_px": [-20.0, 0.0], "nrmse_before": 0.6, "nrmse_after": 0.55}
    short = calibration_check([{**lost, "tip_ratio": 0.5}], cal, "render", (64, 64))
    assert short["status"] == "not usable" and short["suggested_pixel_size_m"] == pytest.approx(3e-4)
    assert "the measured spray is 0.5 x as long as the render image's" in short["message"]
    same = calibration_check([{**lost, "tip_ratio": 1.05}], cal, "render", (64, 64))
    assert "neither the pixel size nor the injector is checked" in same["message"]
    assert "suggested_pixel_size_m" not in same
    # a measured tip at the frame edge is a lower bound: a shorter spray says nothing
    edge = calibration_check([{**lost, "tip_ratio": 0.5, "measured_at_edge": True}], cal, "render", (64, 64))
    assert "suggested_pixel_size_m" not in edge


def test_an_absolute_threshold_is_counts_and_the_models_get_the_same_fraction_of_their_peak(case, small_scene,
                                                                                              tmp_path, capsys):
    # --threshold 300 was applied to the shots' counts and to the eq12 image's own units alike
    from mitsuspray.cli import main

    px = scene.place(small_scene, case.snapshot(PLUME_T)).pixel_size_m
    cal = compare.Calibration(px, PLUME_INJ)
    pattern, bg = _model_frames(tmp_path, case, small_scene, cal, PLUME_SHAPE, "m")  # peak ~3000 counts
    res = _plume_compare(case, small_scene, pattern, bg, cal, threshold=300.0)
    meas, row = res.row(PLUME_T, "measurement"), res.row(PLUME_T, "eq12")
    assert meas["boundary_found"] and row["boundary_found"], row["flag"]
    # the frames are the eq12 image itself: at the same relative level both boundaries agree
    assert abs(row["penetration_dev_m"]) < 1.5 * px and abs(row["cone_angle_dev_deg"]) < 3.0
    note = next(f for f in res.flags if "threshold 300 counts" in f)
    frac = float(note.split("counts = ")[1].split(" x ")[0])
    assert 0.05 < frac < 0.2 and "the models are thresholded at that fraction of their own peak" in note
    # a threshold above the measured peak is refused by name, before any model runs
    rc = main(["compare", str(io.sample_case_path()), "--images", pattern, "--background", str(bg),
               "--time", str(PLUME_T), "--pixel-size-mm", str(px * 1e3), "--injector-px", "2.5,32",
               "--models", "eq12", "--scene", str(scene.scenes_dir() / "small_test.toml"),
               "--threshold", "1e5", "--out", str(tmp_path / "o")])
    err = capsys.readouterr().err
    assert rc == 2 and "--threshold 100000: above the peak of the average of the shots at t = 0.0005 s" in err
    assert not (tmp_path / "o" / "compare.csv").exists()


def test_split_noise_estimates_the_variance_of_the_full_average():
    # independent check by Monte Carlo: values with variance c / n per render of n samples; the
    # squared estimate averages to the variance c / (n1 + n2) of the (n1 + n2)-sample average
    from mitsuspray.compare.uncertainty import half_counts, split_noise

    rng = np.random.default_rng(1)
    for n1, n2 in ((4, 4), (3, 1), (9, 8)):
        x1 = rng.normal(0.0, np.sqrt(2.0 / n1), 200_000)
        x2 = rng.normal(0.0, np.sqrt(2.0 / n2), 200_000)
        u2 = np.mean([split_noise(a, b, n1, n2) ** 2 for a, b in zip(x1, x2)])
        assert u2 == pytest.approx(2.0 / (n1 + n2), rel=0.02)
    assert split_noise(1.0, float("nan"), 4, 4) != split_noise(1.0, float("nan"), 4, 4)  # NaN
    assert half_counts(9) == (5, 4) and half_counts(2) == (1, 1)


def test_a_render_counts_its_own_noise_from_two_independent_halves(case, small_scene, tmp_path):
    # a sampled model's noise was not in z: the render is run as two halves with independent
    # seeds, their average compared and their difference its noise
    from mitsuspray.compare.uncertainty import NOISE_SEED_OFFSET

    px = scene.place(small_scene, case.snapshot(PLUME_T)).pixel_size_m
    shape, inj = (64, 64), (32.0, 2.5)
    cal = compare.Calibration(px, inj, (0.0, 1.0))
    pattern, bg = _model_frames(tmp_path, case, small_scene, cal, shape, "render", model="eq12")
    res = _plume_compare(case, small_scene, pattern, bg, cal, models=("eq12", "render"), spp=8, seed=5)
    # the same halves made here: 4 spp each, seeds 5 and 5 + 2^31
    sc, gm = compare.scene_for_calibration(small_scene, cal, shape)
    frame = cal.frame(shape)
    halves = [compare.to_measurement_grid(pipeline.run_snapshot(case.snapshot(PLUME_T), sc, ("render",), spp=4,
                                                                seed=s).images["render"], cal, gm, shape)
              for s in (5, (5 + NOISE_SEED_OFFSET) % 2**32)]
    a1, a2 = (analysis.analyse_image(h, frame, smooth_px=2.0) for h in halves)
    avg = analysis.analyse_image(0.5 * (halves[0] + halves[1]), frame, smooth_px=2.0)
    row, meas = res.row(PLUME_T, "render"), res.row(PLUME_T, "measurement")
    assert a1.penetration_m != a2.penetration_m  # the halves are independent renders
    assert row["penetration_m"] == pytest.approx(avg.penetration_m, rel=1e-9)
    assert row["model_penetration_u_noise_m"] == pytest.approx(abs(a1.penetration_m - a2.penetration_m) / 2)
    assert row["model_cone_angle_u_noise_deg"] == pytest.approx(abs(a1.cone_angle_deg - a2.cone_angle_deg) / 2)
    u_model = np.sqrt((px / np.sqrt(12)) ** 2 + row["model_penetration_u_noise_m"] ** 2)
    assert row["model_penetration_u_m"] == pytest.approx(u_model)
    assert row["penetration_z"] == pytest.approx(row["penetration_dev_m"] / np.hypot(meas["penetration_u_m"], u_model))
    assert res.row(PLUME_T, "eq12")["model_penetration_u_noise_m"] == 0.0
    # one sample per pixel cannot be split: the noise is not estimated, and the row says so
    one = _plume_compare(case, small_scene, pattern, bg, cal, models=("render",), spp=1)
    r1 = one.row(PLUME_T, "render")
    assert np.isnan(r1["model_penetration_u_noise_m"]) and "sampling noise is not estimated" in r1["flag"]
    assert r1["model_penetration_u_m"] == pytest.approx(px / np.sqrt(12))


def test_an_output_inside_the_measurement_folders_is_refused(tmp_path, capsys):
    """The shots are inputs: --out at or inside a folder that holds them, or the background's own
    folder, is refused, one line naming it, before anything is read or written; a folder beside
    the background is fine."""
    from mitsuspray.cli import main

    pattern, bg = _plume_frames(tmp_path / "m", name="shots")
    before = sorted(p.name for p in (tmp_path / "m").rglob("*"))
    args = ["compare", str(io.sample_case_path()), "--images", pattern, "--background", str(bg), "--time",
            str(PLUME_T), "--pixel-size-mm", "0.15", "--injector-px", "2.5,32", "--models", "eq12",
            "--scene", str(scene.scenes_dir() / "small_test.toml")]
    for out, why in ((tmp_path / "m" / "shots" / "cmp", "which holds the measurement's shots"),
                     (tmp_path / "m" / "shots", "which holds the measurement's shots"),
                     (tmp_path / "m", "is the folder of the background")):
        rc = main(args + ["--out", str(out)])
        err = capsys.readouterr().err.strip().splitlines()
        assert rc == 2 and len(err) == 1, err
        assert err[0].startswith(f"mitsuspray compare: error: --out {out}: ") and why in err[0]
    assert sorted(p.name for p in (tmp_path / "m").rglob("*")) == before
    assert main(args + ["--out", str(tmp_path / "m" / "cmp")]) == 0  # below the background's folder
    assert (tmp_path / "m" / "cmp" / "compare.csv").is_file()
    capsys.readouterr()
    # a measurement TOML named like one of compare's outputs, with --out its own folder, was
    # replaced by compare's report
    toml = tmp_path / "t" / "report.md"
    toml.parent.mkdir()
    toml.write_text(f'background = "{bg}"\n[[time]]\ntime_s = {PLUME_T}\nimages = "{pattern}"\n'
                    '[calibration]\npixel_size_mm = 0.15\ninjector_px = [2.5, 32]\n')
    before = toml.read_bytes()
    rc = main(["compare", str(io.sample_case_path()), "--measurement", str(toml), "--models", "eq12",
               "--scene", str(scene.scenes_dir() / "small_test.toml"), "--out", str(toml.parent)])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1 and "is the folder of the measurement file" in err[0], err
    assert toml.read_bytes() == before and sorted(toml.parent.iterdir()) == [toml]


def test_an_output_folder_that_cannot_be_one_is_refused_before_any_work(tmp_path, capsys):
    """--out on a file, or a folder name longer than the file system takes, is one line naming
    --out and exit 2, before frames or the snapshot are read."""
    from mitsuspray.cli import main

    pattern, bg = _plume_frames(tmp_path / "m", name="shots")
    args = ["compare", str(io.sample_case_path()), "--images", pattern, "--background", str(bg), "--time",
            str(PLUME_T), "--pixel-size-mm", "0.15", "--injector-px", "2.5,32", "--models", "eq12",
            "--scene", str(scene.scenes_dir() / "small_test.toml")]
    (tmp_path / "a_file").write_text("x")
    (tmp_path / "o" / "compare_images.png").mkdir(parents=True)  # a folder where a figure goes
    for out, why in ((tmp_path / "a_file", "expected an output folder"), (tmp_path / ("d" * 300), "bytes"),
                     (tmp_path / "o", "compare_images.png there is a directory")):
        rc = main(args + ["--out", str(out)])
        err = capsys.readouterr().err.strip().splitlines()
        assert rc == 2 and len(err) == 1, err
        assert err[0].startswith(f"mitsuspray compare: error: --out {out}") and why in err[0], err[0]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a_file", "m", "o"]
    assert (tmp_path / "a_file").read_text() == "x"
    assert [p.name for p in (tmp_path / "o").iterdir()] == ["compare_images.png"]  # nothing written beside it
