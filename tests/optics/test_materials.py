"""mitsuspray.optics.materials: tabulated values from the cited sources and bad input."""

from __future__ import annotations

import pytest

from mitsuspray.optics import materials as mat


# IUPAC calibration-liquid table (Marsh 1987, reprinted in the CRC Handbook, "Index of
# refraction of liquids for calibration purposes"): n at 20, 25, 30 degC; stated uncertainty
# +-3e-5 (2,2,4-trimethylpentane) and +-8e-5 (hexadecane).
IUPAC_NM = (667.81, 656.28, 589.26, 546.07, 501.57, 486.13, 435.83)
IUPAC_ISOOCTANE = ((1.38916, 1.38670, 1.38424), (1.38945, 1.38698, 1.38452), (1.39145, 1.38898, 1.38650),
                   (1.39316, 1.39068, 1.38820), (1.39544, 1.39294, 1.39044), (1.39639, 1.39389, 1.39138),
                   (1.40029, 1.39776, 1.39523))
IUPAC_HEXADECANE = ((1.43204, 1.43001, 1.42798), (1.43235, 1.43032, 1.42829), (1.43453, 1.43250, 1.43047),
                    (1.43640, 1.43436, 1.43232), (1.43888, 1.43684, 1.43480), (1.43993, 1.43788, 1.43583),
                    (1.44419, 1.44213, 1.44007))


@pytest.mark.parametrize("name, table, tol", [("isooctane", IUPAC_ISOOCTANE, 3e-5),
                                              ("n-hexadecane", IUPAC_HEXADECANE, 8e-5)])
def test_iupac_liquids_reproduce_every_tabulated_line_and_temperature(name, table, tol):
    for nm, row in zip(IUPAC_NM, table):
        for T, n_ref in zip((293.15, 298.15, 303.15), row):
            assert mat.refractive_index(name, nm * 1e-9, T) == pytest.approx(n_ref, abs=tol), (nm, T)


def test_isooctane_temperature_dependence():
    # IUPAC table: n_D 1.39145 (20 degC) -> 1.38650 (30 degC); linear in T between the columns
    n20 = mat.refractive_index("isooctane", 589.26e-9, 293.15)
    n30 = mat.refractive_index("isooctane", 589.26e-9, 303.15)
    assert (n30 - n20) / 10.0 == pytest.approx((1.38650 - 1.39145) / 10.0, abs=5e-6)


def test_heptane_and_dodecane():
    # CRC n_D(20 degC): n-heptane 1.38764, n-dodecane 1.4216
    assert mat.refractive_index("n-heptane", 589.26e-9) == pytest.approx(1.38764, abs=1e-9)
    assert mat.refractive_index("n-dodecane", 589.26e-9) == pytest.approx(1.4216, abs=1e-9)
    # Kerl & Varchmin (1995): n decreases with T by ~5e-4 /K (CRC: 1.38764 -> 1.3851 at 25 degC)
    dn = mat.refractive_index("heptane", 589.26e-9, 298.15) - mat.refractive_index("heptane", 589.26e-9)
    assert dn == pytest.approx(1.3851 - 1.38764, abs=1.5e-4)
    # normal dispersion: n(650) < n(589)
    assert mat.refractive_index("n-dodecane", 650e-9) < mat.refractive_index("n-dodecane", 589.26e-9)


def test_water_iapws_check_values():
    # IAPWS R9-97 release, table of check values (density, T, lambda) -> n
    assert mat._iapws_refractive(997.047435, 298.15, 0.2265e-6) == pytest.approx(1.39277824, abs=1e-8)
    assert mat._iapws_refractive(30.4758534, 773.15, 0.5893e-6) == pytest.approx(1.00949307, abs=1e-8)
    # Kell (1975): density of water at 20 degC = 998.204 kg/m^3
    assert mat.water_density(293.15) == pytest.approx(998.204, abs=2e-3)


def test_water_against_daimon_masumura_2007():
    # Independent measurement: M. Daimon and A. Masumura, Appl. Opt. 46, 3811-3820 (2007),
    # distilled water at 20.0 degC, Sellmeier fit of their 182-1129 nm data (coefficients as in
    # the refractiveindex.info database); n at 355, 450, 532, 650, 1064 nm.
    B = ((5.684027565e-1, 5.101829712e-3), (1.726177391e-1, 1.821153936e-2),
         (2.086189578e-2, 2.620722293e-2), (1.130748688e-1, 1.069792721e1))
    for um in (0.355, 0.450, 0.532, 0.650, 1.064):
        ref = (1 + sum(b * um**2 / (um**2 - c) for b, c in B)) ** 0.5
        assert mat.refractive_index("water", um * 1e-6, 293.15) == pytest.approx(ref, abs=1e-4), um


def test_water_absorption_against_independent_sources():
    # k at 1064 nm: D. J. Segelstein, "The complex refractive index of water", M.S. thesis,
    # U. Missouri-Kansas City (1981), 25 degC: 1.2989e-6 at 1059.25 nm, 1.2589e-6 at 1069.05 nm
    # (log-interpolated: 1.280e-6 at 1064 nm); the built-in table is Kedenburg et al. (2012).
    k = mat.extinction_coefficient("water", 1064e-9)
    assert k == pytest.approx(1.280e-6, rel=0.1)
    # 650 nm: Hale & Querry (1973) 1.64e-8 against the built-in Kedenburg value; the two
    # measurements differ by 14 % (k ~ 1e-8 is hard to measure in cm cells)
    assert mat.extinction_coefficient("water", 650e-9) == pytest.approx(1.64e-8, rel=0.2)
    # the complex index and the relative index carry k; the alkanes have none built in
    n = mat.complex_refractive_index("water", 1064e-9)
    assert n.imag == k and n.real == mat.refractive_index("water", 1064e-9)
    assert mat.relative_index("water", "air", 1064e-9).imag > 0
    assert mat.extinction_coefficient("isooctane", 532e-9) == 0.0


def test_dodecane_dispersion_estimate_bound():
    # The estimate interpolates the relative dispersion (n - n_D)/(n_D - 1) between n-heptane
    # (Kerl & Varchmin 1995, coefficients of their 20 degC fit) and n-hexadecane (IUPAC);
    # the two homologues differ by <= 1.3e-4 in dodecane's n at the IUPAC lines, and
    # dodecane lies between them.
    def kerl(um):
        return 1.38248838 - 4.05375e-3 / um + 4.58433e-3 / um**2
    hexa_d = IUPAC_HEXADECANE[2][0]
    nd = 1.4216
    for nm, row in zip(IUPAC_NM, IUPAC_HEXADECANE):
        um = nm * 1e-3
        r7 = (kerl(um) - kerl(0.58926)) / (1.38764 - 1)  # over the CRC n_D - 1, as anchored
        r16 = (row[0] - hexa_d) / (hexa_d - 1)
        assert abs(r7 - r16) * (nd - 1) <= 1.3e-4
        n = mat.refractive_index("n-dodecane", nm * 1e-9)
        lo, hi = sorted((nd + r7 * (nd - 1), nd + r16 * (nd - 1)))
        assert lo - 1e-5 <= n <= hi + 1e-5, nm


@pytest.mark.parametrize("fuel, nm", [("isooctane", 355), ("isooctane", 1064), ("n-dodecane", 355),
                                      ("n-dodecane", 1064), ("n-hexadecane", 1064), ("n-heptane", 1064),
                                      ("water", 1200)])
def test_wavelengths_without_a_source_are_refused_naming_it(fuel, nm):
    with pytest.raises(ValueError, match=r"no built-in refractive index.*covers.*\[fuel.index\]"):
        mat.refractive_index(fuel, nm * 1e-9)


def test_wavelengths_with_a_source():
    # 355 nm: water (IAPWS) and n-heptane (Kerl & Varchmin fit range 326-644 nm); 450, 532,
    # 650 nm: every liquid; 1064 nm: water
    for fuel in ("isooctane", "n-heptane", "n-dodecane", "n-hexadecane", "water"):
        ns = [mat.refractive_index(fuel, nm * 1e-9, 295.15) for nm in (450, 532, 650)]
        assert ns[0] > ns[1] > ns[2]  # normal dispersion
    assert mat.refractive_index("n-heptane", 355e-9) > mat.refractive_index("n-heptane", 450e-9)
    assert mat.wavelength_range_m("water") == (200e-9, 1100e-9)


def test_air_ciddor():
    # Ciddor (1996) / NIST "Refractive index of air calculator" (Ciddor equation): 633 nm,
    # 20 degC, 101.325 kPa, 0 % humidity, 450 ppm CO2 -> n = 1.00027180
    assert mat.refractive_index("air", 633e-9, 293.15, 101325.0) == pytest.approx(1.00027180, abs=2e-8)
    # humidity lowers n; n - 1 scales ~ with pressure
    assert mat.refractive_index("air", 633e-9, 293.15, 101325.0, relative_humidity=0.5) < \
        mat.refractive_index("air", 633e-9, 293.15, 101325.0)
    r = (mat.refractive_index("air", 650e-9, 293.15, 2e5) - 1) / (mat.refractive_index("air", 650e-9, 293.15, 1e5) - 1)
    assert r == pytest.approx(2.0, rel=2e-3)


def test_nitrogen_against_measured_refractivity():
    # Measured n of nitrogen for the sodium D line at standard density (0 degC, 101325 Pa):
    # 1.0002973 (Mascart) and 1.0002971 (Ramsay & Travers), as tabulated in J. N. Friend,
    # "A Text-book of Inorganic Chemistry" (via nitrogen.atomistry.com/refractivity.html);
    # 1.000297 in the Chronological Scientific Tables (National Astronomical Observatory of
    # Japan, 2000).  Peck & Khanna's 1966 formula (their 0 degC, 101325 Pa fit) agrees to 0.4 %.
    n = mat.refractive_index("N2", 589.3e-9, 273.15, 101325.0)
    assert n - 1 == pytest.approx(2.972e-4, rel=5e-3)
    # Gladstone-Dale: n - 1 scales with the ideal-gas density p / T
    n15 = mat.refractive_index("N2", 589.3e-9, 288.15, 2 * 101325.0)
    assert (n15 - 1) / (n - 1) == pytest.approx(2 * 273.15 / 288.15, rel=1e-12)
    # nitrogen refracts ~2 % more than air (same tables: air 1.000292 at 0 degC, 1 atm)
    air = mat.refractive_index("air", 589.3e-9, 273.15, 101325.0)
    assert (n - 1) / (air - 1) == pytest.approx(2.972 / 2.92, rel=5e-3)


def test_relative_index_isooctane_in_air():
    # Independent estimate at 650 nm, 20 degC, 100 kPa from published numbers only:
    # isooctane: linear in 1/lambda^2 between the CRC D line (1.39145, 589.26 nm) and C line
    # (1.38945, 656.28 nm) -> 1.389611; air: the NIST/Ciddor calculator value 1.00027180 at
    # 633 nm, 101.325 kPa, 20 degC, scaled to 100 kPa and by Edlen's (1966) dispersion
    # 633 -> 650 nm (x 0.99926) -> 1.00026804.  m = 1.389611 / 1.00026804 = 1.389239; the
    # isooctane interpolation is good to ~1e-5.
    m = mat.relative_index("isooctane", "air", 650e-9, ambient_pressure_Pa=1e5)
    assert m.imag == 0.0
    assert mat.refractive_index("air", 650e-9, 293.15, 1e5) == pytest.approx(1.00026804, abs=2e-8)
    assert m.real == pytest.approx(1.389239, abs=3e-5)


@pytest.mark.parametrize(
    "args, match",
    [
        (("kerosene", 650e-9), "unknown material"),
        (("water", float("nan")), "wavelength_m"),
        (("water", 5e-6), "wavelength_m"),
        (("n-hexadecane", 589e-9, 285.0), "temperature_K"),  # frozen (melts at 18 degC)
        (("isooctane", 650e-9, -3.0), "temperature_K"),
        (("air", 650e-9, 293.15, -1.0), "pressure_Pa"),
    ],
)
def test_bad_input(args, match):
    with pytest.raises(ValueError, match=match):
        mat.refractive_index(*args)
