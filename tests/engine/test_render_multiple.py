"""Orders >= 2 of the sheet integrator against exact limits and stock ``volpath``.

References: the thin-medium limit of radiative transfer (the n-th scattering order is
proportional to tau^n as tau -> 0, so orders >= 2 scale as tau^2) and Mitsuba 3's own
``volpath`` (an independent estimator of the same transport) on the same full Mie table.
"""

from __future__ import annotations

import numpy as np
import pytest

from mitsuspray import engine as render
from mitsuspray.scene import place, scene_from_dict


def _scene(res, thickness_mm, fov_mm=16.0, profile="tophat"):
    sc = scene_from_dict({
        "name": "ms-box", "sheet": {"thickness_mm": thickness_mm, "profile": profile, "height_mm": 100.0},
        "camera": {"resolution": [res, res], "field_of_view_mm": fov_mm, "injector_in_frame": [0.5, 0.5]}})
    return sc, place(sc, None, origin=[0, 0, 0], axis=[0, 0, 1], check=False)


def _hg(g, M=2001):
    mu = np.linspace(-1, 1, M)
    p = (1 - g**2) / (4 * np.pi * (1 + g**2 - 2 * g * mu) ** 1.5)
    p = p / (2 * np.pi * np.trapezoid(p, mu))
    from types import SimpleNamespace

    return SimpleNamespace(mu=mu, phase=p[None], n_bins=1, truncation_deg=0.0)


@pytest.mark.filterwarnings("ignore:multiple scattering with the untruncated")  # smooth HG table
def test_orders_two_and_up_scale_as_tau_squared_in_the_thin_limit():
    """Uniform 16 mm cube (albedo 0.9, HG g = 0.3) inside a sheet thicker than the cube, orders
    2-3 only (``single_scattering=False``): the ratio r(tau) = L(2 tau) / L(tau) of the image
    means tends to 4 as tau -> 0. Attenuation makes r = 4 (1 - k tau + O(tau^2)), so the check
    is the linear extrapolation 2 r(tau/2) - r(tau) = 4 + O(tau^2) (Richardson), and r < 4
    growing toward 4 as tau halves. Each ratio uses the same seeds at both optical depths
    (common random numbers); its error comes from the spread over 8 seeds."""
    sc, geo = _scene(res=32, thickness_mm=60.0)
    n = 4  # uniform: 4 x 4 x 4 voxels of 4 mm
    opt = _hg(0.3)

    def mean_radiance(tau, seed):
        sig_t = np.full((n, n, n), tau / 16e-3)  # tau across the cube along any axis
        inp = render.inputs_from_arrays(geo, sc, sig_t, 0.9 * sig_t, [-8e-3] * 3, 4e-3, opt)
        return render.render_snapshot(None, inputs=inp, spp=256, seed=seed, max_scattering_order=3,
                                      single_scattering=False, light_photons=1 << 18).image.mean()

    taus = (0.05, 0.1, 0.2, 0.4)
    seeds = range(8)
    L = {t: np.array([mean_radiance(t, s) for s in seeds]) for t in taus}
    r = {t: L[2 * t] / L[t] for t in taus[:3]}  # per-seed ratios
    r_m = {t: float(v.mean()) for t, v in r.items()}
    r_e = {t: float(v.std(ddof=1) / np.sqrt(v.size)) for t, v in r.items()}
    extrap = 2 * r_m[0.05] - r_m[0.1]
    err = float(np.hypot(2 * r_e[0.05], r_e[0.1]))
    # second Richardson step (removes the tau^2 term that the first leaves): 4 + O(tau^3)
    extrap2 = (8 * r_m[0.05] - 6 * r_m[0.1] + r_m[0.2]) / 3
    err2 = float(np.sqrt((8 / 3 * r_e[0.05]) ** 2 + (2 * r_e[0.1]) ** 2 + (r_e[0.2] / 3) ** 2))
    print(f"thin limit: r(0.1) = {r_m[0.1]:.3f} +- {r_e[0.1]:.3f}, r(0.05) = {r_m[0.05]:.3f} +- "
          f"{r_e[0.05]:.3f}, 2 r(0.05) - r(0.1) = {extrap:.4f} +- {err:.4f}, second step "
          f"{extrap2:.4f} +- {err2:.4f}")
    # resolves tau^2 (-> 4) from tau^1.7 (-> 3.25) or tau^2.3 (-> 4.92) at 3 sigma; a term
    # linear in tau (order 1 leaking in) sends the limit to 2, one extra sigma_s to 8
    assert err < 0.25
    assert abs(extrap - 4.0) < 3 * err + 0.02  # + the first step's O(tau^2) remainder
    # the O(tau^3) remainder of the second step is ~1e-3 here: 0.01 is 0.25 % of the limit
    assert abs(extrap2 - 4.0) < max(3 * err2, 0.01)
    assert r_m[0.1] < r_m[0.05] < 4.0 + 3 * r_e[0.05]


def _block_chi2(a, b, blocks=4):
    """(mean a, mean b, z of the means, chi^2 of the blocks x blocks block means) of two image
    sets (one image per seed) against their seed-to-seed errors."""
    A, B = (np.array([im.reshape(blocks, im.shape[0] // blocks, blocks, -1).mean(axis=(1, 3))
                      for im in x]) for x in (a, b))
    # each block's variance from the relative seed-to-seed variance pooled over the blocks
    # (16 x (seeds - 1) dof instead of seeds - 1, so the statistic follows chi^2(16) closely)
    pooled = lambda X: np.mean(X.var(0, ddof=1) / X.mean(0) ** 2) * X.mean(0) ** 2 / len(X)  # noqa: E731
    var = pooled(A) + pooled(B)
    chi2 = float((((A.mean(0) - B.mean(0)) ** 2) / var).sum())
    ma, mb = A.mean(axis=(1, 2)), B.mean(axis=(1, 2))
    z = (ma.mean() - mb.mean()) / np.hypot(ma.std(ddof=1) / np.sqrt(len(ma)), mb.std(ddof=1) / np.sqrt(len(mb)))
    return ma.mean(), mb.mean(), float(z), chi2


@pytest.mark.slow
@pytest.mark.filterwarnings("ignore:multiple scattering with the untruncated")  # on purpose
def test_orders_two_and_up_match_volpath_with_the_full_mie_table():
    """Orders 2-4 with the untruncated Mie table of 3 um water droplets (mitsuspray.optics,
    the scene's 100001-cosine grid) in a heterogeneous 16 mm cube (tau ~ 1 across) lit by a
    4 mm Gaussian sheet: the sheet integrator (``single_scattering=False``) agrees with stock
    volpath (orders 1-4 minus the sheet integrator's order 1, whose noise is negligible) within
    the combined Monte Carlo error, image-wide (|z| < 4) and over 4 x 4 blocks (chi^2(16))."""
    from mitsuspray.optics import build_optics

    sc, geo = _scene(res=16, thickness_mm=4.0, profile="gaussian")
    opt = build_optics(sc, np.array([3e-6]), n_bins=1, truncation_deg=0.0)
    assert len(opt.mu) == 100_001 and float(opt.truncation_deg) == 0.0
    rng = np.random.default_rng(4)
    sig_t = 60.0 * (0.3 + 1.4 * rng.random((16, 16, 16)))  # 1/m
    albedo = float(opt.c_sca_eff[0] / opt.c_ext_eff[0])
    inp = render.inputs_from_arrays(geo, sc, sig_t, albedo * sig_t, [-8e-3] * 3, 1e-3, opt)
    kw = {"inputs": inp, "max_scattering_order": 4}
    # both estimators are heavy-tailed here (the forward peak: g = 0.79); 16 seeds each, about
    # 1.5 % (sheet) and 1 % (volpath) standard error on the orders 2-4 image mean
    seeds = range(16)
    sheet = [render.render_snapshot(None, spp=1024, seed=s, single_scattering=False, **kw).image
             for s in seeds]
    single = render.render_snapshot(None, inputs=inp, spp=1024, seed=99).image
    vol = [render.render_snapshot(None, spp=4096, seed=100 + s, method="volpath", **kw).image - single
           for s in seeds]
    ms, mv, z, chi2 = _block_chi2(sheet, vol)
    rel = lambda ims: np.std([im.mean() for im in ims], ddof=1) / np.sqrt(len(ims)) / np.mean(ims)  # noqa: E731
    print(f"orders 2-4, full Mie 3 um: sheet {ms:.6g} (+- {rel(sheet):.2%}) volpath {mv:.6g} "
          f"(+- {rel(vol):.2%}), ratio {ms / mv:.4f}, z = {z:.2f}, chi2(16 blocks) = {chi2:.1f}; "
          f"single {single.mean():.6g}")
    assert ms > 0.1 * single.mean()  # real multiple scattering
    assert np.hypot(rel(sheet), rel(vol)) < 0.04  # the comparison resolves a few per cent
    assert abs(z) < 4
    assert chi2 < 45.0  # 16 dof, p ~ 1e-4
