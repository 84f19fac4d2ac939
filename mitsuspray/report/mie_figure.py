"""Matplotlib figures.  Every function writes its PNG atomically (temp file + rename) and
returns the numbers it shows.

``figure_mie_intensity``: Fig. 1 of the paper (90 deg Mie intensity of one droplet versus
diameter, with the I ~ D^2 law and where it stops holding).
"""

from __future__ import annotations


import numpy as np

from mitsuspray import _lazy
from mitsuspray._files import atomic_savefig
from mitsuspray.optics import materials, mie

plt = _lazy.pyplot()

__all__ = ["figure_mie_intensity", "mie_intensity_data"]


def _running_log_mean(log_d: np.ndarray, log_i: np.ndarray, window_factor: float) -> np.ndarray:
    """Mean of log I over diameters within a factor ``window_factor`` (centred) in D, which
    removes the Mie ripple and the interference oscillation but keeps the trend."""
    half = 0.5 * np.log(window_factor)
    c = np.concatenate([[0.0], np.cumsum(log_i)])
    lo = np.searchsorted(log_d, log_d - half, side="left")
    hi = np.searchsorted(log_d, log_d + half, side="right")
    return (c[hi] - c[lo]) / (hi - lo)


def mie_intensity_data(fuel: str = "isooctane", wavelength_m: float = 650e-9, *,
                       ambient: str = "air", ambient_pressure_Pa: float = 1e5,
                       temperature_K: float = 293.15, d_min_m: float = 1e-6,
                       d_max_m: float = 100e-6, n_diameters: int = 4000,
                       scattering_angle_deg: float = 90.0, window_factor: float = 1.5,
                       tolerance_factor: float = 2.0) -> dict:
    """Numbers behind :func:`figure_mie_intensity`.

    Intensities are the paper's eq. (2) ``I(theta, phi)`` in Bohren & Huffman units
    (``|S|^2``; eq. 1 multiplies them by ``I0 lambda^2 / (8 pi^2 r^2)``): unpolarised
    ``(|S1|^2 + |S2|^2)/2``, perpendicular polarisation (phi = 90 deg) ``|S1|^2`` and parallel
    (phi = 0) ``|S2|^2``.

    The D^2 law ``I = c D^2`` is fitted (least squares in log I, exponent fixed at 2) to the
    ripple-smoothed unpolarised intensity (running mean of log I over a factor
    ``window_factor`` in D) on ``[d_min, D_u]``.  The breakdown diameter is the largest
    ``D_u`` for which the smoothed intensity stays within a factor ``tolerance_factor`` of
    that fit over the whole fitted range; beyond it the D^2 law no longer holds.  A free
    power law ``I = c D^p`` over the full range is reported for comparison.
    """
    if not (0 < d_min_m < d_max_m):
        raise ValueError(f"need 0 < d_min_m < d_max_m, got {d_min_m!r}, {d_max_m!r}")
    if n_diameters < 50:
        raise ValueError(f"n_diameters must be >= 50, got {n_diameters}")
    m = materials.relative_index(fuel, ambient, wavelength_m, fuel_temperature_K=temperature_K,
                                 ambient_temperature_K=temperature_K,
                                 ambient_pressure_Pa=ambient_pressure_Pa)
    n_amb = materials.refractive_index(ambient, wavelength_m, temperature_K, ambient_pressure_Pa)
    d = np.geomspace(d_min_m, d_max_m, int(n_diameters))
    x = mie.size_parameter(d, wavelength_m, n_amb)
    mu = np.cos(np.radians(float(scattering_angle_deg)))
    if abs(scattering_angle_deg - 90.0) < 1e-12:
        mu = 0.0
    s1, s2 = mie.amplitudes(m, x, [mu])
    i_perp = np.abs(s1[:, 0]) ** 2
    i_par = np.abs(s2[:, 0]) ** 2
    i_unpol = 0.5 * (i_perp + i_par)

    log_d = np.log(d)
    smooth = _running_log_mean(log_d, np.log(i_unpol), window_factor)
    resid = smooth - 2.0 * log_d
    tol = np.log(tolerance_factor)
    breakdown_idx = 0
    best_c = None
    csum = np.cumsum(resid)
    for j in range(10, len(d)):
        c = csum[j] / (j + 1)
        if np.max(np.abs(resid[: j + 1] - c)) <= tol:
            breakdown_idx, best_c = j, c
        else:
            break
    if best_c is None:
        best_c = float(np.mean(resid[:10]))
    p_free, lnc_free = np.polyfit(log_d, np.log(i_unpol), 1)
    # local log-log slope of the smoothed curve at a few diameters
    slope = np.gradient(smooth, log_d)
    probe_um = [2.0, 5.0, 10.0, 20.0, 50.0]
    local = {f"{v:g}": float(slope[np.argmin(np.abs(d - v * 1e-6))]) for v in probe_um
             if d_min_m <= v * 1e-6 <= d_max_m}
    return {
        "m": complex(m),
        "n_ambient": float(n_amb),
        "diameter_m": d,
        "x": x,
        "i_unpolarised": i_unpol,
        "i_perpendicular": i_perp,
        "i_parallel": i_par,
        "i_smoothed": np.exp(smooth),
        "d2_coefficient": float(np.exp(best_c)),  # I = coef * (D in m)^2
        "breakdown_diameter_um": float(d[breakdown_idx] * 1e6),
        "free_fit_exponent": float(p_free),
        "free_fit_coefficient": float(np.exp(lnc_free)),
        "local_slope": local,
        "window_factor": window_factor,
        "tolerance_factor": tolerance_factor,
        "scattering_angle_deg": float(scattering_angle_deg),
        "wavelength_m": float(wavelength_m),
        "fuel": fuel,
        "ambient": ambient,
    }


def figure_mie_intensity(out_png, fuel: str = "isooctane", wavelength_m: float = 650e-9,
                         **options) -> dict:
    """Fig. 1 of the paper: scattered intensity at 90 deg versus droplet diameter (1-100 um)
    for unpolarised, perpendicular and parallel incident light, with the I ~ D^2 law fitted
    to the small-diameter end and the diameter where it stops holding (see
    :func:`mie_intensity_data` for the definitions).  Writes ``out_png`` atomically and
    returns the fitted numbers (JSON-serialisable)."""
    data = mie_intensity_data(fuel, wavelength_m, **options)
    d_um = data["diameter_m"] * 1e6
    fig, ax = plt.subplots(figsize=(7.5, 5.0))
    ax.loglog(d_um, data["i_perpendicular"], lw=0.6, color="tab:blue", alpha=0.8,
              label=r"perpendicular, $|S_1|^2$ ($\varphi=90^\circ$)")
    ax.loglog(d_um, data["i_parallel"], lw=0.6, color="tab:orange", alpha=0.8,
              label=r"parallel, $|S_2|^2$ ($\varphi=0^\circ$)")
    ax.loglog(d_um, data["i_unpolarised"], lw=1.0, color="k", label="unpolarised")
    ax.loglog(d_um, data["i_smoothed"], lw=2.0, color="tab:green", alpha=0.8,
              label=f"unpolarised, ripple-smoothed (x{data['window_factor']:g} window)")
    fit = data["d2_coefficient"] * (data["diameter_m"]) ** 2
    db = data["breakdown_diameter_um"]
    ax.loglog(d_um, fit, "--", color="tab:red", lw=1.5,
              label=rf"$I \propto D^2$ fit (within x{data['tolerance_factor']:g} up to {db:.1f} $\mu$m)")
    ax.loglog(d_um, data["free_fit_coefficient"] * data["diameter_m"] ** data["free_fit_exponent"],
              "-.", color="0.4", lw=1.2,
              label=rf"free power law $I \propto D^{{{data['free_fit_exponent']:.2f}}}$ (1-100 $\mu$m)")
    ax.axvline(db, color="tab:red", lw=0.8, ls=":")
    ax.text(db * 1.05, ax.get_ylim()[0] * 3, f"D² law ends\n{db:.1f} µm", color="tab:red", fontsize=8)
    m = data["m"]
    ax.set_xlabel(r"droplet diameter $D$ ($\mu$m)")
    ax.set_ylabel(r"90$^\circ$ intensity $I(\theta,\varphi)$ = $|S|^2$ (Bohren & Huffman units)")
    ax.set_title(f"Mie scattering of one {fuel} droplet at {wavelength_m * 1e9:.0f} nm, "
                 f"{data['scattering_angle_deg']:g}° (m = {m.real:.5f})", fontsize=10)
    ax.grid(True, which="both", lw=0.3, alpha=0.5)
    ax.legend(fontsize=7.5, loc="upper left")
    fig.tight_layout()
    atomic_savefig(fig, out_png)
    plt.close(fig)
    return {
        "out_png": str(out_png),
        "m_relative": round(m.real, 6),
        "d2_coefficient_per_m2": data["d2_coefficient"],
        "d2_breakdown_diameter_um": round(db, 2),
        "free_fit_exponent_1_100um": round(data["free_fit_exponent"], 3),
        "free_fit_coefficient": data["free_fit_coefficient"],
        "local_slope_dlnI_dlnD": {k: round(v, 2) for k, v in data["local_slope"].items()},
        "tolerance_factor": data["tolerance_factor"],
        "window_factor": data["window_factor"],
    }
