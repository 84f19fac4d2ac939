"""Voxel size and the parcels' physical smoothing lengths (see :mod:`mitsuspray.medium`)."""

from __future__ import annotations

import math

import numpy as np

from mitsuspray import _lazy
from mitsuspray.parcels import median_spacing
from mitsuspray.medium.grid import grid_bytes_per_voxel, grid_dims, pad_voxels

spatial = _lazy.load("scipy.spatial")

__all__ = ["SMOOTHING_NEIGHBOURS", "SMOOTHING_CAP", "POISSON_MEDIAN_TO_CELL", "smoothing_lengths",
           "choose_voxel_size", "voxel_size_for"]


#: Neighbours of the local parcel-density estimate behind ``smoothing_length_mm = "local"``.
SMOOTHING_NEIGHBOURS = 8
#: Local smoothing lengths are capped at this multiple of their median (isolated parcels).
SMOOTHING_CAP = 4.0
#: Box width per median nearest-neighbour distance for points of uniform random (Poisson)
#: density n: the median distance r_m satisfies n (4 pi / 3) r_m^3 = ln 2, the cube holding
#: one point has edge n^(-1/3) = r_m (4 pi / (3 ln 2))^(1/3).
POISSON_MEDIAN_TO_CELL = (4.0 * math.pi / (3.0 * math.log(2.0))) ** (1.0 / 3.0)


def smoothing_lengths(q_scene: np.ndarray, mode="auto", *, k: int = SMOOTHING_NEIGHBOURS,
                      cap: float = SMOOTHING_CAP):
    """Physical width (m) of the box each parcel's droplets are spread over.

    Parameters
    ----------
    q_scene : (N, 3) parcel positions, m.
    mode : ``"local"``: per parcel, the edge of the cube that holds one parcel at the
        parcel density of its ``k`` nearest neighbours, ``l_i = r_k,i (4 pi / (3 k))^(1/3)``
        (``r_k,i`` the distance to the k-th neighbour; the k-nearest-neighbour density
        estimate ``n_i = k / (4/3 pi r_k,i^3)``, Loftsgaarden & Quesenberry, Ann. Math. Stat.
        36:1049, 1965), capped at ``cap`` times its median; ``"auto"``: one length for the
        cloud, ``POISSON_MEDIAN_TO_CELL`` times the median nearest-neighbour distance; a
        number: that length, m; ``"voxel"``: None (the kernel is one voxel wide).

    Returns
    -------
    (N,) float64 widths, m, or None for ``"voxel"``. Fewer than ``k + 1`` parcels fall back
    to ``"auto"`` (and a single parcel to a zero width, i.e. one voxel).
    """
    if isinstance(mode, str):
        mode = mode.lower()
        if mode == "voxel":
            return None
        if mode not in ("auto", "local"):
            raise ValueError(f"smoothing length must be 'auto', 'local', 'voxel' or a length in m, "
                             f"got {mode!r}")
    else:
        v = float(mode)
        if not (v >= 0 and math.isfinite(v)):
            raise ValueError(f"smoothing length must be >= 0 m, got {mode!r}")
        return np.full(len(q_scene), v)
    q = np.asarray(q_scene, float)
    n = len(q)
    if mode == "local" and n > k:
        dist, _ = spatial.cKDTree(q).query(q, k=k + 1, workers=-1)
        ell = dist[:, k] * (4.0 * math.pi / (3.0 * k)) ** (1.0 / 3.0)
        med = float(np.median(ell))
        return np.minimum(ell, cap * med) if med > 0 else ell
    s = median_spacing(q, exclude_coincident=True)
    return np.full(n, POISSON_MEDIAN_TO_CELL * s if np.isfinite(s) else 0.0)


def choose_voxel_size(q_scene: np.ndarray, pixel_size_m: float, n_classes: int, *,
                      max_voxels: int, memory_limit_bytes: int,
                      width_max_m: float = 0.0, resolve_m: float = 0.0) -> tuple[float, dict]:
    """Automatic voxel size for parcels at scene coordinates ``q_scene``.

    Parameters
    ----------
    q_scene : numpy.ndarray
        (N, 3) parcel positions in the scene frame. [m]
    pixel_size_m : float
        Object-plane pixel size of the camera. [m]
    n_classes : int
        Number of size classes (sets the bytes per voxel).
    max_voxels : int
        Most voxels of the grid.
    memory_limit_bytes : int
        Most bytes of the grid (:func:`grid_bytes_per_voxel` per voxel). [bytes]
    width_max_m : float, default 0.0
        Widest deposition box (:func:`smoothing_lengths`): the grid is padded by half of it. [m]
    resolve_m : float, default 0.0
        A kernel length to resolve where the pixels do (:func:`voxel_size_for`). [m]

    Returns
    -------
    h : float
        Voxel edge, ``clip(s_nn, pixel, 4 pixel)`` (at most ``max(2 pixel, resolve_m)``),
        coarsened until the grid respects the limits. [m]
    info : dict
        ``median_parcel_spacing_m`` [m], ``voxel_size_unlimited_m`` [m] and
        ``coarsened_by_limits``.
    """
    ext = q_scene.max(0) - q_scene.min(0)
    return voxel_size_for(ext, median_spacing(q_scene, exclude_coincident=True), pixel_size_m, n_classes,
                           max_voxels=max_voxels, memory_limit_bytes=memory_limit_bytes,
                           width_max_m=width_max_m, resolve_m=resolve_m)


def voxel_size_for(ext: np.ndarray, s_nn: float, pixel_size_m: float, n_classes: int, *,
                    max_voxels: int, memory_limit_bytes: int,
                    width_max_m: float = 0.0, resolve_m: float = 0.0) -> tuple[float, dict]:
    """The automatic voxel edge (:func:`choose_voxel_size`, whose parameters these are, with
    the cloud's extent ``ext`` (3,) [m] and median spacing ``s_nn`` [m] given).

    Parameters
    ----------
    ext : numpy.ndarray
        Extent of the parcels, (3,). [m]
    s_nn : float
        Median nearest-neighbour parcel spacing (NaN: none). [m]
    pixel_size_m : float
        Object-plane pixel size. [m]
    n_classes : int
        Number of size classes.
    max_voxels, memory_limit_bytes : int
        Grid limits (voxels, bytes).
    width_max_m : float, default 0.0
        Widest deposition box (padding). [m]
    resolve_m : float, default 0.0
        A length the grid should resolve where the pixels do (the ``"gaussian"`` kernel's
        sigma): the edge is at most ``max(2 pixel, resolve_m)``, so a smooth kernel is imaged
        smooth once pixels are finer than the parcel spacing (a box of ``s_nn`` voxels would
        show as squares). [m]

    Returns
    -------
    h : float
        Voxel edge. [m]
    info : dict
        ``median_parcel_spacing_m``, ``voxel_size_unlimited_m`` [m], ``coarsened_by_limits``.
    """
    h = pixel_size_m if not np.isfinite(s_nn) else float(np.clip(s_nn, pixel_size_m, 4 * pixel_size_m))
    if resolve_m > 0:
        h = min(h, max(2.0 * pixel_size_m, float(resolve_m)))
    h0 = h
    per = grid_bytes_per_voxel(n_classes)
    for _ in range(200):
        nv = int(np.prod(grid_dims(ext, h, pad_voxels(width_max_m, h))))
        over = max(nv / max_voxels, nv * per / memory_limit_bytes)
        if over <= 1.0:
            break
        h *= max(over ** (1.0 / 3.0), 1.01)
    return h, {"median_parcel_spacing_m": s_nn, "voxel_size_unlimited_m": h0,
               "coarsened_by_limits": bool(h > h0 * (1 + 1e-12))}
