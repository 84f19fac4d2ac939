"""Scene files (TOML validation) and scene geometry (frame, projection, camera rays, sheet)."""

from pathlib import Path

import numpy as np
import pytest

from mitsuspray.parcels import EmptyCloudError, ParcelCloud
from mitsuspray.scene import (SceneError, default_scene, load_scene, place, scene_from_dict,
                              scenes_dir, with_overrides)
from mitsuspray.synthetic import synthetic_spray

SCENES = scenes_dir()


def _write(tmp_path: Path, text: str) -> Path:
    p = tmp_path / "scene.toml"
    p.write_text(text)
    return p


# ----------------------------------------------------------------------------- parsing
def test_default_scene_is_the_papers_experiment():
    s = default_scene()
    # Table 1 of the paper: 650 nm, isooctane at 20 degC, 100 kPa ambient.
    assert s.wavelength_m == pytest.approx(650e-9)
    assert s.fuel.name == "isooctane" and s.fuel.temperature_K == pytest.approx(293.15)
    assert s.ambient.name == "air" and s.ambient.pressure_Pa == pytest.approx(1e5)
    assert s.camera.scattering_angle_deg == 90.0
    assert s.camera.pixel_size_m == pytest.approx(0.3e-3)
    assert s.camera.image_shape == (320, 192)


@pytest.mark.parametrize("name", ["paper_isooctane_10MPa.toml", "small_test.toml"])
def test_bundled_scenes_load(name):
    # Reference: the file itself, read with the standard library's TOML parser.
    import tomllib

    raw = tomllib.loads((SCENES / name).read_text())
    s = load_scene(SCENES / name)
    cols, rows = raw["camera"]["resolution"]  # [cols, rows] in the file
    assert s.camera.image_shape == (rows, cols)
    assert s.camera.pixel_size_m == pytest.approx(raw["camera"]["field_of_view_mm"] * 1e-3 / cols, rel=1e-12)
    assert s.wavelength_m == pytest.approx(raw["wavelength_nm"] * 1e-9, rel=1e-12)
    assert s.sheet.thickness_m == pytest.approx(raw["sheet"]["thickness_mm"] * 1e-3, rel=1e-12)
    assert s.fuel.name == raw["fuel"]["name"] and s.ambient.pressure_Pa == raw["ambient"]["pressure_Pa"]


@pytest.mark.parametrize("text, message", [
    ("[sheet]\nthickness_mm = -1\n", "sheet.thickness_mm must be > 0, got -1"),
    ("[sheet]\nthicknes_mm = 1\n", "unknown scene key 'sheet.thicknes_mm'"),
    ("colour = 'red'\n", "unknown scene key 'colour'"),
    ("[camera]\nresolution = [0, 64]\n", "camera.resolution must be > 0"),
    ("[camera]\nscattering_angle_deg = 180\n", "camera.scattering_angle_deg must be < 180"),
    ("[camera]\nprojection = 'fisheye'\n", "camera.projection must be one of"),
    ("[sheet]\nprofile = 'gaussian'\npolarization = 'sideways'\n", "sheet.polarization"),
    ("[grid]\nkernel = 'tsc'\n", "grid.kernel must be one of"),
    ("[grid]\nvoxel_size_mm = 0.2\nresolution = [10, 10, 10]\n", "grid.resolution"),
    ("[integrator]\nspp = 0\n", "integrator.spp must be >= 1, got 0"),
    ("[integrator]\nspp = 2.5\n", "integrator.spp must be an integer"),
    ("[ambient]\ntemperature_K = -5\n", "ambient.temperature_K must be > 0"),
    ("wavelength_nm = 'red'\n", "wavelength_nm must be a number"),
    ("[camera]\nfield_of_view_mm = [10, 20]\nresolution = [64, 64]\n", "non-square pixels"),
    ("[sheet]\nthickness_definition = 'fwhm'\n", "sheet.thickness_definition applies only"),
    ("[placement]\naxis = [0, 0, 0]\n", "placement.axis must not be the zero vector"),
    ("[fuel]\nname = 'unobtainium'\n", "fuel.name = 'unobtainium'"),
    # accepted, then numpy's "lam value too large" after the render
    ("[camera]\nexposure_s = 1e300\n", "camera.exposure_s must be <= 10, got 1e+300"),
    # accepted, then "needs about 0 MiB ... above grid.memory_limit_MB = 0" (item 20)
    ("[grid]\nmemory_limit_MB = 1e-6\n", "grid.memory_limit_MB must be >= 1, got 1e-06"),
    # accepted, then the Mie core's "m: real part n must be >= 1e-12" at render time (item 20)
    ("[fuel.index]\ncauchy = [1e-300]\n", "fuel.index: Re m = 9.997e-301 at 650 nm"),
])
def test_bad_scene_keys_are_named(tmp_path, text, message):
    with pytest.raises(SceneError) as exc:
        load_scene(_write(tmp_path, text))
    assert message in str(exc.value)
    assert str(tmp_path / "scene.toml") in str(exc.value)


def test_invalid_toml_and_missing_file(tmp_path):
    with pytest.raises(SceneError, match="not valid TOML"):
        load_scene(_write(tmp_path, "[sheet\n"))
    with pytest.raises(SceneError, match="does not exist"):
        load_scene(tmp_path / "nope.toml")


def test_units_and_alternatives(tmp_path):
    s = load_scene(_write(tmp_path, """
[wavelength]
nm = 532
[sheet]
profile = "gaussian"
thickness_mm = 2.0
thickness_definition = "1/e2"
polarization = 30
[camera]
resolution = [100, 50]
magnification = 0.5
sensor_pixel_um = 20
"""))
    assert s.wavelength_m == pytest.approx(532e-9)
    assert s.camera.pixel_size_m == pytest.approx(40e-6)  # 20 um / 0.5
    assert s.camera.image_shape == (50, 100)
    assert s.sheet.gaussian_sigma_m == pytest.approx(0.5e-3)  # 1/e^2 full width = 4 sigma
    assert s.sheet.polarization_angle_rad == pytest.approx(np.pi / 6)
    # FWHM definition: sigma = FWHM / (2 sqrt(2 ln 2))
    g = with_overrides(s, {"sheet.thickness_definition": "fwhm"})
    assert g.sheet.gaussian_sigma_m == pytest.approx(2e-3 / 2.354820045)
    assert g.sheet.profile_weight(1e-3) == pytest.approx(0.5)  # half maximum at FWHM/2


def test_relative_index_from_materials():
    # isooctane / air at 650 nm, 20 degC, 100 kPa (the paper's Table 1): 1.389239, estimated
    # from published numbers only (CRC isooctane D and C lines interpolated in 1/lambda^2;
    # NIST/Ciddor air at 633 nm scaled to 100 kPa and 650 nm; see test_materials), good to ~1e-5.
    m = default_scene().relative_index()
    assert m.real == pytest.approx(1.389239, abs=3e-5) and m.imag == 0


def test_overrides_are_validated():
    s = default_scene()
    t = with_overrides(s, {"camera.resolution": [32, 16], "integrator.spp": 4})
    assert t.camera.image_shape == (16, 32) and t.integrator.spp == 4
    with pytest.raises(SceneError, match="integrator.spp must be >= 1"):
        with_overrides(s, {"integrator.spp": -3})


# ----------------------------------------------------------------------------- geometry
def _cloud(axis=(0.0, 0.0, 1.0), origin=(0.0, 0.0, 0.0), n=2000):
    return synthetic_spray(n, axis=axis, origin=origin)


@pytest.mark.parametrize("axis", [(0, 0, 1), (0, -1, 0), (1, 1, 0.3)])
def test_frame_is_right_handed_and_follows_the_cloud(axis):
    origin = np.array([0.01, -0.02, 0.03])
    g = place(default_scene(), _cloud(axis=axis, origin=origin))
    a = np.asarray(axis, float) / np.linalg.norm(axis)
    np.testing.assert_allclose(g.e_axis, a, atol=1e-12)
    np.testing.assert_allclose(g.origin, origin)
    R = g.rotation
    np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-12)
    assert np.linalg.det(R) == pytest.approx(1.0)
    np.testing.assert_allclose(np.cross(g.e_sheet, g.e_axis), g.e_normal, atol=1e-12)
    # world <-> scene frame round trip
    p = np.random.default_rng(1).normal(size=(5, 3))
    np.testing.assert_allclose(g.to_world(g.to_scene(p)), p, atol=1e-12)
    np.testing.assert_allclose(g.to_scene(origin + 0.01 * g.e_axis), [[0, 0.01, 0]][0], atol=1e-12)


@pytest.mark.parametrize("projection", ["telecentric", "perspective"])
def test_projection_conventions(projection):
    s = with_overrides(default_scene(), {"camera.projection": projection})
    g = place(s, _cloud())
    r, c = g.project(g.origin[None])
    assert (r[0], c[0]) == pytest.approx(g.injector_px, abs=1e-9)
    assert g.injector_px == pytest.approx((0.03 * 320, 0.5 * 192))
    # A point moved along +e_axis (in the sheet plane) moves along +rows, by d / pixel size.
    r2, c2 = g.project((g.origin + 0.01 * g.e_axis)[None])
    assert r2[0] - r[0] == pytest.approx(0.01 / g.pixel_size_m, rel=1e-9)
    assert c2[0] == pytest.approx(c[0], abs=1e-9)
    # The sheet travels right to left: +e_sheet is -col (non-mirrored camera view).
    r3, c3 = g.project((g.origin + 0.01 * g.e_sheet)[None])
    assert c3[0] - c[0] == pytest.approx(-0.01 / g.pixel_size_m, rel=1e-9)
    # Pixel centres: rays through (i+0.5, j+0.5) hit object-plane points that project back.
    o, d = g.camera_rays(np.array([0.5, 100.5]), np.array([0.5, 150.5]))
    t = ((g.sheet_center - o) @ g.e_normal) / (d @ g.e_normal)
    hit = o + t[:, None] * d
    rr, cc = g.project(hit)
    np.testing.assert_allclose(rr, [0.5, 100.5], atol=1e-8)
    np.testing.assert_allclose(cc, [0.5, 150.5], atol=1e-8)


def test_telecentric_rays_are_perpendicular_to_the_sheet():
    g = place(default_scene(), _cloud(axis=(0, -1, 0)))
    o, d = g.camera_rays()
    assert o.shape == (320, 192, 3)
    np.testing.assert_allclose(d, np.broadcast_to(-g.e_normal, d.shape), atol=0)
    assert np.abs(d @ g.e_sheet).max() == 0 and np.abs(d @ g.e_axis).max() == 0
    # ray origins are in front of the sheet on the camera side
    np.testing.assert_allclose(g.sheet_coordinate(o.reshape(-1, 3)), 0.5, rtol=1e-12)
    # depth grows away from the camera
    _, _, dep = g.project(np.array([g.origin, g.origin - 0.01 * g.e_normal]), depth=True)
    assert dep[1] - dep[0] == pytest.approx(0.01)


def test_sheet_irradiance_profile():
    s = with_overrides(default_scene(), {"sheet.offset_mm": 2.0, "sheet.irradiance_W_m2": 5.0})
    g = place(s, _cloud())
    p = g.origin + 0.02 * g.e_axis + 0.05 * g.e_sheet
    n = g.e_normal
    E = g.sheet_irradiance(np.array([p + 2e-3 * n, p + 2.49e-3 * n, p + 2.51e-3 * n, p]))
    np.testing.assert_array_equal(E, [5.0, 5.0, 0.0, 0.0])
    lo, hi = g.sheet_axial_range_m
    assert hi - lo == pytest.approx(0.10)
    out = g.sheet_irradiance((g.origin + 2e-3 * n + (hi + 1e-4) * g.e_axis)[None])
    assert out[0] == 0


def test_placement_errors():
    cloud = _cloud()
    bare = ParcelCloud(position=cloud.position, diameter=cloud.diameter, count=cloud.count,
                       source="bare.csv")
    with pytest.raises(SceneError, match=r"\[placement\] origin_m"):
        place(default_scene(), bare)
    g = place(scene_from_dict({"placement": {"origin_m": [0, 0, 0], "axis": [0, 0, 1]}}), bare)
    assert g.e_axis[2] == 1.0
    empty = cloud.subset(np.zeros(len(cloud), bool))
    with pytest.raises(EmptyCloudError, match="no parcels"):
        place(default_scene(), empty)
    far = ParcelCloud(position=cloud.position + [0, 0, 1.0], diameter=cloud.diameter,
                      count=cloud.count, origin=[0, 0, 0], axis=[0, 0, 1], source="far")
    with pytest.raises(SceneError, match="field of view"):
        place(default_scene(), far)
    off = with_overrides(default_scene(), {"sheet.offset_mm": 30.0})
    with pytest.raises(SceneError, match="light sheet"):
        place(off, cloud)
    tilted = with_overrides(default_scene(), {"sheet.direction": [0, 0.5, 1]})
    with pytest.raises(SceneError, match="not perpendicular"):
        place(tilted, cloud)


# ------------------------------------------------------------------------ camera lens
def test_acceptance_half_angle_of_the_paper_lens():
    """f/2.8 with ~10 mm of sensor across the 57.6 mm field (M = 0.1736):
    tan(a) = 1 / (2 N (1 + 1/M)) = 1 / (5.6 x 6.760) = 0.02642 -> a = 1.513 deg; the same lens
    given by focal length and distance (f = M D / (1 + M)) has the same cone; pinhole: 0."""
    from mitsuspray.scene import camera_acceptance_half_angle_rad

    s = default_scene()
    assert s.camera.lens == "thin"
    assert np.degrees(camera_acceptance_half_angle_rad(s)) == pytest.approx(1.513, abs=2e-3)
    f_mm = 0.1736 * 500.0 / 1.1736
    t = with_overrides(s, {"camera.magnification": None, "camera.focal_length_mm": f_mm})
    assert camera_acceptance_half_angle_rad(t) == pytest.approx(camera_acceptance_half_angle_rad(s), rel=1e-9)
    assert camera_acceptance_half_angle_rad(with_overrides(s, {"camera.lens": "pinhole"})) == 0.0
    # f/16 accepts 5.7x less
    f16 = with_overrides(s, {"camera.f_number": 16.0})
    assert np.tan(camera_acceptance_half_angle_rad(f16)) == pytest.approx(0.02642 * 2.8 / 16, rel=1e-3)


@pytest.mark.parametrize("overrides,message", [
    ({"camera.lens": "fisheye"}, "camera.lens must be one of 'pinhole', 'thin'"),
    ({"camera.f_number": 0.0}, "camera.f_number = 0 is not an aperture"),
    ({"camera.f_number": None, "camera.aperture_diameter_mm": 0.0},
     "camera.aperture_diameter_mm = 0 is a closed aperture"),
    ({"camera.magnification": None, "camera.focal_length_mm": 600.0}, "camera.focal_length_mm = 600 cannot focus"),
    ({"camera.magnification": None, "camera.focal_length_mm": 50.0, "camera.sensor_pixel_um": 20.0},
     "camera.focal_length_mm = 50 cannot form the stated field of view"),
    ({"camera.magnification": 0.5, "camera.sensor_pixel_um": 20.0},
     "camera.magnification = 0.5 cannot form the stated field of view"),
    ({"camera.focal_length_mm": 50.0}, "camera.focal_length_mm and camera.magnification are exclusive"),
    ({"camera.f_number": 0.1}, "camera.f_number = 0.1 is not an aperture"),
    ({"integrator.max_scattering_order": 0}, "integrator.max_scattering_order must be >= 1"),
    ({"integrator.max_scattering_order": -2}, "integrator.max_scattering_order must be >= 1"),
    ({"integrator.roulette_order": 0}, "integrator.roulette_order must be >= 1"),
    ({"optics.forward_truncation_deg": 90.0}, "optics.forward_truncation_deg must be < 90"),
    ({"optics.forward_truncation_deg": -1.0}, "optics.forward_truncation_deg must be >= 0"),
    ({"integrator.sheet_lobe_fraction": 1.0}, "integrator.sheet_lobe_fraction must be < 1"),
    ({"integrator.method": "foo"}, "integrator.method must be one of 'sheet', 'volpath'"),
    # a 1001-point table's last cell spans 0-3.62 deg (cosines uniform on [-1, 1])
    ({"optics.n_mu": 1001, "optics.forward_truncation_deg": 2.0},
     "optics.forward_truncation_deg = 2 lies inside the last cell of the optics.n_mu = 1001 table"),
    ({"sheet.irradiance_W_m2": 1e300}, "sheet.irradiance_W_m2 must be <= 1e+20"),
    ({"fuel.name": "air"}, "fuel.name = 'air' is a gas: the droplets must be a liquid"),
    # float32 ray origins ~1e7 mm away lost the voxels: +54 % brightness, -99 % at 1e8 mm
    ({"camera.projection": "perspective", "camera.distance_mm": 1e7},
     "camera.distance_mm = 1e+07 is more than 1000 times the field of view width"),
])
def test_bad_lens_order_and_truncation_name_the_key(overrides, message):
    with pytest.raises(SceneError) as exc:
        with_overrides(default_scene(), overrides)
    assert message in str(exc.value), str(exc.value)


def test_integrator_method_is_case_insensitive_like_the_other_choices():
    # "VOLPATH" used to render with the sheet integrator, silently
    sc = with_overrides(default_scene(), {"integrator.method": "VOLPATH"})
    assert sc.integrator.method == "volpath"


def test_perspective_camera_within_the_distance_bound_is_accepted():
    sc = default_scene()
    width_mm = sc.camera.resolution[0] * sc.camera.pixel_size_m * 1e3
    far = with_overrides(sc, {"camera.projection": "perspective", "camera.distance_mm": 999 * width_mm})
    assert far.camera.distance_m == pytest.approx(0.999 * width_mm)


def test_fuel_index_equal_to_the_ambient_is_refused_naming_the_key():
    # m = 1 gave numpy's "invalid value in divide" and an empty-array error at the optics stage
    sc = default_scene()
    n_ambient = sc.n_medium()
    with pytest.raises(SceneError, match=r"fuel.index: the droplets do not scatter"):
        with_overrides(sc, {"fuel.index": {"n": n_ambient}})
    with_overrides(sc, {"fuel.index": {"n": n_ambient * 1.01}})  # 1 % contrast: a real scene


@pytest.mark.parametrize("index", [{"n": 1e6}, {"n": 1.4, "k": 1e6}])
def test_index_beyond_the_mie_core_is_refused_at_load(index):
    with pytest.raises(SceneError, match=r"fuel.index: \|m\| = .* above the Mie core's limit"):
        with_overrides(default_scene(), {"fuel.index": index})


def test_place_names_an_axis_or_origin_of_the_wrong_length():
    # numpy's "cannot reshape array of size 2 into shape (3,)" before
    with pytest.raises(SceneError, match="placement axis must be 3 numbers"):
        place(default_scene(), None, origin=(0, 0, 0), axis=(0, 1))
    with pytest.raises(SceneError, match="placement origin must be 3 numbers"):
        place(default_scene(), None, origin=(0, 0, 0, 0), axis=(0, -1, 0))
