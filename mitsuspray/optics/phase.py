"""Phase tables: the oversampled mixture phase function, cell averages, forward-peak truncation."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np

from mitsuspray.optics import mie
from mitsuspray.optics.inputs import OpticsError
from mitsuspray.optics.table import OpticsTable

__all__ = ["symmetric_theta_cosines", "mixture_phase", "cell_average_table", "trapz", "truncate"]


def symmetric_theta_cosines(theta_half: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Ascending cosines (and their angles) from angles on [0, pi/2] (ending at pi/2) mirrored
    to [pi/2, pi], so that values come in exact +mu/-mu pairs (one recurrence each in the
    native core)."""
    up = np.cos(theta_half)  # 1 .. 0
    up[-1] = 0.0
    mu = np.concatenate([-up[:-1], up[::-1]])  # -1 .. 0 .. 1, symmetric
    return mu, np.arccos(mu)


def mixture_phase(m, wl: float, nmed: float, d: np.ndarray, wc: np.ndarray,
                   n_forward: int = 32, fine: bool | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Scattering-weighted mixture phase function of diameters ``d`` (weights ``wc`` = number
    weight x C_sca at each diameter) on an oversampled, ascending mu grid. Returns (mu, p).

    Two passes (see module docstring): every diameter on a uniform theta grid, 0.1 deg (0.5 deg
    for >= 256 diameters unless ``fine``; no second pass when x_max <= 100); and ``n_forward``
    groups of them on a fine grid over the diffraction peak, theta < 1.5 theta_e with
    theta_e = min(30 / x_min, pi/4) (the peak varies smoothly with d), blended linearly into
    the wide pass over [theta_e, 1.5 theta_e].
    """
    use = wc > 0
    d, wc = d[use], wc[use]
    x = np.atleast_1d(mie.size_parameter(d, wl, nmed))
    x_lo, x_hi = float(x.min()), float(x.max())
    small = x_hi <= 100.0
    # 0.5 deg suffices once >= 256 evenly log-spaced diameters average out the single-droplet
    # angular ripple (period ~ pi / x); a snapshot's own diameters (``fine``), or fewer, keep
    # 0.1 deg: 0.5 deg does not resolve it (validation/results/docstring_measurements.md).
    if fine is None:
        fine = small or len(d) < 256
    mu_w, th_w = symmetric_theta_cosines(np.linspace(0.0, 0.5 * np.pi, 901 if fine else 181))
    p_w = (wc[:, None] * mie.phase_function(m, x, mu_w)).sum(0) / wc.sum()
    if small:
        return mu_w, p_w  # 0.1 deg: >= 20 angles across the forward lobe (3.8 / x rad)
    th_e = min(30.0 / x_lo, 0.25 * np.pi)
    order = np.argsort(d)
    groups = np.array_split(order, min(n_forward, len(d)))
    d_f = np.array([d[g[len(g) // 2]] for g in groups])
    wc_f = np.array([wc[g].sum() for g in groups])
    # Rescale the group weights so that each group's representative carries its group's
    # scattering (wc sums), keeping the forward pass a quadrature of the same mixture.
    n_f = int(np.clip(math.ceil(1.5 * th_e * x_hi * 8.0), 200, 20000))
    th_f = np.linspace(0.0, 1.5 * th_e, n_f)
    p_node = mie.phase_function(m, mie.size_parameter(d_f, wl, nmed), np.cos(th_f))
    p_f = (wc_f[:, None] * p_node).sum(0) / wc_f.sum()
    order_w = np.argsort(th_w)
    th_ws, p_ws = th_w[order_w], p_w[order_w]
    th = np.union1d(th_f, th_ws[th_ws >= th_e])
    s_blend = np.clip((th - th_e) / (0.5 * th_e), 0.0, 1.0)
    p = (1.0 - s_blend) * np.interp(th, th_f, p_f) + s_blend * np.interp(th, th_ws, p_ws)
    mu = np.cos(th)[::-1]
    mu[0], mu[-1] = -1.0, 1.0
    return mu, p[::-1]


def cell_average_table(mu_f: np.ndarray, p_f: np.ndarray, mu_out: np.ndarray):
    """Cell averages on ``mu_out`` (uniform) of a phase function known at ascending ``mu_f``.

    Returns (node values normalised to 1 with the trapezoid rule, raw integral 2 pi int p).
    """
    # Cumulative integral from mu = -1, trapezoid on the fine nodes.
    seg = 0.5 * (p_f[1:] + p_f[:-1]) * np.diff(mu_f)
    cdf = np.concatenate([[0.0], np.cumsum(seg)])
    total = cdf[-1]
    h = mu_out[1] - mu_out[0]
    bounds = np.clip(np.concatenate([[mu_out[0]], 0.5 * (mu_out[1:] + mu_out[:-1]), [mu_out[-1]]]),
                     -1.0, 1.0)
    c = np.interp(bounds, mu_f, cdf)
    widths = np.diff(bounds)
    vals = np.diff(c) / widths  # mean p over each cell
    # Trapezoid weights of a uniform grid are h (interior) and h/2 (ends) = the cell widths,
    # so sum(widths * vals) = total exactly; normalise to 1 over 4 pi.
    vals = vals / total / (2.0 * np.pi)
    del h
    return vals, 2.0 * np.pi * total


def trapz(y, x):
    return float(np.sum(0.5 * (y[1:] + y[:-1]) * np.diff(x)))


def truncate(table: OpticsTable, truncation_deg: float) -> OpticsTable:
    """The same size classes with the forward peak truncated (delta-M style [1]_, flat top).

    Parameters
    ----------
    table : OpticsTable
        The classes; truncation always starts from ``table.phase_full``, so truncations do not
        compound.
    truncation_deg : float
        Truncation half-angle in [0, 90); 0 returns the untruncated table. [degree]

    Returns
    -------
    OpticsTable
        ``phase`` truncated and renormalised [sr^-1], ``trunc_fraction`` ``f``,
        ``c_ext_eff = c_ext - f c_sca``, ``c_sca_eff = (1 - f) c_sca`` [m^2].

    References
    ----------
    .. [1] W. J. Wiscombe, "The delta-M method: rapid yet accurate radiative flux calculations
           for strongly asymmetric phase functions", *Journal of the Atmospheric Sciences*
           34(9), 1408-1422, 1977.
    """
    tr = float(truncation_deg)
    if not (0.0 <= tr < 90.0):
        raise OpticsError(f"truncation_deg must be in [0, 90), got {truncation_deg!r}")
    full = table.phase_full
    mu = table.mu
    K = table.n_bins
    if tr == 0.0:
        phase, f_tr = full, np.zeros(K)
    else:
        mu_t = math.cos(math.radians(tr))
        if mu_t >= mu[-2]:
            raise OpticsError(f"truncation_deg = {tr:g} is inside the last mu cell of a "
                              f"{len(mu)}-point table; use a larger angle or more points")
        phase = np.empty_like(full)
        f_tr = np.empty(K)
        above = mu > mu_t
        for k in range(K):
            p_t = np.interp(mu_t, mu, full[k])
            row = np.where(above, p_t, full[k])
            # Integral of the flat-topped table as tabphase sees it (piecewise linear).
            kept = 2 * np.pi * trapz(row, mu)
            f_tr[k] = 1.0 - kept
            phase[k] = row / kept
    g_table = np.array([2 * np.pi * trapz(mu * row, mu) for row in phase])
    c_ext_eff = table.c_ext - f_tr * table.c_sca
    c_sca_eff = (1 - f_tr) * table.c_sca
    for a in (phase, f_tr, g_table, c_ext_eff, c_sca_eff):
        a.setflags(write=False)
    return replace(table, phase=phase, truncation_deg=tr, trunc_fraction=f_tr,
                   c_ext_eff=c_ext_eff, c_sca_eff=c_sca_eff, g_table=g_table)
