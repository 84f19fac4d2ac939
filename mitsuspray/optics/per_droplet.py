"""Exact per-droplet Mie: cross sections and differential cross sections, polarised or not.

Per distinct diameter up to :data:`MAX_EXACT_DIAMETERS` of them, tables in size parameter
beyond. :mod:`mitsuspray.optics.droplet` is the public entry point.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from mitsuspray.optics import cache as _cache
from mitsuspray.optics import mie
from mitsuspray.optics.cross_sections import cross_section_table
from mitsuspray.optics.inputs import OpticsError, table_code_version

__all__ = ["MAX_EXACT_DIAMETERS", "n_distinct", "distinct_optics", "DropletNodes", "droplet_mie_nodes",
           "droplet_mie", "dcs_table"]


#: Most distinct diameters that :func:`droplet_scattering` (and so per-parcel cross sections)
#: evaluates with exact Mie; above it, tables (see :func:`droplet_scattering`). The cost per
#: diameter is in validation/results/docstring_measurements.md.
MAX_EXACT_DIAMETERS = 1 << 17


def n_distinct(d: np.ndarray) -> int:
    return int(np.unique(np.asarray(d, float).ravel()).size)


def distinct_optics(m, wl: float, nmed: float, d: np.ndarray, n: np.ndarray) -> dict:
    """Exact Mie (C_ext, C_sca, g) at a snapshot's distinct diameters ``d`` (ascending) with
    droplet numbers ``n`` (the fine table beyond MAX_EXACT_DIAMETERS of them)."""
    if d.size <= MAX_EXACT_DIAMETERS:
        e = mie.efficiencies(m, np.atleast_1d(mie.size_parameter(d, wl, nmed)))
        area = 0.25 * np.pi * d * d
        ce, cs, g = np.asarray(e.qext) * area, np.asarray(e.qsca) * area, np.asarray(e.g, float)
        if d.size >= 64:  # later per-parcel lookups of these diameters read them
            _XS_MEMO.clear()
            _XS_MEMO[(complex(m), float(wl), float(nmed))] = (d.copy(), ce.copy(), cs.copy())
    else:
        xs = cross_section_table(m, wl, nmed, float(d[0]), float(d[-1]))
        ce, cs = xs.lookup(d)
        g = xs.g_at(d)
    return {"d": d, "n": n, "c_ext": ce, "c_sca": cs, "g": g}


@dataclass(frozen=True, eq=False)
class DropletNodes:
    """Per-droplet Mie as values at nodes and each droplet's linear interpolation between two.

    Attributes
    ----------
    c_ext, c_sca : numpy.ndarray
        (N,) each droplet's extinction and scattering cross sections. [m^2]
    node_diameter_m : numpy.ndarray
        (K,) the nodes: the distinct diameters (exact) or the table's sizes uniform in size
        parameter. [m]
    dcs : numpy.ndarray
        (K, M) dC_sca/dOmega at the nodes and the cosines ``mu``. [m^2 sr^-1]
    index : numpy.ndarray
        (N, 2) int64 the two nodes of each droplet (equal when exact).
    weight : numpy.ndarray
        (N,) the second node's weight, the first's is ``1 - weight`` (0 when exact).
        [dimensionless]
    exact : bool
        Nodes are the droplets' own distinct diameters (True) or a table in size parameter.
    """

    c_ext: np.ndarray
    c_sca: np.ndarray
    node_diameter_m: np.ndarray
    dcs: np.ndarray
    index: np.ndarray
    weight: np.ndarray
    exact: bool

    def at_droplets(self, values, select=None) -> np.ndarray:
        """Node values at the droplets: ``values[index[:, 0]] + weight (values[index[:, 1]] - values[index[:, 0]])``.

        Parameters
        ----------
        values : array_like
            (K, ...) a quantity at the nodes, linear in dC_sca/dOmega (``dcs`` or any linear map
            of it). [any]
        select : slice or array_like, optional
            The droplets wanted (default all).

        Returns
        -------
        numpy.ndarray
            (n, ...) the quantity at the selected droplets. [as ``values``]
        """
        v = np.asarray(values)
        idx = self.index if select is None else self.index[select]
        out = v[idx[:, 0]]
        if self.exact:
            return out
        w = (self.weight if select is None else self.weight[select]).reshape((-1,) + (1,) * (v.ndim - 1))
        step = v[idx[:, 1]]
        step -= out
        step *= w
        out += step
        return out


def droplet_mie_nodes(m, wl: float, nmed: float, diameter_m, mu=None, polarization: float | None = None, *,
                      max_exact: int | None = None, exact: bool | None = None) -> DropletNodes:
    """:func:`mitsuspray.optics.droplet_scattering_nodes` for a resolved ``(m, wl, nmed)``:
    relative index, vacuum wavelength (m), ambient index."""
    d = np.asarray(diameter_m, dtype=float).ravel()
    mu = np.zeros(0) if mu is None else np.atleast_1d(np.asarray(mu, dtype=float)).ravel()
    if d.size == 0:
        z = np.zeros(0)
        return DropletNodes(z, z, z, np.zeros((0, mu.size)), np.zeros((0, 2), np.int64), z, True)
    if not np.isfinite(d).all() or (d <= 0).any():
        raise OpticsError("diameter_m must be finite and > 0")
    if mu.size and (not np.isfinite(mu).all() or np.abs(mu).max() > 1.0):
        raise OpticsError("mu (cosine of the scattering angle) must lie in [-1, 1]")
    if polarization is not None and not math.isfinite(float(polarization)):
        raise OpticsError(f"polarization angle must be finite (rad), got {polarization!r}")
    limit = int(MAX_EXACT_DIAMETERS if max_exact is None else max_exact)
    uniq, inv = np.unique(d, return_inverse=True)
    inv = inv.ravel().astype(np.int64)
    # tables in x over a quarter-decade range (reused across snapshots)
    if (uniq.size > limit) if exact is None else not exact:
        lo = 10 ** (math.floor(math.log10(uniq[0]) * 4) / 4)
        hi = 10 ** (math.ceil(math.log10(uniq[-1]) * 4) / 4)
        pol = None if polarization is None else float(polarization)
        x_t, dcs_t = dcs_table(complex(m), float(wl), float(nmed), tuple(float(v) for v in mu),
                                pol, lo, hi, max(limit, 2))
        xs = cross_section_table(m, wl, nmed, float(uniq[0]), float(uniq[-1]))
        c_ext, c_sca = xs.lookup(d)
        # linear in x between the two table sizes about each droplet, clamped at the ends (np.interp)
        x = np.atleast_1d(np.asarray(mie.size_parameter(d, wl, nmed), float))
        j = np.clip(np.searchsorted(x_t, x, side="right") - 1, 0, x_t.size - 2)
        f = np.clip((x - x_t[j]) / (x_t[j + 1] - x_t[j]), 0.0, 1.0)
        return DropletNodes(c_ext, c_sca, x_t * wl / (np.pi * nmed), dcs_t,
                            np.stack([j, j + 1], axis=1).astype(np.int64), f, False)
    c_ext, c_sca, dcs = _exact_scattering(m, wl, nmed, uniq, mu, polarization)
    return DropletNodes(c_ext[inv], c_sca[inv], uniq, dcs, np.stack([inv, inv], axis=1), np.zeros(d.size), True)


def droplet_mie(m, wl: float, nmed: float, diameter_m, mu=None, polarization: float | None = None, *,
                max_exact: int | None = None, exact: bool | None = None):
    """:func:`mitsuspray.optics.droplet_scattering` for a resolved ``(m, wl, nmed)``: relative
    index, vacuum wavelength (m), ambient index."""
    nodes = droplet_mie_nodes(m, wl, nmed, diameter_m, mu, polarization, max_exact=max_exact, exact=exact)
    return nodes.c_ext, nodes.c_sca, nodes.at_droplets(nodes.dcs)


@lru_cache(maxsize=8)
def dcs_table(m, wl, nmed, mu, pol, d_lo, d_hi, n):
    """dC_sca/dOmega (n, len(mu)), m^2/sr, on n sizes uniform in x over [d_lo, d_hi]; cached
    in this process and on disk (namespace ``mie-dcs``)."""
    x = np.linspace(float(mie.size_parameter(d_lo, wl, nmed)), float(mie.size_parameter(d_hi, wl, nmed)), n)

    def compute():
        d = x * wl / (np.pi * nmed)
        return {"dcs": _exact_scattering(m, wl, nmed, d, np.asarray(mu, float), pol)[2]}

    a = _cache.cached_arrays("mie-dcs", {"m": complex(m), "wavelength_m": wl, "n_medium": nmed,
                                         "mu": list(mu), "polarization": pol, "d_lo": d_lo,
                                         "d_hi": d_hi, "n": n, "code": table_code_version()}, compute)
    dcs = np.array(a["dcs"])
    for v in (x, dcs):
        v.setflags(write=False)
    return x, dcs


#: The last set of exact cross sections computed per (m, wavelength, n_medium): (ascending
#: diameters, C_ext, C_sca). build_optics evaluates a snapshot's distinct diameters once; the
#: voxel deposit then reads them instead of calling Mie again for every slice.
_XS_MEMO: dict = {}


def _exact_scattering(m, wl, nmed, d, mu, polarization):
    """Exact Mie (C_ext, C_sca, dC_sca/dOmega at mu) at each diameter ``d`` (1-D, distinct)."""
    key = (complex(m), float(wl), float(nmed))
    if not mu.size:
        memo = _XS_MEMO.get(key)
        if memo is not None and d.size:
            dm, cem, csm = memo
            j = np.clip(np.searchsorted(dm, d), 0, dm.size - 1)
            if np.array_equal(dm[j], d):
                return cem[j], csm[j], np.zeros((d.size, 0))
    k2 = (2.0 * np.pi * nmed / wl) ** 2
    x_eval = np.atleast_1d(np.asarray(mie.size_parameter(d, wl, nmed), float))
    mu_eval = mu if mu.size else np.zeros(1)
    # Chunks bound the (sizes x cosines) complex temporaries.
    chunk = max(1, (1 << 22) // max(mu_eval.size, 1))
    n_x = x_eval.size
    qe, qs = np.empty(n_x), np.empty(n_x)
    dcs = np.empty((n_x, mu.size))
    if polarization is not None:
        s2p, c2p = math.sin(float(polarization)) ** 2, math.cos(float(polarization)) ** 2
    if not mu.size:  # efficiencies alone (half the cost of the amplitudes)
        e = mie.efficiencies(m, x_eval)
        qe[:], qs[:] = e.qext, e.qsca
        chunk = n_x
    for a in range(0, n_x if mu.size else 0, chunk):
        t = mie.scattering_table(m, x_eval[a:a + chunk], mu_eval)
        qe[a:a + chunk], qs[a:a + chunk] = t.qext, t.qsca
        if mu.size:
            i1, i2 = np.abs(t.s1) ** 2, np.abs(t.s2) ** 2
            dcs[a:a + chunk] = (0.5 * (i1 + i2) if polarization is None else s2p * i1 + c2p * i2) / k2
    area = 0.25 * np.pi * d * d
    ce, cs = qe * area, qs * area
    if not mu.size and d.size >= 64:
        o = np.argsort(d)
        _XS_MEMO.clear()  # one snapshot at a time: bounded memory
        _XS_MEMO[key] = (d[o].copy(), ce[o].copy(), cs[o].copy())
    return ce, cs, dcs
