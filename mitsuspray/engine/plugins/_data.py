"""Plain NumPy description of what the Mitsuba plugins render (no Mitsuba import here).

The plugins read a :class:`MediumData` (the droplet medium on a voxel grid in the
scene frame, the size-class phase tables) and a :class:`SheetData` (the light sheet)
from a registry, by key: Mitsuba plugin constructors only take scalar/string
properties, so ``render.py`` stores the arrays under a key and names the key in the
scene dictionary.

Grid convention (the *render frame*): array axis 0 runs along ``e_sheet`` (the sheet's
propagation direction, so the sheet enters the grid at index 0), axis 1 along
``e_axis`` (spray axis), axis 2 along ``e_normal`` (sheet normal, toward the camera).
Voxel ``(i, j, k)`` covers ``corner + [i, i+1) h0 e_sheet + [j, j+1) h1 e_axis +
[k, k+1) h2 e_normal`` (world metres). Quantities are piecewise constant per voxel
(nearest-voxel lookup), so transmittances along grid-aligned rays are exact sums.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass, field

import numpy as np

from mitsuspray import _lazy

special = _lazy.load("scipy.special")

_REGISTRY: dict[str, object] = {}
_counter = itertools.count()


def register_data(obj: object) -> str:
    """Store ``obj`` for a plugin constructor; return its key."""
    key = f"mitsuspray-{next(_counter)}"
    _REGISTRY[key] = obj
    return key


def get_data(key: str):
    try:
        return _REGISTRY[key]
    except KeyError:
        raise ValueError(f"mitsuspray plugin data key {key!r} is not registered") from None


def release_data(key: str) -> None:
    _REGISTRY.pop(key, None)


@dataclass(eq=False)
class SheetData:
    """A collimated light sheet (top-hat or Gaussian across its thickness), in the units of
    the coordinates it is given in (the render uses millimetres, see ``render.py``).

    Attributes
    ----------
    center : (3,) a point on the sheet's mid-plane.
    e_sheet : (3,) unit propagation direction of the light.
    e_normal : (3,) unit sheet normal (toward the camera).
    e_axis : (3,) unit in-plane direction perpendicular to ``e_sheet`` (spray axis).
    irradiance_w_m2 : peak irradiance E0 on the mid-plane, W/m^2, before extinction.
    profile : "tophat": E = E0 for |s| <= thickness/2; "gaussian": E = E0 exp(-s^2 / (2
        sigma^2)) for |s| <= half_extent, 0 beyond (s: signed distance from the mid-plane).
    thickness, sigma, half_extent : lengths (see profile).
    axis_origin : (3,) reference point (the injector) of the axial extent;
    axial_lo, axial_hi : the sheet lights (x - axis_origin) . e_axis in [axial_lo, axial_hi].
    far : a distance beyond which the emitter is placed for next-event rays.
    """

    center: np.ndarray
    e_sheet: np.ndarray
    e_normal: np.ndarray
    e_axis: np.ndarray
    irradiance_w_m2: float
    profile: str
    thickness: float
    sigma: float
    half_extent: float
    axis_origin: np.ndarray
    axial_lo: float = -float("inf")
    axial_hi: float = float("inf")
    far: float = 1.0e4

    @property
    def slab_half_width(self) -> float:
        return float(self.half_extent)

    def irradiance(self, points: np.ndarray) -> np.ndarray:
        """Sheet irradiance (W/m^2) at points (N, 3), no extinction."""
        p = np.asarray(points, float)
        s = (p - self.center) @ self.e_normal
        a = (p - self.axis_origin) @ self.e_axis
        if self.profile == "gaussian":
            f = np.exp(-0.5 * (s / self.sigma) ** 2) * (np.abs(s) <= self.half_extent)
        else:
            f = (np.abs(s) <= 0.5 * self.thickness).astype(float)
        f = f * ((a >= self.axial_lo) & (a <= self.axial_hi))
        return self.irradiance_w_m2 * f


@dataclass(eq=False)
class MediumData:
    """Droplet medium on a voxel grid in the render frame (see module docstring).

    sigma_t : (n0, n1, n2) extinction coefficient, 1/m.
    sigma_s_k : (K, n0, n1, n2) scattering coefficient of each size class, 1/m.
    phase : (K, M) phase function of each class on ``mu`` (1/sr, 2 pi \u222b p d mu = 1).
    mu : (M,) uniform grid on [-1, 1] (-1 backscatter, +1 forward).
    corner : (3,) world position of the grid corner (m); voxel : (3,) voxel edges (m).
    beta : (P, n0, n1, nk) or None: exact single-scattering coefficient sum n dC_sca/dOmega / V
        (1/(length sr)) at the ascending cosines ``beta_mu`` (P,), for the layers
        ``beta_k0 .. beta_k0 + nk - 1`` along axis 2 (the sheet slab); see :meth:`set_beta`.
    """

    sigma_t: np.ndarray
    sigma_s_k: np.ndarray
    phase: np.ndarray
    mu: np.ndarray
    corner: np.ndarray
    e_sheet: np.ndarray
    e_axis: np.ndarray
    e_normal: np.ndarray
    voxel: np.ndarray
    extra: dict = field(default_factory=dict)
    beta: np.ndarray | None = None
    beta_mu: np.ndarray | None = None
    beta_k0: int = 0

    def __post_init__(self):
        # float32 like the Dr.Jit copies (halves host memory for large grids)
        self.sigma_t = np.ascontiguousarray(self.sigma_t, dtype=np.float32)
        self.sigma_s_k = np.ascontiguousarray(self.sigma_s_k, dtype=np.float32)
        if self.sigma_s_k.ndim == 3:
            self.sigma_s_k = self.sigma_s_k[None]
        self.phase = np.atleast_2d(np.asarray(self.phase, dtype=np.float64))
        self.mu = np.asarray(self.mu, dtype=np.float64)
        self.corner = np.asarray(self.corner, float)
        self.voxel = np.broadcast_to(np.asarray(self.voxel, float), (3,)).copy()
        for name in ("e_sheet", "e_axis", "e_normal"):
            v = np.asarray(getattr(self, name), float)
            setattr(self, name, v / np.linalg.norm(v))
        if self.sigma_s_k.shape[1:] != self.sigma_t.shape:
            raise ValueError(f"sigma_s_k shape {self.sigma_s_k.shape} does not match sigma_t {self.sigma_t.shape}")
        if self.phase.shape != (self.sigma_s_k.shape[0], self.mu.size):
            raise ValueError(f"phase shape {self.phase.shape} != (K={self.sigma_s_k.shape[0]}, M={self.mu.size})")
        dmu = np.diff(self.mu)
        if self.mu.size < 2 or abs(self.mu[0] + 1) > 1e-9 or abs(self.mu[-1] - 1) > 1e-9 or \
                np.ptp(dmu) > 1e-6 * dmu.mean():
            raise ValueError("phase mu grid must be uniform on [-1, 1]")

    def set_beta(self, beta, beta_mu, k0: int) -> None:
        """Attach the exact single-scattering coefficient (see the class docstring)."""
        beta = np.ascontiguousarray(beta, dtype=np.float32)
        mu = np.atleast_1d(np.asarray(beta_mu, dtype=np.float64))
        n0, n1, n2 = self.shape
        if beta.ndim != 4 or beta.shape[0] != mu.size or beta.shape[1:3] != (n0, n1) \
                or not (0 <= int(k0) and int(k0) + beta.shape[3] <= n2):
            raise ValueError(f"beta shape {beta.shape} (k0 = {k0}) does not fit the grid {self.shape} "
                             f"with {mu.size} angles")
        if mu.size > 1 and (np.diff(mu) <= 0).any():
            raise ValueError("beta_mu must be ascending")
        self.beta, self.beta_mu, self.beta_k0 = beta, mu, int(k0)

    @property
    def shape(self) -> tuple[int, int, int]:
        return tuple(int(v) for v in self.sigma_t.shape)

    @property
    def n_classes(self) -> int:
        return int(self.sigma_s_k.shape[0])

    @property
    def frame(self) -> np.ndarray:
        """(3, 3) rows e_sheet, e_axis, e_normal (world -> render-frame components)."""
        return np.stack([self.e_sheet, self.e_axis, self.e_normal])

    @property
    def extent(self) -> np.ndarray:
        return self.voxel * np.array(self.shape, float)

    @property
    def sigma_s(self) -> np.ndarray:
        return self.sigma_s_k.sum(axis=0, dtype=np.float64).astype(np.float32)

    def tau_sheet_entry(self) -> np.ndarray:
        """Optical depth along e_sheet from the grid face where the sheet enters to each
        voxel's entry face (exclusive cumulative sum along axis 0), dimensionless."""
        cum = np.cumsum(self.sigma_t.astype(np.float64) * self.voxel[0], axis=0)  # float64 sums
        return np.concatenate([np.zeros_like(cum[:1]), cum[:-1]], axis=0)

    def world_to_index(self, points: np.ndarray) -> np.ndarray:
        """Continuous voxel coordinates (N, 3) of world points."""
        return ((np.asarray(points, float) - self.corner) @ self.frame.T) / self.voxel

    def center_world(self) -> np.ndarray:
        return self.corner + self.frame.T @ (0.5 * self.extent)


@dataclass(eq=False)
class FaceCells:
    """The sheet's power through the cells of the grid face where it enters (see
    :func:`face_cells`): cell (j, k), j along e_axis, k along e_normal.

    power : (n1, n2) sheet power through each cell, W/m^2 x length^2, before extinction.
    tau_row : (n1, n2) optical depth of each cell's whole row along e_sheet.
    width_n, len_a : (n2,), (n1,) the profile's integral across each cell (length, the
        profile's peak as 1) and the lit length of each cell along the axis.
    """

    sheet: SheetData
    medium: MediumData
    power: np.ndarray
    tau_row: np.ndarray
    width_n: np.ndarray
    len_a: np.ndarray
    s_lo: np.ndarray
    s_hi: np.ndarray
    a_lo: np.ndarray
    s0: float
    a0: float
    sgn_n: float
    sgn_a: float

    def across(self, k: np.ndarray, u: np.ndarray) -> np.ndarray:
        """Signed distances from the mid-plane of points of cells ``k`` distributed like the
        sheet's profile across them, for uniforms ``u``."""
        if self.sheet.profile == "gaussian":
            sg = float(self.sheet.sigma)
            p_lo, p_hi = special.ndtr(self.s_lo[k] / sg), special.ndtr(self.s_hi[k] / sg)
            return sg * special.ndtri(p_lo + u * (p_hi - p_lo))
        return self.s_lo[k] + u * (self.s_hi[k] - self.s_lo[k])

    def points(self, j: np.ndarray, k: np.ndarray, u_n: np.ndarray, u_a: np.ndarray) -> np.ndarray:
        """Points (n, 3) on the entry face in cells (j, k): like the profile across the sheet
        (uniforms ``u_n``), uniform along the axis (``u_a``)."""
        f, c = self.medium.frame, self.medium.corner
        s = self.across(k, u_n)
        a = self.a_lo[j] + u_a * self.len_a[j]
        return (c[None] + ((a - self.a0) / self.sgn_a)[:, None] * f[1][None]
                + ((s - self.s0) / self.sgn_n)[:, None] * f[2][None])


def face_cells(sheet: SheetData, medium: MediumData) -> FaceCells:
    """The cells of the grid face where ``sheet`` enters ``medium`` (grid axes along e_sheet,
    e_axis, e_normal), with the sheet's power through each and the optical depth of its row."""
    f = medium.frame
    n0, n1, n2 = medium.shape
    h = medium.voxel
    c = medium.corner
    e_n, e_a = np.asarray(sheet.e_normal, float), np.asarray(sheet.e_axis, float)
    if abs(f[2] @ e_n) < 1 - 1e-9 or abs(f[1] @ e_a) < 1 - 1e-9:
        raise ValueError("light tracing needs the grid axes along e_sheet, e_axis, e_normal")
    sgn_n, sgn_a = float(f[2] @ e_n), float(f[1] @ e_a)
    s0 = float((c - sheet.center) @ e_n)
    a0 = float((c - sheet.axis_origin) @ e_a)
    # cell edges in sheet coordinates s (across the sheet) and a (along the axis)
    s_edges = s0 + sgn_n * h[2] * np.arange(n2 + 1)
    a_edges = a0 + sgn_a * h[1] * np.arange(n1 + 1)
    s_lo_c, s_hi_c = np.minimum(s_edges[:-1], s_edges[1:]), np.maximum(s_edges[:-1], s_edges[1:])
    a_lo_c = np.maximum(np.minimum(a_edges[:-1], a_edges[1:]), sheet.axial_lo)
    a_hi_c = np.minimum(np.maximum(a_edges[:-1], a_edges[1:]), sheet.axial_hi)
    len_a = np.clip(a_hi_c - a_lo_c, 0.0, None)
    if sheet.profile == "gaussian":
        sg, W = float(sheet.sigma), float(sheet.half_extent)
        lo, hi = np.clip(s_lo_c, -W, W), np.clip(s_hi_c, -W, W)
        width = sg * math.sqrt(2 * math.pi) * (special.ndtr(hi / sg) - special.ndtr(lo / sg))  # \u222b profile ds
    else:
        t2 = 0.5 * float(sheet.thickness)
        lo, hi = np.clip(s_lo_c, -t2, t2), np.clip(s_hi_c, -t2, t2)
        width = hi - lo
    tau_row = (medium.sigma_t.astype(np.float64) * h[0]).sum(axis=0)  # (n1, n2)
    power = float(sheet.irradiance_w_m2) * len_a[:, None] * width[None, :]
    return FaceCells(sheet=sheet, medium=medium, power=power, tau_row=tau_row, width_n=width,
                     len_a=len_a, s_lo=lo, s_hi=hi, a_lo=a_lo_c, s0=s0, a0=a0, sgn_n=sgn_n, sgn_a=sgn_a)
