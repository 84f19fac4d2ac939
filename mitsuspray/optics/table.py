"""The size-class table: cross sections and phase tables per class, and the class of a diameter."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from mitsuspray.optics import mie
from mitsuspray.optics.cross_sections import CrossSectionTable
from mitsuspray.optics.per_droplet import MAX_EXACT_DIAMETERS, droplet_mie, n_distinct

__all__ = ["OpticsTable", "bin_index"]


@dataclass(frozen=True, eq=False)
class OpticsTable:
    """Size classes with their cross sections and phase tables (see the module docstring).

    Attributes
    ----------
    m : complex
        Relative refractive index. [dimensionless]
    wavelength_m : float
        Vacuum wavelength. [m]
    n_medium : float
        Refractive index of the ambient. [dimensionless]
    edges_m : numpy.ndarray
        (K+1,) class edges. [m]
    diameter_m : numpy.ndarray
        (K,) geometric class centres. [m]
    sub_diameter_m : numpy.ndarray
        (K, J) averaging diameters (padded with the last one). [m]
    sub_weight : numpy.ndarray
        (K, J) their number weights, each row summing to 1 (zero for padding).
        [dimensionless]
    sub_c_sca : numpy.ndarray
        (K, J) ``C_sca`` at each sub-diameter; the phase-mixture weight of node j is
        ``sub_weight * sub_c_sca``. [m^2]
    c_ext, c_sca : numpy.ndarray
        (K,) class-mean cross sections per droplet (untruncated). [m^2]
    g : numpy.ndarray
        (K,) scattering-weighted mean asymmetry parameter from Mie (untruncated).
        [dimensionless]
    mu : numpy.ndarray
        (M,) uniform cosines on [-1, 1]. [dimensionless]
    phase : numpy.ndarray
        (K, M) tabulated phase functions, normalised (trapezoid rule) to 1 over 4 pi;
        truncated if ``truncation_deg > 0``. [sr^-1]
    phase_full : numpy.ndarray
        (K, M) untruncated table (``phase`` when not truncated). [sr^-1]
    truncation_deg : float
        Forward truncation angle (0: none). [degree]
    trunc_fraction : numpy.ndarray
        (K,) fraction ``f`` of each class's scattering inside the truncation cone.
        [dimensionless]
    c_ext_eff, c_sca_eff : numpy.ndarray
        (K,) cross sections to render with (truncation applied). [m^2]
    g_table : numpy.ndarray
        (K,) asymmetry parameter of ``phase`` (trapezoid). [dimensionless]
    norm_error : numpy.ndarray
        (K,) ``|1 - integral|`` of the oversampled mixture before renormalisation (quadrature
        diagnostic). [dimensionless]
    weighting : str
        ``"counts"`` or ``"uniform-log-d"``.
    xs : CrossSectionTable
        The fine per-diameter table over the classes' range.
    info : dict
        JSON-friendly build record (class edges rule, distinct diameters per class, ...).
    """

    m: complex
    wavelength_m: float
    n_medium: float
    edges_m: np.ndarray
    diameter_m: np.ndarray
    sub_diameter_m: np.ndarray
    sub_weight: np.ndarray
    sub_c_sca: np.ndarray
    c_ext: np.ndarray
    c_sca: np.ndarray
    g: np.ndarray
    mu: np.ndarray
    phase: np.ndarray
    phase_full: np.ndarray
    truncation_deg: float
    trunc_fraction: np.ndarray
    c_ext_eff: np.ndarray
    c_sca_eff: np.ndarray
    g_table: np.ndarray
    norm_error: np.ndarray
    weighting: str
    xs: CrossSectionTable
    info: dict = field(default_factory=dict)

    @property
    def n_bins(self) -> int:
        return len(self.diameter_m)

    @property
    def albedo(self) -> np.ndarray:
        """(K,) single-scattering albedo c_sca_eff / c_ext_eff."""
        return self.c_sca_eff / self.c_ext_eff

    def bin_index(self, diameter_m) -> np.ndarray:
        """Size class of each diameter, (N,) int; values outside the range go to the end bins."""
        return bin_index(self, diameter_m)

    def parcel_cross_sections(self, diameter_m, truncated: bool = True, exact: bool | None = None):
        """Per-droplet cross sections at each exact diameter (module docstring).

        Parameters
        ----------
        diameter_m : array_like
            Droplet diameters. [m]
        truncated : bool, default True
            Apply the class's forward-peak truncation (no-op without truncation).
        exact : bool, optional
            Force exact Mie (True) or the fine table (False); None: exact when there are at most
            :data:`MAX_EXACT_DIAMETERS` distinct diameters in this call.

        Returns
        -------
        c_ext : numpy.ndarray
            Extinction cross sections; shape of ``diameter_m``. [m^2]
        c_sca : numpy.ndarray
            Scattering cross sections; shape of ``diameter_m``. [m^2]
        """
        d = np.asarray(diameter_m, dtype=float)
        c_ext, c_sca = self.xs.lookup(d)  # range check; the answer for many distinct sizes
        if exact is None:
            exact = 0 < d.size and n_distinct(d) <= MAX_EXACT_DIAMETERS
        if exact and d.size:
            c_ext, c_sca, _ = droplet_mie(self.m, self.wavelength_m, self.n_medium, d)
            c_ext, c_sca = c_ext.reshape(d.shape), c_sca.reshape(d.shape)
        if truncated and self.truncation_deg > 0:
            f = self.trunc_fraction[self.bin_index(diameter_m)]
            c_ext = c_ext - f * c_sca
            c_sca = (1.0 - f) * c_sca
        return c_ext, c_sca

    def phase_at(self, mu) -> np.ndarray:
        """Tabulated phase (K, len(mu)), 1/sr, linearly interpolated like tabphase."""
        mu = np.atleast_1d(np.asarray(mu, dtype=float))
        return np.stack([np.interp(mu, self.mu, row) for row in self.phase])

    def bin_phase(self, mu, polarization: float | None = None) -> np.ndarray:
        """Exact (not tabulated, untruncated) class-mixture phase function.

        Parameters
        ----------
        mu : array_like
            Cosines of the scattering angle. [dimensionless]
        polarization : float, optional
            Angle of the incident electric field to the scattering plane (eq. (2) of the paper);
            None: unpolarised. [rad]

        Returns
        -------
        numpy.ndarray
            (K, len(mu)) phase functions from Mie at the classes' sub-diameters. [sr^-1]
        """
        mu = np.atleast_1d(np.asarray(mu, dtype=float))
        out = np.empty((self.n_bins, len(mu)))
        for k in range(self.n_bins):
            use = self.sub_weight[k] > 0
            d = self.sub_diameter_m[k][use]
            x = mie.size_parameter(d, self.wavelength_m, self.n_medium)
            p = mie.phase_function(self.m, x, mu, polarization)
            w = self.sub_weight[k][use] * self.sub_c_sca[k][use]
            out[k] = (w[:, None] * p).sum(0) / w.sum()
        return out

    def summary(self) -> dict:
        """JSON-friendly summary (no tables)."""
        f = lambda a: [float(v) for v in np.asarray(a).ravel()]  # noqa: E731
        return {"m": [float(np.real(self.m)), float(np.imag(self.m))],
                "wavelength_m": self.wavelength_m, "n_medium": self.n_medium,
                "edges_m": f(self.edges_m), "c_ext_m2": f(self.c_ext), "c_sca_m2": f(self.c_sca),
                "g": f(self.g), "g_table": f(self.g_table), "n_mu": int(len(self.mu)),
                "truncation_deg": self.truncation_deg, "trunc_fraction": f(self.trunc_fraction),
                "weighting": self.weighting, **self.info}


def bin_index(table: OpticsTable, diameter_m) -> np.ndarray:
    """Size class of each diameter.

    Parameters
    ----------
    table : OpticsTable
        The classes (``edges_m``).
    diameter_m : array_like
        Droplet diameters. [m]

    Returns
    -------
    numpy.ndarray
        Class index 0..K-1 (intp), shape of ``diameter_m``; diameters below the first or above
        the last edge go to the first / last class.
    """
    d = np.asarray(diameter_m, dtype=float)
    k = np.searchsorted(table.edges_m, d, side="right") - 1
    return np.clip(k, 0, table.n_bins - 1).astype(np.intp)
