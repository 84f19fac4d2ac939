"""The voxel grid: :class:`VoxelGrid`, its size limits and index helpers (see :mod:`mitsuspray.medium`)."""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from mitsuspray.scene import apply_rotation

__all__ = ["VoxelGrid", "GridTooLargeError", "grid_bytes_per_voxel", "grid_dims", "pad_voxels"]


class GridTooLargeError(ValueError):
    """A voxel grid that would exceed the configured voxel or memory limit."""


def grid_bytes_per_voxel(n_classes: int) -> int:
    """Memory per voxel of a grid with ``n_classes`` size classes.

    Parameters
    ----------
    n_classes : int
        Number of size classes K.

    Returns
    -------
    int
        Float32 sigma_t, albedo and K class grids, uint8 dominant class, plus 16 bytes of
        float64 temporaries during deposition. [bytes]
    """
    return 4 * (2 + int(n_classes)) + 1 + 16


@dataclass(frozen=True, eq=False)
class VoxelGrid:
    """Voxelised medium (see the module docstring for axes, units and kernel).

    Attributes
    ----------
    sigma_t : numpy.ndarray
        (nz, ny, nx) float32 extinction coefficient. [m^-1]
    albedo : numpy.ndarray
        (nz, ny, nx) float32 single-scattering albedo. [dimensionless]
    sigma_s_by_class : numpy.ndarray
        (K, nz, ny, nx) float32 scattering coefficient per size class. [m^-1]
    dominant_class : numpy.ndarray
        (nz, ny, nx) uint8, class with the largest ``sigma_s_k``.
    lower : numpy.ndarray
        (3,) scene-frame coordinates (s, a, n) of the grid's lower corner. [m]
    voxel_size_m : float
        Voxel edge ``h``. [m]
    origin, rotation : numpy.ndarray
        Scene frame: ``world = origin + rotation.T @ q``. [m], [dimensionless]
    kernel : str
        ``"cic"`` or ``"ngp"``.
    optics : mitsuspray.optics.OpticsTable
        The table whose classes and cross sections were used.
    total_ext_m2, total_sca_m2 : float
        Float64 sums of ``n C_ext`` and ``n C_sca`` over the parcels. [m^2]
    stats : dict
        Diagnostics (parcels, occupied voxels, parcels per occupied voxel, spacing, timings,
        max optical depths).
    beta : numpy.ndarray or None
        (P, nk, ny, nx) float32 single-scattering coefficient
        ``sum n dC_sca/dOmega(mu_p) / V`` of each parcel's own diameter at the cosines
        ``beta_mu``, for the grid layers ``beta_k0 .. beta_k0 + nk - 1`` along z (the sheet
        slab); None when not requested (see :func:`voxelize`). [m^-1 sr^-1]
    beta_mu : numpy.ndarray or None
        (P,) cosines of the scattering angle of ``beta``. [dimensionless]
    beta_k0 : int
        First z layer of ``beta``.
    beta_polarization : float or None
        The sheet polarisation ``beta`` was computed for (angle of the electric field to the
        scattering plane, rad; None: unpolarised).
    kernel_width_m : numpy.ndarray or None
        (N,) float64 edge of each parcel's deposition box, >= the voxel size (None: one voxel,
        or ``"ngp"``); :func:`single_scattering_grid` reuses it. [m]
    derived : dict
        Arrays computed from the grid on first use (``sigma_s``, cumulative optical depths);
        a copy with other coefficients must start from an empty one.
    """

    sigma_t: np.ndarray
    albedo: np.ndarray
    sigma_s_by_class: np.ndarray
    dominant_class: np.ndarray
    lower: np.ndarray
    voxel_size_m: float
    origin: np.ndarray
    rotation: np.ndarray
    kernel: str
    optics: object
    total_ext_m2: float
    total_sca_m2: float
    stats: dict = field(default_factory=dict)
    beta: np.ndarray | None = None
    beta_mu: np.ndarray | None = None
    beta_k0: int = 0
    beta_polarization: float | None = None
    kernel_width_m: np.ndarray | None = None
    derived: dict = field(default_factory=dict, repr=False)

    # -- shape and placement -------------------------------------------------------------
    @property
    def shape(self) -> tuple[int, int, int]:
        """(nz, ny, nx)."""
        return tuple(self.sigma_t.shape)

    @property
    def resolution(self) -> tuple[int, int, int]:
        """(nx, ny, nz) along (e_sheet, e_axis, e_normal)."""
        nz, ny, nx = self.shape
        return (nx, ny, nz)

    @property
    def n_classes(self) -> int:
        return self.sigma_s_by_class.shape[0]

    @property
    def voxel_volume_m3(self) -> float:
        return self.voxel_size_m**3

    @property
    def extent_m(self) -> np.ndarray:
        """(3,) grid size along (e_sheet, e_axis, e_normal), m."""
        return np.array(self.resolution, dtype=float) * self.voxel_size_m

    @property
    def upper(self) -> np.ndarray:
        return self.lower + self.extent_m

    @property
    def bbox_scene(self) -> tuple[np.ndarray, np.ndarray]:
        """(lower, upper) corners in scene-frame coordinates, m."""
        return self.lower, self.upper

    @property
    def to_world(self) -> np.ndarray:
        """4x4 matrix mapping the unit cube [0, 1]^3 (x, y, z grid axes) onto the grid in
        world coordinates."""
        m = np.eye(4)
        m[:3, :3] = self.rotation.T @ np.diag(self.extent_m)
        m[:3, 3] = self.origin + self.rotation.T @ self.lower
        return m

    def bbox_world(self) -> tuple[np.ndarray, np.ndarray]:
        """World-axis-aligned bounding box (min, max) of the (rotated) grid, m."""
        corners = np.array([[i, j, k] for i in (0, 1) for j in (0, 1) for k in (0, 1)], float)
        w = corners @ self.to_world[:3, :3].T + self.to_world[:3, 3]
        return w.min(0), w.max(0)

    def to_scene(self, points) -> np.ndarray:
        """World points (..., 3) -> scene-frame coordinates (s, a, n), m."""
        return apply_rotation(np.asarray(points, dtype=float) - self.origin, self.rotation)

    def to_index(self, points) -> np.ndarray:
        """World points -> continuous voxel coordinates (x, y, z); voxel faces at integers."""
        return (self.to_scene(points) - self.lower) / self.voxel_size_m

    def voxel_centers_scene(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """1-D arrays of voxel-centre coordinates along (s, a, n), m."""
        nx, ny, nz = self.resolution
        h = self.voxel_size_m
        return tuple(self.lower[d] + (np.arange(n) + 0.5) * h for d, n in enumerate((nx, ny, nz)))

    @property
    def sigma_s(self) -> np.ndarray:
        """(nz, ny, nx) float32 total scattering coefficient, 1/m."""
        if "sigma_s" not in self.derived:
            self.derived["sigma_s"] = self.sigma_s_by_class.sum(0, dtype=np.float64).astype(np.float32)
        return self.derived["sigma_s"]

    @property
    def nbytes(self) -> int:
        return int(self.sigma_t.nbytes + self.albedo.nbytes + self.sigma_s_by_class.nbytes
                   + self.dominant_class.nbytes + (0 if self.beta is None else self.beta.nbytes))

    # -- optical depths ----------------------------------------------------------------
    def cum_x(self) -> np.ndarray:
        """(nz, ny, nx+1) optical depth from the x = 0 face to each x face (float64)."""
        if "cum_x" not in self.derived:
            s = self.sigma_t.astype(np.float64) * self.voxel_size_m
            c = np.zeros(s.shape[:2] + (s.shape[2] + 1,))
            np.cumsum(s, axis=2, out=c[:, :, 1:])
            self.derived["cum_x"] = c
        return self.derived["cum_x"]

    def cum_z_from_top(self) -> np.ndarray:
        """(nz+1, ny, nx) optical depth from each z face to the z = nz face (float64)."""
        if "cum_z" not in self.derived:
            s = self.sigma_t.astype(np.float64) * self.voxel_size_m
            c = np.zeros((s.shape[0] + 1,) + s.shape[1:])
            c[:-1] = np.cumsum(s[::-1], axis=0)[::-1]
            self.derived["cum_z"] = c
        return self.derived["cum_z"]

    def max_optical_depths(self) -> dict:
        """Largest optical depth across the grid along the sheet (x) and the camera (z)."""
        return {"along_sheet": float(self.cum_x()[:, :, -1].max()),
                "along_camera": float(self.cum_z_from_top()[0].max())}

    def summary(self) -> dict:
        return {"shape_zyx": list(self.shape), "voxel_size_m": self.voxel_size_m,
                "lower_scene_m": [float(v) for v in self.lower], "kernel": self.kernel,
                "n_classes": self.n_classes, "nbytes": self.nbytes,
                "total_ext_m2": self.total_ext_m2, "total_sca_m2": self.total_sca_m2,
                **{k: v for k, v in self.stats.items() if np.isscalar(v)}}


def grid_dims(ext: np.ndarray, h: float, pad: int = 1) -> np.ndarray:
    """Voxels per axis covering ``ext`` (m) plus ``pad`` voxels on each side."""
    return np.ceil(np.maximum(ext, 0.0) / h).astype(np.int64) + 2 * int(pad)


def pad_voxels(width_max_m: float, h: float) -> int:
    """Voxels of padding on each side that hold a box kernel of width ``width_max_m`` (m)
    around any parcel of the cloud (one voxel for the voxel-wide kernel)."""
    return max(1, int(math.ceil(0.5 * width_max_m / h - 1e-9)) + 1) if width_max_m > h else 1
