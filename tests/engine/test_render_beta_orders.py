"""Orders >= 2 of the sheet integrator when the medium carries the exact single-scattering grid.

The exact per-droplet coefficient ``beta`` is tabulated only at the camera rays' scattering
angles (about 90 deg). The next-event segments of the higher orders scatter the sheet's light
at any angle, so they must use the size classes' phase functions, never beta at a clamped
angle. Reference: stock Mitsuba ``volpath`` (an independent estimator that knows nothing of
beta) on the same medium, orders 1-3, forward-peaked Henyey-Greenstein classes.
"""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np

from mitsuspray import engine as render
from mitsuspray.scene import place, scene_from_dict


def _scene(res=16):
    sc = scene_from_dict({
        "name": "box", "sheet": {"thickness_mm": 4.0, "profile": "gaussian", "height_mm": 100.0},
        "camera": {"resolution": [res, res], "field_of_view_mm": 16.0,
                   "injector_in_frame": [0.5, 0.5], "lens": "pinhole"},
        "integrator": {"max_scattering_order": 1}})
    return sc, place(sc, None, origin=[0, 0, 0], axis=[0, 0, 1], check=False)


def _hg_table(g, M=20001):
    mu = np.linspace(-1, 1, M)
    g = np.asarray(g, float)[:, None]
    phase = (1 - g**2) / (4 * np.pi * (1 + g**2 - 2 * g * mu) ** 1.5)
    return SimpleNamespace(mu=mu, phase=phase, n_bins=g.shape[0], truncation_deg=0.0)


def test_higher_orders_with_exact_single_grid_match_volpath():
    """With a beta grid attached (consistent with the classes at the camera's 90 deg), orders
    1-3 agree with volpath; beta at 90 deg used for the segments would miss the classes'
    forward peak (g = 0.6 / 0.9: p(0 deg) / p(90 deg) ~ 50-4000) and fall far below."""
    sc, geo = _scene()
    n, sigma = 16, 150.0
    rng = np.random.default_rng(3)
    sig_t = sigma * (0.3 + 1.4 * rng.random((n, n, n)))
    frac = rng.random((n, n, n))
    sig_s = np.stack([0.95 * sig_t * frac, 0.95 * sig_t * (1 - frac)])
    opt = _hg_table([0.6, 0.9])
    inp = render.inputs_from_arrays(geo, sc, sig_t, sig_s, [-8e-3] * 3, 1e-3, opt)
    # beta = sum_k sigma_s_k p_k(mu) at two cosines about the camera's mu = 0, whole grid
    mu_nodes = np.array([-0.01, 0.01])
    pk = np.array([np.interp(mu_nodes, opt.mu, opt.phase[k]) for k in range(2)])  # (K, P)
    beta = np.einsum("kp,kxyz->pxyz", pk, sig_s) * render.SCENE_UNIT_M
    inp.medium.set_beta(beta, mu_nodes, 0)

    def mean(method, spp, seeds):
        # the hybrid: its camera-side walk runs the next-event segments this test is about
        ims = [render.render_snapshot(None, inputs=inp, spp=spp, seed=s, method=method,
                                      max_scattering_order=3, estimator="hybrid").image.mean()
               for s in seeds]
        return np.mean(ims), np.std(ims, ddof=1) / np.sqrt(len(ims))

    ma, ea = mean("sheet", 64, range(4))
    mb, eb = mean("volpath", 1024, range(100, 104))
    single = render.render_snapshot(None, inputs=inp, spp=16, seed=0,
                                    max_scattering_order=1).image.mean()
    z = (ma - mb) / np.hypot(ea, eb)
    print(f"beta grid, orders 1-3: sheet {ma:.6g} +- {ea:.2g}, volpath {mb:.6g} +- {eb:.2g}, "
          f"z = {z:.2f}, single {single:.6g}")
    assert ma > 1.5 * single  # the higher orders are a large share here
    assert abs(z) < 4
    assert abs(ma / mb - 1) < 0.08  # volpath's own noise through g = 0.9 is a few per cent
