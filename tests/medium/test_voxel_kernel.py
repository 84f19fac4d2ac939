"""The deposition kernel of a physical width (mitsuspray.medium: grid.smoothing_length_mm).

References, all independent of the code under test: Monte Carlo points drawn uniformly in the
promised box and histogrammed onto the voxel edges (numpy); brute-force nearest-neighbour
distances; the mean volume per point of a Poisson cloud (1 / density); the own-shadowing
factor of a uniform cube, ((1 - e^-tau) / tau)^2 for light entering one face and leaving
through a perpendicular one.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from mitsuspray.optics import cache
from mitsuspray import engine as render
from mitsuspray import medium as voxels
from mitsuspray.optics import build_optics
from mitsuspray.parcels import ParcelCloud
from mitsuspray.scene import SceneError, place, scene_from_dict
from mitsuspray.synthetic import synthetic_spray

SRC = (1.39 + 0j, 650e-9, 1.000277)


@pytest.fixture(autouse=True, scope="module")
def _private_cache(tmp_path_factory):
    with cache.settings(root=tmp_path_factory.mktemp("kernel-cache"), enabled=True):
        yield


def _scene(**grid):
    grid.setdefault("kernel", "cic")  # the box's checks (the default is "gaussian")
    return scene_from_dict({"camera": {"resolution": [64, 64], "field_of_view_mm": 38.4},
                            "grid": grid}, "kernel-test")


def test_box_kernel_integral_and_width_match_monte_carlo_box():
    """One parcel with a 1.3-mm box on 0.25-mm voxels: the deposited sigma_t integrates to
    n C_ext and each voxel holds the share of a uniform 1.3-mm cube that falls in it."""
    g0 = place(_scene(), None, origin=[0, 0, 0], axis=[0, -1, 0], check=False)
    p = g0.origin + 0.01 * g0.e_axis + np.array([1.1e-4, -0.7e-4, 0.37e-4])
    c = ParcelCloud(position=[p, p + 0.004 * g0.e_axis], diameter=[20e-6, 20e-6], count=[500.0, 1e-9],
                    origin=g0.origin, axis=g0.e_axis)
    t = build_optics(SRC, c, n_bins=1, n_mu=2001, sub_diameters=2)
    g = place(_scene(), c)
    ell, h = 1.3e-3, 0.25e-3
    grid = voxels.voxelize(c, t, g, voxel_size_m=h, smoothing_length=ell)
    ce, _ = t.parcel_cross_sections(c.diameter)
    total = grid.sigma_t.astype(np.float64).sum() * h**3
    assert total == pytest.approx(float((c.count * ce).sum()), rel=1e-6)
    # Monte Carlo: uniform points in the promised box around the first parcel, histogrammed
    rng = np.random.default_rng(0)
    q0 = g.to_scene(np.asarray(p)[None])[0]
    pts = q0 + (rng.random((4_000_000, 3)) - 0.5) * ell
    nx, ny, nz = grid.resolution
    edges = [grid.lower[d] + h * np.arange(n + 1) for d, n in enumerate((nx, ny, nz))]
    hist, _ = np.histogramdd(pts, bins=edges)
    want = hist.transpose(2, 1, 0) / len(pts) * float(c.count[0] * ce[0]) / h**3
    zc, yc, xc = np.meshgrid(*[grid.lower[d] + h * (np.arange(n) + 0.5)
                               for d, n in ((2, nz), (1, ny), (0, nx))], indexing="ij")
    close = (np.abs(xc - q0[0]) < 2e-3) & (np.abs(yc - q0[1]) < 2e-3) & (np.abs(zc - q0[2]) < 2e-3)
    got = np.where(close, grid.sigma_t.astype(np.float64), 0.0)  # not the far marker parcel
    near = want > 0
    assert got[~near].sum() < 1e-9 * got.sum()  # nothing outside the box
    rel = np.abs(got[near] - want[near]) / want.max()
    assert rel.max() < 0.03  # MC noise: ~0.6 % per full voxel (28000 points), 4 sigma
    # the box is ell wide: its variance along each axis is ell^2 / 12, plus h^2 / 12 from
    # putting each voxel's share at its centre (exact on average over parcel offsets)
    for axis, n in zip((2, 1, 0), (nx, ny, nz)):
        prof = got.sum(axis=tuple(a for a in range(3) if a != axis))
        xc = grid.lower[2 - axis] + h * (np.arange(n) + 0.5)
        var = (prof * (xc - q0[2 - axis]) ** 2).sum() / prof.sum()
        assert math.sqrt(var) == pytest.approx(math.sqrt((ell**2 + h**2) / 12), rel=0.03)


def test_local_smoothing_length_is_the_volume_per_parcel_of_a_poisson_cloud():
    """'local' widths: the k-th neighbour distance times (4 pi / 3k)^(1/3) (checked against
    brute-force distances); for a uniform random cloud of density n their median is the
    edge of the cube holding one parcel, n^(-1/3), to the k-NN estimator's spread."""
    rng = np.random.default_rng(1)
    L, N = 0.02, 20000
    q = rng.random((N, 3)) * L
    ell = voxels.smoothing_lengths(q, "local")
    k = voxels.SMOOTHING_NEIGHBOURS
    pick = rng.choice(N, 50, replace=False)
    d = np.sort(np.linalg.norm(q[pick, None, :] - q[None, :, :], axis=2), axis=1)[:, k]
    np.testing.assert_allclose(ell[pick], np.minimum(d * (4 * np.pi / (3 * k)) ** (1 / 3),
                                                     voxels.SMOOTHING_CAP * np.median(ell)), rtol=1e-12)
    cell = (L**3 / N) ** (1 / 3)
    inner = ((q > 3 * cell) & (q < L - 3 * cell)).all(1)
    # median of (Gamma(k) / k)^(1/3) for k = 8: ((k - 1/3) / k)^(1/3) ~ 0.986
    assert np.median(ell[inner]) / cell == pytest.approx(((k - 1 / 3) / k) ** (1 / 3), rel=0.02)
    g = voxels.smoothing_lengths(q, "auto")
    assert np.median(g) / cell == pytest.approx(1.0, rel=0.03)


def _ss_total(cloud, sc, h, smoothing, spp=4):
    geo = place(sc, cloud)
    opt = build_optics(SRC, cloud, n_bins=2, n_mu=2001, sub_diameters=2)
    n_c = float(geo.to_scene(np.asarray(geo.sheet_center, float)[None])[0, 2])
    w = sc.sheet.half_extent_m
    grid = voxels.voxelize(cloud, opt, geo, voxel_size_m=h, smoothing_length=smoothing,
                           beta_mu=render.single_scattering_mu_nodes(geo, 0.0),
                           beta_slab_m=(n_c - w, n_c + w))
    inp = render.prepare(cloud, sc, geometry=geo, grid=grid, optics=opt)
    img = render.render_snapshot(None, inputs=inp, spp=spp, seed=0, max_scattering_order=1).image
    return float(img.sum()), grid, opt


def test_single_cube_parcel_dims_by_its_own_optical_depth():
    """A dense parcel whose box fills exactly 4^3 voxels (box 1.2 mm, voxels 0.3 mm, parcel at
    a voxel corner) is a uniform cube: its single-scattered light is the thin-limit value times
    ((1 - e^-tau) / tau)^2, tau = n C_ext / ell^2, for a sheet thicker than the cube."""
    sc = scene_from_dict({"camera": {"resolution": [32, 32], "field_of_view_mm": 9.6,
                                     "lens": "pinhole", "injector_in_frame": [0.5, 0.5]},
                          "sheet": {"thickness_mm": 4.0}, "grid": {"kernel": "cic"}}, "cube-test")
    g0 = place(sc, None, origin=[0, 0, 0], axis=[0, -1, 0], check=False)
    out = {}
    for n in (1e-2, 6e3):  # thin, and tau ~ 2.7
        c = ParcelCloud(position=[g0.origin], diameter=[20e-6], count=[n], origin=g0.origin,
                        axis=g0.e_axis)
        out[n] = _ss_total(c, sc, 0.3e-3, 1.2e-3, spp=64)
    (thin, grid, opt), (dense, _, _) = out[1e-2], out[6e3]
    ce, _ = opt.parcel_cross_sections(np.array([20e-6]), truncated=False)
    tau = 6e3 * float(ce[0]) / 1.2e-3**2
    assert grid.stats["kernel_width_median_m"] == pytest.approx(1.2e-3)
    want = ((1 - math.exp(-tau)) / tau) ** 2
    ratio = (dense / 6e3) / (thin / 1e-2)
    print(f"tau {tau:.3f}: measured {ratio:.4f}, cube {want:.4f}")
    assert 1.0 < tau < 5.0
    assert ratio == pytest.approx(want, rel=0.01)


def _own_shadow(t):
    """((1 - e^-t) / t)^2: light of a uniform cube of optical depth t entering one face and
    leaving through a perpendicular one, relative to the thin limit."""
    t = np.asarray(t, float)
    return np.where(t > 1e-9, -np.expm1(-t) / np.where(t > 1e-9, t, 1.0), 1.0) ** 2


def test_single_scattering_of_a_cloud_is_stable_when_voxels_halve():
    """A synthetic spray with the 'auto' kernel: the render_ss total changes, when the voxel
    size h halves below the kernel width, by less than the isolated-parcel bound: a box of
    width w put on voxels has the variance (w^2 + h^2) / 12, i.e. an own optical depth
    tau = n C_ext / (w^2 + h^2); the light-weighted change of ((1 - e^-tau) / tau)^2 between
    h and h / 2 bounds the change (parcels that overlap shadow each other whatever the
    voxels). The one-voxel kernel (tau x4 per halving) changes by more than that bound."""
    cloud = synthetic_spray(1500, penetration_m=0.02, liquid_mass_kg=1.5e-7, axis=(0, -1, 0), seed=2)
    sc = scene_from_dict({"camera": {"resolution": [48, 64], "field_of_view_mm": 18.0,
                                     "lens": "pinhole", "injector_in_frame": [0.5, 0.05]}},
                         "stability-test")
    ell = voxels.smoothing_lengths(place(sc, cloud).to_scene(cloud.position), "auto")
    h1 = 0.5 * float(np.median(ell))
    a1, grid, opt = _ss_total(cloud, sc, h1, "auto")
    a2, _, _ = _ss_total(cloud, sc, 0.5 * h1, "auto")
    v1, _, _ = _ss_total(cloud, sc, h1, "voxel")
    v2, _, _ = _ss_total(cloud, sc, 0.5 * h1, "voxel")
    ce, cs = opt.parcel_cross_sections(cloud.diameter, truncated=False)
    w_light = cloud.count * cs / np.sum(cloud.count * cs)

    def shadow(h):
        return float(np.sum(w_light * _own_shadow(cloud.count * ce / (np.maximum(ell, h) ** 2 + h**2))))

    bound = abs(shadow(0.5 * h1) / shadow(h1) - 1) + 0.005  # + sub-pixel jitter at 4 spp
    print(f"auto {a1:.5g} -> {a2:.5g} ({a2 / a1 - 1:+.4f}), voxel {v1:.5g} -> {v2:.5g} "
          f"({v2 / v1 - 1:+.4f}); isolated-parcel bound {bound:.4f}")
    assert abs(a2 / a1 - 1) < bound
    assert abs(v2 / v1 - 1) > bound  # the test can tell the kernels apart


def test_bad_smoothing_length_names_the_key():
    with pytest.raises(SceneError, match="grid.smoothing_length_mm"):
        scene_from_dict({"grid": {"smoothing_length_mm": -1.0}}, "bad")
    with pytest.raises(SceneError, match="grid.smoothing_length_mm"):
        scene_from_dict({"grid": {"smoothing_length_mm": "wide"}}, "bad")
    with pytest.raises(SceneError, match="grid.smoothing_length_mm"):
        scene_from_dict({"grid": {"smoothing_length_mm": 1.0, "kernel": "ngp"}}, "bad")
    assert scene_from_dict({"grid": {"smoothing_length_mm": 0.8}}, "ok").grid.smoothing_length == \
        pytest.approx(0.8e-3)


def test_auto_kernel_without_a_parcel_spacing_warns_naming_the_key():
    """One parcel (no nearest neighbour): 'auto' has no spacing and spreads it over one voxel,
    which makes its self-shadowing follow the voxel size (a hostile test: the ``incoherent``
    total of one parcel was 12 % to 97 % of n dC_sca/dOmega E as the pixel, and with it the
    voxel, grew from 0.1 to 0.8 mm), so it warns; two distinct parcels do not."""
    import warnings

    g0 = place(_scene(), None, origin=[0, 0, 0], axis=[0, -1, 0], check=False)
    p = g0.origin + 0.01 * g0.e_axis
    one = ParcelCloud(position=[p], diameter=[20e-6], count=[500.0], origin=g0.origin, axis=g0.e_axis)
    t = build_optics(SRC, one, n_bins=1, n_mu=2001, sub_diameters=2)
    with pytest.warns(UserWarning, match="grid.smoothing_length_mm = 'auto'"):
        voxels.voxelize(one, t, place(_scene(), one), voxel_size_m=0.25e-3)
    two = ParcelCloud(position=[p, p + 1e-3 * g0.e_axis], diameter=[20e-6, 20e-6], count=[500.0, 500.0],
                      origin=g0.origin, axis=g0.e_axis)
    with warnings.catch_warnings():
        warnings.simplefilter("error", UserWarning)
        voxels.voxelize(two, t, place(_scene(), two), voxel_size_m=0.25e-3)



def test_a_smoothing_length_wider_than_the_snapshot_is_refused_before_allocating():
    """grid.smoothing_length_mm = 200 on the sample (49 mm across its parcels) (the old code allocated ~12 GiB of box
    weights and died with a numpy traceback): refused, naming the key, the length and the span."""
    import time

    from mitsuspray import io, scene

    cloud = io.read_snapshot(io.sample_case_path(), time=1e-3)
    spec = scene.with_overrides(scene.default_scene(), {"grid.smoothing_length_mm": 200.0})
    geom = scene.place(spec, cloud)
    t0 = time.perf_counter()
    with pytest.raises(voxels.GridTooLargeError, match=r"grid\.smoothing_length_mm = 200 is wider than the "
                                                        r"whole snapshot \(\d+\.\d+ mm across"):
        voxels.voxelize(cloud, build_optics(spec, cloud), geom)
    assert time.perf_counter() - t0 < 30


def test_gaussian_kernel_keeps_the_mass_and_has_the_truncated_normal_moments():
    """The "gaussian" kernel of a box of width w: weights sum to 1 and, per axis, the
    deposited variance is that of a normal of sigma = w / sqrt(12) truncated at 3 sigma,
    sigma^2 (1 - 6 phi(3) / (2 Phi(3) - 1)) (the truncated-normal variance, analytic)."""
    from math import erf, exp, pi, sqrt

    from mitsuspray.medium.weights import gaussian_weights

    rng = np.random.default_rng(5)
    dims = np.array([64, 64, 64])
    u = 20 + 20 * rng.random((50, 3))
    half = 1.0 + 4.0 * rng.random(50)
    idx, w = gaussian_weights(u, half, dims)
    np.testing.assert_allclose(w.sum(axis=1), 1.0, rtol=1e-12)
    z, rem = np.divmod(idx, 64 * 64)
    y, x = np.divmod(rem, 64)
    sig = 2 * half / sqrt(12)
    phi3, Phi3 = exp(-4.5) / sqrt(2 * pi), 0.5 * (1 + erf(3 / sqrt(2)))
    var_t = sig**2 * (1 - 6 * phi3 / (2 * Phi3 - 1))
    for c, a in ((x, 0), (y, 1), (z, 2)):
        mean = (w * (c + 0.5)).sum(1)
        # voxel-centre sums of a Gaussian of sigma >= 0.58 voxels alias by < exp(-2 pi^2 sigma^2)
        np.testing.assert_allclose(mean, u[:, a], atol=2e-3)
        # the voxel average of a smooth density adds the voxel's own 1/12 to the variance
        var = (w * (c + 0.5 - mean[:, None]) ** 2).sum(1)
        np.testing.assert_allclose(var, var_t + 1 / 12, rtol=0.03)


def test_gaussian_kernel_deposit_integrates_to_n_cext_and_matches_monte_carlo_normals():
    """One parcel, the "gaussian" kernel of a 1.3-mm box on 0.25-mm voxels: sigma_t integrates
    to n C_ext, and the voxel shares match normal points (sigma = 1.3 mm / sqrt(12) per axis,
    kept within 3 sigma) histogrammed on the same voxels."""
    g0 = place(_scene(kernel="gaussian"), None, origin=[0, 0, 0], axis=[0, -1, 0], check=False)
    p = g0.origin + 0.01 * g0.e_axis + np.array([1.1e-4, -0.7e-4, 0.37e-4])
    c = ParcelCloud(position=[p, p + 0.004 * g0.e_axis], diameter=[20e-6, 20e-6], count=[500.0, 1e-9],
                    origin=g0.origin, axis=g0.e_axis)
    t = build_optics(SRC, c, n_bins=1, n_mu=2001, sub_diameters=2)
    g = place(_scene(kernel="gaussian"), c)
    ell, h = 1.3e-3, 0.25e-3
    grid = voxels.voxelize(c, t, g, voxel_size_m=h, smoothing_length=ell, kernel="gaussian")
    ce, _ = t.parcel_cross_sections(c.diameter)
    total = grid.sigma_t.astype(np.float64).sum() * h**3
    assert total == pytest.approx(float((c.count * ce).sum()), rel=1e-6)
    rng = np.random.default_rng(1)
    sig = ell / np.sqrt(12.0)
    pts = rng.normal(0.0, sig, (6_000_000, 3))
    pts = g.to_scene(np.asarray(p)[None])[0] + pts[(np.abs(pts) <= 3 * sig).all(axis=1)]
    nx, ny, nz = grid.resolution
    edges = [grid.lower[d] + h * np.arange(n + 1) for d, n in enumerate((nx, ny, nz))]
    hist, _ = np.histogramdd(pts, bins=edges)
    want = hist.transpose(2, 1, 0) / len(pts) * float(c.count[0] * ce[0]) / h**3
    big = want > 0.05 * want.max()
    # each voxel's Monte Carlo share to 4 of its own Poisson standard deviations
    err = 4 * want[big] / np.sqrt(hist.transpose(2, 1, 0)[big])
    assert (np.abs(grid.sigma_t[big] - want[big]) < err + 1e-3 * want.max()).all()
