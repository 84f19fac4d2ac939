"""The sheet integrator against stock Mitsuba ``volpath`` on the same medium, emitter and
camera; the size-resolved phase function against Mitsuba's chi^2 sampling test; camera
orientation against SceneGeometry.project; bad input refused before rendering.

References: Mitsuba 3.9.1's own ``volpath`` integrator (an independent estimator of the same
radiative transfer) and ``mitsuba.chi2.ChiSquareTest`` (Jakob et al., the test Mitsuba runs
on its own phase functions).
"""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest

from mitsuspray import engine as render
from mitsuspray.parcels import ParcelCloud
from mitsuspray.scene import SceneError, place, scene_from_dict
from mitsuspray.synthetic import synthetic_spray


def _box_scene(res=16, fov_mm=16.0, thickness_mm=4.0, profile="tophat", **camera):
    sc = scene_from_dict({
        "name": "box", "sheet": {"thickness_mm": thickness_mm, "profile": profile, "height_mm": 100.0},
        "camera": {"resolution": [res, res], "field_of_view_mm": fov_mm,
                   "injector_in_frame": [0.5, 0.5], "lens": "pinhole", **camera},
        "integrator": {"max_scattering_order": 1}})
    return sc, place(sc, None, origin=[0, 0, 0], axis=[0, 0, 1], check=False)


def _hg(g, M=2001):
    """Henyey-Greenstein tables (1/sr, normalised over 4 pi) as a stand-in optics table."""
    mu = np.linspace(-1, 1, M)
    g = np.atleast_1d(np.asarray(g, float))[:, None]
    phase = (1 - g**2) / (4 * np.pi * (1 + g**2 - 2 * g * mu) ** 1.5)
    return SimpleNamespace(mu=mu, phase=phase, n_bins=g.shape[0], truncation_deg=0.0)


def _random_medium(n=16, sigma=150.0, albedo=0.9, seed=0):
    rng = np.random.default_rng(seed)
    sig_t = sigma * (0.3 + 1.4 * rng.random((n, n, n)))
    frac = rng.random((n, n, n))
    sig_s = np.stack([albedo * sig_t * frac, albedo * sig_t * (1 - frac)])
    return sig_t, sig_s


def _mean_and_error(imgs):
    means = np.array([im.mean() for im in imgs])
    return means.mean(), means.std(ddof=1) / np.sqrt(len(means))


def _compare(inp, order, spp_sheet, spp_vol, n_seeds=4, **kw):
    a = [render.render_snapshot(None, inputs=inp, spp=spp_sheet, seed=s,
                                max_scattering_order=order, **kw).image for s in range(n_seeds)]
    b = [render.render_snapshot(None, inputs=inp, spp=spp_vol, seed=100 + s, method="volpath",
                                max_scattering_order=order).image for s in range(n_seeds)]
    (ma, ea), (mb, eb) = _mean_and_error(a), _mean_and_error(b)
    z = (ma - mb) / np.hypot(ea, eb)
    # 4 x 4 blocks of the image: chi^2 of the block means against the volpath error
    blocks = lambda ims: np.array([im.reshape(4, 4, 4, 4).mean(axis=(1, 3)) for im in ims])  # noqa: E731
    A, B = blocks(a), blocks(b)
    # variance of each block mean, pooled over the blocks as a relative variance (48 dof per
    # integrator instead of 3, so the statistic follows chi^2(16) closely)
    pooled = lambda X: np.mean(X.var(0, ddof=1) / X.mean(0) ** 2) * X.mean(0) ** 2 / n_seeds  # noqa: E731
    var = pooled(A) + pooled(B)
    chi2 = float((((A.mean(0) - B.mean(0)) ** 2) / var).sum())
    return ma, mb, z, chi2


def test_single_scattering_matches_volpath():
    """Same mean as stock volpath (max_depth 2) within the noise, image-wide and per block, on a
    heterogeneous two-class medium (tau ~ 2.4 across) with a 4 mm top-hat sheet."""
    sc, geo = _box_scene()
    sig_t, sig_s = _random_medium()
    inp = render.inputs_from_arrays(geo, sc, sig_t, sig_s, [-8e-3] * 3, 1e-3, _hg([0.2, 0.6]))
    ma, mb, z, chi2 = _compare(inp, 1, spp_sheet=16, spp_vol=1024)
    print(f"single: sheet {ma:.6g} volpath {mb:.6g} z={z:.2f} chi2(16 blocks)={chi2:.1f}")
    assert abs(z) < 4
    assert chi2 < 45.0  # 16 dof, p = 1e-4
    assert abs(ma / mb - 1) < 0.03


@pytest.mark.parametrize("estimator", ["hybrid", "camera"])
def test_multiple_scattering_albedo_one_matches_volpath(estimator):
    """Orders 1-3 with albedo 1 (no absorption) and a Gaussian sheet: the sheet integrator's
    continuation (exact free flights, size-resolved phase sampling, NEE to the sheet) agrees
    with volpath max_depth 4; the multiple-scattering part is a large share of the image."""
    sc, geo = _box_scene(profile="gaussian")
    sig_t, sig_s = _random_medium(albedo=1.0, seed=1)
    inp = render.inputs_from_arrays(geo, sc, sig_t, sig_s, [-8e-3] * 3, 1e-3, _hg([0.0, 0.5]))
    ma, mb, z, chi2 = _compare(inp, 3, spp_sheet=64, spp_vol=1024, estimator=estimator)
    single = render.render_snapshot(None, inputs=inp, spp=16, seed=0).image.mean()
    print(f"multiple {estimator}: sheet {ma:.6g} volpath {mb:.6g} z={z:.2f} chi2={chi2:.1f} single {single:.6g}")
    assert ma > 1.5 * single  # the test exercises real multiple scattering
    assert abs(z) < 4
    assert chi2 < 45.0
    assert abs(ma / mb - 1) < 0.03


@pytest.mark.parametrize("estimator", ["hybrid", "camera"])
def test_multiple_scattering_forward_peaked_matches_volpath(estimator):
    """Orders 1-3 with strongly forward-peaked classes (Henyey-Greenstein g = 0.7 and 0.95,
    albedo 0.95): the one-sample MIS directions (local phase / phase about the source
    direction) and the segment next-event estimate stay unbiased against stock volpath, which
    samples the phase function alone."""
    sc, geo = _box_scene(profile="gaussian")
    sig_t, sig_s = _random_medium(albedo=0.95, seed=4)
    inp = render.inputs_from_arrays(geo, sc, sig_t, sig_s, [-8e-3] * 3, 1e-3,
                                    _hg([0.7, 0.95], M=20001))
    ma, mb, z, chi2 = _compare(inp, 3, spp_sheet=64, spp_vol=1024, estimator=estimator)
    print(f"forward-peaked {estimator}: sheet {ma:.6g} volpath {mb:.6g} z={z:.2f} chi2={chi2:.1f}")
    assert abs(z) < 4  # volpath's own noise is ~2 % here (phase sampling through g = 0.95)
    assert chi2 < 45.0
    assert abs(ma / mb - 1) < 0.08


@pytest.mark.parametrize("extra", [
    {"walk_lobe_lit_only": False},  # the earlier default: the walk mixture everywhere
    {"walk_lobe_fraction": 0.0, "rr_mode": "albedo"},
    {"nee_stratified": True, "next_event_segments_deep": 2},
    {"walk_lobe_vertices": 1},
], ids=["walk-mixture-everywhere", "phase-walk-albedo-roulette", "stratified-split",
        "walk-mixture-first-vertex"])
def test_estimator_options_match_volpath(extra):
    """Orders 1-4 (Russian roulette from order 2, albedo 0.8 so that the albedo roulette
    cuts paths) with forward-peaked classes: each option of the multiple-scattering
    estimator (the source-lobe mixture in the walk directions everywhere / at the first vertex
    / not at all, the albedo roulette, a fixed split of the next-event segments between the
    mixture components, fewer segments beyond the first vertex) against stock volpath, with the
    camera-side walk counting every path (``estimator = "camera"``)."""
    sc, geo = _box_scene(profile="gaussian")
    sig_t, sig_s = _random_medium(albedo=0.8, seed=5)
    inp = render.inputs_from_arrays(geo, sc, sig_t, sig_s, [-8e-3] * 3, 1e-3,
                                    _hg([0.7, 0.95], M=20001))
    ma, mb, z, chi2 = _compare(inp, 4, spp_sheet=64, spp_vol=1024, roulette_order=2,
                               integrator_extra=extra, estimator="camera")
    print(f"{extra}: sheet {ma:.6g} volpath {mb:.6g} z={z:.2f} chi2={chi2:.1f}")
    assert abs(z) < 4
    assert chi2 < 45.0
    assert abs(ma / mb - 1) < 0.08


def test_size_phase_passes_chi2():
    """Mitsuba's own chi^2 goodness-of-fit test of sample() against eval_pdf() for the
    size-resolved phase function at a point holding a 30/70 mixture of two classes."""
    mi = render.load_mitsuba()
    from mitsuspray.engine.plugins import MediumData, register_data

    opt = _hg([0.7, -0.3], M=4001)
    n = 3
    sig_t = np.full((n, n, n), 1.0)
    sig_s = np.stack([0.3 * sig_t, 0.7 * sig_t])
    med = MediumData(sig_t, sig_s, opt.phase, opt.mu, corner=[-1.5, -1.5, -1.5],
                     e_sheet=[1, 0, 0], e_axis=[0, 1, 0], e_normal=[0, 0, 1], voxel=1.0)
    key = register_data(med)
    sample_func, pdf_func = mi.chi2.PhaseFunctionAdapter(
        "size_phase", f'<string name="data_key" value="{key}"/>', wi=[0.3, -0.2, 0.932])
    chi2 = mi.chi2.ChiSquareTest(domain=mi.chi2.SphericalDomain(), sample_func=sample_func,
                                 pdf_func=pdf_func, sample_dim=3, res=101, ires=32)
    assert chi2.run(), chi2.messages


def test_size_phase_value_matches_mixture():
    """eval_pdf returns sum_k sigma_s_k p_k / sigma_s at the interaction point, with the
    physics convention mu = cos(angle between the incoming propagation and wo)."""
    mi = render.load_mitsuba()
    import drjit as dr

    from mitsuspray.engine.plugins import MediumData, register_data

    opt = _hg([0.7, -0.3], M=4001)
    n = 3
    sig_t = np.ones((n, n, n))
    sig_s = np.stack([0.3 * sig_t, 0.7 * sig_t])
    med = MediumData(sig_t, sig_s, opt.phase, opt.mu, corner=[-1.5] * 3, e_sheet=[1, 0, 0],
                     e_axis=[0, 1, 0], e_normal=[0, 0, 1], voxel=1.0)
    phase = mi.load_dict({"type": "size_phase", "data_key": register_data(med)})
    mei = dr.zeros(mi.MediumInteraction3f, 3)
    mei.wi = mi.Vector3f(0, 0, 1)  # light propagating along -z
    mei.p = mi.Point3f(0, 0, 0)
    mu = np.array([-0.5, 0.0, 0.9])
    wo = mi.Vector3f(np.sqrt(1 - mu**2), 0 * mu, -mu)
    val, pdf = phase.eval_pdf(mi.PhaseFunctionContext(), mei, wo)
    g = np.array([0.7, -0.3])[:, None]
    hg = (1 - g**2) / (4 * np.pi * (1 + g**2 - 2 * g * mu) ** 1.5)
    np.testing.assert_allclose(np.array(val)[0] if np.ndim(val) > 1 else np.array(val),
                               0.3 * hg[0] + 0.7 * hg[1], rtol=2e-3)


@pytest.mark.parametrize("projection", ["telecentric", "perspective"])
def test_camera_orientation_matches_project(projection):
    """A single small cluster off-axis lands in the pixel SceneGeometry.project predicts."""
    sc = scene_from_dict({"name": "orient", "camera": {"resolution": [32, 24], "field_of_view_mm": 32.0,
                                                       "projection": projection, "distance_mm": 100.0},
                          "sheet": {"thickness_mm": 2.0},
                          "grid": {"voxel_size_mm": 0.25, "n_size_bins": 1},
                          "optics": {"n_mu": 1001, "sub_diameters": 1}})
    rng = np.random.default_rng(0)
    origin = np.array([0.01, 0.02, -0.03])
    axis = np.array([0.0, -1.0, 0.0])
    e_sheet = np.array([1.0, 0.0, 0.0])
    e_normal = np.cross(e_sheet, axis)
    # cluster 9 mm along the axis and 5 mm to one side in the sheet plane
    center = origin + 9e-3 * axis + 5e-3 * e_sheet
    pos = center + rng.normal(0, 0.15e-3, (400, 3)) * [1, 1, 0.3]
    cloud = ParcelCloud(position=pos, diameter=np.full(400, 10e-6), count=np.full(400, 50.0),
                        origin=origin, axis=axis, source="orientation cluster")
    res = render.render_snapshot(cloud, sc, spp=4, seed=0)
    geo = res.geometry
    assert np.allclose(geo.e_normal, e_normal) or np.allclose(geo.e_normal, -e_normal)
    r, c = geo.project(center[None])
    img = res.image
    i, j = np.unravel_index(np.argmax(img), img.shape)
    assert img.shape == (24, 32)
    assert abs(i + 0.5 - r[0]) <= 1.0 and abs(j + 0.5 - c[0]) <= 1.0


@pytest.mark.parametrize("profile", ["tophat", "gaussian"])
def test_sheet_profile_matches_scene_geometry(profile):
    """The plugins' sheet (Mitsuba units) gives the same irradiance as
    SceneGeometry.sheet_irradiance at the same world points."""
    sc = scene_from_dict({"name": "sheet", "sheet": {"thickness_mm": 1.5, "profile": profile,
                                                     "height_mm": 20.0, "offset_mm": 0.4}})
    geo = place(sc, None, origin=[0.01, 0.0, 0.02], axis=[0, -1, 0], check=False)
    sig_t, sig_s = _random_medium(n=4)
    inp = render.inputs_from_arrays(geo, sc, sig_t, sig_s, [-2e-3, 0.0, -2e-3], 1e-3, _hg([0.2, 0.6]))
    rng = np.random.default_rng(5)
    q = np.column_stack([rng.uniform(-5e-3, 5e-3, 4000), rng.uniform(-5e-3, 80e-3, 4000),
                         rng.uniform(-3e-3, 3e-3, 4000)])
    pts = geo.to_world(q)
    ours = inp.sheet.irradiance(inp.to_scene_units(pts))
    theirs = geo.sheet_irradiance(pts)
    assert (theirs > 0).sum() > 100 and (theirs == 0).sum() > 100
    np.testing.assert_allclose(ours, theirs, rtol=1e-9, atol=1e-12)


def test_sheet_integrator_beats_volpath_in_efficiency_on_small_scene():
    """Not a timing assertion: the variance per sample of the sheet estimator is far below
    volpath's on the same medium (the benchmark in validation/bench_render.py measures time)."""
    sc, geo = _box_scene(thickness_mm=1.0)
    sig_t, sig_s = _random_medium(seed=2)
    inp = render.inputs_from_arrays(geo, sc, sig_t, sig_s, [-8e-3] * 3, 1e-3, _hg([0.2, 0.6]))
    a = [render.render_snapshot(None, inputs=inp, spp=4, seed=s).image for s in range(3)]
    b = [render.render_snapshot(None, inputs=inp, spp=64, seed=s, method="volpath").image for s in range(3)]
    noise = lambda ims: np.mean(np.std(ims, axis=0, ddof=1)) / np.mean(ims)  # noqa: E731
    var_per_sample_sheet = noise(a) ** 2 * 4
    var_per_sample_vol = noise(b) ** 2 * 64
    assert var_per_sample_vol > 100 * var_per_sample_sheet


# ----------------------------------------------------------------------------- bad input
def _small():
    return scene_from_dict({"name": "small", "camera": {"resolution": [16, 16]},
                            "grid": {"n_size_bins": 2}, "optics": {"n_mu": 1001, "sub_diameters": 1}})


def test_empty_cloud_is_refused():
    empty = ParcelCloud(position=np.zeros((0, 3)), diameter=np.zeros(0), count=np.zeros(0),
                        origin=np.zeros(3), axis=[0, 0, 1], source="empty.csv")
    with pytest.raises(ValueError, match="no parcels"):
        render.render_snapshot(empty, _small())


def test_cloud_outside_view_is_refused():
    cloud = synthetic_spray(500, origin=(0.0, 0.0, 0.0), axis=(0.0, 0.0, 1.0))
    moved = ParcelCloud(position=cloud.position + [1.0, 0, 0], diameter=cloud.diameter,
                        count=cloud.count, origin=cloud.origin, axis=cloud.axis, source="far.csv")
    with pytest.raises(SceneError, match="field of view"):
        render.render_snapshot(moved, _small())


def test_cloud_outside_sheet_is_refused():
    cloud = synthetic_spray(500)
    sc = scene_from_dict({"name": "offset", "camera": {"resolution": [16, 16]},
                          "sheet": {"offset_mm": 30.0}, "grid": {"n_size_bins": 2},
                          "optics": {"n_mu": 1001, "sub_diameters": 1}})
    with pytest.raises(SceneError, match="sheet"):
        render.render_snapshot(cloud, sc)


@pytest.mark.filterwarnings("ignore:.*field of view")
def test_grid_too_large_is_refused_before_rendering():
    cloud = synthetic_spray(500)
    sc = scene_from_dict({"name": "huge", "camera": {"resolution": [16, 16]},
                          "grid": {"voxel_size_mm": 0.01, "max_voxels": 1_000_000, "n_size_bins": 2},
                          "optics": {"n_mu": 1001, "sub_diameters": 1}})
    with pytest.raises(ValueError, match="voxel"):
        render.render_snapshot(cloud, sc)


def test_unknown_method_is_refused():
    sc, geo = _box_scene(res=8)
    sig_t, sig_s = _random_medium(n=4)
    inp = render.inputs_from_arrays(geo, sc, sig_t, sig_s, [-2e-3] * 3, 1e-3, _hg([0.2, 0.6]))
    with pytest.raises(render.RenderError, match="method"):
        render.render_snapshot(None, inputs=inp, method="photon-mapping")


def test_all_zero_render_is_refused():
    """Droplets in view but only outside the sheet's slab (n in [-4, -3] mm, sheet |n| <= 2 mm):
    single scattering gives a black image -> an error says why instead of a black result."""
    sc, geo = _box_scene(res=8)
    sig_s_k = np.zeros((1, 8, 8, 8))
    sig_s_k[0, :, :, 0] = 10.0  # axes (class, s, a, n): only the n index 0 layer scatters
    inp = render.inputs_from_arrays(geo, sc, sig_s_k[0], sig_s_k, [-4e-3] * 3, 1e-3, _hg([0.0]))
    with pytest.raises(render.RenderError, match="all zero"):
        render.render_snapshot(None, inputs=inp, spp=2)
