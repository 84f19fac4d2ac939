"""Per-droplet cross sections for any source: an OpticsTable, a SceneSpec or ``(m, wavelength_m, n_medium)``."""

from __future__ import annotations

import numpy as np

from mitsuspray.optics.cross_sections import cross_section_table
from mitsuspray.optics.inputs import OpticsError, optics_inputs
from mitsuspray.optics.per_droplet import MAX_EXACT_DIAMETERS, DropletNodes, droplet_mie, droplet_mie_nodes, n_distinct
from mitsuspray.optics.table import OpticsTable

__all__ = ["droplet_scattering", "droplet_scattering_nodes", "DropletNodes", "parcel_cross_sections"]


def droplet_scattering(source, diameter_m, mu=None, polarization: float | None = None, *,
                       max_exact: int | None = None, exact: bool | None = None):
    """Exact per-droplet Mie cross sections and differential scattering cross sections.

    Parameters
    ----------
    source : OpticsTable, SceneSpec or tuple
        An optics table, a scene (relative index from :mod:`mitsuspray.optics.materials`, wavelength)
        or ``(m, wavelength_m [m], n_medium)``.
    diameter_m : array_like
        (N,) droplet diameters. [m]
    mu : array_like, optional
        (M,) cosines of the scattering angle at which to evaluate ``dC_sca/dOmega`` (None:
        none, the third value is an (N, 0) array). [dimensionless]
    polarization : float, optional
        Angle ``phi`` of the incident electric field to the scattering plane; None:
        unpolarised. [rad]
    max_exact : int, optional
        Most distinct diameters evaluated one by one (default :data:`MAX_EXACT_DIAMETERS`).
        Beyond, every quantity is interpolated linearly on ``max_exact`` sizes uniform in size
        parameter over the diameters' range rounded out to quarter decades (cached in this
        process, so later snapshots reuse it; cross sections: the fine log-d table of
        :func:`cross_section_table`); sums over many droplets stay accurate, single droplets
        on a narrow resonance ripple do not.
    exact : bool, optional
        Force exact Mie (True) or the tables (False) whatever the number of distinct diameters
        (None: by ``max_exact``), e.g. to decide once for a whole cloud processed in slices.

    Returns
    -------
    c_ext : numpy.ndarray
        (N,) extinction cross sections. [m^2]
    c_sca : numpy.ndarray
        (N,) scattering cross sections. [m^2]
    dcsca : numpy.ndarray
        (N, M) untruncated differential scattering cross section: the light a droplet sends
        into the direction ``mu`` per unit incident irradiance. [m^2 sr^-1]

    Notes
    -----
    Unpolarised ``dC_sca/dOmega = (|S1|^2 + |S2|^2) / (2 k^2)``; polarised (eq. (2) of the
    paper, [Wang] in :mod:`mitsuspray`) ``(|S1|^2 sin^2 phi + |S2|^2 cos^2 phi) / k^2``, with
    ``k = 2 pi n_medium / lambda`` (Bohren & Huffman [1]_, ch. 4).

    References
    ----------
    .. [1] C. F. Bohren and D. R. Huffman, *Absorption and Scattering of Light by Small
           Particles*, Wiley, New York, 1983.
    """
    m, wl, nmed = _resolve(source)
    return droplet_mie(m, wl, nmed, diameter_m, mu, polarization, max_exact=max_exact, exact=exact)


def _resolve(source):
    return (source.m, source.wavelength_m, source.n_medium) if isinstance(source, OpticsTable) \
        else optics_inputs(source)


def droplet_scattering_nodes(source, diameter_m, mu=None, polarization: float | None = None, *,
                             max_exact: int | None = None, exact: bool | None = None) -> DropletNodes:
    """:func:`droplet_scattering` as node values and per-droplet interpolation weights.

    ``dC_sca/dOmega`` of droplet i is ``(1 - w_i) dcs[j_i] + w_i dcs[k_i]`` over K nodes: the
    distinct diameters (exact Mie; ``j_i = k_i``, ``w_i = 0``) or the table's sizes uniform in
    size parameter (linear in size parameter between the two about the droplet), exactly the
    values :func:`droplet_scattering` returns, which expands them. Any linear map of
    ``dC_sca/dOmega`` (band averages, angular integrals) can so be applied once per node and
    interpolated to the droplets (:meth:`DropletNodes.at_droplets`): K x M work instead of
    N x M. The cross sections are per droplet, as in :func:`droplet_scattering`.

    Parameters
    ----------
    source : OpticsTable, SceneSpec or tuple
        As :func:`droplet_scattering`.
    diameter_m : array_like
        (N,) droplet diameters. [m]
    mu : array_like, optional
        (M,) cosines of the scattering angle (None: none). [dimensionless]
    polarization : float, optional
        As :func:`droplet_scattering` (None: unpolarised). [rad]
    max_exact : int, optional
        As :func:`droplet_scattering`: most distinct diameters evaluated one by one, else the
        table's number of sizes.
    exact : bool, optional
        As :func:`droplet_scattering`: force exact Mie (True) or the tables (False).

    Returns
    -------
    DropletNodes
        Per-droplet ``c_ext``, ``c_sca`` [m^2]; the nodes' diameters [m] and ``dcs`` (K, M)
        [m^2 sr^-1]; each droplet's two nodes and the second's weight.
    """
    m, wl, nmed = _resolve(source)
    return droplet_mie_nodes(m, wl, nmed, diameter_m, mu, polarization, max_exact=max_exact, exact=exact)


def parcel_cross_sections(table_or_scene, diameter_m, *, truncated: bool = True):
    """Exact per-droplet cross sections for each parcel's diameter.

    Parameters
    ----------
    table_or_scene : OpticsTable, SceneSpec or tuple
        An optics table (its fine table and, if ``truncated``, its forward-peak truncation), or
        a scene or ``(m, wavelength_m [m], n_medium)`` (a fine table over the diameters' range
        is built, no truncation).
    diameter_m : array_like
        Droplet diameters. [m]
    truncated : bool, default True
        Apply the table's forward-peak truncation.

    Returns
    -------
    c_ext : numpy.ndarray
        Extinction cross sections; shape of ``diameter_m``. [m^2]
    c_sca : numpy.ndarray
        Scattering cross sections; shape of ``diameter_m``. [m^2]
    """
    d = np.asarray(diameter_m, dtype=float)
    if isinstance(table_or_scene, OpticsTable):
        return table_or_scene.parcel_cross_sections(d, truncated=truncated)
    m, wl, nmed = optics_inputs(table_or_scene)
    if d.size == 0:
        return np.zeros(d.shape), np.zeros(d.shape)
    if not np.isfinite(d).all() or (d <= 0).any():
        raise OpticsError("diameter_m must be finite and > 0")
    if n_distinct(d) <= MAX_EXACT_DIAMETERS:
        c_ext, c_sca, _ = droplet_scattering((m, wl, nmed), d)
        return c_ext.reshape(d.shape), c_sca.reshape(d.shape)
    xs = cross_section_table(m, wl, nmed, float(d.min()), float(d.max()))
    return xs.lookup(d)
