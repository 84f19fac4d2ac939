"""The fine log-d table of Mie efficiencies, for fast per-parcel lookup."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from mitsuspray.optics import cache as _cache
from mitsuspray.optics import mie
from mitsuspray.optics.inputs import OpticsError, table_code_version

__all__ = ["CrossSectionTable", "cross_section_table", "clear_cross_section_cache"]


@dataclass(frozen=True, eq=False)
class CrossSectionTable:
    """Mie efficiencies on a log-spaced diameter grid, for fast per-parcel lookup.

    Attributes
    ----------
    m : complex
        Relative refractive index. [dimensionless]
    wavelength_m : float
        Vacuum wavelength. [m]
    n_medium : float
        Refractive index of the ambient. [dimensionless]
    log_d : numpy.ndarray
        Uniform grid of ``ln(d / 1 m)``. [dimensionless]
    qext, qsca, g : numpy.ndarray
        Extinction and scattering efficiencies and asymmetry parameter at ``log_d``.
        [dimensionless]
    """

    m: complex
    wavelength_m: float
    n_medium: float
    log_d: np.ndarray
    qext: np.ndarray
    qsca: np.ndarray
    g: np.ndarray

    @property
    def d_min(self) -> float:
        return float(np.exp(self.log_d[0]))

    @property
    def d_max(self) -> float:
        return float(np.exp(self.log_d[-1]))

    def lookup(self, diameter_m) -> tuple[np.ndarray, np.ndarray]:
        """Cross sections at each diameter, linear in log d on the table.

        Parameters
        ----------
        diameter_m : array_like
            Droplet diameters inside the table's range. [m]

        Returns
        -------
        c_ext : numpy.ndarray
            Extinction cross sections; shape of ``diameter_m``. [m^2]
        c_sca : numpy.ndarray
            Scattering cross sections; shape of ``diameter_m``. [m^2]
        """
        d = np.asarray(diameter_m, dtype=float)
        if d.size == 0:
            return np.zeros(d.shape), np.zeros(d.shape)
        lo, hi = d.min(), d.max()
        tol = 1e-9
        if lo < self.d_min * (1 - tol) or hi > self.d_max * (1 + tol):
            raise OpticsError(
                f"diameters {lo:.4g}..{hi:.4g} m lie outside the cross-section table "
                f"({self.d_min:.4g}..{self.d_max:.4g} m); build the optics for these diameters")
        # log_d is uniform: locate the interval arithmetically (much faster than np.interp).
        n = len(self.log_d)
        t = (np.log(d) - self.log_d[0]) * ((n - 1) / (self.log_d[-1] - self.log_d[0]))
        t = np.clip(t, 0.0, n - 1.0)
        i = np.minimum(t.astype(np.intp), n - 2)
        f = t - i
        area = 0.25 * np.pi * d * d
        qe = self.qext[i] * (1.0 - f) + self.qext[i + 1] * f
        qs = self.qsca[i] * (1.0 - f) + self.qsca[i + 1] * f
        return qe * area, qs * area

    def g_at(self, diameter_m) -> np.ndarray:
        return np.interp(np.log(np.asarray(diameter_m, dtype=float)), self.log_d, self.g)


_XS_CACHE: dict = {}


def clear_cross_section_cache() -> None:
    """Forget the fine tables kept in this process (the disk cache is not touched)."""
    _XS_CACHE.clear()


def cross_section_table(m, wavelength_m: float, n_medium: float, d_min: float, d_max: float,
                        *, dx: float = 1.0, min_points: int = 2000,
                        max_points: int = 60000) -> CrossSectionTable:
    """Fine log-spaced table of Mie efficiencies over ``[d_min, d_max]``.

    Parameters
    ----------
    m : complex
        Relative refractive index. [dimensionless]
    wavelength_m : float
        Vacuum wavelength. [m]
    n_medium : float
        Refractive index of the ambient. [dimensionless]
    d_min, d_max : float
        Diameter range, ``0 < d_min <= d_max``. [m]
    dx : float, default 1.0
        Step in size parameter at ``d_max`` (about 8 points per period ``pi / (m - 1)`` of the
        extinction interference structure of a water-like droplet). [dimensionless]
    min_points, max_points : int, default 2000, 60000
        Bounds on the number of grid points.

    Returns
    -------
    CrossSectionTable
        Cached per (m, wavelength, n_medium, range) in this process and on disk
        (:mod:`mitsuspray.optics.cache`, namespace ``mie-xs``).
    """
    if not (d_min > 0 and d_max >= d_min and math.isfinite(d_max)):
        raise OpticsError(f"diameter range must satisfy 0 < d_min <= d_max, got {d_min!r}..{d_max!r}")
    # Pad a little so that round-off on the range never falls outside.
    lo, hi = math.log(d_min) - 1e-6, math.log(d_max) + 1e-6
    key = (complex(m), float(wavelength_m), float(n_medium), round(lo, 9), round(hi, 9), dx)
    hit = _XS_CACHE.get(key)
    if hit is not None:
        return hit
    def compute():
        x_max = float(mie.size_parameter(math.exp(hi), wavelength_m, n_medium))
        n = int(np.clip(math.ceil((hi - lo) * x_max / dx) + 1, min_points, max_points))
        log_d = np.linspace(lo, hi, n)
        eff = mie.efficiencies(m, mie.size_parameter(np.exp(log_d), wavelength_m, n_medium))
        return {"log_d": log_d, "qext": np.asarray(eff.qext, float),
                "qsca": np.asarray(eff.qsca, float), "g": np.asarray(eff.g, float)}

    a = _cache.cached_arrays("mie-xs", {"m": complex(m), "wavelength_m": float(wavelength_m),
                                        "n_medium": float(n_medium), "lo": lo, "hi": hi, "dx": dx,
                                        "min_points": min_points, "max_points": max_points,
                                        "code": table_code_version()}, compute)
    tab = CrossSectionTable(complex(m), float(wavelength_m), float(n_medium), a["log_d"],
                            a["qext"], a["qsca"], a["g"])
    if len(_XS_CACHE) > 16:
        _XS_CACHE.clear()
    _XS_CACHE[key] = tab
    return tab
