"""User-given refractive index of a fuel or ambient: constant, Cauchy, Sellmeier or a table.

A scene names a built-in material (:mod:`mitsuspray.optics.materials`) or gives its own index in a
``[fuel.index]`` / ``[ambient.index]`` table (exactly one dispersion form)::

    [fuel.index]            # constant
    n = 1.4216
    k = 0.0                 # absorption index, >= 0 (optional, default 0)

    [fuel.index]            # Cauchy: n = A + B / lambda^2 + C / lambda^4 + ...
    cauchy = [1.4100, 0.0040]          # A, B (um^2), C (um^4), ... (lambda in um)

    [fuel.index]            # Sellmeier: n^2 = 1 + sum B_i lambda^2 / (lambda^2 - C_i)
    sellmeier_B = [0.9]
    sellmeier_C_um2 = [0.01]

    [fuel.index]            # table, linear interpolation in lambda; no extrapolation
    table_nm = [450, 532, 650]
    table_n = [1.43, 1.425, 1.42]
    table_k = [0, 0, 0]     # optional

Any form may add a linear temperature coefficient ``dn_dT_per_K`` (1/K, applied to n at every
wavelength) about ``reference_temperature_K`` (default 293.15 K), evaluated at the
material's ``temperature_K``; ``k`` (constant) may accompany the Cauchy and Sellmeier forms.

A gas (an ambient) instead gives ``reference_pressure_Pa``: the law is then its index at that
pressure and ``reference_temperature_K``, and ``n - 1`` scales with the ideal-gas density,
``(n - 1) (p / p_ref) (T_ref / T)`` (Gladstone-Dale), at the material's ``pressure_Pa`` and
``temperature_K`` (``dn_dT_per_K`` does not apply then).

Wavelengths are vacuum wavelengths. Every bad value raises :class:`IndexLawError` naming
the scene key (``fuel.index.table_nm`` ...): n <= 0, k < 0, a table that does not cover the
wavelength, a Sellmeier pole at the wavelength.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

__all__ = ["IndexLaw", "IndexLawError", "parse_index_law"]

_KEYS = ("n", "k", "cauchy", "sellmeier_B", "sellmeier_C_um2", "table_nm", "table_n",
         "table_k", "dn_dT_per_K", "reference_temperature_K", "reference_pressure_Pa")


class IndexLawError(ValueError):
    """A user refractive index that cannot be used (the message names the scene key)."""


@dataclass(frozen=True)
class IndexLaw:
    """A refractive-index law ``n(lambda, T) + i k(lambda)``.

    Attributes
    ----------
    form : str
        ``"constant"``, ``"cauchy"``, ``"sellmeier"`` or ``"table"``.
    n : float
        Constant real index (form ``"constant"``). [dimensionless]
    k : float
        Constant absorption index (forms ``"constant"``, ``"cauchy"``, ``"sellmeier"``).
        [dimensionless]
    coefficients : tuple of float
        Cauchy ``A, B, C, ...`` in ``n = A + B / lambda^2 + C / lambda^4 + ...`` with lambda in
        um, so [1, um^2, um^4, ...]; or the Sellmeier ``B_i`` [dimensionless].
    poles_um2 : tuple of float
        Sellmeier ``C_i`` in ``n^2 = 1 + sum B_i lambda^2 / (lambda^2 - C_i)``. [um^2]
    table_m : tuple of float
        Tabulated vacuum wavelengths, ascending. [m]
    table_n, table_k : tuple of float
        Tabulated real and imaginary index (linear interpolation in lambda). [dimensionless]
    dn_dT_per_K : float
        Linear temperature coefficient of ``n``. [K^-1]
    reference_temperature_K : float
        Temperature at which the law holds as given. [K]
    reference_pressure_Pa : float or None
        For a gas: pressure at which the law holds; ``n - 1`` then scales with the ideal-gas
        density ``(p / p_ref) (T_ref / T)`` (Gladstone-Dale). [Pa]
    key : str
        Dotted scene key of the table this law came from (for error messages).
    """

    form: str
    n: float = float("nan")
    k: float = 0.0
    coefficients: tuple[float, ...] = ()
    poles_um2: tuple[float, ...] = ()
    table_m: tuple[float, ...] = ()
    table_n: tuple[float, ...] = ()
    table_k: tuple[float, ...] = ()
    dn_dT_per_K: float = 0.0
    reference_temperature_K: float = 293.15
    reference_pressure_Pa: float | None = None
    key: str = "index"

    def __call__(self, wavelength_m: float, temperature_K: float | None = None,
                 pressure_Pa: float | None = None) -> complex:
        """Complex refractive index at one wavelength.

        Parameters
        ----------
        wavelength_m : float
            Vacuum wavelength. [m]
        temperature_K : float, optional
            Material temperature (``None``: the reference temperature). [K]
        pressure_Pa : float, optional
            Gas pressure for a gas law (``None``: the reference pressure). [Pa]

        Returns
        -------
        complex
            ``n + i k``. [dimensionless]

        Raises
        ------
        IndexLawError
            The law gives ``n <= 0``, hits a Sellmeier pole or a table does not cover the
            wavelength; the message names the scene key.
        """
        lam = float(wavelength_m)
        T = self.reference_temperature_K if temperature_K is None else float(temperature_K)
        k = self.k
        if self.form == "constant":
            n = self.n
            where = f"{self.key}.n"
        elif self.form == "cauchy":
            lu2 = (lam * 1e6) ** 2
            n = sum(c / lu2**i for i, c in enumerate(self.coefficients))
            where = f"{self.key}.cauchy"
        elif self.form == "sellmeier":
            lu2 = (lam * 1e6) ** 2
            if any(abs(lu2 - c) < 1e-9 for c in self.poles_um2):
                raise IndexLawError(f"{self.key}.sellmeier_C_um2 has a pole at "
                                    f"{lam * 1e9:g} nm")
            n2 = 1.0 + sum(b * lu2 / (lu2 - c) for b, c in zip(self.coefficients, self.poles_um2))
            if not n2 > 0:
                raise IndexLawError(f"{self.key}.sellmeier_B/C_um2 give n^2 = {n2:.4g} <= 0 at "
                                    f"{lam * 1e9:g} nm")
            n = math.sqrt(n2)
            where = f"{self.key}.sellmeier_B"
        else:
            lo, hi = self.table_m[0], self.table_m[-1]
            if not (lo * (1 - 1e-12) <= lam <= hi * (1 + 1e-12)):
                raise IndexLawError(
                    f"{self.key}.table_nm covers {lo * 1e9:g}..{hi * 1e9:g} nm and does not "
                    f"cover the wavelength {lam * 1e9:g} nm (no extrapolation)")
            n = float(np.interp(lam, self.table_m, self.table_n))
            k = float(np.interp(lam, self.table_m, self.table_k)) if self.table_k else 0.0
            where = f"{self.key}.table_n"
        if self.reference_pressure_Pa is not None:  # ideal-gas density scaling of n - 1
            p = self.reference_pressure_Pa if pressure_Pa is None else float(pressure_Pa)
            n = 1.0 + (n - 1.0) * (p / self.reference_pressure_Pa) * (self.reference_temperature_K / T)
        else:
            n = n + self.dn_dT_per_K * (T - self.reference_temperature_K)
        if not (math.isfinite(n) and n > 0):
            raise IndexLawError(f"{where} gives n = {n:.6g} <= 0 at {lam * 1e9:g} nm, "
                                f"{T:g} K; a refractive index must be > 0")
        return complex(n, k)

    def describe(self) -> dict:
        """JSON-friendly description."""
        return {"form": self.form, "n": self.n, "k": self.k,
                "coefficients": list(self.coefficients), "poles_um2": list(self.poles_um2),
                "table_nm": [v * 1e9 for v in self.table_m], "table_n": list(self.table_n),
                "table_k": list(self.table_k), "dn_dT_per_K": self.dn_dT_per_K,
                "reference_temperature_K": self.reference_temperature_K,
                "reference_pressure_Pa": self.reference_pressure_Pa}


def _num(data: dict, key: str, dotted: str, default=None) -> float | None:
    if key not in data:
        return default
    v = data[key]
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
        raise IndexLawError(f"{dotted}.{key} must be a finite number, got {v!r}")
    return float(v)


def _list(data: dict, key: str, dotted: str) -> tuple[float, ...] | None:
    if key not in data:
        return None
    v = data[key]
    if not isinstance(v, (list, tuple)) or not v or any(
            isinstance(x, bool) or not isinstance(x, (int, float)) or not math.isfinite(x)
            for x in v):
        raise IndexLawError(f"{dotted}.{key} must be a non-empty list of finite numbers, "
                            f"got {v!r}")
    return tuple(float(x) for x in v)


def parse_index_law(data, dotted: str) -> IndexLaw:
    """Validate a ``[fuel.index]``-style scene table.

    Parameters
    ----------
    data : dict
        The TOML table (keys as in the module docstring; wavelengths of ``table_nm`` in nm,
        Cauchy coefficients for lambda in um, ``sellmeier_C_um2`` in um^2, ``dn_dT_per_K`` in
        K^-1, ``reference_temperature_K`` in K, ``reference_pressure_Pa`` in Pa).
    dotted : str
        Its scene key, e.g. ``"fuel.index"`` prefixed by the file name (for error messages).

    Returns
    -------
    IndexLaw
        The validated law (table wavelengths converted to m).

    Raises
    ------
    IndexLawError
        Unknown key, not exactly one dispersion form, or a value out of range.
    """
    if not isinstance(data, dict):
        raise IndexLawError(f"[{dotted}] must be a table, got {type(data).__name__}")
    unknown = sorted(set(data) - set(_KEYS))
    if unknown:
        raise IndexLawError(f"unknown scene key {dotted}.{unknown[0]!r}; known keys here: "
                            f"{', '.join(_KEYS)}")
    forms = [f for f, keys in (("constant", ("n",)), ("cauchy", ("cauchy",)),
                               ("sellmeier", ("sellmeier_B", "sellmeier_C_um2")),
                               ("table", ("table_nm", "table_n", "table_k")))
             if any(k in data for k in keys)]
    if len(forms) != 1:
        raise IndexLawError(
            f"[{dotted}] needs exactly one dispersion form (n, cauchy, sellmeier_B + "
            f"sellmeier_C_um2, or table_nm + table_n), got "
            f"{', '.join(forms) if forms else 'none'}")
    form = forms[0]
    dndt = _num(data, "dn_dT_per_K", dotted, 0.0)
    tref = _num(data, "reference_temperature_K", dotted, 293.15)
    if not tref > 0:
        raise IndexLawError(f"{dotted}.reference_temperature_K must be > 0 K, got {tref:g}")
    k = _num(data, "k", dotted, 0.0)
    if k < 0:
        raise IndexLawError(f"{dotted}.k = {k:g} is negative; the absorption index must be >= 0")
    pref = _num(data, "reference_pressure_Pa", dotted, None)
    if pref is not None and not pref > 0:
        raise IndexLawError(f"{dotted}.reference_pressure_Pa must be > 0 Pa, got {pref:g}")
    if pref is not None and "dn_dT_per_K" in data:
        raise IndexLawError(f"{dotted}.dn_dT_per_K does not apply to a gas law "
                            "(reference_pressure_Pa given: n - 1 scales with p / T)")
    common = {"dn_dT_per_K": dndt, "reference_temperature_K": tref,
              "reference_pressure_Pa": pref, "key": dotted}
    if form == "table" and "k" in data:
        raise IndexLawError(f"{dotted}.k: give the table's absorption as table_k instead")
    if form == "constant":
        n = _num(data, "n", dotted)
        if not n > 0:
            raise IndexLawError(f"{dotted}.n = {n:g}; a refractive index must be > 0")
        return IndexLaw("constant", n=n, k=k, **common)
    if form == "cauchy":
        c = _list(data, "cauchy", dotted)
        if not c[0] > 0:
            raise IndexLawError(f"{dotted}.cauchy: the first coefficient A = {c[0]:g} must be > 0")
        return IndexLaw("cauchy", k=k, coefficients=c, **common)
    if form == "sellmeier":
        b = _list(data, "sellmeier_B", dotted)
        c = _list(data, "sellmeier_C_um2", dotted)
        if b is None or c is None or len(b) != len(c):
            raise IndexLawError(f"{dotted}.sellmeier_B and sellmeier_C_um2 must be given "
                                "together, with the same number of terms")
        return IndexLaw("sellmeier", k=k, coefficients=b, poles_um2=c, **common)
    lam = _list(data, "table_nm", dotted)
    n = _list(data, "table_n", dotted)
    kk = _list(data, "table_k", dotted)
    if lam is None or n is None:
        raise IndexLawError(f"{dotted}.table_nm and table_n must be given together")
    if len(n) != len(lam) or (kk is not None and len(kk) != len(lam)):
        raise IndexLawError(f"{dotted}.table_n (and table_k) must have as many values as "
                            f"table_nm ({len(lam)})")
    if any(b <= a for a, b in zip(lam, lam[1:])) or lam[0] <= 0:
        raise IndexLawError(f"{dotted}.table_nm must be positive and strictly ascending")
    if any(v <= 0 for v in n):
        bad = next(v for v in n if v <= 0)
        raise IndexLawError(f"{dotted}.table_n holds n = {bad:g}; a refractive index must be > 0")
    if kk is not None and any(v < 0 for v in kk):
        bad = next(v for v in kk if v < 0)
        raise IndexLawError(f"{dotted}.table_k holds k = {bad:g}; the absorption index must "
                            "be >= 0")
    return IndexLaw("table", table_m=tuple(v * 1e-9 for v in lam), table_n=n,
                    table_k=kk or (), **common)
