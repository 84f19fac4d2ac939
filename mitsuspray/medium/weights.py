"""Deposition and interpolation weights on the voxel grid (see :mod:`mitsuspray.medium`)."""

from __future__ import annotations

import math

import numpy as np

from mitsuspray import _lazy

special = _lazy.load("scipy.special")

__all__ = ["linear_weights", "box_weights", "deposit_weights", "DEPOSIT_SLICE", "slice_for",
           "kernel_voxels_per_axis", "BOX_BYTES_PER_VOXEL", "gaussian_weights", "kernel_support",
           "GAUSS_SUPPORT"]


def linear_weights(u: np.ndarray, n) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Linear interpolation between voxel centres, clamped to the grid: for continuous voxel
    coordinates ``u`` (faces at integers) and ``n`` voxels per axis (scalar or per column of
    ``u``), the lower and upper voxel indices and the weight ``f`` of the upper one."""
    v = np.clip(u - 0.5, 0.0, np.asarray(n) - 1.0)
    i0 = np.minimum(np.floor(v).astype(np.int64), np.maximum(np.asarray(n) - 2, 0))
    f = v - i0
    i1 = np.minimum(i0 + 1, np.asarray(n) - 1)
    return i0, i1, f


def box_weights(u: np.ndarray, half: np.ndarray, dims: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Exact overlaps of the boxes ``[u - half, u + half]`` (continuous voxel coordinates,
    faces at integers; ``half`` (n,) in voxels, >= 0.5) with the voxels, per unit box volume:
    flat indices and weights (n, m^3), m = ceil(2 max(half)) + 1 voxels per axis. A half
    width of 0.5 gives the trilinear cloud-in-cell weights."""
    half = np.asarray(half, float)[:, None]
    m = int(math.ceil(2.0 * float(half.max()) - 1e-9)) + 1
    lo = u - half
    i0 = np.floor(lo).astype(np.int64)
    js = np.arange(m)
    per_axis = []
    for d in range(3):
        idx = i0[:, d:d + 1] + js[None, :]  # (n, m)
        ov = np.minimum(idx + 1.0, u[:, d:d + 1] + half) - np.maximum(idx, lo[:, d:d + 1])
        w = np.clip(ov, 0.0, None) / (2.0 * half)
        per_axis.append((np.clip(idx, 0, dims[d] - 1), w))
    (ix, wx), (iy, wy), (iz, wz) = per_axis
    nx, ny = int(dims[0]), int(dims[1])
    flat = ((iz[:, :, None, None] * ny + iy[:, None, :, None]) * nx + ix[:, None, None, :])
    w = wz[:, :, None, None] * wy[:, None, :, None] * wx[:, None, None, :]
    return flat.reshape(len(u), -1), w.reshape(len(u), -1)


#: Half support of the ``"gaussian"`` kernel in units of the box's half width: the Gaussian of
#: the box's variance (sigma = w / sqrt(12)) truncated at 3 sigma = sqrt(3) w / 2.
GAUSS_SUPPORT = math.sqrt(3.0)


def kernel_support(kernel: str) -> float:
    """Half support of ``kernel`` per unit box half width (1 for the box)."""
    return GAUSS_SUPPORT if kernel == "gaussian" else 1.0


def gaussian_weights(u: np.ndarray, half: np.ndarray, dims: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Isotropic truncated Gaussians of the variance of the boxes ``[u - half, u + half]``
    (sigma = 2 half / sqrt(12) voxels, cut at 3 sigma and renormalised), integrated exactly
    over the voxels: flat indices and weights (n, m^3) per unit volume, as :func:`box_weights`.
    A smooth kernel: the box's faces show as squares once pixels are finer than its width."""
    sig = np.asarray(half, float)[:, None] * (2.0 / math.sqrt(12.0))
    reach = 3.0 * sig
    m = int(math.ceil(2.0 * float(reach.max()) - 1e-9)) + 1
    i0 = np.floor(u - reach).astype(np.int64)
    js = np.arange(m)
    per_axis = []
    for d in range(3):
        idx = i0[:, d:d + 1] + js[None, :]
        lo = np.maximum(idx, u[:, d:d + 1] - reach)
        hi = np.minimum(idx + 1.0, u[:, d:d + 1] + reach)
        w = np.where(hi > lo, special.ndtr((hi - u[:, d:d + 1]) / sig) - special.ndtr((lo - u[:, d:d + 1]) / sig), 0.0)
        w /= w.sum(axis=1, keepdims=True)
        per_axis.append((np.clip(idx, 0, dims[d] - 1), w))
    (ix, wx), (iy, wy), (iz, wz) = per_axis
    nx, ny = int(dims[0]), int(dims[1])
    flat = ((iz[:, :, None, None] * ny + iy[:, None, :, None]) * nx + ix[:, None, None, :])
    w = wz[:, :, None, None] * wy[:, None, :, None] * wx[:, None, None, :]
    return flat.reshape(len(u), -1), w.reshape(len(u), -1)


def deposit_weights(u: np.ndarray, dims: np.ndarray, kernel: str,
             half: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Flat voxel indices (n, c) and weights (n, c) of the voxels a parcel at continuous voxel
    coordinates ``u`` (n, 3; faces at integers, order x, y, z) deposits into: c = 1 (NGP),
    the 8 corners of trilinear cloud-in-cell (C order (dz, dy, dx)), or with ``half`` (n,)
    the half widths in voxels of wider boxes, :func:`box_weights`."""
    nx, ny = int(dims[0]), int(dims[1])
    if kernel == "gaussian":
        h_ = np.full(len(u), 0.5) if half is None else np.maximum(half, 0.5)
        return gaussian_weights(u, h_, dims)
    if kernel == "cic" and half is not None and float(np.max(half, initial=0.0)) > 0.5 + 1e-9:
        return box_weights(u, np.maximum(half, 0.5), dims)
    if kernel == "ngp":
        i = np.clip(np.floor(u).astype(np.int64), 0, dims - 1)
        flat = (i[:, 2] * ny + i[:, 1]) * nx + i[:, 0]
        return flat[:, None], np.ones((len(u), 1))
    i0, _, f = linear_weights(u, dims)  # the grid's padding keeps every parcel off the clamp
    base = (i0[:, 2] * ny + i0[:, 1]) * nx + i0[:, 0]
    offs = np.array([(dz * ny + dy) * nx + dx for dz in (0, 1) for dy in (0, 1)
                     for dx in (0, 1)], dtype=np.int64)
    wz = np.stack([1.0 - f[:, 2], f[:, 2]], axis=1)
    wy = np.stack([1.0 - f[:, 1], f[:, 1]], axis=1)
    wx = np.stack([1.0 - f[:, 0], f[:, 0]], axis=1)
    corner_w = (wz[:, :, None, None] * wy[:, None, :, None] * wx[:, None, None, :]).reshape(-1, 8)
    return base[:, None] + offs[None, :], corner_w


#: Parcels deposited per slice in :func:`voxelize`: bounds its per-parcel temporaries (corner
#: indices and weights, scene coordinates, cross sections: ~450 bytes per parcel) to ~0.5 GB
#: whatever the cloud's size; the grid-sized totals are accumulated in float64.
DEPOSIT_SLICE = 1 << 20


def slice_for(half, S: int, kernel: str = "cic") -> int:
    """Parcels per slice so that kernels of ``half`` widths (voxels) touching m^3 > 8 voxels
    keep the slice temporaries of an 8-voxel kernel."""
    if half is None and kernel != "gaussian":
        return S
    m = kernel_voxels_per_axis(kernel_support(kernel) * np.asarray(0.5 if half is None else half))
    return min(S, max(1, S * 8 // m**3))


#: Bytes of temporaries per voxel a box kernel touches (int64 index + float64 weight, and the
#: per-axis products and the weighted copies made from them).
BOX_BYTES_PER_VOXEL = 40


def kernel_voxels_per_axis(half) -> int:
    """Voxels per axis m that boxes of ``half`` widths (voxels, >= 0.5) touch at most."""
    return int(math.ceil(2.0 * max(float(np.max(half, initial=0.5)), 0.5) - 1e-9)) + 1
