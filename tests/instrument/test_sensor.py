"""Sensor model: radiance -> electrons (camera equation), noise statistics, saturation, the
[sensor] scene section."""

import math
import re

import numpy as np
import pytest

from mitsuspray import scene as S
from mitsuspray.instrument import sensor as Z


@pytest.fixture(scope="module")
def small_scene():
    return S.load_scene(S.scenes_dir() / "small_test.toml")


def test_electrons_per_radiance_matches_image_side_camera_equation(small_scene):
    """Independent estimator: the image-side camera equation E = pi L T / (4 N_w^2),
    N_w = N (1 + M) (e.g. Smith, Modern Optical Engineering, ch. on radiometry), times the
    sensor pixel area and exposure, over the photon energy; the code uses the object side."""
    m12 = 12e-6 / small_scene.camera.pixel_size_m  # a lens that images a pixel onto 12 um
    sc = S.with_overrides(small_scene, {"camera.f_number": 4.0, "camera.exposure_s": 50e-6,
                                        "camera.magnification": m12,
                                        "sensor.pixel_pitch_um": 12.0, "sensor.laser_power_W": 3.0,
                                        "sensor.quantum_efficiency": 0.5, "sensor.lens_transmission": 0.8})
    L = 2.5e-3 * 3.0 / (sc.sheet.thickness_m * sc.sheet.height_m)  # radiance under 3 W over the sheet
    M = 12e-6 / sc.camera.pixel_size_m
    E_sensor = math.pi * L * 0.8 / (4 * (4.0 * (1 + M)) ** 2)  # W/m^2 on the sensor
    photons = E_sensor * (12e-6) ** 2 * 50e-6 / (6.62607015e-34 * 299792458.0 / 650e-9)
    got = 2.5e-3 * Z.electrons_per_radiance(sc)  # radiance 2.5e-3 per unit scene irradiance
    assert got == pytest.approx(0.5 * photons, rel=1e-12)


def test_pixel_pitch_is_the_cameras_and_a_contradiction_is_refused(small_scene):
    """The sensor pitch is magnification x object pixel (one magnification for the lens cone
    and the camera equation); a stated pitch that disagrees names both keys."""
    cam = small_scene.camera
    assert small_scene.sensor.pixel_pitch_m is None
    assert Z.sensor_pixel_pitch_m(small_scene) == pytest.approx(cam.lens_magnification * cam.pixel_size_m,
                                                                rel=1e-12)
    ok = cam.lens_magnification * cam.pixel_size_m * 1e6 * 1.005  # within the 1 % check
    S.with_overrides(small_scene, {"sensor.pixel_pitch_um": ok})
    with pytest.raises(S.SceneError, match=r"sensor.pixel_pitch_um.*camera.magnification"):
        S.with_overrides(small_scene, {"sensor.pixel_pitch_um": 20.0})
    # the paper scene: M = 0.1736 and 0.3 mm object pixels -> 52.1 um on the sensor
    paper = S.default_scene()
    assert Z.sensor_pixel_pitch_m(paper) == pytest.approx(0.1736 * 0.3e-3, rel=1e-3)


def test_pulse_energy_uses_fluence_and_ignores_exposure(small_scene):
    raw = {k: dict(v) if isinstance(v, dict) else v for k, v in small_scene.raw.items()}
    del raw["sensor"]["laser_power_W"]  # a pulsed sheet instead of small_test's CW power
    pulsed = S.scene_from_dict(raw, "small_test without laser_power_W")
    a = S.with_overrides(pulsed, {"sensor.pulse_energy_mJ": 2.0, "camera.exposure_s": 1e-6})
    b = S.with_overrides(pulsed, {"sensor.pulse_energy_mJ": 2.0, "camera.exposure_s": 1e-3})
    assert Z.electrons_per_radiance(a) == Z.electrons_per_radiance(b)
    fluence = 2e-3 / (a.sheet.thickness_m * a.sheet.height_m)  # J/m^2
    assert Z.effective_exposure_s(a) == pytest.approx(fluence / a.sheet.irradiance_W_m2, rel=1e-12)


def test_frame_statistics_follow_poisson_read_noise_and_quantisation(small_scene):
    """Mean and variance of a uniform image against the analytic noise model:
    var(counts) = (e + sigma_read^2) / g^2 + 1/12 (rounding)."""
    s = Z.SensorSpec(read_noise_e=15.0, laser_power_W=None, gain_e_per_count=2.0, dark_level_counts=80)
    e_target = 3000.0
    rad = np.full((128, 128), e_target / Z.electrons_per_radiance(small_scene, s))
    fr = Z.draw_frames(rad, small_scene, 4, s, seed=11)
    c = fr.frames.astype(float)
    mean_expected = e_target / 2.0 + 80
    n = c.size
    var_expected = (e_target + 15.0**2) / 4.0 + 1 / 12
    assert c.mean() == pytest.approx(mean_expected, abs=4 * math.sqrt(var_expected / n))
    # variance of a sample variance of n ~normal values: 2 var^2 / (n - 1)
    assert c.var(ddof=1) == pytest.approx(var_expected, abs=4 * var_expected * math.sqrt(2 / (n - 1)))
    assert fr.expected == pytest.approx(np.full(rad.shape, mean_expected))
    assert (fr.saturated_px == 0).all()


def test_saturation_clips_at_full_well_and_adc_and_is_counted(small_scene):
    s = Z.SensorSpec()
    rad = np.zeros((32, 32))
    rad[:4] = 3 * s.full_well_e / Z.electrons_per_radiance(small_scene, s)  # 4 rows far above the well
    fr = Z.draw_frames(rad, small_scene, 2, s, seed=0)
    assert (fr.frames[:, :4] == s.adc_max).all()
    assert (fr.saturated_px == 4 * 32).all()
    assert fr.frames.max() <= s.adc_max and fr.frames.dtype == np.uint16
    # a mean of 1e20 electrons (numpy's Poisson refuses ~9e18: "lam value too large") is a
    # saturated pixel like any other
    rad[:4] = 1e20 / Z.electrons_per_radiance(small_scene, s)
    fr = Z.draw_frames(rad, small_scene, 1, s, seed=0)
    assert (fr.frames[:, :4] == s.adc_max).all() and fr.saturated_px[0] == 4 * 32


def test_a_seed_that_is_not_an_integer_is_refused(small_scene):
    rad = np.full((4, 4), 1.0)
    with pytest.raises(Z.SensorError, match="seed must be an integer"):  # 1.7 used to be 1
        Z.draw_frames(rad, small_scene, 1, seed=1.7)


def test_frames_reproducible_one_by_one(small_scene):
    rad = np.full((16, 16), 2000.0 / Z.electrons_per_radiance(small_scene))  # 2000 e-: mid-range
    all3 = Z.draw_frames(rad, small_scene, 3, seed=5).frames
    third = Z.draw_frames(rad, small_scene, 1, seed=7).frames[0]
    np.testing.assert_array_equal(all3[2], third)
    assert not np.array_equal(all3[0], all3[1])


def test_sensor_section_validation(small_scene):
    with pytest.raises(S.SceneError, match="sensor.quantum_eff"):
        S.with_overrides(small_scene, {"sensor.quantum_eff": 0.5})
    with pytest.raises(S.SceneError, match="sensor.quantum_efficiency"):
        S.with_overrides(small_scene, {"sensor.quantum_efficiency": 1.5})
    with pytest.raises(S.SceneError, match="exclusive"):
        S.with_overrides(small_scene, {"sensor.laser_power_W": 1.0, "sensor.pulse_energy_mJ": 1.0})
    with pytest.raises(S.SceneError, match="sensor.dark_level_counts"):
        S.with_overrides(small_scene, {"sensor.bit_depth": 8, "sensor.dark_level_counts": 300})
    with pytest.raises(S.SceneError, match="sensor.bit_depth"):
        S.with_overrides(small_scene, {"sensor.bit_depth": 20})
    with pytest.raises(S.SceneError, match="sensor.gain_e_per_count"):
        S.with_overrides(small_scene, {"sensor.gain_e_per_count": "high"})
    with pytest.raises(S.SceneError, match="sensor.pulse_energy_mJ must be <= 1e"):  # NaN counts
        S.scene_from_dict({"sensor": {"pulse_energy_mJ": 1e300}})
    with pytest.raises(S.SceneError, match="sensor.laser_power_W must be <= 1e"):
        S.with_overrides(small_scene, {"sensor.laser_power_W": 1e300})
    sc = S.with_overrides(small_scene, {"sensor.bit_depth": 10, "sensor.full_well_e": 10000,
                                        "sensor.dark_level_counts": 23})
    assert sc.sensor.gain == pytest.approx(0.95 * 10000 / (1023 - 23))
    assert S.default_scene().sensor == Z.SensorSpec()  # the paper's file states the defaults


def test_bad_radiance_is_refused(small_scene):
    with pytest.raises(Z.SensorError, match="negative"):
        Z.draw_frames(-np.ones((4, 4)), small_scene, 1)
    with pytest.raises(Z.SensorError, match="frames"):
        Z.draw_frames(np.ones((4, 4)), small_scene, 0)


def test_write_camera_frames_folder(small_scene, tmp_path):
    import tomllib

    from mitsuspray.instrument import frames
    from mitsuspray import engine as render

    geom = S.place(small_scene, None, origin=(0, 0, 0), axis=(0, -1, 0))
    rows, cols = geom.image_shape
    img = np.zeros((rows, cols))
    img[10:30, 30:34] = 5e-4
    res = render.RenderResult(image=img, seconds=0, spp=1, seed=0,
                              metadata={"snapshot": {"time_s": 0.0005}}, geometry=geom)
    info = Z.write_camera_frames(res, small_scene, tmp_path / "f", 3)
    assert info["n_frames"] == 3 and info["bit_depth"] == 12
    meta = tomllib.loads((tmp_path / "f" / "measurement.toml").read_text())
    assert meta["time"][0]["time_s"] == 0.0005
    assert meta["calibration"]["injector_px"] == list(geom.injector_px)
    st = frames.read_shot_set(str(tmp_path / "f" / "frame_*.tif"))
    assert len(st) == 3 and st.bit_depth == 12
    # an existing folder that is not a frames folder is never overwritten
    (tmp_path / "mine").mkdir()
    (tmp_path / "mine" / "notes.txt").write_text("keep")
    with pytest.raises(Z.SensorError, match="mine.*not a frames folder"):
        Z.write_camera_frames(res, small_scene, tmp_path / "mine", 2)
    assert (tmp_path / "mine" / "notes.txt").read_text() == "keep"
    # the last seed: the background frame's seed wraps like the frames' (was refused, late)
    import json

    Z.write_camera_frames(res, small_scene, tmp_path / "wrap", 2, seed=2**32 - 1)
    assert json.loads((tmp_path / "wrap" / "frames.json").read_text())["background_seed"] == 1
    # rewriting an earlier frames folder replaces it, leaving no temporary folder behind
    Z.write_camera_frames(res, small_scene, tmp_path / "f", 2)
    assert len(list((tmp_path / "f").glob("frame_*.tif"))) == 2
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".")]


def _render_of(scene, value):
    from mitsuspray import engine as render

    geom = S.place(scene, None, origin=(0, 0, 0), axis=(0, -1, 0))
    img = np.zeros(geom.image_shape)
    img[10:30, 30:34] = value
    return render.RenderResult(image=img, seconds=0, spp=1, seed=0,
                               metadata={"snapshot": {"time_s": 0.0005}}, geometry=geom)


@pytest.mark.parametrize("value, sensor, message", [
    # an image far below one count of a noiseless sensor: every frame is the dark level
    (1e-12, {"read_noise_e": 0.0}, "every frame holds 100 counts in every pixel (the image is "
                                   "below one count"),
    # a background above the full well: every frame at the ADC top
    (5e-4, {"background_e": 1e6}, "every frame holds 4095 counts in every pixel (the ADC top"),
])
def test_frames_compare_would_refuse_are_not_written(small_scene, tmp_path, value, sensor, message):
    # written, then refused by compare ("every pixel holds 100: an all-dark (or constant)
    # frame carries no image")
    sc = S.with_overrides(small_scene, {f"sensor.{k}": v for k, v in sensor.items()})
    with pytest.raises(Z.SensorError, match=re.escape(message)):
        Z.write_camera_frames(_render_of(sc, value), sc, tmp_path / "f", 2)
    assert list(tmp_path.iterdir()) == []


def test_a_constant_background_frame_is_written_with_a_warning(small_scene, tmp_path):
    sc = S.with_overrides(small_scene, {"sensor.read_noise_e": 0.0})
    with pytest.warns(UserWarning, match="the background frame holds 100 counts in every pixel "
                                         r"\(read noise and background, 0 counts rms"):
        info = Z.write_camera_frames(_render_of(sc, 5e-4), sc, tmp_path / "f", 2)
    assert info["n_frames"] == 2 and (tmp_path / "f" / "background.tif").is_file()
    # read back with the peer reader: a zero-radiance frame of a noiseless sensor with no
    # background electrons is the scene's dark level in every pixel of the camera's image
    import tifffile

    assert sc.sensor.background_e == 0.0 and sc.sensor.read_noise_e == 0.0
    bg = np.squeeze(tifffile.imread(tmp_path / "f" / "background.tif"))
    assert bg.dtype == np.uint16 and bg.shape == tuple(sc.camera.image_shape)
    assert (bg == sc.sensor.dark_level_counts).all()
    assert sorted(p.name for p in (tmp_path / "f").glob("frame_*.tif")) == ["frame_0000.tif", "frame_0001.tif"]


def test_check_frames_sensor_bounds_the_signal_range():
    Z.check_frames_sensor(Z.SensorSpec())  # 3995 counts of signal: fine
    Z.check_frames_sensor(Z.SensorSpec(gain_e_per_count=8000.0))  # a full well = 2 counts
    with pytest.raises(Z.SensorError, match=r"a full pixel is 1.99 counts"):
        Z.check_frames_sensor(Z.SensorSpec(gain_e_per_count=16000 / 1.99))
    with pytest.raises(Z.SensorError, match=r"leaves 1 count\(s\) below the ADC top 4095"):
        Z.check_frames_sensor(Z.SensorSpec(dark_level_counts=4094))
