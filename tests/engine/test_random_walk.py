"""The random-walk core (exact free flight through the voxels, tabulated size-resolved phase
sampling) against published slab benchmarks and exact limits.

References:
* MCML slab: tau = 2, albedo 0.9, Henyey-Greenstein g = 0.75, index-matched (n = 1), collimated
  normal incidence: diffuse reflectance 0.09739, total transmittance 0.66096 (the reference
  values of Wang, Jacques & Zheng, Comput. Methods Programs Biomed. 47:131, 1995,
  doi:10.1016/0169-2607(95)01640-F, which take them from van de Hulst's tables).
* Orders 0 and 1 of any slab: Beer-Lambert e^-tau and the exact single-scattering integrals
  (tests/rt_reference.py, Gauss-Legendre quadrature of the analytic phase function).
* Finite isotropic slabs: R and T from the integral equation of the collision density
  (E1 kernel, exact cell integrals, Richardson-extrapolated; tests/rt_reference.py).
* Semi-infinite isotropic medium: plane albedo 1 - H(1) sqrt(1 - omega) and the angular
  distribution of the reflected light from Chandrasekhar's H-function (Radiative Transfer,
  1960, ch. IV), computed independently in tests/rt_reference.py.
"""

from __future__ import annotations

import numpy as np
import pytest

from mitsuspray.engine.plugins import MediumData
from mitsuspray.engine.plugins.random_walk import ABSORBED, MISSED, UNFINISHED, random_walk
from rt_reference import (henyey_greenstein, isotropic_slab,  # tests/rt_reference.py
                          semi_infinite_plane_albedo, semi_infinite_reflected_cosines,
                          slab_single_scattering)

# The slab is grid axis 2 (e_normal = +z); photons enter at z = 0 moving +z.
TOP, BOTTOM = 4, 5  # face codes 2 a + s of axis 2
SIDES = (0, 1, 2, 3)
N_MU = 100_001  # the scene default [optics] n_mu: the phase tables the renderer samples


def _table(phase, n_mu=N_MU):
    """phase(mu) tabulated on the uniform mu grid and renormalised by the trapezoid rule (what
    the renderer does with any table)."""
    mu = np.linspace(-1.0, 1.0, n_mu)
    p = np.atleast_2d(phase(mu))
    return mu, p / (2 * np.pi * np.trapezoid(p, mu, axis=1)[:, None])


def _slab(tau, albedo, phase, nz=4, lateral=1.0e4, n_lat=3):
    """A slab of unit thickness and optical thickness tau, nz voxels deep (the walk crosses
    voxel faces), n_lat x n_lat voxels laterally, each ``lateral`` thick: 10^4 mean free paths
    of side so that no photon reaches the side faces (checked by the tests)."""
    mu, p = _table(phase)
    sig_t = np.full((n_lat, n_lat, nz), float(tau))
    return MediumData(sig_t, albedo * sig_t, p, mu, corner=[-0.5 * n_lat * lateral] * 2 + [0.0],
                      e_sheet=[1, 0, 0], e_axis=[0, 1, 0], e_normal=[0, 0, 1],
                      voxel=[lateral, lateral, 1.0 / nz])


def _normal_incidence(med, n, **kw):
    return random_walk(med, np.zeros((n, 3)), [0.0, 0.0, 1.0], **kw)


@pytest.fixture(scope="module")
def mcml():
    med = _slab(2.0, 0.9, lambda m: henyey_greenstein(0.75, m))
    # a 0.5 % standard error of Rd needs ~4e5 photons analog, ~1.5e5 weighted
    return {mode: _normal_incidence(med, n, mode=mode, max_order=400, seed=7)
            for mode, n in (("weight", 400_000), ("analog", 500_000))}


@pytest.mark.parametrize("mode", ["weight", "analog"])
def test_mcml_slab_benchmark(mcml, mode):
    """Diffuse reflectance and total transmittance of the MCML slab within 3 standard errors of
    Wang, Jacques & Zheng's 0.09739 and 0.66096 (standard error <= 0.5 % of each: 4 10^5 photons
    weighted, 5 10^5 analog);
    no photon leaves through the sides or is left in flight."""
    r = mcml[mode]
    R, eR = r.fraction(TOP)
    T, eT = r.fraction(BOTTOM)
    print(f"MCML slab ({mode}, {r.n} photons): Rd = {R:.5f} +- {eR:.5f}, Tt = {T:.5f} +- {eT:.5f}")
    assert eR <= 0.005 * R and eT <= 0.005 * T
    assert abs(R - 0.09739) < 3 * eR
    assert abs(T - 0.66096) < 3 * eT
    assert not np.isin(r.face, SIDES + (UNFINISHED, MISSED)).any()
    if mode == "analog":  # every photon is reflected, transmitted or absorbed, once
        assert set(np.unique(r.face)) == {TOP, BOTTOM, ABSORBED}
        assert np.all(r.weight[r.face != ABSORBED] == 1.0)
    else:
        # absorbed + escaped weight = 1 per photon (bookkeeping of the albedo weighting)
        assert np.allclose(r.absorbed + r.weight, 1.0, atol=1e-5)


def test_mcml_slab_orders_zero_and_one(mcml):
    """By order: the unscattered transmittance is e^-2 and the singly scattered R1, T1 match the
    exact single-scattering integrals of the analytic HG phase function (both modes)."""
    R1, T1 = slab_single_scattering(lambda m: henyey_greenstein(0.75, m), 0.9, 2.0)
    for mode, r in mcml.items():
        t0, e0 = r.fraction(BOTTOM, orders=0)
        r1, er1 = r.fraction(TOP, orders=1)
        t1, et1 = r.fraction(BOTTOM, orders=1)
        print(f"{mode}: T0 {t0:.5f}+-{e0:.5f} ({np.exp(-2):.5f}), R1 {r1:.5f}+-{er1:.5f} ({R1:.5f}), "
              f"T1 {t1:.5f}+-{et1:.5f} ({T1:.5f})")
        assert r.fraction(TOP, orders=0)[0] == 0.0
        assert abs(t0 - np.exp(-2.0)) < 4 * e0
        assert abs(r1 - R1) < 4 * er1
        assert abs(t1 - T1) < 4 * et1


def _heterogeneous(seed=0, n=6, scale=2.0):
    """A cube of random voxels (sigma_t 0.3..1.7 x scale per unit length, 6 x 6 x 6 unit voxels,
    i.e. tau ~ 6 scale across) with two size classes of different HG phase functions mixed in
    random proportions and albedo 1."""
    rng = np.random.default_rng(seed)
    sig_t = scale * (0.3 + 1.4 * rng.random((n, n, n)))
    frac = rng.random((n, n, n))
    mu, p = _table(lambda m: np.stack([henyey_greenstein(0.8, m), henyey_greenstein(-0.3, m)]))
    return MediumData(sig_t, np.stack([sig_t * frac, sig_t * (1 - frac)]), p, mu,
                      corner=[0.0, 0.0, 0.0], e_sheet=[1, 0, 0], e_axis=[0, 1, 0],
                      e_normal=[0, 0, 1], voxel=[1.0, 1.0, 1.0])


def test_energy_conservation_at_albedo_one():
    """Albedo 1: (i) the MCML slab with omega = 1: R + T = 1 exactly per photon (no weight lost
    in the free flights or the phase weights; none left in flight after 2000 orders), and by
    order the unscattered and singly scattered escape match the exact values; (ii) a
    heterogeneous two-class cube lit obliquely: every photon leaves through some face with
    its full weight, in both modes."""
    med = _slab(2.0, 1.0, lambda m: henyey_greenstein(0.75, m))
    r = _normal_incidence(med, 200_000, mode="weight", max_order=2000, seed=3)
    R, eR = r.fraction(TOP)
    T, eT = r.fraction(BOTTOM)
    print(f"albedo 1 slab: R = {R:.5f} +- {eR:.5f}, T = {T:.5f} +- {eT:.5f}, R + T = {R + T:.7f}")
    assert np.isin(r.face, (TOP, BOTTOM)).all()
    assert np.allclose(r.weight, 1.0, atol=1e-5) and np.allclose(r.absorbed, 0.0, atol=1e-5)
    assert R + T == pytest.approx(1.0, abs=1e-5)
    R1, T1 = slab_single_scattering(lambda m: henyey_greenstein(0.75, m), 1.0, 2.0)
    assert abs(r.fraction(BOTTOM, orders=0)[0] - np.exp(-2.0)) < 4 * r.fraction(BOTTOM, orders=0)[1]
    assert abs(r.fraction(TOP, orders=1)[0] - R1) < 4 * r.fraction(TOP, orders=1)[1]
    assert abs(r.fraction(BOTTOM, orders=1)[0] - T1) < 4 * r.fraction(BOTTOM, orders=1)[1]

    cube = _heterogeneous()
    n = 100_000
    rng = np.random.default_rng(1)
    start = np.column_stack([rng.uniform(0.5, 5.5, n), rng.uniform(0.5, 5.5, n), np.full(n, -1.0)])
    d = np.array([0.3, -0.2, 1.0])
    for mode in ("weight", "analog"):
        w = random_walk(cube, start, d, mode=mode, max_order=5000, seed=5)
        faces = np.bincount(w.face, minlength=9)
        print(f"albedo 1 cube ({mode}): faces {faces[:6]}, max order {w.order.max()}")
        assert faces[6:].sum() == 0  # none absorbed, none unfinished, none missed
        assert (faces[:6] > 0).all()  # light leaves through every face
        assert np.allclose(w.weight, 1.0, atol=1e-4)


def test_semi_infinite_isotropic_matches_chandrasekhar():
    """A half-space (tau = 40, omega = 0.9, isotropic): reflected fraction 1 - H(1) sqrt(0.1)
    and its distribution over exit cosines (10 bins, chi^2) from Chandrasekhar's H-function;
    the transmission through 40 optical depths is below 1e-5."""
    omega = 0.9
    med = _slab(40.0, omega, lambda m: np.full_like(m, 1 / (4 * np.pi)), nz=8)
    r = _normal_incidence(med, 400_000, mode="analog", max_order=100_000, seed=11)
    A, eA = r.fraction(TOP)
    exact = semi_infinite_plane_albedo(omega)
    print(f"semi-infinite omega 0.9: R = {A:.5f} +- {eA:.5f}, exact {exact:.5f}")
    assert abs(A - exact) < 3 * eA
    assert r.fraction(BOTTOM)[0] < 1e-5
    edges = np.linspace(0.0, 1.0, 11)
    up = r.face == TOP
    counts = np.histogram(-r.direction[up, 2], bins=edges)[0]
    expected = semi_infinite_reflected_cosines(omega, edges) * r.n
    chi2 = float(((counts - expected) ** 2 / expected).sum())
    print(f"exit cosines chi^2 = {chi2:.1f} (10 bins)")
    assert chi2 < 35.0  # 10 dof (the total is not fixed), p ~ 1e-4


@pytest.mark.parametrize("omega,tau", [(1.0, 1.0), (0.9, 2.0)])
def test_isotropic_slab_matches_the_integral_equation(omega, tau):
    """Reflectance and total transmittance of an isotropic slab (weighted walk, 2 10^5 photons)
    within 3.5 standard errors of the integral-equation solution (accurate to ~1e-7)."""
    med = _slab(tau, omega, lambda m: np.full_like(m, 1 / (4 * np.pi)))
    r = _normal_incidence(med, 200_000, mode="weight", max_order=2000, seed=13)
    R_ref, T_ref = isotropic_slab(omega, tau)
    (R, eR), (T, eT) = r.fraction(TOP), r.fraction(BOTTOM)
    print(f"isotropic slab omega {omega} tau {tau}: R = {R:.5f} +- {eR:.5f} ({R_ref:.5f}), "
          f"T = {T:.5f} +- {eT:.5f} ({T_ref:.5f})")
    assert abs(R - R_ref) < 3.5 * eR
    assert abs(T - T_ref) < 3.5 * eT


def test_free_flight_distances_follow_the_exact_transmittance():
    """JitMedium.free_flight along an oblique ray through the random cube, started outside it:
    P(collision before s) = 1 - exp(-tau(s)) at several s and P(no collision) = exp(-tau)
    through the box, with tau(s) from a dense midpoint sum of the nearest-voxel sigma_t along
    the ray (NumPy, 2 10^5 steps: an independent quadrature)."""
    from mitsuspray._llvm import import_mitsuba
    from mitsuspray.engine.plugins._jit import JitMedium

    mi = import_mitsuba("llvm_ad_mono")
    import drjit as dr  # noqa: PLC0415 (after mitsuspray chose the libLLVM)

    cube = _heterogeneous(scale=0.25)
    med = JitMedium(mi, cube)
    o = np.array([-1.0, 0.7, 2.3])
    d = np.array([1.0, 0.55, 0.35])
    d /= np.linalg.norm(d)
    n = 200_000
    u = np.random.default_rng(2).random(n, dtype=np.float32)
    hit, x = med.free_flight(mi.Point3f(*map(float, o)), mi.Vector3f(*map(float, d)), mi.Float(u),
                             mi.Bool(True))
    dr.eval(hit, x)
    hit = np.array(hit)
    t_hit = (np.stack([np.array(x.x), np.array(x.y), np.array(x.z)], 1) - o) @ d
    # reference optical depth along the ray (the cube is [0, 6]^3 with unit voxels)
    s = np.linspace(0.0, 12.0, 200_001)
    mid = 0.5 * (s[1:] + s[:-1])
    p = o + mid[:, None] * d
    idx = np.floor(p).astype(int)
    inside = np.all((idx >= 0) & (idx < 6), axis=1)
    sig = np.where(inside, cube.sigma_t[tuple(np.clip(idx, 0, 5).T)], 0.0)
    tau = np.concatenate([[0.0], np.cumsum(sig * np.diff(s))])
    assert 1.0 < tau[-1] < 3.0  # the ray crosses several voxels of the cube
    print(f"free flight: P(no hit) {1 - hit.mean():.5f}, exp(-tau) {np.exp(-tau[-1]):.5f}")
    assert abs((1 - hit.mean()) - np.exp(-tau[-1])) < 4 * np.sqrt(np.exp(-tau[-1]) / n) + 1e-4
    for frac in (0.1, 0.3, 0.5, 0.7, 0.9):
        k = np.searchsorted(tau, frac * tau[-1])
        expect = 1 - np.exp(-tau[k])
        got = np.mean(hit & (t_hit < s[k]))
        assert abs(got - expect) < 4 * np.sqrt(expect * (1 - expect) / n) + 1e-4


def test_photons_missing_the_grid_are_tallied_apart():
    med = _slab(1.0, 0.5, lambda m: np.full_like(m, 1 / (4 * np.pi)), nz=1)
    r = random_walk(med, [[0, 0, -1.0], [0, 0, -1.0]], [[0, 0, -1.0], [0, 0, 1.0]], seed=1)
    assert r.face[0] == MISSED and r.face[1] != MISSED
    assert r.fraction(MISSED)[0] == 0.5


def test_bad_input_is_refused():
    med = _slab(1.0, 0.5, lambda m: np.full_like(m, 1 / (4 * np.pi)), nz=1)
    with pytest.raises(ValueError, match="mode"):
        random_walk(med, [0, 0, 0], [0, 0, 1], mode="implicit")
    with pytest.raises(ValueError, match="max_order"):
        random_walk(med, [0, 0, 0], [0, 0, 1], max_order=0)
    with pytest.raises(ValueError, match="directions"):
        random_walk(med, [0, 0, 0], [0, 0, 0])
