"""Refractive indices of fuels and ambients versus wavelength and temperature (with sources).

One file: the refractive-index data of every fuel and ambient, each with its source; most of the
length is those tables and their citations.

All wavelengths are vacuum wavelengths in metres, temperatures in kelvin, pressures in
pascal.  Liquids ignore ``pressure_Pa`` (compressibility effects on n are ~1e-5 per MPa for
alkanes, below the other uncertainties here); gases scale with density.

A scene can instead give its own index law (constant, Cauchy, Sellmeier or a table, with a
temperature coefficient): ``[fuel.index]`` / ``[ambient.index]``, :mod:`mitsuspray.optics.index_law`.

Wavelength coverage (``_LAMBDA_RANGE``; outside it a clear error names the source and its
range, and points to ``[fuel.index]``):

============== ============== ==========================================================
material       range, nm      source of n(lambda) (k: water only; the others are treated
                              as non-absorbing, no k table is built in for them)
============== ============== ==========================================================
water          200-1100       IAPWS R9-97 (n); Hale & Querry 1973 / Kedenburg et al. 2012 (k)
isooctane      435.8-667.9    IUPAC calibration table (Marsh 1987), 7 lines, 20/25/30 degC
n-hexadecane   435.8-667.9    the same IUPAC table
n-heptane      326-668        Kerl & Varchmin 1995 (fit range 326-644 nm; see below)
n-dodecane     435.8-667.9    estimate from its homologues (see below), anchored to n_D
air            300-1700       Ciddor 1996
nitrogen       300-2000       Peck & Khanna 1966
============== ============== ==========================================================

So 450, 532 and 650 nm are covered for every liquid and 355 nm for water and n-heptane;
1064 nm only for water.  The sources searched give no n(lambda) of isooctane or n-dodecane
below 435.8 nm or above 668 nm (IUPAC/Marsh and Forziati 1950: 435.8-667.8 nm; Kerl &
Varchmin 1995, Kozma et al. 2005 and Chang et al. 2024: other alkanes; Myers et al. 2018 and
Anderson 2009: from 1.28 and 2 um), so those wavelengths are refused rather than extrapolated.

Materials
---------
``"isooctane"`` (2,2,4-trimethylpentane) and ``"n-hexadecane"``
    IUPAC recommended calibration-liquid table: K. N. Marsh (ed.), "Recommended Reference
    Materials for the Realization of Physicochemical Properties", Blackwell, Oxford (1987),
    reprinted in the CRC Handbook of Chemistry and Physics ("Index of refraction of liquids
    for calibration purposes"): n at 435.83, 486.13, 501.57, 546.07, 589.26, 656.28 and
    667.81 nm, at 20, 25 and 30 degC, uncertainty +-3e-5 (isooctane) and +-8e-5
    (hexadecane).  Per temperature a three-term Cauchy law ``A + B/lambda^2 + C/lambda^4``
    is fitted to the seven lines (residual <= 1.2e-5); between the temperatures n is linear
    in T, and outside 20-30 degC it is extrapolated linearly (the slope of 25-30 or 20-25
    degC).  n-Hexadecane freezes at 18 degC, so its range starts at 291.35 K.
``"n-heptane"``
    K. Kerl and H. Varchmin, "Refractive index dispersion (RID) of some liquids in the UV/VIS
    between 20 degC and 60 degC", J. Mol. Struct. 349, 257-260 (1995): fits
    ``c0 + c1/lambda + c2/lambda^2`` (lambda in um) at 20, 40 and 60 degC for 326-644 nm (the
    coefficients as given in the refractiveindex.info database); linear interpolation in T,
    linear extrapolation outside 20-60 degC; anchored so that n_D(20 degC) = 1.38764 (CRC
    Handbook), Kerl's absolute values being 1.2e-3 higher.  Accepted to 668 nm, 24 nm past
    the fit range: the relative dispersion ``(n - n_D)/(n_D - 1)`` so extrapolated to 656 and
    668 nm differs from n-hexadecane's (IUPAC, measured there) by 9e-5 in heptane's n at
    656 nm, no more than at 436 nm inside the fit range (1.1e-4).
``"n-dodecane"``
    n_D(20 degC) = 1.4216 (CRC Handbook), dn/dT = -4.1e-4 1/K (n_D 1.41995 at 25 degC,
    API-44/TRC; as quoted, not re-checked against the tables here; it lies between the
    measured -5.0e-4 of n-heptane and -4.1e-4 of n-hexadecane).  Dispersion: **an estimate,
    not a measurement** -- the relative dispersion ``(n(lambda) - n_D)/(n_D - 1)``
    interpolated linearly in carbon number between n-heptane (C7, Kerl & Varchmin) and
    n-hexadecane (C16, IUPAC), weight 5/9 on C16.  The two homologues differ by at most 1.3e-4
    in dodecane's n over 435.8-667.8 nm, so the estimate is good to about +-7e-5.
``"water"``
    n: IAPWS formulation 1997 (Harvey, Gallagher, Levelt Sengers, J. Phys. Chem. Ref. Data
    27, 761 (1998)) with the liquid density at 0.1 MPa from Kell, J. Chem. Eng. Data 20, 97
    (1975).  Valid 0-100 degC, 0.2-1.1 um.  k (the imaginary part, at any temperature):
    G. M. Hale and M. R. Querry, "Optical constants of water in the 200-nm to 200-um
    wavelength region", Appl. Opt. 12, 555-563 (1973), 25 degC, at 200-475 nm; S. Kedenburg,
    M. Vieweg, T. Gissibl and H. Giessen, "Linear refractive index and absorption
    measurements of nonlinear optical liquids in the visible and near-infrared spectral
    region", Opt. Mater. Express 2, 1588-1611 (2012), 20 degC, at 500-1100 nm (their table
    sampled every 10 nm); log-linear interpolation.  k is ~1e-9 in the visible and 1.2e-6 at
    1064 nm (absorption length ~7 cm): what it does to Mie extinction by size is in
    validation/results/water_absorption.md.
``"air"``
    P. E. Ciddor, Appl. Opt. 35, 1566 (1996): standard-air dispersion, CO2 content
    ``co2_ppm`` (default 450), water vapour from ``relative_humidity`` (default 0), BIPM
    compressibility.  Defaults: 101325 Pa.
``"nitrogen"``
    E. R. Peck and B. N. Khanna, J. Opt. Soc. Am. 56, 1059 (1966) at 0 degC, 101325 Pa,
    scaled with the ideal-gas density ``p / T`` (Gladstone-Dale); at 10 MPa the real-gas
    compressibility (Z ~ 1.0-1.03) adds up to ~3 % of (n - 1).
"""

from __future__ import annotations

import math

import numpy as np

__all__ = ["MATERIALS", "refractive_index", "complex_refractive_index", "extinction_coefficient",
           "relative_index", "wavelength_range_m"]

MATERIALS = ("isooctane", "n-heptane", "n-dodecane", "n-hexadecane", "water", "air", "nitrogen")

_ALIASES = {
    "iso-octane": "isooctane",
    "2,2,4-trimethylpentane": "isooctane",
    "heptane": "n-heptane",
    "nheptane": "n-heptane",
    "dodecane": "n-dodecane",
    "ndodecane": "n-dodecane",
    "hexadecane": "n-hexadecane",
    "nhexadecane": "n-hexadecane",
    "cetane": "n-hexadecane",
    "h2o": "water",
    "n2": "nitrogen",
}


def _canonical(name: str) -> str:
    if not isinstance(name, str):
        raise ValueError(f"material must be a name (one of {', '.join(MATERIALS)}), got {name!r}")
    key = name.strip().lower().replace("_", "-")
    key = _ALIASES.get(key, key)
    if key not in MATERIALS:
        raise ValueError(f"unknown material {name!r}; known: {', '.join(MATERIALS)}")
    return key


def _check(value, name: str, lo: float, hi: float, unit: str) -> float:
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be a number ({unit}), got {value!r}") from None
    if not math.isfinite(v) or not (lo <= v <= hi):
        raise ValueError(f"{name} must be within [{lo:g}, {hi:g}] {unit}, got {value!r}")
    return v


# ------------------------------------------- IUPAC calibration liquids (Marsh 1987)
_IUPAC_LAMBDA_NM = (435.83, 486.13, 501.57, 546.07, 589.26, 656.28, 667.81)
_IUPAC_T_K = (293.15, 298.15, 303.15)
# n at (20, 25, 30 degC) for each line above (CRC Handbook reprint of the IUPAC table)
_IUPAC_N = {
    "isooctane": ((1.40029, 1.39776, 1.39523), (1.39639, 1.39389, 1.39138),
                  (1.39544, 1.39294, 1.39044), (1.39316, 1.39068, 1.38820),
                  (1.39145, 1.38898, 1.38650), (1.38945, 1.38698, 1.38452),
                  (1.38916, 1.38670, 1.38424)),
    "n-hexadecane": ((1.44419, 1.44213, 1.44007), (1.43993, 1.43788, 1.43583),
                     (1.43888, 1.43684, 1.43480), (1.43640, 1.43436, 1.43232),
                     (1.43453, 1.43250, 1.43047), (1.43235, 1.43032, 1.42829),
                     (1.43204, 1.43001, 1.42798)),
}


def _cauchy_fits(table) -> np.ndarray:
    """Least-squares ``A + B/lambda^2 + C/lambda^4`` (lambda in um) per temperature column."""
    inv2 = (1e3 / np.asarray(_IUPAC_LAMBDA_NM)) ** 2
    X = np.stack([np.ones_like(inv2), inv2, inv2**2], axis=1)
    n = np.asarray(table, dtype=np.float64)
    return np.stack([np.linalg.lstsq(X, n[:, j], rcond=None)[0] for j in range(n.shape[1])])


_IUPAC_FIT = {k: _cauchy_fits(v) for k, v in _IUPAC_N.items()}


def _iupac(key: str, lam: float, T: float) -> float:
    inv2 = (1e-6 / lam) ** 2
    vals = [a + b * inv2 + c * inv2 * inv2 for a, b, c in _IUPAC_FIT[key]]
    i = 0 if T <= _IUPAC_T_K[1] else 1  # piecewise linear in T, linear extrapolation
    return vals[i] + (vals[i + 1] - vals[i]) * (T - _IUPAC_T_K[i]) / (_IUPAC_T_K[i + 1] - _IUPAC_T_K[i])


# ------------------------------------------------- n-heptane (Kerl & Varchmin 1995)
# refractiveindex.info "formula 5": n = c0 + c1 / lambda_um + c2 / lambda_um^2
_KERL_HEPTANE = (
    (293.15, (1.38248838, -4.05375e-3, 4.58433e-3)),
    (313.15, (1.37239718, -3.99406e-3, 4.46458e-3)),
    (333.15, (1.36230598, -3.93436e-3, 4.34483e-3)),
)
_HEPTANE_ND20 = 1.38764  # CRC Handbook, 20 degC, 589.26 nm
_LAMBDA_D = 589.26e-9


def _kerl_heptane(lam: float, T: float) -> float:
    lu = lam * 1e6
    vals = [c0 + c1 / lu + c2 / lu**2 for _, (c0, c1, c2) in _KERL_HEPTANE]
    Ts = [t for t, _ in _KERL_HEPTANE]
    i = 0 if T <= Ts[1] else 1  # piecewise linear in T, linear extrapolation at both ends
    return vals[i] + (vals[i + 1] - vals[i]) * (T - Ts[i]) / (Ts[i + 1] - Ts[i])


def _heptane(lam: float, T: float) -> float:
    offset = _HEPTANE_ND20 - _kerl_heptane(_LAMBDA_D, 293.15)
    return _kerl_heptane(lam, T) + offset


# ------------------------------------- n-dodecane: n_D and a homologue estimate of dispersion
_DODECANE_ND20 = 1.4216
_DODECANE_DNDT = (1.41995 - 1.4216) / 5.0
_DODECANE_C16_WEIGHT = (12 - 7) / (16 - 7)  # linear in carbon number between C7 and C16


def _relative_dispersion_c7(lam: float) -> float:
    return (_kerl_heptane(lam, 293.15) - _kerl_heptane(_LAMBDA_D, 293.15)) / (_HEPTANE_ND20 - 1.0)


def _relative_dispersion_c16(lam: float) -> float:
    nd = _iupac("n-hexadecane", _LAMBDA_D, 293.15)
    return (_iupac("n-hexadecane", lam, 293.15) - nd) / (nd - 1.0)


def _dodecane(lam: float, T: float) -> float:
    w = _DODECANE_C16_WEIGHT
    rel = (1.0 - w) * _relative_dispersion_c7(lam) + w * _relative_dispersion_c16(lam)
    return _DODECANE_ND20 + rel * (_DODECANE_ND20 - 1.0) + _DODECANE_DNDT * (T - 293.15)


# --------------------------------------------------------------- water (IAPWS 1997)
_IAPWS = (0.244257733, 9.74634476e-3, -3.73234996e-3, 2.68678472e-4, 1.58920570e-3,
          2.45934259e-3, 0.900704920, -1.66626219e-2)
_IAPWS_LUV, _IAPWS_LIR = 0.2292020, 5.432937


def water_density(temperature_K: float) -> float:
    """Density of liquid water at 0.1 MPa, kg/m^3 (Kell 1975, 0-150 degC)."""
    t = temperature_K - 273.15
    num = (999.83952 + 16.945176 * t - 7.9870401e-3 * t**2 - 46.170461e-6 * t**3
           + 105.56302e-9 * t**4 - 280.54253e-12 * t**5)
    return num / (1.0 + 16.879850e-3 * t)


def _water(lam: float, T: float) -> float:
    return _iapws_refractive(water_density(T), T, lam)


def _iapws_refractive(rho_kg_m3: float, T: float, lam: float) -> float:
    """IAPWS R9-97 refractive index for density (kg/m^3), temperature (K), wavelength (m)."""
    rho = rho_kg_m3 / 1000.0
    Tb = T / 273.15
    lb = lam / 0.589e-6
    a = _IAPWS
    rhs = rho * (a[0] + a[1] * rho + a[2] * Tb + a[3] * lb**2 * Tb + a[4] / lb**2
                 + a[5] / (lb**2 - _IAPWS_LUV**2) + a[6] / (lb**2 - _IAPWS_LIR**2) + a[7] * rho**2)
    # Lorentz-Lorenz: (n^2 - 1)/(n^2 + 2) = rhs
    return math.sqrt((1.0 + 2.0 * rhs) / (1.0 - rhs))


# Imaginary part k of liquid water: (wavelength nm, k).  Hale & Querry (1973, 25 degC) at
# 200-475 nm; Kedenburg et al. (2012, 20 degC) at 500-1100 nm, their table every 10 nm.
_WATER_K = (
    (200, 1.10e-7), (225, 4.90e-8), (250, 3.35e-8), (275, 2.35e-8), (300, 1.60e-8),
    (325, 1.08e-8), (350, 6.50e-9), (375, 3.50e-9), (400, 1.86e-9), (425, 1.30e-9),
    (450, 1.02e-9), (475, 9.35e-10),
    (500, 1.89394e-09), (510, 2.32143e-09), (520, 2.64006e-09), (530, 2.69927e-09),
    (540, 2.9049e-09), (550, 3.79465e-09), (560, 3.91267e-09), (570, 4.2683e-09),
    (580, 5.40013e-09), (590, 7.69992e-09), (600, 1.24618e-08), (610, 1.46112e-08),
    (620, 1.53441e-08), (630, 1.63436e-08), (640, 1.7367e-08), (650, 1.87246e-08),
    (660, 2.17963e-08), (670, 2.29796e-08), (680, 2.44048e-08), (690, 2.7564e-08),
    (700, 3.39796e-08), (710, 4.5991e-08), (720, 6.99009e-08), (730, 1.11536e-07),
    (740, 1.57818e-07), (750, 1.64725e-07), (760, 1.66922e-07), (770, 1.66054e-07),
    (780, 1.59521e-07), (790, 1.48364e-07), (800, 1.3751e-07), (810, 1.34717e-07),
    (820, 1.48778e-07), (830, 2.06734e-07), (840, 2.56685e-07), (850, 2.80033e-07),
    (860, 3.01806e-07), (870, 3.28162e-07), (880, 3.65547e-07), (890, 4.10779e-07),
    (900, 4.55501e-07), (910, 5.13426e-07), (920, 6.38402e-07), (930, 9.17687e-07),
    (940, 1.40629e-06), (950, 2.20748e-06), (960, 3.31552e-06), (970, 3.64337e-06),
    (980, 3.68873e-06), (990, 3.51366e-06), (1000, 3.19106e-06), (1010, 2.79699e-06),
    (1020, 2.37014e-06), (1030, 1.96716e-06), (1040, 1.63038e-06), (1050, 1.39539e-06),
    (1060, 1.24841e-06), (1070, 1.2091e-06), (1080, 1.26337e-06), (1090, 1.42253e-06),
    (1100, 1.67192e-06),
)
_WATER_K_NM = np.array([w for w, _ in _WATER_K], dtype=np.float64)
_WATER_LOGK = np.log(np.array([k for _, k in _WATER_K], dtype=np.float64))


def _water_k(lam: float) -> float:
    return float(np.exp(np.interp(lam * 1e9, _WATER_K_NM, _WATER_LOGK)))


# ----------------------------------------------------------------- air (Ciddor 1996)
_R = 8.314510


def _ciddor_Z(p: float, T: float, xw: float) -> float:
    t = T - 273.15
    a0, a1, a2 = 1.58123e-6, -2.9331e-8, 1.1043e-10
    b0, b1 = 5.707e-6, -2.051e-8
    c0, c1 = 1.9898e-4, -2.376e-6
    d, e = 1.83e-11, -0.765e-8
    pt = p / T
    return (1.0 - pt * (a0 + a1 * t + a2 * t * t + (b0 + b1 * t) * xw + (c0 + c1 * t) * xw * xw)
            + pt * pt * (d + e * xw * xw))


def _air(lam: float, T: float, p: float, co2_ppm: float, rh: float) -> float:
    s2 = (1.0 / (lam * 1e6)) ** 2  # sigma^2, um^-2
    n_as = 1e-8 * (5792105.0 / (238.0185 - s2) + 167917.0 / (57.362 - s2))
    n_axs = n_as * (1.0 + 0.534e-6 * (co2_ppm - 450.0))
    n_ws = 1e-8 * 1.022 * (295.235 + 2.6422 * s2 - 0.032380 * s2**2 + 0.004028 * s2**3)
    Ma = 1e-3 * (28.9635 + 12.011e-6 * (co2_ppm - 400.0))
    Mw = 0.018015
    t = T - 273.15
    if rh > 0.0:
        psv = math.exp(1.2378847e-5 * T * T - 1.9121316e-2 * T + 33.93711047 - 6.3431645e3 / T)
        f = 1.00062 + 3.14e-8 * p + 5.6e-7 * t * t
        xw = f * rh * psv / p
    else:
        xw = 0.0
    rho_axs = 101325.0 * Ma / (_ciddor_Z(101325.0, 288.15, 0.0) * _R * 288.15)
    rho_ws = 1333.0 * Mw / (_ciddor_Z(1333.0, 293.15, 1.0) * _R * 293.15)
    Z = _ciddor_Z(p, T, xw)
    rho_a = p * Ma * (1.0 - xw) / (Z * _R * T)
    rho_w = p * Mw * xw / (Z * _R * T)
    return 1.0 + (rho_a / rho_axs) * n_axs + (rho_w / rho_ws) * n_ws


def _nitrogen(lam: float, T: float, p: float) -> float:
    s2 = (1.0 / (lam * 1e6)) ** 2
    n1 = 6.8552e-5 + 3.243157e-2 / (144.0 - s2)  # Peck & Khanna 1966, 0 degC, 101325 Pa
    return 1.0 + n1 * (p / 101325.0) * (273.15 / T)


# ------------------------------------------------------------------------------- API
_LIQUID_T = {"isooctane": (253.15, 353.15), "n-heptane": (253.15, 353.15),
             "n-dodecane": (253.15, 423.15), "n-hexadecane": (291.35, 353.15),
             "water": (273.15, 373.15)}
_IUPAC_RANGE = (435.8e-9, 667.9e-9)
#: (lowest, highest) vacuum wavelength with a source, m, and the source named in errors
_LAMBDA_RANGE = {
    "isooctane": (*_IUPAC_RANGE, "the IUPAC calibration table (Marsh 1987)"),
    "n-hexadecane": (*_IUPAC_RANGE, "the IUPAC calibration table (Marsh 1987)"),
    "n-dodecane": (*_IUPAC_RANGE, "its homologue estimate (n-heptane, Kerl & Varchmin 1995; "
                                  "n-hexadecane, IUPAC/Marsh 1987)"),
    "n-heptane": (326e-9, 668e-9, "Kerl & Varchmin 1995 (fit 326-644 nm)"),
    "water": (200e-9, 1100e-9, "IAPWS R9-97 (n) and Hale & Querry 1973 / Kedenburg et al. 2012 (k)"),
    "air": (300e-9, 1700e-9, "Ciddor 1996"),
    "nitrogen": (300e-9, 2000e-9, "Peck & Khanna 1966"),
}


def wavelength_range_m(material: str) -> tuple[float, float]:
    """Wavelength range in which the built-in data of a material has a source.

    Parameters
    ----------
    material : str
        One of :data:`MATERIALS` (aliases accepted).

    Returns
    -------
    tuple of float
        (lowest, highest) vacuum wavelength covered by the material's source (module
        docstring). [m]
    """
    lo, hi, _ = _LAMBDA_RANGE[_canonical(material)]
    return lo, hi


def _wavelength(key: str, wavelength_m) -> float:
    lo, hi, src = _LAMBDA_RANGE[key]
    try:
        lam = float(wavelength_m)
    except (TypeError, ValueError):
        raise ValueError(f"wavelength_m must be a number (m), got {wavelength_m!r}") from None
    if not math.isfinite(lam):
        raise ValueError(f"wavelength_m must be a finite number (m), got {wavelength_m!r}")
    if not lo <= lam <= hi:
        raise ValueError(f"wavelength_m = {lam:g} m ({lam * 1e9:.4g} nm): no built-in refractive "
                         f"index of {key} there; {src} covers {lo * 1e9:.4g}-{hi * 1e9:.4g} nm "
                         "and no published data beyond it is built in (give the index in the "
                         "scene: [fuel.index] / [ambient.index], see mitsuspray.optics.index_law)")
    return lam


def refractive_index(material: str, wavelength_m: float, temperature_K: float = 293.15,
                     pressure_Pa: float | None = None, *, co2_ppm: float = 450.0,
                     relative_humidity: float = 0.0) -> float:
    """Refractive index of a fuel or ambient gas.

    The real part ``n``; :func:`complex_refractive_index` adds ``k``. Sources per material are
    listed in the module docstring.

    Parameters
    ----------
    material : str
        One of :data:`MATERIALS` (aliases such as ``"heptane"``, ``"N2"`` accepted).
    wavelength_m : float
        Vacuum wavelength, inside the source's range (module docstring,
        :func:`wavelength_range_m`). [m]
    temperature_K : float, default 293.15
        Temperature of the material. [K]
    pressure_Pa : float, optional
        Gas pressure (default 101325); ignored for liquids. [Pa]
    co2_ppm : float, default 450.0
        CO2 content of air (Ciddor's formula only). [ppm by mole]
    relative_humidity : float, default 0.0
        Relative humidity of air, in [0, 1] (Ciddor's formula only). [dimensionless]

    Returns
    -------
    float
        Refractive index ``n``. [dimensionless]

    Raises
    ------
    ValueError
        Unknown material, or an argument outside the range of the material's source (the
        message names the source and its range).
    """
    key = _canonical(material)
    lam = _wavelength(key, wavelength_m)
    if key in _LIQUID_T:
        tlo, thi = _LIQUID_T[key]
        T = _check(temperature_K, "temperature_K", tlo, thi, f"K (liquid {key})")
        if key in _IUPAC_N:
            return _iupac(key, lam, T)
        if key == "n-heptane":
            return _heptane(lam, T)
        if key == "n-dodecane":
            return _dodecane(lam, T)
        return _water(lam, T)
    T = _check(temperature_K, "temperature_K", 150.0, 1500.0, "K")
    p = 101325.0 if pressure_Pa is None else _check(pressure_Pa, "pressure_Pa", 1.0, 1e8, "Pa")
    if key == "air":
        co2 = _check(co2_ppm, "co2_ppm", 0.0, 1e4, "ppm")
        rh = _check(relative_humidity, "relative_humidity", 0.0, 1.0, "(fraction)")
        return _air(lam, T, p, co2, rh)
    return _nitrogen(lam, T, p)


def extinction_coefficient(material: str, wavelength_m: float) -> float:
    """Imaginary part k of the refractive index (>= 0): water from Hale & Querry (1973) and
    Kedenburg et al. (2012), module docstring; 0 for the alkanes and gases (no k table is
    built in for them: they are treated as non-absorbing).

    Parameters
    ----------
    material : str
        One of :data:`MATERIALS` (aliases accepted).
    wavelength_m : float
        Vacuum wavelength, in the range of :func:`refractive_index`. [m]

    Returns
    -------
    float
        ``k``. [dimensionless]
    """
    key = _canonical(material)
    lam = _wavelength(key, wavelength_m)
    return _water_k(lam) if key == "water" else 0.0


def complex_refractive_index(material: str, wavelength_m: float, temperature_K: float = 293.15,
                             pressure_Pa: float | None = None, **kw) -> complex:
    """Complex refractive index ``n + i k`` of a fuel, water or ambient gas.

    Parameters
    ----------
    material : str
        One of :data:`MATERIALS` (aliases accepted).
    wavelength_m : float
        Vacuum wavelength, inside the source's range (:func:`wavelength_range_m`). [m]
    temperature_K : float, default 293.15
        Temperature of the material (``n`` only: ``k`` has no temperature dependence here). [K]
    pressure_Pa : float, optional
        Gas pressure (default 101325); ignored for liquids. [Pa]
    **kw
        Further keywords of :func:`refractive_index` (air composition).

    Returns
    -------
    complex
        ``n + i k`` from :func:`refractive_index` and :func:`extinction_coefficient`.
        [dimensionless]
    """
    n = refractive_index(material, wavelength_m, temperature_K, pressure_Pa, **kw)
    return complex(n, extinction_coefficient(material, wavelength_m))


def relative_index(fuel: str, ambient: str, wavelength_m: float, *,
                   fuel_temperature_K: float = 293.15, ambient_temperature_K: float = 293.15,
                   ambient_pressure_Pa: float | None = None) -> complex:
    """Relative refractive index of droplets in an ambient gas, for Mie theory.

    The droplet's ``k`` comes from :func:`extinction_coefficient`; the ambient is
    non-absorbing.

    Parameters
    ----------
    fuel : str
        Droplet material, one of :data:`MATERIALS`.
    ambient : str
        Surrounding material, one of :data:`MATERIALS`.
    wavelength_m : float
        Vacuum wavelength. [m]
    fuel_temperature_K : float, default 293.15
        Droplet temperature. [K]
    ambient_temperature_K : float, default 293.15
        Ambient temperature. [K]
    ambient_pressure_Pa : float, optional
        Ambient pressure (default 101325). [Pa]

    Returns
    -------
    complex
        ``m = n_drop / n_ambient``, ``Im m >= 0``. [dimensionless]

    Examples
    --------
    Isooctane droplets in air at 650 nm, 20 degC, 100 kPa (Table 1 of the paper, [Wang] in
    :mod:`mitsuspray`):

    >>> relative_index("isooctane", "air", 650e-9, ambient_pressure_Pa=1e5)  # doctest: +SKIP
    (1.3893...+0j)
    """
    n_drop = complex_refractive_index(fuel, wavelength_m, fuel_temperature_K)
    n_amb = refractive_index(ambient, wavelength_m, ambient_temperature_K, ambient_pressure_Pa)
    return complex(n_drop / n_amb)
