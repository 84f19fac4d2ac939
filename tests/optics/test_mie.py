"""mitsuspray.optics.mie: published values, identities, properties and bad input."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from mitsuspray.optics import mie

# --------------------------------------------------------------------------- published
# Bohren & Huffman (1983), Appendix A, p. 482 (BHMIE output): water-like sphere m = 1.55,
# radius 0.525 um, wavelength 0.6328 um -> x = 2 pi 0.525 / 0.6328 = 5.213;
# Qext = 3.10543, Qsca = 3.10543, Qback = 2.92534; S11/S11(0) = 0.785390 at 9 deg and
# 0.356897 at 18 deg.
BH_X = 2 * math.pi * 0.525 / 0.6328


def test_bohren_huffman_p482_efficiencies():
    e = mie.efficiencies(1.55, BH_X)
    assert float(e.qext) == pytest.approx(3.10543, abs=5e-6)
    assert float(e.qsca) == pytest.approx(3.10543, abs=5e-6)
    assert float(e.qback) == pytest.approx(2.92534, abs=5e-6)


def test_bohren_huffman_p482_s11():
    s1, s2 = mie.amplitudes(1.55, BH_X, np.cos(np.radians([0.0, 9.0, 18.0])))
    s11 = 0.5 * (np.abs(s1[0]) ** 2 + np.abs(s2[0]) ** 2)
    assert s11[1] / s11[0] == pytest.approx(0.785390, abs=5e-7)
    assert s11[2] / s11[0] == pytest.approx(0.356897, abs=5e-7)


# Wiscombe (1979), NCAR/TN-140+STR "Mie scattering calculations", MIEV0 test-case table
# (his m = n - ik convention; here m = n + ik).  (m, x, Qext, Qsca, g) as printed there.
WISCOMBE = [
    (0.75, 0.099, 7.417859e-06, 7.417859e-06, 0.001448),
    (0.75, 0.101, 8.033538e-06, 8.033538e-06, 0.001507),
    (0.75, 10.0, 2.232265, 2.232265, 0.896473),
    (0.75, 1000.0, 1.997908, 1.997908, 0.844944),
    (1.5, 10.0, 2.881999, 2.881999, 0.742913),
    (1.5, 100.0, 2.094388, 2.094388, 0.818246),
    (1.5, 1000.0, 2.013945, 2.013945, 0.827882),
    (1.33 + 1e-5j, 100.0, 2.101321, 2.096594, 0.868959),
    (1.33 + 1e-5j, 10000.0, 2.004089, 1.723857, 0.907840),
    (1.5 + 1j, 0.055, 0.101491, 1.131687e-05, 0.000491),
    (1.5 + 1j, 0.056, 0.103347, 1.216311e-05, 0.000509),
    (1.5 + 1j, 1.0, 2.336321, 0.663454, 0.192136),
    (1.5 + 1j, 100.0, 2.097502, 1.283697, 0.850252),
    (1.5 + 1j, 10000.0, 2.004368, 1.236574, 0.846310),
    (10 + 10j, 1.0, 2.532993, 2.049405, -0.110664),
    (10 + 10j, 100.0, 2.071124, 1.836785, 0.556215),
    (10 + 10j, 10000.0, 2.005914, 1.795393, 0.548194),
]


@pytest.mark.parametrize("m, x, qext, qsca, g", WISCOMBE)
def test_wiscombe_miev0_table(m, x, qext, qsca, g):
    e = mie.efficiencies(m, x)
    assert float(e.qext) == pytest.approx(qext, rel=1e-6, abs=5e-7 if qext > 1e-3 else 0)
    assert float(e.qsca) == pytest.approx(qsca, rel=1e-6, abs=5e-7 if qsca > 1e-3 else 0)
    assert float(e.g) == pytest.approx(g, abs=5e-7)


# Wiscombe (1979) MIEV0 test cases 5-8: backscattering amplitude S1(180 deg) for m = 0.75,
# printed to 6 significant digits.  MIEV0 uses exp(+i omega t) (m = n - ik), so its amplitudes
# are the complex conjugates of Bohren & Huffman's.
MIEV0_S1_BACK = [
    (0.099, 1.81756e-8 - 1.64810e-4j),
    (0.101, 2.04875e-8 - 1.74965e-4j),
    (10.0, -1.07857 - 3.60881e-2j),
    (1000.0, 1.70578e1 + 4.84251e2j),
]


@pytest.mark.parametrize("x, s1_miev0", MIEV0_S1_BACK)
def test_wiscombe_miev0_backscatter_amplitude(x, s1_miev0):
    s1, s2 = mie.amplitudes(0.75, [x], [-1.0])
    got = np.conj(s1[0, 0])
    assert got.real == pytest.approx(s1_miev0.real, rel=6e-6)
    assert got.imag == pytest.approx(s1_miev0.imag, rel=6e-6)
    assert s2[0, 0] == pytest.approx(-s1[0, 0], rel=1e-10)  # separate sums: round-off ~1e-11


# -------------------------------------------------------------------------- identities
M_GRID = [1.3892, 1.33, 1.5 + 0.1j, 1.5 + 1j, 1.5 + 10j, 10 + 0j, 10 + 10j, 1.0001]


@pytest.mark.parametrize("m", [1.3892, 1.33, 10.0, 1.0001, 0.75])
@pytest.mark.parametrize("x", [1e-6, 1e-3, 0.3, 5.0, 100.0, 2000.0])
def test_real_m_re_a_equals_abs_a_squared(m, x):
    # For a non-absorbing sphere Re(a_n) = |a_n|^2 and Re(b_n) = |b_n|^2 (B&H sec. 4.4)
    a, b = mie._amplitude_coefficients(m, x)
    for c in (a, b):
        big = np.abs(c) >= 1e-300 ** 0.5
        assert np.all(np.abs(c.real[big] - np.abs(c[big]) ** 2) <= 1e-13 * np.maximum(c.real[big], np.abs(c[big]) ** 2) + 1e-300)


@pytest.mark.parametrize("m", M_GRID)
@pytest.mark.parametrize("x", [1e-6, 1e-3, 0.1, 1.0, 10.0, 100.0, 1000.0])
def test_optical_theorem_and_forward_equality(m, x):
    t = mie.scattering_table(m, [x], [1.0, -1.0, 0.3])
    s1_0, s2_0 = t.s1[0, 0], t.s2[0, 0]
    # S1(0) = S2(0) (B&H 4.74 with pi_n(1) = tau_n(1) = n(n+1)/2)
    assert abs(s1_0 - s2_0) <= 1e-13 * abs(s1_0)
    # optical theorem Q_ext = 4/x^2 Re S(0) (B&H 4.76)
    assert 4.0 / x**2 * s1_0.real == pytest.approx(float(t.qext[0]), rel=1e-12)
    # S1(180) = -S2(180) and Q_back = 4 |S1(180)|^2 / x^2.  The backward sums cancel strongly
    # (m -> 1, large x), so round-off is judged against the series scale |S(0)|.
    assert abs(t.s1[0, 1] + t.s2[0, 1]) <= 1e-13 * abs(s1_0)
    assert abs(2.0 * abs(t.s1[0, 1]) / x - math.sqrt(float(t.qback[0]))) <= 1e-13 * 2.0 * abs(s1_0) / x


@pytest.mark.parametrize("m", [1.3892, 1.5 + 1j, 10 + 10j, 1.0001])
@pytest.mark.parametrize("x", [0.05, 3.0, 40.0])
def test_phase_function_normalised(m, x):
    # |S|^2 is a polynomial in mu of degree <= 2 N, so Gauss-Legendre with N + 2 nodes is
    # exact up to the accuracy of the nodes and weights themselves (~1e-12 for ~100 nodes)
    n = mie.n_terms(x) + 2
    mu, w = np.polynomial.legendre.leggauss(n)
    for pol in (None, 0.0, math.pi / 2, 0.3):
        p = mie.phase_function(m, [x], mu, polarization=pol)[0]
        if pol is None:
            assert 2 * math.pi * np.sum(w * p) == pytest.approx(1.0, rel=1e-11)
    # eq. 2: the average over the polarisation angle is the unpolarised phase function
    p0 = mie.phase_function(m, [x], mu, polarization=0.0)
    p90 = mie.phase_function(m, [x], mu, polarization=math.pi / 2)
    pu = mie.phase_function(m, [x], mu)
    np.testing.assert_allclose(0.5 * (p0 + p90), pu, rtol=1e-13)


def test_g_matches_phase_function_moment():
    m, x = 1.3892, 25.0
    n = mie.n_terms(x) + 2
    mu, w = np.polynomial.legendre.leggauss(n)
    t = mie.scattering_table(m, [x], mu)
    p = t.phase_function()[0]
    assert 2 * math.pi * np.sum(w * p * mu) == pytest.approx(float(t.g[0]), rel=1e-11)


def test_extinction_paradox_large_x():
    # Q_ext -> 2 for x -> infinity (van de Hulst); at x = 1e5 within 2 %
    e = mie.efficiencies([1.3892, 1.5 + 1j, 10 + 10j], 1e5)
    assert np.all(np.abs(e.qext - 2.0) < 0.02)


def test_negative_and_positive_mu_symmetry_path_equals_direct():
    # the paired (+mu/-mu) kernel must give the same numbers as the single-angle kernel
    x = np.array([0.5, 7.0, 60.0])
    mu = mie.symmetric_mu_grid(41)
    s1, s2 = mie.amplitudes(1.5 + 0.1j, x, mu)
    for j in range(len(mu)):
        a1, a2 = mie.amplitudes(1.5 + 0.1j, x, [mu[j]])
        np.testing.assert_allclose(s1[:, j], a1[:, 0], rtol=1e-12, atol=1e-14 * np.abs(s1).max())
        np.testing.assert_allclose(s2[:, j], a2[:, 0], rtol=1e-12, atol=1e-14 * np.abs(s2).max())


def test_threads_give_identical_results():
    x = np.geomspace(1, 300, 64)
    mu = mie.symmetric_mu_grid(181)
    a = mie.amplitudes(1.39, x, mu, threads=1)
    b = mie.amplitudes(1.39, x, mu, threads=2)
    np.testing.assert_array_equal(a[0], b[0])
    np.testing.assert_array_equal(a[1], b[1])


def test_concurrent_python_threads_agree():
    # the core releases the GIL; concurrent calls must not interfere
    from concurrent.futures import ThreadPoolExecutor

    x = np.geomspace(1, 200, 40)
    mu = mie.symmetric_mu_grid(91)
    ref = mie.amplitudes(1.39, x, mu, threads=1)
    with ThreadPoolExecutor(4) as pool:
        outs = list(pool.map(lambda _: mie.amplitudes(1.39, x, mu, threads=1), range(4)))
    for s1, s2 in outs:
        np.testing.assert_array_equal(s1, ref[0])
        np.testing.assert_array_equal(s2, ref[1])


def test_efficiencies_broadcast_against_miepython():
    # m of shape (2, 1) and x of shape (3,) broadcast to (2, 3); every element against the peer
    # library miepython 3 (Prahl; accepts either sign of k) on the same (m, x).  Tolerances are
    # miepython's own error: against the 50-digit mpmath series (validation/mie_reference.py)
    # it is off by 4e-10 in Q_ext and 4e-8 in Q_back at m = 1.5 + 0.01i, x = 50, where
    # mitsuspray.optics.mie agrees to 4e-15.
    import miepython  # peer library, in the [test] extra

    m = np.array([[1.33], [1.5 + 0.01j]])
    x = np.array([0.5, 5.0, 50.0])
    e = mie.efficiencies(m, x)
    assert e.qext.shape == e.qsca.shape == e.qabs.shape == e.g.shape == (2, 3)
    for i in range(2):
        for j in range(3):
            qext, qsca, qback, g = miepython.efficiencies_mx(complex(m[i, 0]), float(x[j]))
            assert e.qext[i, j] == pytest.approx(qext, rel=1e-9)
            assert e.qsca[i, j] == pytest.approx(qsca, rel=1e-9)
            assert e.qabs[i, j] == pytest.approx(qext - qsca, abs=1e-9 * qext)
            assert e.qback[i, j] == pytest.approx(qback, rel=1e-7)
            assert e.g[i, j] == pytest.approx(g, rel=1e-11)
    assert np.all(e.qabs[0] == pytest.approx(0.0, abs=1e-13))  # real m absorbs nothing
    assert np.all(e.qabs[1] > 0)


def test_cross_sections_and_size_parameter():
    # Reference: miepython.efficiencies(m, d, lambda0, n_env) (peer library, which takes the
    # diameter and vacuum wavelength itself), times the geometric cross section pi d^2 / 4.
    import miepython  # peer library, in the [test] extra

    d, lam, n_env = 10e-6, 650e-9, 1.000268
    assert mie.size_parameter(d, lam, n_env) == pytest.approx(math.pi * d * n_env / lam, rel=1e-15)
    c_ext, c_sca = mie.cross_sections(1.39 * n_env, d, lam, n_env)
    qext, qsca, _, _ = miepython.efficiencies(1.39 * n_env, d, lam, n_env=n_env)
    assert c_ext == pytest.approx(qext * math.pi * d**2 / 4, rel=1e-11)
    assert c_sca == pytest.approx(qsca * math.pi * d**2 / 4, rel=1e-11)
    # Extinction paradox (van de Hulst): C_ext -> 2 x geometric area for x >> 1 (here x = 48)
    assert c_ext / (math.pi * d**2 / 4) == pytest.approx(2.0, abs=0.1)


def test_droplet_report_against_miepython():
    # The report of one droplet against miepython 3 on the same input.  S1_sq, S2_sq are
    # |S|^2 in Bohren & Huffman's normalisation, fixed by the optical theorem
    # Q_ext = 4 Re S(0) / x^2 (B&H 4.76): miepython's norm="wiscombe" is that one.
    import miepython  # peer library, in the [test] extra

    m, lam, d = 1.3892, 650e-9, 10e-6
    r = mie.droplet_report(m, lam, d, angles_deg=[0, 90, 180])
    x = math.pi * d / lam
    assert r["x"] == pytest.approx(x, rel=1e-15)
    qext, qsca, qback, g = miepython.efficiencies_mx(m, x)
    for key, ref in (("qext", qext), ("qsca", qsca), ("g", g)):
        assert r[key] == pytest.approx(float(ref), rel=1e-11), key
    assert r["qback"] == pytest.approx(float(qback), rel=1e-8)
    assert r["c_ext_m2"] == pytest.approx(float(qext) * math.pi * d**2 / 4, rel=1e-11)
    mu = np.cos(np.radians([0.0, 90.0, 180.0]))
    s1, s2 = miepython.S1_S2(m, x, mu, norm="wiscombe")
    np.testing.assert_allclose(r["S1_sq"], np.abs(s1) ** 2, rtol=1e-9)
    np.testing.assert_allclose(r["S2_sq"], np.abs(s2) ** 2, rtol=1e-9)
    np.testing.assert_allclose(r["phase_per_sr"], miepython.i_unpolarized(m, x, mu, norm="one"), rtol=1e-9)
    s0 = miepython.S1_S2(m, x, np.array([1.0]), norm="wiscombe")[0][0]
    assert 4 * s0.real / x**2 == pytest.approx(float(qext), rel=1e-10)  # the normalisation check


# ------------------------------------------------------------------------- properties
@settings(max_examples=60, deadline=None)
@given(n=st.floats(1.0001, 10.0), k=st.floats(0.0, 10.0), logx=st.floats(-6.0, 3.0))
def test_random_inputs_finite_and_bounded(n, k, logx):
    m, x = complex(n, k), 10.0**logx
    t = mie.scattering_table(m, [x], [1.0, 0.5, 0.0, -0.5, -1.0])
    for q in (t.qext, t.qsca, t.qback, t.g):
        assert np.all(np.isfinite(q))
    assert np.all(np.isfinite(t.s1)) and np.all(np.isfinite(t.s2))
    assert t.qsca[0] <= t.qext[0] * (1 + 1e-12)
    assert t.qsca[0] > 0 and t.qback[0] >= 0
    assert -1.0 <= t.g[0] <= 1.0
    assert 4.0 / x**2 * t.s1[0, 0].real == pytest.approx(float(t.qext[0]), rel=1e-10)


@settings(max_examples=30, deadline=None)
@given(n=st.floats(1.01, 3.0), logx=st.floats(-3.0, 2.5))
def test_random_real_m_no_absorption(n, logx):
    e = mie.efficiencies(n, 10.0**logx)
    assert float(e.qabs) == pytest.approx(0.0, abs=1e-13 * float(e.qext))


# --------------------------------------------------------------------------- bad input
@pytest.mark.parametrize(
    "m, x, match",
    [
        (1.33, float("nan"), "x .*NaN"),
        (1.33, 0.0, "x .*> 0"),
        (1.33, -1.0, "x .*> 0"),
        (1.33, 2e5, r"x .*<= 100000"),
        (1.33, 1e-7, r"x .*>= 1e-06"),
        (1.33 - 0.1j, 1.0, "k must be >= 0"),
        (float("nan"), 1.0, "m .*finite"),
        (-1.5, 1.0, "real part"),
        (1e-160, 1.0, r"real part n must be >= 1e-12"),  # gave NaN, silently
        (2000.0, 1.0, r"\|m\| must be <= 1000"),
    ],
)
def test_bad_input_messages(m, x, match):
    with pytest.raises(ValueError, match=match):
        mie.efficiencies(m, x)


def test_index_matched_sphere_scatters_nothing():
    e = mie.efficiencies(1.0, [1e-6, 1.0, 1000.0])
    assert np.all(e.qext == 0) and np.all(e.qsca == 0) and np.all(e.g == 0)
    with pytest.raises(ValueError, match="m = 1"):
        mie.phase_function(1.0, [1.0], [0.0])


def test_bad_shapes_and_mu():
    with pytest.raises(ValueError, match="broadcast"):
        mie.efficiencies([1.33, 1.5], [1.0, 2.0, 3.0])
    with pytest.raises(ValueError, match="mu"):
        mie.amplitudes(1.33, [1.0], [1.5])
    with pytest.raises(ValueError, match="mu .*NaN"):
        mie.amplitudes(1.33, [1.0], [float("nan")])
    with pytest.raises(ValueError, match="scalar"):
        mie.amplitudes([1.33, 1.4], [1.0], [0.0])
    with pytest.raises(ValueError, match="polarization"):
        mie.phase_function(1.33, [1.0], [0.0], polarization=float("nan"))
    with pytest.raises(ValueError, match="diameter_m"):
        mie.size_parameter(-1e-6, 650e-9)
    with pytest.raises(ValueError, match="angles_deg"):
        mie.droplet_report(1.33, 650e-9, 1e-5, angles_deg=[200])


@pytest.mark.parametrize("threads", [-5, 0, 1.5, True])
def test_threads_must_be_a_positive_integer(threads):
    with pytest.raises(ValueError, match="threads must be an integer >= 1"):
        mie.efficiencies(1.33, [1.0], threads=threads)
    assert mie.efficiencies(1.33, [1.0], threads=2).qext[0] == mie.efficiencies(1.33, [1.0]).qext[0]
