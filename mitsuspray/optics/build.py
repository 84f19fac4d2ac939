"""Building the size classes of a snapshot (or of a size range): :func:`build_optics`."""

from __future__ import annotations

import math
import warnings

import numpy as np

from mitsuspray.optics import cache as _cache
from mitsuspray.optics import mie
from mitsuspray.optics.cross_sections import cross_section_table
from mitsuspray.optics.inputs import OpticsError, optics_inputs, table_code_version
from mitsuspray.optics.per_droplet import distinct_optics
from mitsuspray.optics.phase import cell_average_table, mixture_phase, trapz, truncate
from mitsuspray.optics.table import OpticsTable

__all__ = ["build_optics", "light_edges", "build_from_snapshot", "auto_n_mu", "required_n_mu",
           "N_MU_MIN", "N_MU_MAX"]

#: bounds of ``[optics] n_mu``; ``"auto"`` never goes below the floor (the former fixed default)
N_MU_MIN, N_MU_MAX, N_MU_FLOOR = 101, 2_000_001, 100_001
#: first zero of J1: the first diffraction minimum of size parameter x lies at 3.8317 / x rad
J1_ZERO = 3.8317
#: mu cells across the first diffraction lobe when a recorded angle lies inside two lobes
#: (the count against DBI optical depth: validation/results/dbi_forward_peak.md)
PEAK_CELLS = 16
#: cells inside a truncation angle (the truncated top must not fall inside the last cell)
CONE_CELLS = 4
#: auto counts are rounded up to multiples of this (+1), so nearby snapshots share tables
N_MU_STEP = 50_000


def _one_minus_cos(theta_rad: float) -> float:
    return 2.0 * math.sin(0.5 * theta_rad) ** 2  # no cancellation at small angles


def required_n_mu(x_max: float, *, collection_half_angle_rad: float | None = None,
                  lens_half_angle_rad: float = 0.0, truncation_rad: float = 0.0) -> tuple[int, dict]:
    """Fewest phase-table cosines that resolve the forward peak where it is recorded.

    Parameters
    ----------
    x_max : float
        Size parameter of the largest droplet. [dimensionless]
    collection_half_angle_rad : float, optional
        DBI source cone ``theta_src`` seen from a droplet (None: no DBI). [rad]
    lens_half_angle_rad : float
        DBI lens acceptance half-angle ``theta_L``. [rad]
    truncation_rad : float
        Forward truncation angle (0: none). [rad]

    Returns
    -------
    (int, dict)
        The count (no floor, cap or rounding; :data:`N_MU_MIN` when nothing needs more) and
        why (JSON-friendly).

    Notes
    -----
    The uniform cells (``2 / (n_mu - 1)`` in mu) must resolve the forward peak's shape only
    where a recorded quantity depends on it: when the innermost angle at which the DBI
    acceptance changes (``|theta_src - theta_L|``) or the truncation angle lies within two
    first diffraction minima (``3.83 / x_max``) of forward, the first lobe gets
    :data:`PEAK_CELLS` cells; a truncation angle gets :data:`CONE_CELLS`. Elsewhere (side
    scatter, acceptance edges past the lobes, droplets whose peak is flat across the cone)
    the cell averages keep the peak's integral exact and the shape is not seen
    (validation/results/dbi_forward_peak.md).
    """
    theta_d = min(J1_ZERO / float(x_max), math.pi)
    need, why = N_MU_MIN, {"x_max": float(x_max), "first_minimum_deg": math.degrees(theta_d),
                           "limited_by": "nothing"}
    inner = []
    if collection_half_angle_rad is not None:
        inner.append(abs(collection_half_angle_rad - lens_half_angle_rad))
    if truncation_rad > 0:
        inner.append(truncation_rad)
        n = math.ceil(2.0 * CONE_CELLS / _one_minus_cos(truncation_rad)) + 1
        if n > need:
            need, why["limited_by"] = n, "truncation angle"
    if inner and min(inner) < 2.0 * theta_d:
        n = math.ceil(2.0 * PEAK_CELLS / _one_minus_cos(theta_d)) + 1
        if n > need:
            need, why["limited_by"] = n, "diffraction peak"
    why["needed"] = int(need)
    return int(need), why


def auto_n_mu(x_max: float, **angles) -> tuple[int, dict]:
    """Phase-table cosines for ``[optics] n_mu = "auto"``: :func:`required_n_mu` rounded up
    to ``k N_MU_STEP + 1``, at least ``N_MU_FLOOR`` (the former fixed default), at most
    ``N_MU_MAX`` (a warning past it). Keywords as :func:`required_n_mu`; returns (count, why).
    """
    need, why = required_n_mu(x_max, **angles)
    why["setting"] = "auto"
    n = math.ceil((need - 1) / N_MU_STEP) * N_MU_STEP + 1
    if n <= N_MU_FLOOR:
        n, why["limited_by"] = N_MU_FLOOR, "floor"
    if n > N_MU_MAX:
        warnings.warn(f"[optics] n_mu = 'auto': the {why['limited_by']} (x_max = {x_max:.4g}) "
                      f"needs {need} phase-table cosines, above the most, {N_MU_MAX}; using "
                      f"{N_MU_MAX}: the forward peak is under-resolved (DBI optical depth "
                      "biased high, validation/results/dbi_forward_peak.md)", stacklevel=3)
        n = N_MU_MAX
    return int(n), why


def light_edges(snap: dict, K: int, d_lo: float, d_hi: float) -> np.ndarray:
    """Class edges at equal shares of n C_sca over the distinct diameters (an edge between two
    neighbouring diameters, at their geometric mean); coinciding edges merge (fewer classes
    when single diameters carry more than 1/K of the light)."""
    d, light = snap["d"], snap["n"] * snap["c_sca"]
    cum = np.cumsum(light) / light.sum()
    cut = np.searchsorted(cum, np.arange(1, K) / K, side="left")  # first index at or past the share
    cut = np.unique(np.clip(cut, 0, d.size - 2))
    inner = np.sqrt(d[cut] * d[cut + 1])
    edges = np.concatenate([[d_lo * (1 - 1e-9)], inner, [d_hi * (1 + 1e-9)]])
    return np.unique(edges)


def build_from_snapshot(m, wl, nmed, snap, edges, J, M, ce_mode) -> "OpticsTable":
    """Size classes of a snapshot's own diameters (see the module docstring, 'Size classes').

    Per class: its distinct diameters with their droplet numbers, exactly, when there are at
    most ``J``; otherwise ``J`` groups holding equal shares of the class's n C_sca, each
    represented by its light-weighted median diameter carrying the group's n C_sca.
    Cross sections and g are exact averages over all the class's distinct diameters.
    """
    K = len(edges) - 1
    d, n, ce, cs, gg = snap["d"], snap["n"], snap["c_ext"], snap["c_sca"], snap["g"]
    kb = np.clip(np.searchsorted(edges, d, side="right") - 1, 0, K - 1)
    nodes_d, nodes_w, nodes_cs, exact = [], [], [], []
    c_ext, c_sca, g = np.empty(K), np.empty(K), np.empty(K)
    xs = cross_section_table(m, wl, nmed, float(edges[0]), float(edges[-1]))
    for k in range(K):
        sel = kb == k
        if not sel.any():  # an empty class: 8 log-spaced diameters, uniform (never deposited)
            dk = np.geomspace(edges[k], edges[k + 1], 17)[1::2]
            cek, csk = xs.lookup(dk)
            wk = np.ones(dk.size)
            gk = xs.g_at(dk)
            nodes_d.append(dk), nodes_w.append(wk), nodes_cs.append(csk), exact.append(False)
            c_ext[k], c_sca[k] = cek.mean(), csk.mean()
            g[k] = (csk * gk).sum() / csk.sum()
            continue
        dk, nk, cek, csk, gk = d[sel], n[sel], ce[sel], cs[sel], gg[sel]
        c_ext[k] = (nk * cek).sum() / nk.sum()
        c_sca[k] = (nk * csk).sum() / nk.sum()
        g[k] = (nk * csk * gk).sum() / (nk * csk).sum()
        if dk.size <= J:
            nodes_d.append(dk), nodes_w.append(nk), nodes_cs.append(csk), exact.append(True)
            continue
        light = nk * csk
        cum = np.cumsum(light)
        mid = (cum - 0.5 * light) / cum[-1]
        grp = np.minimum((mid * J).astype(np.intp), J - 1)  # non-decreasing along d
        start = np.flatnonzero(np.concatenate([[True], grp[1:] != grp[:-1]]))
        end = np.concatenate([start[1:], [grp.size]])
        before = np.concatenate([[0.0], cum])[start]
        g_light = cum[end - 1] - before
        # light-weighted median of each group: first diameter whose cumulative light reaches
        # half the group's
        r = np.clip(np.searchsorted(cum, before + 0.5 * g_light, side="left"), start, end - 1)
        nodes_d.append(dk[r]), nodes_cs.append(csk[r])
        nodes_w.append(g_light / csk[r])  # droplets of d_r carrying the group's light
        exact.append(False)
    Jm = max(len(a) for a in nodes_d)
    sub_d = np.empty((K, Jm))
    w = np.zeros((K, Jm))
    node_csca = np.empty((K, Jm))
    for k in range(K):
        L = len(nodes_d[k])
        sub_d[k, :L], sub_d[k, L:] = nodes_d[k], nodes_d[k][-1]
        node_csca[k, :L], node_csca[k, L:] = nodes_cs[k], nodes_cs[k][-1]
        w[k, :L] = nodes_w[k] / nodes_w[k].sum()
    node_w = w * node_csca
    mu = mie.symmetric_mu_grid(M)

    def phase_tables():
        phase = np.empty((K, M))
        norm_err = np.empty(K)
        for k in range(K):
            mu_f, mix = mixture_phase(m, wl, nmed, sub_d[k], node_w[k], fine=True)
            phase[k], integral = cell_average_table(mu_f, mix, mu)
            norm_err[k] = abs(1.0 - integral)
        return {"phase": phase, "norm_error": norm_err}

    pt = _cache.cached_arrays("optics-phase", {"m": m, "wavelength_m": wl, "n_medium": nmed,
                                               "sub_diameter_m": sub_d, "node_weight": node_w,
                                               "n_mu": M, "fine": True, "code": table_code_version()}, phase_tables)
    phase, norm_err = np.array(pt["phase"]), np.array(pt["norm_error"])
    centers = np.sqrt(edges[:-1] * edges[1:])
    g_table = np.array([2 * np.pi * trapz(mu * row, mu) for row in phase])
    zeros = np.zeros(K)
    for a in (edges, centers, sub_d, w, node_csca, c_ext, c_sca, g, mu, phase, norm_err, g_table, zeros):
        a.setflags(write=False)
    return OpticsTable(
        m=m, wavelength_m=wl, n_medium=nmed, edges_m=edges, diameter_m=centers,
        sub_diameter_m=sub_d, sub_weight=w, sub_c_sca=node_csca, c_ext=c_ext, c_sca=c_sca, g=g,
        mu=mu, phase=phase, phase_full=phase, truncation_deg=0.0, trunc_fraction=zeros,
        c_ext_eff=c_ext, c_sca_eff=c_sca, g_table=g_table, norm_error=norm_err,
        weighting="counts", xs=xs,
        info={"d_min_m": float(d[0]), "d_max_m": float(d[-1]), "class_edges": ce_mode,
              "distinct_diameters": [int((kb == k).sum()) for k in range(K)],
              "class_exact": [bool(v) for v in exact]})


def build_optics(source, diameters, n_bins: int | None = None, *, counts=None,
                 n_mu: int | None = None, sub_diameters: int | None = None,
                 truncation_deg: float | None = None, edges_m=None,
                 class_edges: str | None = None) -> OpticsTable:
    """Size classes, cross sections and phase tables for a snapshot's droplets.

    Parameters
    ----------
    source : SceneSpec or tuple
        Scene (relative index from :mod:`mitsuspray.optics.materials`, wavelength, and the defaults of
        ``n_bins``, ``n_mu``, ``sub_diameters``, truncation from its ``[grid]``/``[optics]``)
        or ``(m, wavelength_m [m], n_medium)``.
    diameters : array_like or ParcelCloud
        (N,) droplet diameters [m], or a ParcelCloud (then ``counts`` = its counts).
    n_bins : int, optional
        Number of classes (default ``scene.grid.n_size_bins``, or 8). A monodisperse input
        (``d_max / d_min < 1.0001``) gets one narrow class.
    counts : array_like, optional
        (N,) droplets per diameter for the within-class weights; None: uniform in log d.
    n_mu : int or "auto", optional
        Phase-table cosines (odd, 101..2000001) or ``"auto"`` (:func:`auto_n_mu` from the
        largest diameter and the scene's DBI angles and truncation); default
        ``scene.optics.n_mu`` or ``"auto"``.
    sub_diameters : int, optional
        Averaging diameters per class (default ``scene.optics.sub_diameters`` or 512).
    truncation_deg : float, optional
        Forward-peak truncation angle (0 or None: none). [degree]
    edges_m : array_like, optional
        Explicit (K+1,) ascending class edges instead of fitting them to ``diameters``. [m]
    class_edges : {"log", "light"}, optional
        Log-spaced over the range, or (with counts) edges at equal shares of the snapshot's
        ``n C_sca`` (module docstring). Default: the scene's ``[grid] size_class_edges`` or
        ``"log"``.

    Returns
    -------
    OpticsTable
        Classes with cross sections [m^2] and phase tables [sr^-1].

    Raises
    ------
    OpticsError
        No droplets, non-finite or non-positive diameters or counts, a size parameter outside
        the Mie core's range, or an out-of-range setting.
    """
    m, wl, nmed = optics_inputs(source)
    osp = getattr(source, "optics", None)
    gsp = getattr(source, "grid", None)
    origin = "diameters"
    if hasattr(diameters, "diameter") and hasattr(diameters, "count"):
        if counts is None:
            counts = diameters.count
        origin = f"{getattr(diameters, 'source', '<cloud>')}: field 'd' (diameter)"
        diameters = diameters.diameter
    d = np.asarray(diameters, dtype=float).ravel()
    if d.size == 0:
        raise OpticsError("diameters: no droplets (empty cloud); nothing to build optics for")
    if not np.isfinite(d).all() or (d <= 0).any():
        raise OpticsError("diameters must be finite and > 0")
    for dd in (float(d.min()), float(d.max())):  # name the data, not only the size parameter
        x = float(mie.size_parameter(dd, wl, nmed))
        if not mie.X_MIN <= x <= mie.X_MAX:
            raise OpticsError(
                f"{origin}: a droplet of {dd:g} m ({dd * 1e6:g} um) at wavelength {wl * 1e9:g} nm has "
                f"size parameter x = {x:.4g}, outside the supported [{mie.X_MIN:g}, {mie.X_MAX:g}] "
                "(diameters in um or mm read as m?)")
    if counts is not None:
        counts = np.asarray(counts, dtype=float).ravel()
        if counts.shape != d.shape:
            raise OpticsError(f"counts has {counts.size} values, diameters {d.size}")
        if not np.isfinite(counts).all() or (counts < 0).any():
            raise OpticsError("counts must be finite and >= 0")
    K = int(n_bins if n_bins is not None else (gsp.n_size_bins if gsp is not None else 8))
    n_mu = n_mu if n_mu is not None else (osp.n_mu if osp is not None else "auto")
    J = int(sub_diameters if sub_diameters is not None else (osp.sub_diameters if osp is not None else 512))
    tr = float(truncation_deg if truncation_deg is not None else
               (osp.forward_truncation_deg if osp is not None else 0.0))
    if K < 1 or K > 255:
        raise OpticsError(f"n_bins must be in 1..255, got {K}")
    if J < 1 or J > 1024:
        raise OpticsError(f"sub_diameters must be in 1..1024, got {J}")
    if not (0.0 <= tr < 90.0):
        raise OpticsError(f"truncation_deg must be in [0, 90), got {tr}")
    if isinstance(n_mu, str) and n_mu.strip().lower() == "auto":
        bl = getattr(source, "backlight", None)
        M, n_mu_why = auto_n_mu(
            float(mie.size_parameter(float(d.max()), wl, nmed)),
            collection_half_angle_rad=None if bl is None else bl.collection_half_angle_rad,
            lens_half_angle_rad=0.0 if bl is None else bl.lens_half_angle_rad,
            truncation_rad=math.radians(tr))
    elif isinstance(n_mu, bool) or not isinstance(n_mu, (int, float, np.integer)) \
            or not float(n_mu).is_integer():
        raise OpticsError(f"n_mu must be an integer in {N_MU_MIN}..{N_MU_MAX} or 'auto', got {n_mu!r}")
    else:
        M, n_mu_why = int(n_mu), {"setting": int(n_mu)}
    if M < N_MU_MIN or M > N_MU_MAX:
        raise OpticsError(f"n_mu must be in {N_MU_MIN}..{N_MU_MAX} or 'auto', got {M}")

    ce_mode = str(class_edges if class_edges is not None else
                  (getattr(gsp, "size_class_edges", "log") if gsp is not None else "log"))
    if ce_mode not in ("log", "light"):
        raise OpticsError(f"class_edges must be 'log' or 'light', got {ce_mode!r}")
    d_lo, d_hi = float(d.min()), float(d.max())
    snap = None
    if counts is not None:  # the snapshot's own distinct diameters and their droplet numbers
        uniq, inv = np.unique(d, return_inverse=True)
        n_u = np.bincount(inv.ravel(), weights=counts, minlength=uniq.size)
        if not (n_u > 0).any():
            raise OpticsError("counts are all zero: no droplets to build optics for")
        snap = distinct_optics(m, wl, nmed, uniq[n_u > 0], n_u[n_u > 0])
    if edges_m is not None:
        edges = np.asarray(edges_m, dtype=float).ravel()
        if edges.ndim != 1 or len(edges) < 2 or not (np.diff(edges) > 0).all() or edges[0] <= 0:
            raise OpticsError("edges_m must be ascending positive diameters (K+1 values)")
        if d_lo < edges[0] * (1 - 1e-9) or d_hi > edges[-1] * (1 + 1e-9):
            raise OpticsError(f"diameters {d_lo:.4g}..{d_hi:.4g} m outside edges_m "
                              f"{edges[0]:.4g}..{edges[-1]:.4g} m")
        K = len(edges) - 1
    else:
        if d_hi / d_lo < 1.0001:
            K = 1
            edges = np.array([d_lo / 1.00005, d_hi * 1.00005])
        elif ce_mode == "light" and snap is not None:
            edges = light_edges(snap, K, d_lo, d_hi)
            K = len(edges) - 1
        else:
            edges = np.geomspace(d_lo * (1 - 1e-9), d_hi * (1 + 1e-9), K + 1)
    if snap is not None:
        table = build_from_snapshot(m, wl, nmed, snap, edges, J, M, ce_mode)
        table.info["n_mu_rule"] = n_mu_why
        return truncate(table, tr) if tr > 0 else table
    log_e = np.log(edges)
    # Sub-diameters: midpoints (in log d) of J equal sub-intervals of each bin.
    width = np.diff(log_e)
    Jk = np.full(K, J, dtype=int)
    Jm = int(Jk.max())
    jj = np.minimum(np.arange(Jm)[None, :], (Jk - 1)[:, None])  # (K, Jm), padded with last
    valid = np.arange(Jm)[None, :] < Jk[:, None]
    sub_step = (width / Jk)[:, None]
    sub_lo = log_e[:-1, None] + jj * sub_step
    sub_d = np.exp(sub_lo + 0.5 * sub_step)
    if counts is not None:
        kb = np.clip(np.searchsorted(edges, d, side="right") - 1, 0, K - 1)
        js = np.clip(np.floor((np.log(d) - log_e[kb]) / (width[kb] / Jk[kb])).astype(int), 0, Jk[kb] - 1)
        w = np.bincount(kb * Jm + js, weights=counts, minlength=K * Jm).reshape(K, Jm)
        empty = w.sum(1) <= 0
        w[empty] = valid[empty].astype(float)
        weighting = "counts"
    else:
        w = valid.astype(float)
        weighting = "uniform-log-d"
    w = w / w.sum(1, keepdims=True)
    J = Jm

    xs = cross_section_table(m, wl, nmed, float(edges[0]), float(edges[-1]))
    # Cross sections averaged over each sub-interval (uniform in log d, 64 points on the fine
    # table): a few point samples would alias the extinction interference structure (period
    # ~ pi/(m-1) in x, i.e. several periods per bin for large drops).
    n_avg = 64
    t_avg = (np.arange(n_avg) + 0.5) / n_avg
    dd = np.exp(sub_lo[:, :, None] + sub_step[:, :, None] * t_avg[None, None, :])
    ce_f, cs_f = xs.lookup(dd.ravel())
    cext_sub = ce_f.reshape(K, J, n_avg).mean(2)
    csca_sub = cs_f.reshape(K, J, n_avg).mean(2)
    g_sub = (xs.g_at(dd.ravel()).reshape(K, J, n_avg) * cs_f.reshape(K, J, n_avg)).sum(2) / \
        cs_f.reshape(K, J, n_avg).sum(2)
    c_ext = (w * cext_sub).sum(1)
    c_sca = (w * csca_sub).sum(1)
    g = (w * csca_sub * g_sub).sum(1) / (w * csca_sub).sum(1)
    # The phase mixture is a quadrature of dC_sca/dOmega = C_sca p over the nodes, so it weights
    # each node's phase function with that node's own C_sca (resonances raise both together).
    node_csca = np.asarray(mie.efficiencies(m, mie.size_parameter(sub_d.ravel(), wl, nmed)).qsca,
                           float).reshape(K, J) * 0.25 * np.pi * sub_d**2
    ws = w * node_csca

    mu = mie.symmetric_mu_grid(M)
    node_w = np.where(valid, ws, 0.0)

    def phase_tables():
        phase = np.empty((K, M))
        norm_err = np.empty(K)
        for k in range(K):
            mu_f, mix = mixture_phase(m, wl, nmed, sub_d[k], node_w[k])
            phase[k], integral = cell_average_table(mu_f, mix, mu)
            norm_err[k] = abs(1.0 - integral)
        return {"phase": phase, "norm_error": norm_err}

    pt = _cache.cached_arrays("optics-phase", {"m": m, "wavelength_m": wl, "n_medium": nmed,
                                               "sub_diameter_m": sub_d, "node_weight": node_w,
                                               "n_mu": M, "code": table_code_version()}, phase_tables)
    phase, norm_err = np.array(pt["phase"]), np.array(pt["norm_error"])
    centers = np.sqrt(edges[:-1] * edges[1:])
    for a in (edges, centers, sub_d, w, node_csca, c_ext, c_sca, g, mu, phase, norm_err):
        a.setflags(write=False)
    g_table = np.array([2 * np.pi * trapz(mu * row, mu) for row in phase])
    g_table.setflags(write=False)
    zeros = np.zeros(K)
    zeros.setflags(write=False)
    table = OpticsTable(
        m=m, wavelength_m=wl, n_medium=nmed, edges_m=edges, diameter_m=centers,
        sub_diameter_m=sub_d, sub_weight=w, sub_c_sca=node_csca, c_ext=c_ext, c_sca=c_sca, g=g,
        mu=mu, phase=phase, phase_full=phase, truncation_deg=0.0, trunc_fraction=zeros,
        c_ext_eff=c_ext, c_sca_eff=c_sca, g_table=g_table, norm_error=norm_err,
        weighting=weighting, xs=xs, info={"d_min_m": d_lo, "d_max_m": d_hi, "n_mu_rule": n_mu_why})
    return truncate(table, tr) if tr > 0 else table
