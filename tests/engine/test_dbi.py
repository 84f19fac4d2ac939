"""Diffuse back-illumination (DBI) render: physics checks and bad input.

References: Beer-Lambert exp(-n C_ext L) with C_ext from the peer library miepython
(Prahl) on the same input; the forward-scattered fraction inside the collection cone
integrated here from miepython's phase function (a separate estimator); the large-particle
extinction limit Q_ext -> 2 (van de Hulst, "Light Scattering by Small Particles", 1957,
sec. 8.22: half of the extinction is diffraction into a lobe of width ~ lambda / d).
"""

from __future__ import annotations

import math
import warnings

import numpy as np
import pytest

import miepython

from mitsuspray.engine import dbi
from mitsuspray import engine as render
from mitsuspray import io as io_mod, scene as scene_mod
from mitsuspray.scene import SceneError, place, scene_from_dict

from test_render_physics import MieOptics, _cloud, _lattice  # noqa: E402

WL = 650e-9
SPACING = 0.125e-3
SLAB_N = 2e-3  # slab thickness along the line of sight, m
G = lambda d: math.pi * d * d / 4  # noqa: E731


def _scene(emission_deg=0.2, res=8, fov_mm=6.0, fuel=None, **bl):
    back = {"source_diameter_mm": 200.0, "source_distance_mm": 100.0,
            "emission_half_angle_deg": emission_deg, "lens_half_angle_deg": 0.05, **bl}
    return scene_from_dict({
        "name": "dbi_test",
        "camera": {"resolution": [res, res], "field_of_view_mm": fov_mm,
                   "injector_in_frame": [0.5, 0.5]},
        "fuel": fuel or {"name": "isooctane"},
        "grid": {"voxel_size_mm": 0.25, "n_size_bins": 1},
        "optics": {"n_mu": 20001, "sub_diameters": 1},
        "integrator": {"spp": 16, "seed": 1},
        "backlight": back}, "dbi_test.toml")


_OPTICS: dict = {}


def _optics(scene, d):
    """MieOptics (miepython) of one diameter; the backlight does not change the optics, so
    one table serves every collection angle (all test scenes share fuel, ambient, 650 nm)."""
    key = (float(d), str(scene.fuel), str(scene.ambient))
    if key not in _OPTICS:
        _OPTICS[key] = MieOptics(scene, d, n_mu=20001)
    return _OPTICS[key]


def _slab(d, count):
    q = _lattice((-5e-3, -5e-3, -0.5 * SLAB_N), (5e-3, 5e-3, 0.5 * SLAB_N), SPACING)
    return _cloud(q, d, count)


def _tau_centre(cloud, scene, optics, spp, seed=1):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # the slab is wider than the view on purpose
        inp = render.prepare(cloud, scene, optics=optics)
        res = dbi.render_dbi(cloud, inputs=inp, spp=spp, seed=seed, cfd_plv=False)
    return res, float(res.tau[2:6, 2:6].mean())


def _mie_forward_fraction(scene, d, theta_c):
    """Fraction of C_sca within theta_c of forward, from miepython's phase function."""
    m = scene.n_droplet() / scene.n_medium()
    x = math.pi * d * scene.n_medium() / WL
    th = np.linspace(0.0, theta_c, 4001)
    p = miepython.i_unpolarized(m, x, np.cos(th), norm="one")
    return float(2 * math.pi * np.trapezoid(p * np.sin(th), th))


def test_thin_medium_tau_is_beer_lambert_with_exact_cext():
    # d = 2 um: the diffraction lobe (~ lambda/d ~ 19 deg) is far wider than the 0.2 deg
    # collection cone, so the scattered light recorded is < 1e-4 of the extinction.
    d, count = 2e-6, 8.0
    sc = _scene(0.2)
    opt = _optics(sc, d)
    res, tau = _tau_centre(_slab(d, count), sc, opt, spp=16)
    n = count / SPACING**3
    tau_ref = n * opt.c_ext1 * SLAB_N  # miepython C_ext
    assert 0.02 < tau_ref < 0.2
    assert tau == pytest.approx(tau_ref, rel=1e-3)
    assert float(res.tau_beer_lambert[2:6, 2:6].mean()) == pytest.approx(tau_ref, rel=1e-4)


@pytest.fixture(scope="module")
def paradox():
    """Apparent extinction of 20 um droplets (x = 97) versus collection half-angle."""
    d, count = 20e-6, 0.05
    out = {}
    for theta in (0.2, 6.0):
        sc = _scene(theta)
        opt = _optics(sc, d)
        res, tau = _tau_centre(_slab(d, count), sc, opt, spp=256)
        n = count / SPACING**3
        out[theta] = (tau / (n * SLAB_N) / G(d), opt, sc, res)
    return out


def test_apparent_extinction_falls_from_2x_to_1x_geometric(paradox):
    small, opt, _, _ = paradox[0.2]
    large = paradox[6.0][0]
    q_ext = opt.c_ext1 / G(20e-6)  # miepython Q_ext = 2.116 at x = 97
    assert 1.9 < small <= q_ext * 1.001  # inside the diffraction lobe: ~ Q_ext ~ 2
    assert 0.9 < large < 1.25  # past the lobe (x theta ~ 10): diffraction half recorded
    assert small / large > 1.7


@pytest.mark.parametrize("theta", [0.2, 6.0])
def test_apparent_extinction_matches_cone_corrected_cext_from_miepython(paradox, theta):
    c_app, opt, sc, res = paradox[theta]
    F = _mie_forward_fraction(sc, 20e-6, math.radians(theta))
    c_corr = (opt.c_ext1 - F * opt.c_sca1) / G(20e-6)
    # MC noise of the scattered-in part ~ 1 % (16 px x 256 paths); the lens cone (0.05
    # deg) and second-order forward scattering are below that here.
    assert c_app == pytest.approx(c_corr, rel=0.03)
    # the deterministic corrected model of the render (F from its own table: miepython
    # point values on 20001 cosines, renormalised by the trapezoid rule, which over the
    # 5-cell diffraction peak of x = 97 shifts F by ~1 %) agrees to that accuracy
    assert float(res.tau_corrected[2:6, 2:6].mean()) / float(res.tau_beer_lambert[2:6, 2:6].mean()) \
        == pytest.approx(c_corr * G(20e-6) / opt.c_ext1, rel=0.015)


def test_opaque_slab_gives_the_detection_floor_without_nan():
    # Strongly absorbing droplets (user index k = 0.1), tau_ext ~ 90: I/I0 below the floor.
    sc = _scene(5.0, fuel={"index": {"n": 1.4, "k": 0.1}}, min_transmission=1e-4)
    d = 5e-6
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        cloud = _slab(d, 2000.0)
        res = dbi.render_dbi(cloud, sc, spp=16, cfd_plv=False)
    assert np.isfinite(res.tau).all() and np.isfinite(res.transmission).all()
    assert res.inputs.grid_info["max_optical_depth_normal"] > 20
    np.testing.assert_allclose(res.tau_beer_lambert[2:6, 2:6], -math.log(1e-4), rtol=1e-12)
    np.testing.assert_allclose(res.tau[2:6, 2:6], -math.log(1e-4), rtol=1e-12)
    assert res.tau.max() <= -math.log(1e-4) + 1e-12


def test_side_scatter_and_dbi_share_voxels_and_optics():
    # One prepare() -> both renders; the DBI Beer-Lambert tau of the centre pixels equals
    # the column sum of the shared grid's sigma_t along the line of sight (numpy here).
    d, count = 5e-6, 0.5
    sc = _scene(1.0)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        cloud = _slab(d, count)
        inp = render.prepare(cloud, sc)
        side = render.render_snapshot(cloud, inputs=inp, spp=4)
        res = dbi.render_dbi(cloud, inputs=inp, spp=4, cfd_plv=False)
    assert res.inputs.medium is inp.medium and res.inputs.optics is inp.optics
    assert side.image.max() > 0
    col = inp.medium.sigma_t.astype(np.float64).sum(axis=2) * inp.medium.voxel[2]
    i0, j0 = np.array(col.shape) // 2
    tau_col = float(col[i0 - 4:i0 + 4, j0 - 4:j0 + 4].mean())
    assert float(res.tau_beer_lambert[2:6, 2:6].mean()) == pytest.approx(tau_col, rel=2e-3)


@pytest.mark.parametrize("key, value, msg", [
    ("source_diameter_mm", 5.0, "backlight.source_diameter_mm"),
    ("lens_half_angle_deg", 0.0, "backlight.lens_half_angle_deg"),
    ("lens_half_angle_deg", 90.0, "backlight.lens_half_angle_deg"),
    ("emission_half_angle_deg", 0.0, "backlight.emission_half_angle_deg"),
    ("emission_half_angle_deg", "wide", "backlight.emission_half_angle_deg"),
    ("min_transmission", 0.0, "backlight.min_transmission"),
    ("colour", 1, "backlight.colour"),
    ("estimator", "fast", "backlight.estimator"),
    ("deterministic_spp", 0, "backlight.deterministic_spp"),
    ("deterministic_spp", 2.5, "backlight.deterministic_spp"),
    ("residual_smoothing_voxels", -0.5, "backlight.residual_smoothing_voxels"),
])
def test_bad_backlight_names_the_key(key, value, msg):
    with pytest.raises(SceneError) as exc:
        _scene(**{key: value})
    assert "dbi_test.toml" in str(exc.value) and msg in str(exc.value)


def test_lens_cone_from_f_number_and_magnification():
    # thin lens: tan(theta_L) = M / (2 N (1 + M)); f/2.8 at M = 0.25 -> 1.023 deg
    sc = scene_from_dict({
        "camera": {"resolution": [8, 8], "magnification": 0.25, "sensor_pixel_um": 20.0,
                   "f_number": 2.8},
        "backlight": {"source_diameter_mm": 100.0, "source_distance_mm": 200.0}}, "x.toml")
    assert math.degrees(sc.backlight.lens_half_angle_rad) == pytest.approx(
        math.degrees(math.atan(0.25 / (2 * 2.8 * 1.25))), rel=1e-12)
    assert math.degrees(sc.backlight.collection_half_angle_rad) == pytest.approx(
        math.degrees(math.atan(50.0 / 200.0)), rel=1e-12)  # Lambertian: the source's radius
    with pytest.raises(SceneError, match="backlight.lens_half_angle_deg"):
        scene_from_dict({"camera": {"resolution": [8, 8], "lens": "pinhole"},
                         "backlight": {"source_diameter_mm": 100.0, "source_distance_mm": 200.0}},
                        "x.toml")


def test_diffuser_inside_the_grid_and_no_backlight_are_refused():
    d = 5e-6
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        cloud = _slab(d, 0.5)
        with pytest.raises(dbi.DBIError, match="backlight.source_distance_mm"):
            dbi.render_dbi(cloud, _scene(1.0, source_distance_mm=0.5), spp=1)
        with pytest.raises(dbi.DBIError, match=r"\[backlight\]"):
            dbi.render_dbi(cloud, scene_from_dict({"camera": {"resolution": [8, 8]}}), spp=1)


def test_forward_fraction_of_a_linear_table_is_exact():
    # p = (1 + mu) / (4 pi): F(theta) = (1 - c)(3 + c) / 4 with c = cos theta (by hand)
    mu = np.linspace(-1, 1, 101)
    p = (1 + mu) / (4 * math.pi)
    for th in (0.01, 0.3, 1.0, 2.5):
        c = math.cos(th)
        assert dbi.forward_fraction(mu, p[None], th)[0] == pytest.approx((1 - c) * (3 + c) / 4, rel=1e-12)


def test_pipeline_reports_dbi_and_raw_plv_liquid_length_next_to_mie_penetration():
    from mitsuspray import pipeline
    from mitsuspray.io import sample_snapshot
    from mitsuspray.scene import load_scene, scenes_dir

    cloud = sample_snapshot()
    sc = load_scene(scenes_dir() / "dbi_isooctane_460nm.toml",
                    {"camera.resolution": [48, 80], "backlight.spp": 2, "optics.n_mu": 20001,
                     "optics.sub_diameters": 8, "grid.n_size_bins": 4})
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        res = pipeline.run_snapshot(cloud, sc, models=("raw", "dbi", "raw_plv"))
    dbi_row, raw_plv = res.row("dbi"), res.row("raw_plv")
    ll = res.metadata["dbi"]["liquid_length_mm"]
    # no spp given to the pipeline: the scene's [backlight] spp, and the metadata says so
    assert dbi_row["spp"] == 2 and res.metadata["dbi"]["settings"]["spp"] == 2
    assert res.metadata["dbi"]["settings"]["spp_from"] == "backlight.spp"
    assert dbi_row["penetration_m"] * 1e3 == pytest.approx(ll["dbi_render"]["0.0002"])
    assert raw_plv["penetration_m"] * 1e3 == pytest.approx(ll["raw_cfd_plv"]["0.0002"])
    # independent: the raw-CFD PLV of cfd_metrics on the same line of sight and pixels
    from mitsuspray.analysis import cfd as cfd_metrics

    g = res.geometry
    ref = cfd_metrics.projected_liquid_volume(cloud, line_of_sight=g.camera_dir,
                                              pixel_size_m=g.pixel_size_m, origin=g.origin,
                                              axis=g.e_axis).penetration_m[0.2e-3]
    assert raw_plv["penetration_m"] == pytest.approx(ref, rel=1e-12)
    # the sample's spray tip is steep: the DBI and raw-CFD lengths agree within 3 pixels
    assert abs(dbi_row["penetration_m"] - raw_plv["penetration_m"]) < 3 * g.pixel_size_m
    assert "dbi" not in res.images  # tau is not compared with radiance images


def test_bundled_dbi_scene_is_460nm_with_a_backlight():
    from mitsuspray.scene import load_scene, scenes_dir

    sc = load_scene(scenes_dir() / "dbi_isooctane_460nm.toml")
    assert sc.wavelength_m == pytest.approx(460e-9)
    # Lambertian 150 mm diffuser 500 mm behind: theta_c = atan(75 / 500)
    assert sc.backlight.collection_half_angle_rad == pytest.approx(math.atan(75 / 500))
    # 18 mm pupil 500 mm away: theta_L = atan(9 / 500)
    assert sc.backlight.lens_half_angle_rad == pytest.approx(math.atan(9 / 500))


def test_field_lens_setup_needs_the_lens_cone_convolution():
    # Diffuser light only inside the lens cone (1 deg): the recorded scattered light is the
    # source cone convolved with the lens cone, not a 1 deg step. The MC follows the rays;
    # the corrected Beer-Lambert model integrates the phase table against the acceptance
    # kernel; the step model (miepython forward fraction inside 1 deg) overestimates the
    # recorded light (too small C_app).
    d, count = 20e-6, 0.05
    sc = _scene("lens", lens_half_angle_deg=1.0)
    opt = _optics(sc, d)
    res, tau = _tau_centre(_slab(d, count), sc, opt, spp=256)
    n = count / SPACING**3
    c_app = tau / (n * SLAB_N) / G(d)
    c_kernel = float(res.tau_corrected[2:6, 2:6].mean()) / (n * SLAB_N) / G(d)
    F = _mie_forward_fraction(sc, d, math.radians(1.0))
    c_step = (opt.c_ext1 - F * opt.c_sca1) / G(d)
    assert c_app == pytest.approx(c_kernel, rel=0.03)
    assert c_app / c_step > 1.05


@pytest.mark.parametrize("ts, tl", [(1.0, 1.0), (1.0, 0.3), (0.3, 1.0), (2.0, 0.1)])
def test_acceptance_kernel_integrates_to_the_source_cone(ts, tl):
    # For every camera direction the accepted incoming directions are the source disk, so
    # integral A(theta) 2 pi theta d theta = pi theta_src^2 (planar geometry, exact).
    th = np.linspace(0.0, ts + tl, 20001)
    A = dbi.acceptance(th, ts, tl)
    assert np.trapezoid(A * 2 * np.pi * th, th) == pytest.approx(np.pi * ts * ts, rel=1e-6)
    # theta = 0: the camera direction itself must lie in the source cone (Gauss quadrature
    # of that step in r is good to ~1e-2)
    assert A[0] == pytest.approx(1.0 if tl <= ts else (ts / tl) ** 2, abs=1e-2)
    assert (np.diff(A) <= 1e-3).all()  # non-increasing (up to the quadrature of the r step)


def test_collected_fraction_reduces_to_the_forward_fraction_without_lens_cone():
    mu = np.linspace(-1, 1, 2001)
    p = (1 + mu) / (4 * math.pi)
    for th in (0.05, 0.3, 1.0):
        c = math.cos(th)
        assert dbi.collected_fraction(mu, p[None], th, 0.0)[0] == pytest.approx(
            (1 - c) * (3 + c) / 4, rel=1e-5)


def test_lens_cone_from_focal_length_and_f_number():
    # 50 mm f/2.8 lens 500 mm from the spray: pupil 17.86 mm -> tan theta_L = 8.93 / 500
    sc = scene_from_dict({
        "camera": {"resolution": [8, 8], "f_number": 2.8, "distance_mm": 500.0},
        "backlight": {"source_diameter_mm": 100.0, "source_distance_mm": 200.0,
                      "focal_length_mm": 50.0}}, "x.toml")
    assert math.tan(sc.backlight.lens_half_angle_rad) == pytest.approx(25.0 / 2.8 / 500.0)
    with pytest.raises(SceneError, match="backlight.focal_length_mm"):  # no f-number to use
        scene_from_dict({"camera": {"resolution": [8, 8], "aperture_diameter_mm": 10.0},
                         "backlight": {"source_diameter_mm": 100.0, "source_distance_mm": 200.0,
                                       "focal_length_mm": 50.0}}, "x.toml")


def test_dbi_scene_does_not_need_the_sheet_to_hit_the_spray():
    d = 5e-6
    sc = _scene(1.0)
    raw = {**sc.raw, "sheet": {"offset_mm": 40.0}}  # the slab spans only +-1 mm about the sheet plane
    sc2 = scene_from_dict(raw, "dbi_test.toml")
    side = scene_from_dict({k: v for k, v in raw.items() if k != "backlight"}, "side.toml")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        slab = _slab(d, 0.5)
        # the premise: this sheet misses every droplet, which a side-scatter scene refuses
        with pytest.raises(SceneError, match="no parcel lies inside the light sheet"):
            place(side, slab)
        geom = place(sc2, slab)  # no SceneError: the light sheet plays no part in DBI
    assert geom.coverage["in_sheet"] == 0.0
    assert geom.coverage["in_view"] > 0.0
    assert geom.image_shape == (8, 8)  # the scene's camera, as asked
    # the sheet where the scene file puts it: 40 mm from the injector (at 0) along the normal
    assert float(geom.sheet_center @ geom.e_normal) == pytest.approx(40e-3, rel=1e-12)


class _IsotropicOptics:
    """One size class with an isotropic phase function (for the multiple-scattering check)."""

    n_bins = 1
    truncation_deg = 0.0

    def __init__(self, n_mu=2001):
        self.mu = np.linspace(-1.0, 1.0, n_mu)
        self.phase = np.full((1, n_mu), 1.0 / (4.0 * math.pi))


def _slab_transmission_reference(tau, albedo, cos_min, n=400_000, seed=7):
    """Separate estimator written for this test: analog 1D Monte Carlo of a plane-parallel,
    isotropically scattering slab of optical thickness ``tau`` lit at normal incidence;
    returns the energy leaving the far face within acos(cos_min) of the normal. By
    reciprocity this is I/I0 of a camera looking along the normal at a Lambertian back-light
    that covers those directions."""
    rng = np.random.default_rng(seed)
    z = np.zeros(n)
    mu = np.ones(n)
    w = np.ones(n)
    out = 0.0
    alive = np.ones(n, bool)
    for _ in range(400):
        idx = np.nonzero(alive)[0]
        if idx.size == 0:
            break
        s = -np.log1p(-rng.random(idx.size))
        zn = z[idx] + mu[idx] * s
        back = zn >= tau
        front = zn < 0
        out += float(w[idx][back & (mu[idx] >= cos_min)].sum())
        stay = ~(back | front)
        alive[idx[~stay]] = False
        keep = idx[stay]
        z[keep] = zn[stay]
        w[keep] *= albedo
        mu[keep] = 2.0 * rng.random(keep.size) - 1.0
    return out / n


@pytest.mark.parametrize("tau, albedo", [(2.0, 0.9), (0.5, 1.0)])
def test_multiple_scattering_transmission_matches_a_1d_slab_monte_carlo(tau, albedo):
    # A slab 2 mm thick, 40 mm wide (20 thicknesses: lateral leakage negligible), seen at
    # normal incidence through a 2 mm view; the diffuser subtends 89.4 deg half-angle.
    sc = scene_from_dict({
        "camera": {"resolution": [4, 4], "field_of_view_mm": 2.0,
                   "injector_in_frame": [0.5, 0.5]},
        "backlight": {"source_diameter_mm": 20000.0, "source_distance_mm": 100.0,
                      "lens_half_angle_deg": 0.05, "max_scattering_order": 200}}, "ms.toml")
    geom = place(sc, None, origin=(0.0, 0.0, 0.0), axis=(0.0, 0.0, 1.0))
    h = 0.5e-3
    shape = (80, 80, 4)
    sig = np.full(shape, tau / (shape[2] * h))
    inp = render.inputs_from_arrays(geom, sc, sig, albedo * sig[None], (-20e-3, -20e-3, -1e-3),
                                    h, _IsotropicOptics())
    res = dbi.render_dbi(None, inputs=inp, spp=4096, seed=3, cfd_plv=False)
    ref = _slab_transmission_reference(tau, albedo, math.cos(sc.backlight.collection_half_angle_rad))
    # MC noise: ~1.5e-3 (render, 65536 paths) and ~8e-4 (reference)
    assert float(res.transmission.mean()) == pytest.approx(ref, abs=6e-3)
    assert ref > math.exp(-tau) + 0.05  # the scattered light matters here


def test_dbi_kernels_serve_every_snapshot():
    """The backlight's and the grid's placement enter the DBI kernels as opaque values: the
    bundled sample's 0.25 ms and 1 ms snapshots (grids of different shape and corner) render
    with the same compiled kernels (Dr.Jit's kernel history; literals compiled one per
    snapshot)."""
    from mitsuspray._llvm import configure
    from mitsuspray.io import sample_snapshot
    from mitsuspray.models.dbi import VALIDATE_BACKLIGHT
    from mitsuspray.scene import default_scene, with_overrides

    configure()  # picks the libLLVM before drjit loads
    import drjit as dr

    sc = with_overrides(default_scene(), VALIDATE_BACKLIGHT)

    def big_kernels(t):
        dr.kernel_history()  # clears the history
        dbi.render_dbi(sample_snapshot(t), sc, spp=2, seed=0)
        return {k["hash"] for k in dr.kernel_history() if k.get("operation_count", 0) > 300}

    dr.set_flag(dr.JitFlag.KernelHistory, True)
    try:
        ka, kb = big_kernels(0.00025), big_kernels(0.001)
    finally:
        dr.set_flag(dr.JitFlag.KernelHistory, False)
    assert ka and kb == ka


def test_liquid_running_past_the_frame_is_flagged_as_a_lower_bound():
    # the liquid length was the last pixel centre, unflagged, when the PLV still reached the
    # threshold in the last row (a hostile test: 2.6 mm for a 10-mm slab seen over 3 mm)
    from types import SimpleNamespace

    from mitsuspray.models import SnapshotContext
    from mitsuspray.models import dbi as dbi_model

    geom = SimpleNamespace(injector_px=(0.0, 4.0), pixel_size_m=1e-3)
    plv = np.zeros((8, 8))
    plv[:, 3:5] = 3.4e-3  # above both ECN levels down to the last row
    assert dbi.frame_limited(plv) == {0.2e-3: True, 2e-3: True}
    assert dbi.liquid_length(plv, geom)[0.2e-3] == pytest.approx(7.5e-3)  # the last pixel centre
    short = plv.copy()
    short[5:] = 0.0
    assert dbi.frame_limited(short) == {0.2e-3: False, 2e-3: False}
    res = SimpleNamespace(metrics={"liquid_length_m": {"dbi_render": dbi.liquid_length(plv, geom)},
                                   "liquid_length_frame_limited": dbi.frame_limited(plv)})
    ctx = SnapshotContext(shared={"dbi": {"result": res, "spp": 4}})
    row = dbi_model._row("dbi")(None, SimpleNamespace(scene=None), ctx)
    assert row["flag"] == "liquid length at the frame edge (a lower bound)"
    assert row["penetration_m"] == pytest.approx(7.5e-3)


def _edge_transmission(r_blur, pixel, cols, n_x=4001):
    """Separate estimator, double precision: I/I0 of each column of a camera focused on the
    object plane, looking past an opaque half-plane (lateral x < 0, the edge between the
    middle columns) a distance z in front of or behind it. The lens's directions, uniform in
    solid angle within theta_L of the line of sight, meet that plane uniformly over a disk
    of radius r = z tan(theta_L) about the pixel's object point (to O(theta_L^2)); the
    point at x is dimmed by the disk's segment beyond the edge, averaged over the pixel."""
    def segment(s):  # fraction of the unit disk with u < -s
        s = np.clip(s, -1.0, 1.0)
        return (np.arccos(s) - s * np.sqrt(1.0 - s * s)) / np.pi

    out = []
    for j in range(cols):
        x = (j - cols // 2 + (np.arange(n_x) + 0.5) / n_x) * pixel
        out.append(float(np.mean(1.0 - segment(x / r_blur))))
    return np.array(out)


@pytest.mark.parametrize("lens_deg, emission", [(0.01, 90.0), (0.01, "lens"), (0.005, 90.0)])
def test_a_lens_cone_below_0_02_deg_still_blurs_out_of_focus_objects(lens_deg, emission):
    # In float32, cos(0.01 deg) = 1: the lens cone was sampled as 1 - u (1 - cos) = 1, every
    # direction the line of sight, a pinhole: an opaque edge 10 mm out of focus imaged sharp
    # (columns of 0 and 1) instead of blurred over 2 z tan(theta_L) = 3.5 um.
    px, cols, z0, hz = 0.5e-6, 16, 10e-3, 10e-6
    sc = scene_from_dict({
        "camera": {"resolution": [cols, 2], "field_of_view_mm": cols * px * 1e3,
                   "injector_in_frame": [0.5, 0.5]},
        "backlight": {"source_diameter_mm": 200.0, "source_distance_mm": 100.0,
                      "lens_half_angle_deg": lens_deg, "emission_half_angle_deg": emission}},
        "edge.toml")
    geom = place(sc, None, origin=(0.0, 0.0, 0.0), axis=(0.0, 0.0, 1.0))
    sig = np.zeros((2, 1, 1))
    sig[0] = 50.0 / hz  # tau = 50 for x < 0, a layer hz thick z0 behind the object plane
    # (the diffuser side: paths start a grid diagonal before the focus, so not in front)
    inp = render.inputs_from_arrays(geom, sc, sig, 0.0 * sig[None], (-1e-3, -0.5e-3, -z0 - hz),
                                    (1e-3, 1e-3, hz), _IsotropicOptics())
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # a 0.01 deg source cone is below the phase table's cell
        res = dbi.render_dbi(None, inputs=inp, spp=4096, seed=5, cfd_plv=False)
    got = np.sort(res.transmission.mean(axis=0))  # the edge's side in the image: either way
    r = (z0 + 0.5 * hz) * math.tan(math.radians(lens_deg))
    ref = _edge_transmission(r, px, cols)
    # binomial noise of 8192 paths per column: <= 0.0055 rms
    print(f"max |MC - analytic| = {np.abs(got - ref).max():.4f}")
    assert np.abs(got - ref).max() < 0.025, (got, ref)
    assert 0.1 < ref[cols // 2] < 0.9  # the reference itself is blurred: a real check


def _tapered_spray_plv(rows=200, cols=64, length_px=120.0, width_px=4.0):
    """A PLV image (mm^3/mm^2) of a spray tapering to its tip at ``length_px`` rows: the axis
    value 5e-3 (1 - x / L)^1.5, a Gaussian lateral profile widening downstream."""
    x = np.arange(rows) + 0.5
    y = np.arange(cols) + 0.5 - cols / 2
    a = 5e-3 * np.clip(1 - x / length_px, 0, None) ** 1.5
    w = width_px * (0.5 + x / length_px)
    return a[:, None] * np.exp(-y[None] ** 2 / (2 * w[:, None] ** 2))


@pytest.mark.parametrize("noise", [2e-5, 1e-4])  # 0.1 and 0.5 of the low ECN threshold
def test_liquid_length_is_robust_to_pixel_noise(noise):
    # The lateral maximum of each row of a noisy image read the length long (+0.46 mm at 128
    # against 1024 paths per pixel); noise at half the threshold anywhere downstream reached
    # it, reading the frame edge. The ECN processing smooths first.
    from types import SimpleNamespace

    from mitsuspray.analysis.cfd import farthest_crossing

    geom = SimpleNamespace(injector_px=(0.0, 32.0), pixel_size_m=1e-3)  # 1 px = 1 mm
    plv = _tapered_spray_plv()
    x_mm = np.arange(plv.shape[0]) + 0.5

    def unsmoothed(p):  # the old rule: the maximum of each row of the raw image
        return farthest_crossing(p.max(axis=1), x_mm, 0.2e-3)

    truth = unsmoothed(plv)
    # the exact crossing of the noise-free image: 120 (1 - (0.2 / 5)^(2/3)) = 106.0 rows
    assert truth == pytest.approx(120 * (1 - 0.04 ** (2 / 3)), abs=0.05)
    rng = np.random.default_rng(1)
    noisy = [plv + rng.normal(0, noise, plv.shape) for _ in range(100)]
    new = np.array([dbi.liquid_length(p, geom)[0.2e-3] for p in noisy]) * 1e3 - truth
    old = np.array([unsmoothed(p) for p in noisy]) - truth
    print(f"noise {noise:g}: bias/sd unsmoothed {old.mean():+.2f}/{old.std():.2f} px, "
          f"smoothed {new.mean():+.2f}/{new.std():.2f} px")
    assert abs(new.mean()) < (0.3 if noise < 5e-5 else 1.5)  # px
    assert new.std() < 0.5 * old.std() or old.mean() > 10  # the old rule: spread or frame edge
    assert old.mean() > 0.8  # the unsmoothed rule is biased long: what the test guards against
    # without noise the smoothing costs under 0.2 px
    assert abs(dbi.liquid_length(plv, geom)[0.2e-3] * 1e3 - truth) < 0.2


def test_dbi_render_reports_the_liquid_length_noise():
    from mitsuspray.io import sample_snapshot
    from mitsuspray.models.dbi import VALIDATE_BACKLIGHT
    from mitsuspray.scene import default_scene, with_overrides

    sc = with_overrides(default_scene(), {**VALIDATE_BACKLIGHT, "camera.resolution": [48, 80],
                                          "camera.field_of_view_mm": 57.6})
    res = dbi.render_dbi(sample_snapshot(0.001), sc, spp=8, seed=0, cfd_plv=False)
    ll = res.metrics["liquid_length_m"]["dbi_render"]
    noise = res.metrics["liquid_length_noise_m"]["dbi_render"]
    assert set(noise) == set(ll)
    for t in ll:  # a few tenths of a 1.2 mm pixel at 8 paths per pixel, not zero
        assert 0 < noise[t] < 1.2e-3, noise
    assert dbi.dbi_metrics(res)["liquid_length_noise_mm"]["dbi_render"]["0.0002"] == \
        pytest.approx(noise[0.2e-3] * 1e3)


def _sample_near_nozzle(estimator, spp, seed, inputs=None):
    """The bundled 0.5 ms snapshot under the bundled DBI scene, 0.1 mm pixels over the dense
    first 12.8 mm (where the scattered light and its lateral paths matter most)."""
    if inputs is None:
        sc = scene_mod.load_scene(scene_mod.scenes_dir() / "dbi_isooctane_460nm.toml", overrides={
            "camera.resolution": [128, 128], "camera.field_of_view_mm": 12.8,
            "camera.injector_in_frame": [0.5, 0.02], "backlight.estimator": estimator})
        cloud = io_mod.read_snapshot(io_mod.sample_case_path(), time=5e-4)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # most of the spray lies outside this close-up
            inputs = render.prepare(cloud, sc)
    else:
        sc = scene_mod.with_overrides(inputs.scene, {"backlight.estimator": estimator})
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            inputs = render.prepare(inputs.cloud, sc, optics=inputs.optics)
    return dbi.render_dbi(inputs.cloud, inputs=inputs, spp=spp, seed=seed, cfd_plv=False), inputs


def test_residual_estimator_cuts_the_noise_without_moving_the_image():
    # The default ("residual") against the plain Monte Carlo paths it is built on, near the
    # nozzle at 0.5 ms (tau up to ~4.5): at the same 16 paths per pixel its per-pixel noise
    # in I/I0 (two seeds) is several times lower, and its absorbance 1 - I/I0 (linear in the
    # paths, so unbiased to compare) agrees with a long Monte Carlo run in total and in 1.5-mm
    # axial strips, where the deterministic corrected Beer-Lambert image alone is ~1 % high
    # (the multiply scattered light it leaves out: the check sees a missing residual).
    mc_long, inp = _sample_near_nozzle("monte_carlo", 256, 11)
    res = [_sample_near_nozzle("residual", 16, s, inp)[0] for s in (1, 2)]
    mc = [_sample_near_nozzle("monte_carlo", 16, s, inp)[0] for s in (1, 2)]

    def noise(pair):
        return float(np.sqrt(np.mean((pair[0].transmission - pair[1].transmission) ** 2) / 2))

    assert noise(res) < 0.3 * noise(mc)
    assert res[0].metadata["residual_smoothing_px"] == pytest.approx(
        1.25 * float(np.mean(inp.medium.voxel)) / 0.1, rel=1e-6)

    def strips(absorbance):
        return absorbance.sum(axis=1)[:120].reshape(8, 15).sum(axis=1)

    ref = strips(1.0 - mc_long.transmission)
    got = strips(1.0 - 0.5 * (res[0].transmission + res[1].transmission))
    corr = strips(1.0 - np.exp(-res[0].tau_corrected))
    # long run's own noise: ~0.1 % in total, <= 0.5 % per strip (two seeds measured)
    assert got.sum() / ref.sum() == pytest.approx(1.0, abs=0.004)
    np.testing.assert_allclose(got, ref, rtol=0.012)
    assert corr.sum() / ref.sum() - 1 > 0.006


@pytest.mark.parametrize("n_mu, warns", [(100001, True), ("auto", False)])
def test_a_table_coarser_than_the_recorded_forward_peak_warns(n_mu, warns):
    # 60 um droplets (first diffraction minimum 0.76 deg), 0.5 deg source, 0.25 deg lens:
    # 100001 cosines read tau 1.8 % high (validation/results/dbi_forward_peak.md)
    sc = _scene(0.5, lens_half_angle_deg=0.25)
    sc = scene_from_dict({**sc.raw, "optics": {"n_mu": n_mu, "sub_diameters": 1}}, "dbi_test.toml")
    with warnings.catch_warnings(record=True) as rec:
        warnings.simplefilter("always")
        res = dbi.render_dbi(_slab(60e-6, 0.02), sc, spp=2, cfd_plv=False)
    hit = [str(w.message) for w in rec if "do not resolve the forward peak" in str(w.message)]
    assert bool(hit) is warns
    if warns:
        need = int(hit[0].rsplit(">= ", 1)[1])
        assert 3.5e5 < need < 4e5  # 16 cells across 1 - cos(0.76 deg) = 8.7e-5
    assert res.metadata["optics"]["n_mu"] == (100001 if warns else 400001)
