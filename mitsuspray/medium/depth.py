"""Point lookups and optical depths through a voxel grid (see :mod:`mitsuspray.medium`)."""

from __future__ import annotations

import numpy as np

from mitsuspray.medium.grid import VoxelGrid
from mitsuspray.medium.weights import linear_weights

__all__ = ["lookup", "optical_depth_to_sheet_entry", "optical_depth_to_camera", "optical_depth_along"]


def lookup(grid: VoxelGrid, points_world, field: str = "sigma_t",
           interpolation: str = "linear") -> np.ndarray:
    """Value of a grid field at world points.

    Parameters
    ----------
    grid : VoxelGrid
        The grid.
    points_world : array_like
        (..., 3) world points. [m]
    field : str, default "sigma_t"
        ``"sigma_t"``, ``"sigma_s"`` [m^-1], ``"albedo"`` [dimensionless] or ``"class:k"``
        (sigma_s of class k, [m^-1]).
    interpolation : {"linear", "nearest"}, default "linear"
        Trilinear between voxel centres (clamped at the border, like Mitsuba's
        ``gridvolume``), or the containing voxel.

    Returns
    -------
    numpy.ndarray
        (...,) values in the field's unit; points outside the grid get 0 (albedo too).
    """
    if field == "sigma_t":
        data = grid.sigma_t
    elif field == "sigma_s":
        data = grid.sigma_s
    elif field == "albedo":
        data = grid.albedo
    elif field.startswith("class:"):
        data = grid.sigma_s_by_class[int(field.split(":", 1)[1])]
    else:
        raise ValueError(f"unknown field {field!r}")
    u = grid.to_index(points_world).reshape(-1, 3)
    dims = np.array(grid.resolution)
    inside = ((u >= 0) & (u <= dims)).all(1)
    out = np.zeros(len(u))
    if interpolation == "nearest":
        i = np.clip(np.floor(u).astype(np.int64), 0, dims - 1)
        out = data[i[:, 2], i[:, 1], i[:, 0]].astype(np.float64)
    elif interpolation == "linear":
        i0, i1, f = linear_weights(u, dims)
        out = np.zeros(len(u))
        for zsel, wz in ((i0[:, 2], 1 - f[:, 2]), (i1[:, 2], f[:, 2])):
            for ysel, wy in ((i0[:, 1], 1 - f[:, 1]), (i1[:, 1], f[:, 1])):
                for xsel, wx in ((i0[:, 0], 1 - f[:, 0]), (i1[:, 0], f[:, 0])):
                    out += wz * wy * wx * data[zsel, ysel, xsel]
    else:
        raise ValueError(f"interpolation must be 'linear' or 'nearest', got {interpolation!r}")
    out = np.where(inside, out, 0.0)
    return out.reshape(np.shape(points_world)[:-1])


def _column_weights(u_t: np.ndarray, n: int, interpolation: str):
    """Indices and weights of the 1 (nearest) or 2 (linear, clamped) columns along one
    transverse axis for continuous coordinate ``u_t``."""
    if interpolation == "nearest":
        i = np.clip(np.floor(u_t).astype(np.int64), 0, n - 1)
        return [(i, np.ones_like(u_t))]
    i0, i1, f = linear_weights(u_t, n)
    return [(i0, 1.0 - f), (i1, f)]


def optical_depth_to_sheet_entry(grid: VoxelGrid, points_world,
                                 interpolation: str = "linear") -> np.ndarray:
    """Optical depth from where the light sheet enters the grid to each point.

    Parameters
    ----------
    grid : VoxelGrid
        The grid.
    points_world : array_like
        (..., 3) world points. [m]
    interpolation : {"linear", "nearest"}, default "linear"
        Bilinear across the ray between voxel columns (clamped), or the nearest column.

    Returns
    -------
    numpy.ndarray
        (...,) float64 optical depth along ``e_sheet`` from the grid's ``-e_sheet`` face.
        Points before the grid get 0, points past it the full column; points outside the
        grid's cross-section get 0. [dimensionless]

    Notes
    -----
    ``tau = integral sigma_t ds``, a cumulative sum along grid x, exact for the voxel field
    taken as piecewise constant along the ray.
    """
    pts = np.asarray(points_world, dtype=float)
    u = grid.to_index(pts).reshape(-1, 3)
    nx, ny, nz = grid.resolution
    cum = grid.cum_x()
    sig = grid.sigma_t
    h = grid.voxel_size_m
    inside_t = (u[:, 1] >= 0) & (u[:, 1] <= ny) & (u[:, 2] >= 0) & (u[:, 2] <= nz)
    ux = np.clip(u[:, 0], 0.0, float(nx))
    ix = np.minimum(np.floor(ux).astype(np.int64), nx - 1)
    fx = ux - ix
    tau = np.zeros(len(u))
    for iy, wy in _column_weights(u[:, 1], ny, interpolation):
        for iz, wz in _column_weights(u[:, 2], nz, interpolation):
            col = cum[iz, iy, ix] + fx * h * sig[iz, iy, ix]
            tau += wy * wz * col
    return np.where(inside_t, tau, 0.0).reshape(pts.shape[:-1])


def optical_depth_to_camera(grid: VoxelGrid, points_world, geometry=None,
                            interpolation: str = "linear", step_fraction: float = 0.25) -> np.ndarray:
    """Optical depth from each world point to the camera (out of the grid).

    Parameters
    ----------
    grid : VoxelGrid
        The grid.
    points_world : array_like
        (..., 3) world points. [m]
    geometry : mitsuspray.scene.SceneGeometry, optional
        The camera; None: telecentric at 90 deg (along grid +z).
    interpolation : {"linear", "nearest"}, default "linear"
        Bilinear across the ray between voxel columns (clamped), or the nearest column.
    step_fraction : float, default 0.25
        Ray-marching step for other cameras. [voxels]

    Returns
    -------
    numpy.ndarray
        (...,) float64 optical depth. [dimensionless]

    Notes
    -----
    For a telecentric camera at 90 deg this is a cumulative sum along the grid's z axis
    (``+e_normal``). Otherwise the ray toward the camera (``camera_dir``, or toward the pinhole
    for a perspective camera) is marched (:func:`optical_depth_along`).
    """
    pts = np.asarray(points_world, dtype=float)
    if geometry is not None and not (geometry.projection == "telecentric"
                                     and np.allclose(geometry.camera_dir, _grid_axis(grid, 2),
                                                     atol=1e-12)):
        flat = pts.reshape(-1, 3)
        if geometry.projection == "telecentric":
            d = np.broadcast_to(geometry.camera_dir, flat.shape)
        else:
            d = geometry.camera_position - flat
            d = d / np.linalg.norm(d, axis=1, keepdims=True)
        return optical_depth_along(grid, flat, d, step_fraction=step_fraction,
                                   interpolation=interpolation).reshape(pts.shape[:-1])
    u = grid.to_index(pts).reshape(-1, 3)
    nx, ny, nz = grid.resolution
    cum = grid.cum_z_from_top()
    sig = grid.sigma_t
    h = grid.voxel_size_m
    inside_t = (u[:, 0] >= 0) & (u[:, 0] <= nx) & (u[:, 1] >= 0) & (u[:, 1] <= ny)
    uz = np.clip(u[:, 2], 0.0, float(nz))
    iz = np.minimum(np.floor(uz).astype(np.int64), nz - 1)
    rem = (iz + 1) - uz  # fraction of voxel iz still to cross
    tau = np.zeros(len(u))
    for ix, wx in _column_weights(u[:, 0], nx, interpolation):
        for iy, wy in _column_weights(u[:, 1], ny, interpolation):
            col = cum[iz + 1, iy, ix] + rem * h * sig[iz, iy, ix]
            tau += wx * wy * col
    return np.where(inside_t, tau, 0.0).reshape(pts.shape[:-1])


def _grid_axis(grid: VoxelGrid, k: int) -> np.ndarray:
    return grid.rotation[k]


def optical_depth_along(grid: VoxelGrid, points_world, directions, *,
                        step_fraction: float = 0.25, interpolation: str = "linear",
                        chunk: int = 65536) -> np.ndarray:
    """Optical depth from each point along its direction until it leaves the grid.

    Parameters
    ----------
    grid : VoxelGrid
        The grid.
    points_world : array_like
        (..., 3) world points. [m]
    directions : array_like
        (..., 3) unit directions (world). [dimensionless]
    step_fraction : float, default 0.25
        Step of the midpoint rule. [voxels]
    interpolation : {"linear", "nearest"}, default "linear"
        Lookups as :func:`lookup`.
    chunk : int, default 65536
        Points marched at once (bounds the temporaries).

    Returns
    -------
    numpy.ndarray
        (...,) float64 optical depth; error O(step^2). [dimensionless]
    """
    pts = np.asarray(points_world, dtype=float).reshape(-1, 3)
    dirs = np.broadcast_to(np.asarray(directions, dtype=float), pts.shape).reshape(-1, 3)
    # Ray-box intersection in scene coordinates.
    q = grid.to_scene(pts)
    dq = dirs @ grid.rotation.T
    lo, hi = grid.lower, grid.upper
    with np.errstate(divide="ignore", invalid="ignore"):
        t1 = (lo - q) / dq
        t2 = (hi - q) / dq
    tmin = np.where(np.isfinite(t1), np.minimum(t1, t2), -np.inf)
    tmax = np.where(np.isfinite(t1), np.maximum(t1, t2), np.inf)
    inside_slab = (q >= lo) & (q <= hi)
    tmin = np.where(dq == 0, np.where(inside_slab, -np.inf, np.inf), tmin)
    tmax = np.where(dq == 0, np.where(inside_slab, np.inf, -np.inf), tmax)
    t_enter = np.maximum(tmin.max(1), 0.0)
    t_exit = tmax.min(1)
    length = np.maximum(t_exit - t_enter, 0.0)
    step = step_fraction * grid.voxel_size_m
    tau = np.zeros(len(pts))
    n_steps = np.ceil(length / step).astype(np.int64)
    for s in range(0, len(pts), chunk):
        e = min(s + chunk, len(pts))
        ns = n_steps[s:e]
        if ns.max(initial=0) == 0:
            continue
        dt = np.where(ns > 0, length[s:e] / np.maximum(ns, 1), 0.0)
        acc = np.zeros(e - s)
        for j in range(int(ns.max())):
            active = ns > j
            t = t_enter[s:e] + (j + 0.5) * dt
            p = pts[s:e] + t[:, None] * dirs[s:e]
            val = lookup(grid, p, "sigma_t", interpolation)
            acc += np.where(active, val * dt, 0.0)
        tau[s:e] = acc
    return tau
