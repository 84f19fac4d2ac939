"""The exact single-scattering coefficient on the sheet slab: :func:`single_scattering_grid`."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np

from mitsuspray.optics import MAX_EXACT_DIAMETERS, OpticsTable, droplet_scattering
from mitsuspray.medium import weights
from mitsuspray.medium.grid import GridTooLargeError, VoxelGrid
from mitsuspray.medium.weights import deposit_weights, slice_for

__all__ = ["single_scattering_grid", "slab_layers"]


def slab_layers(grid: VoxelGrid, beta_slab_m=None) -> tuple[int, int]:
    """The z layers ``[k0, k1)`` of ``grid`` that overlap the scene-frame ``e_normal`` range
    ``beta_slab_m`` (m; None: every layer), where :func:`single_scattering_grid` stores beta."""
    nz = grid.shape[0]
    if beta_slab_m is None:
        return 0, nz
    h, lower_n = float(grid.voxel_size_m), float(np.asarray(grid.lower)[2])
    s_lo, s_hi = (float(v) for v in beta_slab_m)
    k0 = int(np.clip(math.floor((s_lo - lower_n) / h), 0, nz))
    return k0, int(np.clip(math.ceil((s_hi - lower_n) / h), k0, nz))


def single_scattering_grid(cloud, grid: VoxelGrid, geometry, beta_mu, beta_slab_m=None,
                           polarization: float | None = None, *,
                           memory_limit_bytes: int | None = None) -> VoxelGrid:
    """``grid`` with the exact single-scattering coefficient of ``cloud`` added.

    Parameters
    ----------
    cloud : ParcelCloud
        The parcels the grid was built from.
    grid : VoxelGrid
        Its grid (from :func:`voxelize`).
    geometry : mitsuspray.scene.SceneGeometry
        The placed scene (Mie inputs and the memory limit).
    beta_mu : array_like
        (P,) ascending cosines of the scattering angle. [dimensionless]
    beta_slab_m : (float, float), optional
        Scene-frame ``e_normal`` range of the slab where beta is needed (the light sheet);
        None: the whole grid. [m]
    polarization : float, optional
        Angle of the sheet's electric field to the scattering plane (None: unpolarised).
        [rad]
    memory_limit_bytes : int, optional
        Limit for the grid plus beta (default the scene's ``[grid]``). [bytes]

    Returns
    -------
    VoxelGrid
        A copy with ``beta`` (P, nk, ny, nx) float32 [m^-1 sr^-1], ``beta_mu``, ``beta_k0``
        and ``beta_polarization``.

    Raises
    ------
    GridTooLargeError
        Beta would not fit (names ``grid.memory_limit_MB``; raised before allocating).
    ValueError
        Bad cosines.

    Notes
    -----
    ``beta(mu_p) = sum n dC_sca/dOmega(mu_p) / V`` with each parcel's own diameter
    (:func:`mitsuspray.optics.droplet_scattering`, untruncated), deposited with the grid's
    kernel and placement, for the z layers overlapping ``beta_slab_m``.
    """
    mu = np.atleast_1d(np.asarray(beta_mu, dtype=float)).ravel()
    if mu.size == 0 or not np.isfinite(mu).all() or np.abs(mu).max() > 1 or (np.diff(mu) <= 0).any():
        raise ValueError("beta_mu must be ascending cosines in [-1, 1]")
    nz, ny, nx = grid.shape
    h = grid.voxel_size_m
    lower = grid.lower
    k0, k1 = slab_layers(grid, beta_slab_m)
    P, n_slab = mu.size, (k1 - k0) * ny * nx
    if n_slab == 0:
        return grid
    mem = int(memory_limit_bytes if memory_limit_bytes is not None else
              geometry.scene.grid.memory_limit_bytes)
    need = P * n_slab * (4 + 8)  # float32 result + float64 accumulation
    if grid.nbytes + need > mem:
        src = getattr(cloud, "source", "<cloud>")
        raise GridTooLargeError(
            f"{src}: the single-scattering grid ({P} scattering angles x {n_slab} voxels of the "
            f"sheet slab, {need / 2**20:.0f} MiB) and the voxel grid ({grid.nbytes / 2**20:.0f} MiB) "
            f"exceed grid.memory_limit_MB = {mem / 2**20:.0f}; use a larger grid.voxel_size_mm "
            "or a smaller camera acceptance angle")
    optics = grid.optics
    src_mie = optics if isinstance(optics, OpticsTable) else geometry.scene
    exact = int(np.unique(cloud.diameter).size) <= MAX_EXACT_DIAMETERS
    dims = np.array([nx, ny, nz], dtype=np.int64)
    acc = np.zeros((P, n_slab))
    kw = getattr(grid, "kernel_width_m", None)
    half_all = None if kw is None else np.asarray(kw, float) / (2.0 * h)
    S = slice_for(half_all, int(weights.DEPOSIT_SLICE), grid.kernel)
    for a in range(0, len(cloud), S):
        sl = slice(a, a + S)
        q = geometry.to_scene(cloud.position[sl])
        ci, cw = deposit_weights((q - lower) / h, dims, grid.kernel,
                          None if half_all is None else half_all[sl])
        kz = ci // (nx * ny)
        ok = (kz >= k0) & (kz < k1) & (cw > 0)
        touch = ok.any(1)
        if not touch.any():
            continue
        _, _, dcs = droplet_scattering(src_mie, cloud.diameter[sl][touch], mu, polarization, exact=exact)
        w = cw[touch] * cloud.count[sl][touch][:, None]
        okt = ok[touch]
        fb = (ci[touch] - k0 * nx * ny)[okt]
        for p in range(P):
            acc[p] += np.bincount(fb, weights=(w * dcs[:, p:p + 1])[okt], minlength=n_slab)
    beta = (acc * (1.0 / h**3)).astype(np.float32).reshape(P, k1 - k0, ny, nx)
    del acc
    mu = mu.copy()
    for v in (beta, mu):
        v.setflags(write=False)
    return replace(grid, beta=beta, beta_mu=mu, beta_k0=k0, derived={},
                   beta_polarization=None if polarization is None else float(polarization))
