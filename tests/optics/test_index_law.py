"""User refractive-index laws in scenes ([fuel.index], [ambient.index]) and the 532 nm scene."""

import math

import pytest

from mitsuspray.optics import materials
from mitsuspray.optics.index_law import IndexLawError, parse_index_law
from mitsuspray.scene import SceneError, load_scene, scene_from_dict, scenes_dir


def _scene(fuel: dict, ambient: dict | None = None, wavelength_nm: float = 650.0):
    return scene_from_dict({"wavelength_nm": wavelength_nm, "fuel": fuel,
                            "ambient": ambient or {"name": "air", "pressure_Pa": 1e5}},
                           "test.toml")


def test_constant_index_with_absorption_divides_by_ciddor_air():
    # m = (n + i k) / n_air by definition of the relative index; n_air from Ciddor (1996).
    sc = _scene({"index": {"n": 1.4216, "k": 1e-3}})
    n_air = materials.refractive_index("air", 650e-9, 293.15, 1e5)
    m = sc.relative_index()
    assert m.real == pytest.approx(1.4216 / n_air, rel=1e-12)
    assert m.imag == pytest.approx(1e-3 / n_air, rel=1e-12)
    assert sc.fuel.name == "user-defined"


def test_cauchy_reproduces_isooctane_cauchy_of_crc_iupac():
    # Isooctane: two-term Cauchy through the CRC/IUPAC values n = 1.38945 (656.28 nm) and
    # 1.38916 (667.81 nm) at 20 degC (Marsh 1987): A and B solved here independently.
    l1, n1, l2, n2 = 0.65628, 1.38945, 0.66781, 1.38916  # um
    B = (n1 - n2) / (1 / l1**2 - 1 / l2**2)
    A = n1 - B / l1**2
    sc = _scene({"index": {"cauchy": [A, B]}})
    # the built-in isooctane (three-term Cauchy through all seven IUPAC lines) agrees within
    # the table's stated uncertainty, 3e-5
    assert sc.n_droplet().real == pytest.approx(
        materials.refractive_index("isooctane", 650e-9), abs=3e-5)
    assert sc.n_droplet().real == pytest.approx(A + B / 0.65**2, abs=1e-12)


def test_sellmeier_fused_silica_malitson():
    # Malitson, J. Opt. Soc. Am. 55, 1205 (1965), as given on refractiveindex.info:
    # n(0.5876 um) = 1.45846.
    law = parse_index_law({"sellmeier_B": [0.6961663, 0.4079426, 0.8974794],
                           "sellmeier_C_um2": [0.0684043**2, 0.1162414**2, 9.896161**2]},
                          "fuel.index")
    assert law(587.6e-9).real == pytest.approx(1.45846, abs=1e-5)


def test_table_interpolates_linearly_and_k_follows():
    law = parse_index_law({"table_nm": [400.0, 600.0], "table_n": [1.40, 1.38],
                           "table_k": [0.0, 2e-4]}, "fuel.index")
    v = law(500e-9)  # midpoint: mean of the end values (linear interpolation)
    assert v.real == pytest.approx(1.39, abs=1e-12)
    assert v.imag == pytest.approx(1e-4, abs=1e-15)


def test_temperature_coefficient_applies_about_reference():
    # n_D(25 degC) - n_D(20 degC) of isooctane = 1.38898 - 1.39145 (API-44/TRC): 5 K at
    # dn/dT = -4.94e-4 1/K from a reference at 293.15 K.
    sc = _scene({"temperature_K": 298.15,
                 "index": {"n": 1.39145, "dn_dT_per_K": -4.94e-4,
                           "reference_temperature_K": 293.15}}, wavelength_nm=589.26)
    assert sc.n_droplet().real == pytest.approx(1.38898, abs=1e-5)


def test_user_ambient_index_replaces_ciddor():
    sc = _scene({"name": "water"}, {"index": {"n": 1.000277}})
    assert sc.n_medium() == pytest.approx(1.000277, abs=1e-15)
    assert sc.relative_index().real == pytest.approx(
        materials.refractive_index("water", 650e-9) / 1.000277, rel=1e-12)


@pytest.mark.parametrize("index, key", [
    ({"n": 1.4, "k": -1e-4}, "fuel.index.k"),
    ({"n": 0.0}, "fuel.index.n"),
    ({"n": -1.3}, "fuel.index.n"),
    ({"table_nm": [400.0, 600.0], "table_n": [1.4, 1.38]}, "fuel.index.table_nm"),  # 650 nm
    ({"table_nm": [400.0, 700.0], "table_n": [1.4, 0.0]}, "fuel.index.table_n"),
    ({"table_nm": [400.0, 700.0], "table_n": [1.4, 1.38], "table_k": [0, -1e-3]},
     "fuel.index.table_k"),
    ({"table_nm": [700.0, 400.0], "table_n": [1.4, 1.38]}, "fuel.index.table_nm"),
    ({"cauchy": [-1.0, 0.01]}, "fuel.index.cauchy"),
    ({"n": 1.4, "cauchy": [1.4]}, "fuel.index"),
    ({}, "fuel.index"),
    ({"n": 1.4, "colour": 3}, "fuel.index.'colour'"),
    ({"n": 1.4, "dn_dT_per_K": -1.0}, "fuel.index.n"),  # n <= 0 at 350 K
    ({"sellmeier_B": [1.0]}, "fuel.index.sellmeier_B"),
])
def test_bad_index_names_the_scene_key(index, key):
    fuel = {"index": index, "temperature_K": 350.0}
    with pytest.raises(SceneError) as exc:
        _scene(fuel)
    assert "test.toml" in str(exc.value)
    assert key in str(exc.value)


def test_absorbing_ambient_is_refused():
    with pytest.raises(SceneError, match="ambient.index"):
        _scene({"name": "water"}, {"index": {"n": 1.0003, "k": 1e-3}})


def test_direct_law_errors_are_index_law_errors():
    with pytest.raises(IndexLawError, match="fuel.index.table_nm"):
        parse_index_law({"table_nm": [450.0, 460.0], "table_n": [1.4, 1.4]},
                        "fuel.index")(532e-9)


def test_bundled_532nm_scene_uses_builtin_dodecane_and_hot_nitrogen():
    sc = load_scene(scenes_dir() / "spray_a_dodecane_532nm.toml")
    assert sc.wavelength_m == pytest.approx(532e-9)
    assert sc.n_droplet().real == pytest.approx(
        materials.refractive_index("n-dodecane", 532e-9, 363.0), abs=1e-12)  # wiring
    # N2 at 6 MPa, 900 K: (n - 1) = 2.98e-4 (Peck & Khanna 1966, 15 degC, 1 atm) x
    # density ratio (6e6/101325) (288.15/900) -> 5.6e-3 within 5 %.
    assert sc.n_medium() - 1 == pytest.approx(2.98e-4 * 6e6 / 101325 * 288.15 / 900, rel=0.05)
    assert math.isclose(sc.relative_index().real, sc.n_droplet().real / sc.n_medium(),
                        rel_tol=1e-12)


# IUPAC calibration-liquid table for 2,2,4-trimethylpentane (Marsh, "Recommended Reference
# Materials for the Realization of Physicochemical Properties", Blackwell 1987, reprinted in
# the CRC Handbook "Index of refraction of liquids for calibration purposes"; +-3e-5).
_IUPAC_ISOOCTANE = {  # nm: (20 degC, 30 degC)
    667.81: (1.38916, 1.38424), 656.28: (1.38945, 1.38452), 589.26: (1.39145, 1.38650),
    546.07: (1.39316, 1.38820), 501.57: (1.39544, 1.39044), 486.13: (1.39639, 1.39138),
    435.83: (1.40029, 1.39523)}


@pytest.mark.parametrize("nm", sorted(_IUPAC_ISOOCTANE))
def test_builtin_isooctane_matches_iupac_table_436_to_668nm(nm):
    n20, n30 = _IUPAC_ISOOCTANE[nm]
    assert materials.refractive_index("isooctane", nm * 1e-9, 293.15) == pytest.approx(n20, abs=1.5e-4)
    assert materials.refractive_index("isooctane", nm * 1e-9, 303.15) == pytest.approx(n30, abs=1.5e-4)


def test_isooctane_table_as_a_user_index_law_at_450_and_532nm():
    # The same IUPAC points as a [fuel.index] table: 450 and 532 nm lie inside it. Linear
    # interpolation of the convex n(lambda) between 435.83 and 486.13 nm overshoots by
    # ~ (50 nm)^2 n'' / 8 ~ 2e-4, hence the tolerance.
    nm = sorted(_IUPAC_ISOOCTANE)
    law = {"table_nm": nm, "table_n": [_IUPAC_ISOOCTANE[v][0] for v in nm]}
    for lam in (450.0, 532.0, 650.0):
        sc = _scene({"index": law}, wavelength_nm=lam)
        assert sc.n_droplet().real == pytest.approx(
            materials.refractive_index("isooctane", lam * 1e-9), abs=3e-4)


def test_user_gas_index_scales_with_pressure_and_temperature_like_ciddor_air():
    # A constant index of air at 101325 Pa, 288.15 K given as a gas law, then used at
    # 1 MPa and 350 K: (n - 1) scales with the density p / T (Gladstone-Dale, ideal gas).
    # Ciddor (1996), with its real-gas compressibility, is the independent reference:
    # Z differs from 1 by < 1e-3 here, so the two agree to ~0.2 % of (n - 1).
    n_ref = materials.refractive_index("air", 650e-9, 288.15, 101325.0)
    sc = _scene({"name": "water"}, {"temperature_K": 350.0, "pressure_Pa": 1e6,
                                    "index": {"n": n_ref, "reference_pressure_Pa": 101325.0,
                                              "reference_temperature_K": 288.15}})
    ciddor = materials.refractive_index("air", 650e-9, 350.0, 1e6)
    assert sc.n_medium() - 1 == pytest.approx(ciddor - 1, rel=2e-3)
    assert sc.n_medium() - 1 == pytest.approx((n_ref - 1) * 1e6 / 101325 * 288.15 / 350, rel=1e-12)


def test_gas_law_refuses_a_temperature_coefficient():
    with pytest.raises(SceneError, match="ambient.index.dn_dT_per_K"):
        _scene({"name": "water"}, {"index": {"n": 1.0003, "reference_pressure_Pa": 1e5,
                                             "dn_dT_per_K": -1e-6}})


def test_builtin_fuel_without_a_source_at_the_wavelength_names_the_key_and_the_way_out():
    # isooctane at the Nd:YAG 1064 nm line: the IUPAC table ends at 667.8 nm -> scene error
    # naming fuel.name, the source's range and [fuel.index]; the user's own law then works.
    with pytest.raises(SceneError, match=r"fuel.name = 'isooctane'.*1064 nm.*435.8-667.9 nm.*\[fuel.index\]"):
        _scene({"name": "isooctane"}, wavelength_nm=1064.0)
    sc = _scene({"name": "isooctane", "index": {"n": 1.38}}, wavelength_nm=1064.0)
    assert sc.n_droplet().real == 1.38
    # water at 1064 nm has a source for n and k: the droplet index is absorbing
    w = _scene({"name": "water"}, wavelength_nm=1064.0)
    assert w.n_droplet().imag == materials.extinction_coefficient("water", 1064e-9) > 0
