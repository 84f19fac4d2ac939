"""The field estimator of orders >= 2 (:mod:`mitsuspray.engine.ms_field`).

References: Mitsuba 3.9.1's stock ``volpath`` on the same medium, emitter and camera (a
camera-side path tracer that knows nothing of the bands, the light field or the camera pass);
analytic band integrals of an isotropic phase function; and the Mie core's own C_sca
(efficiencies, a separate code path from the amplitudes the bands integrate).
"""

from __future__ import annotations

import dataclasses
import math
import tracemalloc

import numpy as np
import pytest
from scipy.integrate import quad
from scipy.special import ndtr, ndtri

from mitsuspray import io, optics, scene
from mitsuspray import engine as render
from mitsuspray.engine import _field_kernels as fk
from mitsuspray.engine import ms_field
from mitsuspray.engine.plugins._data import face_cells
from mitsuspray.medium import weights
from mitsuspray.medium.grid import GridTooLargeError
from mitsuspray.medium.weights import deposit_weights

from test_light_tracer import _inputs, _volpath, _z_chi2
from test_light_tracer import _scene as _scene_lt
from test_render_integrator import _hg, _random_medium


@pytest.mark.parametrize("projection", ["telecentric", "perspective"])
def test_field_matches_volpath(projection):
    """Orders 1-3 by the field estimator (single scattering by the sheet integrator, orders 2-3
    as a light field imaged by the camera pass) against volpath orders 1-3: mean and the 4 x 4
    block pattern."""
    inp = _inputs(projection, estimator="field")
    ours = np.array([render.render_snapshot(None, inputs=inp, spp=64, seed=s, max_scattering_order=3,
                                            light_photons=200_000).image for s in range(3)])
    meta = render.render_snapshot(None, inputs=inp, spp=1, seed=0, max_scattering_order=3,
                                  light_photons=1000).metadata["integrator"]
    assert meta["estimator"] == "field" and meta["field"]["per_droplet"] is False
    z, chi2, ratio = _z_chi2(ours, _volpath(inp, 3))
    print(f"{projection}: field / volpath {ratio:.4f} z={z:.2f} chi2={chi2:.1f}")
    assert abs(ratio - 1) < 0.03
    assert chi2 < 60.0


def test_field_with_forward_peaked_phase_converges_as_the_cone_narrows():
    """Forward-peaked classes (g = 0.7, 0.95, whose lobes reach far beyond 10 deg): the light
    kept in the camera ray (sigma_t - sigma_fwd) assumes the radiance toward the camera varies
    little over the cone, so the bias shrinks with the cone; at 2 deg orders 1-5 agree with
    volpath (measured -8.4 % at 10 deg, -5.6 % at 5 deg, -3.1 % at 2 deg, z -1.4)."""
    ratios = {}
    ref = None
    for cone in (10.0, 2.0):
        inp = _inputs("telecentric", albedo=0.95, g=(0.7, 0.95), seed=4, estimator="field", cone=cone)
        ref = _volpath(inp, 5) if ref is None else ref
        ours = np.array([render.render_snapshot(None, inputs=inp, spp=64, seed=s, max_scattering_order=5,
                                                light_photons=200_000).image for s in range(3)])
        z, chi2, ratios[cone] = _z_chi2(ours, ref)
        print(f"g 0.7/0.95, cone {cone}: field / volpath {ratios[cone]:.4f} z={z:.2f} chi2={chi2:.1f}")
    assert abs(ratios[2.0] - 1) < 0.05  # volpath's own noise through g = 0.95 is a few per cent
    assert abs(ratios[2.0] - 1) < abs(ratios[10.0] - 1)


def test_field_with_the_exact_single_scattering_grid_matches_volpath():
    """With a beta grid attached (single scattering exact, so the field's sheet source and its
    forward-cone share enter), forward-peaked classes g = 0.6 / 0.9, orders 1-3: within volpath's
    noise at a 2 deg cone (measured 0.997; 1.063 at 10 deg, the cone approximation's bias)."""
    from test_render_beta_orders import _hg_table, _scene

    sc, geo = _scene()
    sc = scene.with_overrides(sc, {"integrator.forward_cone_deg": 2.0})
    rng = np.random.default_rng(3)
    sig_t = 150.0 * (0.3 + 1.4 * rng.random((16, 16, 16)))
    frac = rng.random((16, 16, 16))
    sig_s = np.stack([0.95 * sig_t * frac, 0.95 * sig_t * (1 - frac)])
    opt = _hg_table([0.6, 0.9])
    inp = render.inputs_from_arrays(geo, sc, sig_t, sig_s, [-8e-3] * 3, 1e-3, opt)
    mu_nodes = np.array([-0.01, 0.01])
    pk = np.array([np.interp(mu_nodes, opt.mu, opt.phase[k]) for k in range(2)])
    inp.medium.set_beta(np.einsum("kp,kxyz->pxyz", pk, sig_s) * render.SCENE_UNIT_M, mu_nodes, 0)
    ours = [render.render_snapshot(None, inputs=inp, spp=64, seed=s, max_scattering_order=3,
                                   light_photons=200_000).image.mean() for s in range(3)]
    ref = [render.render_snapshot(None, inputs=inp, spp=1024, seed=s, method="volpath",
                                  max_scattering_order=3).image.mean() for s in range(100, 104)]
    z = (np.mean(ours) - np.mean(ref)) / np.hypot(np.std(ours, ddof=1) / np.sqrt(3),
                                                  np.std(ref, ddof=1) / 2)
    print(f"beta grid, cone 2 deg: field / volpath {np.mean(ours) / np.mean(ref):.4f}, z = {z:.2f}")
    assert abs(np.mean(ours) / np.mean(ref) - 1) < 0.03
    assert abs(z) < 4


def test_dense_core_matches_volpath_only_with_the_in_voxel_shelter():
    """A dense core (8^3 voxels of optical depth 1.5-4.5 each, in a thin medium), orders 1-3 at
    a 2 deg cone: the block pattern agrees with volpath only when each track's emission carries
    its in-voxel transmittance to the camera-side face (measured chi^2 13 with it, 113 with the
    plain voxel mean: +15 % in one block, volpath's block error 1 %), with either track
    estimator of the photon pass."""
    sc, geo = _scene_lt("telecentric", estimator="field", cone=2.0)
    rng = np.random.default_rng(5)
    sig_t = 100.0 * (0.5 + rng.random((16, 16, 16)))
    sig_t[4:12, 4:12, 4:12] = 3000.0 * (0.5 + rng.random((8, 8, 8)))
    frac = rng.random((16, 16, 16))
    sig_s = np.stack([0.95 * sig_t * frac, 0.95 * sig_t * (1 - frac)])
    inp = render.inputs_from_arrays(geo, sc, sig_t, sig_s, [-8e-3] * 3, 1e-3, _hg([0.0, 0.3], M=20001))
    single = render.render_snapshot(None, inputs=inp, spp=64, seed=0, max_scattering_order=1).image
    ref = _volpath(inp, 3)
    chi2, segments = {}, {}
    # the default track (each flight's own, to its next collision) and the expected track to the
    # grid's exit are both unbiased: both must match volpath, the former crossing fewer segments;
    # so must the directions aimed toward the camera (the default 0.1, none, and half of them)
    for shelter, track, aim in ((True, "collision", 0.1), (True, "expected", 0.1), (False, "collision", 0.1),
                                (True, "collision", 0.0), (True, "collision", 0.5)):
        runs = [ms_field.field_image(inp, None, 16, 16, 0.0, ms_field.FieldSettings(
            photons=200_000, seed=s, forward_cone_deg=2.0, max_order=3, shelter=shelter, track=track, aim=aim))
            for s in range(3)]
        ours = np.array([single + img for img, _ in runs])
        key = shelter, track, aim
        segments[key] = sum(info["collisions_recorded"] for _, info in runs)
        z, chi2[key], ratio = _z_chi2(ours, ref)
        print(f"dense core, shelter {shelter}, track {track}, aim {aim}: field / volpath {ratio:.4f} z={z:.2f} "
              f"chi2={chi2[key]:.1f} segments {segments[key]}")
        if shelter:
            assert abs(ratio - 1) < 0.02 and abs(z) < 4
            assert chi2[key] < 40.0
    assert chi2[False, "collision", 0.1] > 2 * chi2[True, "collision", 0.1]  # the medium shows the voxel mean's bias
    assert segments[True, "collision", 0.1] < 0.8 * segments[True, "expected", 0.1]


def _hg_kernel_table(g, M=20001):
    """An HG phase table in the photon pass's layout: (node CDF and value, guide, mu0, dmu)."""
    pdf, cdf, mu0, dmu = ms_field._phase_cdf(_hg([g], M=M))
    return np.ascontiguousarray(np.stack([cdf, pdf], -1)), fk.phase_guide(cdf), mu0, dmu


def _hg_per_sr(g, mu):
    """Henyey-Greenstein phase function, analytic, normalised over 4 pi sr."""
    return (1 - g * g) / (4 * np.pi * (1 + g * g - 2 * g * mu) ** 1.5)


def test_phase_density_is_the_tabulated_phase_function_per_steradian():
    """The density the aimed directions are weighted by: HG g = 0.9 tabulated on 20001 cosines,
    read between the nodes, against the analytic function; and its integral over the sphere
    (a trapezoid 20x finer than the table) is 1."""
    cp, _, mu0, dmu = _hg_kernel_table(0.9)
    mu = np.linspace(-1, 1, 997)
    ours = np.array([fk._phase_density(cp, 0, mu0, dmu, m) for m in mu])
    assert np.allclose(ours, _hg_per_sr(0.9, mu), rtol=2e-3)
    fine = np.linspace(-1, 1, 400_001)
    dens = np.array([fk._phase_density(cp, 0, mu0, dmu, m) for m in fine])
    assert abs(2 * np.pi * np.sum(0.5 * (dens[1:] + dens[:-1]) * np.diff(fine)) - 1) < 1e-6


def test_phase_density_is_what_the_sampler_draws_on_a_coarse_table():
    """On an 11-node table the piecewise-linear density between nodes matters: the cosines
    :func:`_sample_mu` draws fall in 20 bins as the density :func:`_phase_density` gives,
    integrated exactly (Simpson's rule is exact on each linear piece split at the bins)."""
    cp, guide, mu0, dmu = _hg_kernel_table(0.8, M=11)
    rng = np.random.default_rng(3)
    n = 400_000
    mus = np.array([fk._sample_mu(cp, guide, 0, mu0, dmu, u) for u in rng.random(n)])
    edges = np.linspace(-1, 1, 21)  # two bins per node interval: linear on each
    dens = lambda m: 2 * np.pi * fk._phase_density(cp, 0, mu0, dmu, m)  # noqa: E731
    prob = np.array([(b - a) / 6 * (dens(a) + 4 * dens(0.5 * (a + b)) + dens(b))
                     for a, b in zip(edges[:-1], edges[1:])])
    counts = np.histogram(mus, edges)[0]
    z = (counts - n * prob) / np.sqrt(n * prob * (1 - prob))
    assert abs(prob.sum() - 1) < 1e-12
    assert np.abs(z).max() < 4.5 and np.sum(z * z) < 45


@pytest.mark.parametrize("tele", [True, False])
def test_aimed_directions_with_their_weights_are_the_phase_function(tele):
    """Half the directions drawn toward the camera (10-60 deg about it), half from HG g = 0.7
    about a flight across the camera direction: with their weight factors, the histogram of the
    cosine to the camera is the phase function's own. Reference: for a flight across the camera
    direction that cosine is sin(theta) cos(phi), theta from HG, phi uniform, whose bin
    probabilities are a quadrature over mu of HG x the arc of phi (analytic). A perspective
    camera (``tele`` False) gives its position: the direction toward it from the point."""
    g, n = 0.7, 300_000
    cp, guide, mu0, dmu = _hg_kernel_table(g)
    cam = np.array([0.0, 0.0, 1.0]) if tele else np.array([0.3, -0.2, 50.0])
    x = (0.0, 0.0, 0.0) if tele else (0.3, -0.2, 7.5)  # the camera straight along +z from it
    cos_in, cos_out = math.cos(math.radians(10.0)), math.cos(math.radians(60.0))
    st = np.uint64(12345)
    cc, w = np.empty(n), np.empty(n)
    for i in range(n):
        st, ox, oy, oz, f = fk._aimed_direction(st, 1.0, 0.0, 0.0, *x, tele, cam, cp, guide, 0,
                                                mu0, dmu, 0.5, cos_in, cos_out, math.radians(10.0),
                                                math.radians(60.0))
        st = np.uint64(st)  # a Python int below 2^63 would compile an int64 state
        cc[i], w[i] = oz, f
    edges = np.linspace(-1, 1, 41)
    mu = np.linspace(-1, 1, 400_001)
    s = np.sqrt(np.clip(1 - mu * mu, 1e-300, None))
    dens_mu = 2 * np.pi * _hg_per_sr(g, mu)
    arc = np.arccos(np.clip(edges[:, None] / s, -1, 1)) / np.pi  # P(cos phi >= e / s)
    prob = np.array([np.trapezoid(dens_mu * (arc[b] - arc[b + 1]), mu) for b in range(edges.size - 1)])
    idx = np.clip(np.digitize(cc, edges) - 1, 0, edges.size - 2)
    hist = np.bincount(idx, w, edges.size - 1) / n
    var = (np.bincount(idx, w * w, edges.size - 1) / n - hist ** 2) / n
    z = (hist - prob) / np.sqrt(var)
    print(f"aimed HG: max |z| {np.abs(z).max():.2f}, chi2 {np.sum(z * z):.1f} over {z.size} bins, "
          f"weights {w.min():.3f}-{w.max():.3f}, aimed share {np.mean((cc >= cos_out) & (cc <= cos_in)):.3f}")
    assert abs(prob.sum() - 1) < 1e-6  # the reference's own quadrature
    assert np.abs(z).max() < 4.5 and np.sum(z * z) < 80
    assert np.mean((cc >= cos_out) & (cc <= cos_in)) > 0.5  # the draws do go toward the camera


def test_shelter_weight_is_the_quadrature_of_the_in_voxel_transmittance():
    """:func:`_field_kernels._shelter` against a direct quadrature of
    integral exp(-s u) exp(-se l(u)) du / mean_voxel exp(-se l), l(u) the distance to the
    camera-side face along the camera direction, for tracks toward and away from the camera."""
    h, lo = 0.3, 1.2
    for xa, da, ca, s, se, seg in [(1.25, 0.6, 0.98, 12.0, 7.0, 0.15), (1.45, -0.8, 0.95, 5.0, 3.0, 0.2),
                                   (1.3, 0.1, -0.99, 8.0, 4.0, 0.1), (1.35, 0.0, 1.0, 1e-3, 1e-3, 0.05)]:
        face = lo + h if ca > 0 else lo
        num = quad(lambda u: math.exp(-s * u - se * (face - xa - da * u) / ca), 0, seg)[0]
        mean = quad(lambda x: math.exp(-se * abs(face - x) / abs(ca)), lo, lo + h)[0] / h
        got = fk._shelter.py_func(xa, da, ca, lo, h, s, se, seg, -1.0)
        np.testing.assert_allclose(got, num / mean, rtol=1e-9)
        # the photon pass's per-voxel inverse mean (telecentric: one axis for every voxel)
        cam = np.zeros(3)
        cam[2] = ca
        inv = float(fk.shelter_inverse_mean(np.array([se]), np.array([9.0, 9.0, h]), cam)[0])
        if se * h / abs(ca) < fk.SHELTER_MIN_DEPTH:  # thin voxel: the plain track length
            assert inv == 0.0
            continue
        np.testing.assert_allclose(inv, 1.0 / mean, rtol=1e-9)
        np.testing.assert_allclose(fk._shelter.py_func(xa, da, ca, lo, h, s, se, seg, inv), num / mean,
                                   rtol=1e-9)


def test_aligned_camera_pass_is_the_pixel_area_integral():
    """Voxels offset by 0.3 of a pixel from the pixel grid (pixels as large as voxels): the
    camera pass on cells nested in the voxel columns, area-weighted onto the pixels, equals
    the brute-force footprint quadrature (24 x 24 points per pixel, the pixel-area integral's
    limit) at any footprint, where 2 x 2 points per pixel move light by a quarter voxel."""
    sc, geo = _scene_lt("telecentric", estimator="field")
    sig_t, sig_s = _random_medium(seed=2)
    sig_t[:, :8] *= 8.0  # a steep step along the rows
    sig_s[:, :, :8] *= 8.0
    inp = render.inputs_from_arrays(geo, sc, sig_t, sig_s, [-7.7e-3] * 3, 1e-3, _hg([0.0, 0.5], M=2001))

    def img(**kw):
        return ms_field.field_image(inp, None, 16, 16, 0.0, ms_field.FieldSettings(photons=20_000, seed=3,
                                                                                     max_order=3, **kw))[0]

    ref = img(align=False, footprint=24)
    rows = lambda a: a.sum(1)  # noqa: E731
    for fp in (1, 2):
        np.testing.assert_allclose(rows(img(footprint=fp)), rows(ref), rtol=0.02 / 24 * 16)
    off = np.abs(rows(img(align=False, footprint=2)) / rows(ref) - 1).max()
    print(f"unaligned 2 x 2 footprint: worst row {off:.3f} off the area integral")
    assert off > 0.05


def test_noise_does_not_grow_with_the_pixel_count():
    """The same photons imaged at 16 x 16 and 64 x 64 pixels: the per-pixel relative
    difference of two seeds stays about the same (a per-pixel estimator's would grow 4x)."""
    inp = _inputs("telecentric", estimator="field")

    def noise(res):
        a, b = (render.render_snapshot(None, inputs=inp, spp=4, seed=s, max_scattering_order=3,
                                       light_photons=50_000, single_scattering=False,
                                       resolution=(res, res)).image for s in (0, 1))
        m = 0.5 * (a + b)
        k = m > 0.2 * m.max()
        return float(np.sqrt(np.mean(((a - b)[k] / m[k]) ** 2) / 2))

    n16, n64 = noise(16), noise(64)
    print(f"per-pixel noise 16^2 {n16:.4f}, 64^2 {n64:.4f}")
    assert n16 > 0  # two seeds differ
    assert n64 < 1.5 * n16


def test_isotropic_bands_are_the_analytic_solid_angle_shares():
    """An isotropic phase function: every band's coefficient is sigma_s / (4 pi) and the
    forward cone holds (1 - cos theta_c) / 2 of sigma_s."""
    inp = _inputs("telecentric", g=(0.0, 0.0), estimator="field")
    edges = ms_field.band_edges_rad(10.0, 1.0)
    occ, beta, fwd = ms_field.class_bands(inp.medium, edges)
    sig_s = inp.medium.sigma_s.ravel()[occ].astype(np.float64)
    np.testing.assert_allclose(beta, np.repeat(sig_s[:, None] / (4 * np.pi), beta.shape[1], 1), rtol=2e-3)
    np.testing.assert_allclose(fwd, sig_s * (1 - math.cos(math.radians(10))) / 2, rtol=2e-3)


def test_per_droplet_bands_conserve_the_scattering_cross_section():
    """On the bundled sample, sum_b beta_b dOmega_b + sigma_fwd of every voxel equals the
    voxel's deposited sigma_s, whose C_sca comes from the Mie efficiencies (not the amplitudes
    the bands integrate)."""
    cloud = io.read_snapshot(io.sample_case_path(), time=2.5e-4)
    sc = scene.load_scene("scenes/small_test.toml")
    inp = render.prepare(cloud, sc)
    edges = ms_field.band_edges_rad(10.0, 1.0)
    occ, beta, fwd = ms_field.last_scattering_bands(cloud, inp.grid, inp.geometry, edges, 0.0)
    om = 2 * np.pi * (np.cos(edges[:-1]) - np.cos(edges[1:]))
    total = beta.astype(np.float64) @ om + fwd
    sig_s = np.asarray(inp.grid.sigma_s_by_class, np.float64).sum(axis=0).ravel()[occ]
    big = sig_s > 1e-3 * sig_s.max()
    np.testing.assert_allclose(total[big], sig_s[big], rtol=2e-3)



def test_last_scattering_bands_memory_check_bounds_what_it_allocates():
    """The bytes last_scattering_bands checks against grid.memory_limit before allocating
    cover what it allocates (the peak traced by tracemalloc, which numpy reports to, beyond the
    grid it is given) and are not a vacuous overestimate (under 3x); a limit one byte short is
    refused before any allocation, with the GridTooLargeError the grid's own limit raises. The
    fine grid's kernel spans 4 voxels per axis: its chunk touches ~20x more voxels than parcels
    (the estimate was 0.44x the peak when it counted the product by parcels)."""
    sample = io.read_snapshot(io.sample_case_path(), time=2.5e-4)
    d = sample.diameter
    binned = dataclasses.replace(sample, diameter=np.geomspace(d.min(), d.max(), 48)[
        np.clip(np.searchsorted(np.geomspace(d.min(), d.max(), 48), d), 0, 47)])  # 48 distinct sizes
    sc = scene.load_scene("scenes/small_test.toml")
    fine = dataclasses.replace(sc, grid=dataclasses.replace(sc.grid, voxel_size_m=0.15e-3))
    edges = ms_field.band_edges_rad(10.0, 1.0)
    for cloud, spec in ((sample, sc), (binned, sc), (binned, fine)):
        inp = render.prepare(cloud, spec)
        need = ms_field.last_scattering_bands_memory(cloud, inp.grid, edges, 0.0)
        with pytest.raises(GridTooLargeError, match="last-scattering bands"):
            ms_field.last_scattering_bands(cloud, inp.grid, inp.geometry, edges, 0.0, memory_limit_bytes=need - 1)
        tracemalloc.start()
        try:
            base = tracemalloc.get_traced_memory()[0]
            ms_field.last_scattering_bands(cloud, inp.grid, inp.geometry, edges, 0.0, memory_limit_bytes=need)
            peak = tracemalloc.get_traced_memory()[1] - base
        finally:
            tracemalloc.stop()
        beyond_grid = need - inp.grid.nbytes
        assert peak <= beyond_grid < 3 * peak, (np.unique(cloud.diameter).size, peak, beyond_grid)


def test_last_scattering_bands_in_small_chunks_and_blocks_are_the_same_and_bounded(monkeypatch):
    """Chunks of parcels and blocks of the product's voxels 64x smaller than the default (7
    chunks, each product in 17-33 blocks, on the fine grid whose kernel spans 4 voxels per
    axis) give the same bands to float32 rounding, and their peak stays within the estimate."""
    sample = io.read_snapshot(io.sample_case_path(), time=2.5e-4)
    sc = scene.load_scene("scenes/small_test.toml")
    inp = render.prepare(sample, dataclasses.replace(sc, grid=dataclasses.replace(sc.grid, voxel_size_m=0.15e-3)))
    edges = ms_field.band_edges_rad(10.0, 1.0)
    occ, beta, fwd = ms_field.last_scattering_bands(sample, inp.grid, inp.geometry, edges, 0.0)
    monkeypatch.setattr(ms_field, "BAND_BLOCK", ms_field.BAND_BLOCK // 64)
    need = ms_field.last_scattering_bands_memory(sample, inp.grid, edges, 0.0)
    tracemalloc.start()
    try:
        base = tracemalloc.get_traced_memory()[0]
        occ2, beta2, fwd2 = ms_field.last_scattering_bands(sample, inp.grid, inp.geometry, edges, 0.0,
                                                           memory_limit_bytes=need)
        peak = tracemalloc.get_traced_memory()[1] - base
    finally:
        tracemalloc.stop()
    assert peak <= need - inp.grid.nbytes
    np.testing.assert_array_equal(occ2, occ)
    np.testing.assert_allclose(beta2, beta, rtol=1e-5, atol=1e-6 * float(beta.max()))
    np.testing.assert_allclose(fwd2, fwd, rtol=1e-12, atol=1e-12 * float(fwd.max()))

def _per_parcel_bands(cloud, grid, geometry, edges, lens_half, max_exact):
    """The band coefficients as last_scattering_bands computed them parcel by parcel: every
    parcel's dC/dOmega at the sub-angles (droplet_scattering on the whole cloud) times the band
    weights, and its C_sca minus their plain solid-angle sum, deposited with the grid's kernel
    (np.add.at in float64 on every voxel)."""
    th, w_sm, w_plain = ms_field._band_weights(edges, lens_half)
    _, c_sca, dcs = optics.droplet_scattering(grid.optics, cloud.diameter, np.cos(th), None, max_exact=max_exact)
    band = dcs @ w_sm
    fwd = c_sca - dcs @ w_plain.sum(axis=1)
    nz, ny, nx = grid.shape
    h = float(grid.voxel_size_m)
    half = np.asarray(grid.kernel_width_m, float) / (2 * h)
    ci, cw = deposit_weights((geometry.to_scene(cloud.position) - grid.lower) / h,
                             np.array([nx, ny, nz], np.int64), grid.kernel, half)
    w = cw * cloud.count[:, None]
    p, c = np.nonzero(cw > 0)
    beta = np.zeros((nz * ny * nx, band.shape[1]))
    np.add.at(beta, ci[p, c], w[p, c, None] * band[p])
    sig_fwd = np.zeros(nz * ny * nx)
    np.add.at(sig_fwd, ci[p, c], w[p, c] * fwd[p])
    return beta / h**3, sig_fwd / h**3


@pytest.mark.parametrize("path", ["exact", "table"])
def test_per_droplet_bands_equal_the_per_parcel_sum(path, monkeypatch):
    """last_scattering_bands (band averages once per distinct diameter or table size, each
    parcel's interpolation of them) equals the per-parcel computation to rounding, on the exact
    path (2500 distinct diameters <= MAX_EXACT_BAND_DIAMETERS) and on the table path (the limit
    lowered to 64: tables on 64 sizes), over several deposit slices and a lens cone."""
    cloud = io.read_snapshot(io.sample_case_path(), time=2.5e-4)
    inp = render.prepare(cloud, scene.load_scene("scenes/small_test.toml"))
    edges = ms_field.band_edges_rad(10.0, 1.0)
    lens = math.radians(1.0)
    n_d = np.unique(cloud.diameter).size
    max_exact = ms_field.MAX_EXACT_BAND_DIAMETERS if path == "exact" else 64
    assert (n_d <= max_exact) == (path == "exact")
    monkeypatch.setattr(ms_field, "MAX_EXACT_BAND_DIAMETERS", max_exact)
    monkeypatch.setattr(weights, "DEPOSIT_SLICE", 700)  # four slices of the 2500 parcels
    occ, beta, fwd = ms_field.last_scattering_bands(cloud, inp.grid, inp.geometry, edges, lens)
    ref_beta, ref_fwd = _per_parcel_bands(cloud, inp.grid, inp.geometry, edges, lens, max_exact)
    assert occ.size > 400 and np.array_equal(occ, np.flatnonzero(inp.grid.sigma_t.ravel() > 0))
    assert not ref_beta[np.setdiff1d(np.arange(ref_beta.shape[0]), occ)].any()
    np.testing.assert_allclose(beta, ref_beta[occ], rtol=1e-6, atol=1e-12 * ref_beta.max())
    np.testing.assert_allclose(fwd, np.clip(ref_fwd[occ], 0, None), rtol=1e-6, atol=1e-9 * ref_fwd.max())
    if path == "table":  # the tables' interpolation is not exact Mie: the path taken was the table's
        exact_beta, _ = _per_parcel_bands(cloud, inp.grid, inp.geometry, edges, lens, None)
        assert np.abs(ref_beta[occ] / exact_beta[occ] - 1).max() > 1e-3


def test_same_seed_same_image_and_seeds_differ():
    inp = _inputs("telecentric", estimator="field")
    kw = dict(spp=4, max_scattering_order=3, light_photons=20_000, single_scattering=False)
    a = render.render_snapshot(None, inputs=inp, seed=7, **kw).image
    b = render.render_snapshot(None, inputs=inp, seed=7, **kw).image
    c = render.render_snapshot(None, inputs=inp, seed=8, **kw).image
    assert np.array_equal(a, b)
    assert not np.array_equal(a, c)
    assert abs(c.sum() / a.sum() - 1) < 0.05


def test_lens_widened_bands_keep_their_mean():
    """The lens's smearing of the bands moves light between neighbouring bands but keeps each
    class's integral over the bands (a smooth phase function: HG g = 0.5)."""
    inp = _inputs("telecentric", g=(0.5, 0.5), estimator="field")
    edges = ms_field.band_edges_rad(10.0, 1.0)
    om = 2 * np.pi * (np.cos(edges[:-1]) - np.cos(edges[1:]))
    _, b0, _ = ms_field.class_bands(inp.medium, edges, 0.0)
    _, b1, _ = ms_field.class_bands(inp.medium, edges, math.radians(1.5))
    mid = slice(5, -5)  # away from the cone's edge and the backward end
    np.testing.assert_allclose((b1[:, mid] @ om[mid]), (b0[:, mid] @ om[mid]), rtol=3e-3)
    assert not np.allclose(b1, b0, rtol=1e-3)  # the smear did move light between bands


@pytest.mark.parametrize("profile", ["tophat", "gaussian"])
def test_kernel_emission_is_the_stratified_emission(profile):
    """The photons the kernel makes from the per-cell tables are those of the plain array
    formulation of the stratified emission (systematic sampling of the cells by power x (1 - T),
    a shifted R3 sequence within each cell): the same points, weights and first-collision
    uniforms (a Gaussian profile's inverse CDF by Newton's method, to 1e-9 of a voxel)."""
    inp = _inputs("telecentric")
    sheet, med = inp.sheet, inp.medium
    if profile == "tophat":
        sheet = type(sheet)(**{**sheet.__dict__, "profile": "tophat"})
    n = 50_000
    fc = face_cells(sheet, med)
    rng = np.random.default_rng(7)
    Wc = (fc.power * -np.expm1(-fc.tau_row)).ravel()
    cdf = np.cumsum(Wc) / Wc.sum()
    cell = np.minimum(np.searchsorted(cdf, (np.arange(n) + rng.random()) / n, side="right"), Wc.size - 1)
    rank = np.arange(n) - np.searchsorted(cell, cell, side="left")
    r3 = 1.0 / 1.2207440846057596 ** np.arange(1, 4)
    u = np.mod(rng.random((Wc.size, 3))[cell] + rank[:, None] * r3[None, :], 1.0)
    j, k = np.divmod(cell, med.shape[2])
    if profile == "gaussian":
        sg = float(sheet.sigma)
        p_lo, p_hi = ndtr(fc.s_lo[k] / sg), ndtr(fc.s_hi[k] / sg)
        s = sg * ndtri(p_lo + u[:, 0] * (p_hi - p_lo))
    else:
        s = fc.s_lo[k] + u[:, 0] * (fc.s_hi[k] - fc.s_lo[k])
    a = fc.a_lo[j] + u[:, 1] * fc.len_a[j]
    pts = (med.corner[None] + ((a - fc.a0) / fc.sgn_a)[:, None] * med.frame[1][None]
           + ((s - fc.s0) / fc.sgn_n)[:, None] * med.frame[2][None])
    w = Wc.sum() / n / -np.expm1(-fc.tau_row[j, k])
    em = ms_field._emission_tables(sheet, med, n, np.random.default_rng(7))
    P, W, U = fk.emit_photons(0, n, n, em["e_cdf"], em["e_start"], em["e_shift"], em["e_w"], em["e_axis"],
                              em["e_across"], em["e_frame"], em["e_par"], np.asarray(med.corner, float),
                              med.shape[2])
    assert np.array_equal(W, w) and np.array_equal(U, u[:, 2])
    if profile == "tophat":
        assert np.array_equal(P, pts)
    else:
        assert np.abs(P - pts).max() < 1e-9 * float(med.voxel.min())


def test_unknown_track_estimator_is_named():
    with pytest.raises(ValueError, match="FieldSettings.track"):
        ms_field.FieldSettings(track="exit")
