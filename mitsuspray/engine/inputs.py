"""Render inputs: checks, optics and the voxel medium in numpy, before Mitsuba (see :mod:`mitsuspray.engine`)."""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import numpy as np

from mitsuspray import scene as scene_mod
from mitsuspray._files import plain_json
from mitsuspray.optics import build_optics
from mitsuspray.parcels import ParcelCloud
from mitsuspray.engine.plugins import MediumData, SheetData
from mitsuspray.medium import single_scattering_grid, voxelize
from mitsuspray.medium.single import slab_layers

__all__ = ["SCENE_UNIT_M", "RADIANCE_UNIT", "RenderError", "RenderInputs", "BETA_NODE_SPACING_RAD",
           "single_scattering_mu_nodes", "beta_angles_cover", "beta_covers", "prepare", "inputs_from_arrays"]


#: Length of one Mitsuba scene unit, m (see module docstring).
SCENE_UNIT_M = 1.0e-3
#: Radiance unit of every rendered image.
RADIANCE_UNIT = "W m^-2 sr^-1 (radiance toward the camera for the sheet's peak irradiance in W/m^2)"


class RenderError(ValueError):
    """A render that cannot (or must not) be done; says why and what to change."""


@dataclass(eq=False)
class RenderInputs:
    """Everything a render needs, in numpy (see :func:`prepare`)."""

    cloud: ParcelCloud
    scene: object
    geometry: object
    optics: object
    medium: object  # plugins.MediumData in scene units (mm), Mitsuba frame
    sheet: object  # plugins.SheetData in scene units
    grid_center_m: np.ndarray  # world point of the Mitsuba origin
    rotation: np.ndarray  # (3,3) world -> Mitsuba axes (rows e_sheet, e_axis, e_normal)
    grid_info: dict = field(default_factory=dict)
    seconds: dict = field(default_factory=dict)
    grid: object = None  # the voxels.VoxelGrid the medium was made from (None: from arrays)

    def to_scene_units(self, points_m) -> np.ndarray:
        """World points (N, 3) in m -> Mitsuba scene coordinates (mm, grid-centred)."""
        return ((np.asarray(points_m, float) - self.grid_center_m) @ self.rotation.T) / SCENE_UNIT_M


#: Spacing of the scattering angles at which the exact single-scattering coefficient is
#: stored for cameras whose rays span a range of angles (linear interpolation in between), rad.
#: Measured in validation/study_single_exact.py (node-spacing table in
#: validation/results/single_exact.md).
BETA_NODE_SPACING_RAD = 5.0e-4


def single_scattering_mu_nodes(geometry, acceptance_half_angle_rad: float = 0.0, *,
                               spacing_rad: float | None = None) -> np.ndarray:
    """Cosines of the scattering angle at which :func:`prepare` stores the exact
    single-scattering coefficient: the range ``mu = e_sheet . (-ray direction)`` of every
    camera ray through the image, widened by ``acceptance_half_angle_rad`` (the half angle of
    the cone of ray directions a lens adds about each pixel's chief ray, rad; 0 for a pinhole
    or telecentric camera), on nodes ``spacing_rad`` apart in angle (default
    :data:`BETA_NODE_SPACING_RAD`). One node for a telecentric camera without acceptance.
    Returns an ascending (P,) array.
    """
    a = float(acceptance_half_angle_rad)
    if not (math.isfinite(a) and 0.0 <= a < 0.5 * math.pi):
        raise RenderError(f"acceptance_half_angle_rad must be in [0, pi/2), got {acceptance_half_angle_rad!r}")
    step = float(BETA_NODE_SPACING_RAD if spacing_rad is None else spacing_rad)
    if not (math.isfinite(step) and step > 0):
        raise RenderError(f"spacing_rad must be > 0, got {spacing_rad!r}")
    e_s = np.asarray(geometry.e_sheet, float)
    if geometry.projection == "telecentric":
        mus = np.array([float(e_s @ np.asarray(geometry.camera_dir, float))])
    else:  # rays from the pinhole through the image's boundary (mu is extremal there)
        rows, cols = geometry.image_shape
        t = np.linspace(0.0, 1.0, 65)
        rc = np.concatenate([np.stack([t * rows, np.zeros_like(t)], 1),
                             np.stack([t * rows, np.full_like(t, cols)], 1),
                             np.stack([np.zeros_like(t), t * cols], 1),
                             np.stack([np.full_like(t, rows), t * cols], 1)])
        px = geometry.pixel_size_m
        pts = (np.asarray(geometry.image_origin, float) + rc[:, :1] * px * np.asarray(geometry.e_row, float)
               + rc[:, 1:] * px * np.asarray(geometry.e_col, float))
        to_cam = np.asarray(geometry.camera_position, float) - pts
        mus = (to_cam @ e_s) / np.linalg.norm(to_cam, axis=1)
    th = np.arccos(np.clip(mus, -1.0, 1.0))
    th_lo, th_hi = max(float(th.min()) - a, 0.0), min(float(th.max()) + a, math.pi)
    if th_hi - th_lo < 1e-12:
        return np.array([float(np.cos(th_lo))])
    n = int(math.ceil((th_hi - th_lo) / step)) + 1
    return np.sort(np.cos(np.linspace(th_lo, th_hi, n)))


def _largest_step_rad(mu: np.ndarray) -> float:
    """Largest angle between neighbouring cosines ``mu``, rad."""
    return float(np.max(np.abs(np.diff(np.arccos(np.clip(mu, -1.0, 1.0))))))


def beta_angles_cover(have_mu, need_mu) -> bool:
    """Whether single-scattering coefficients stored at the ascending cosines ``have_mu`` serve a
    camera whose rays need ``need_mu`` (:func:`single_scattering_mu_nodes`): one stored angle
    serves only that angle; several must span ``need_mu``'s range on nodes no farther apart
    (than its own or :data:`BETA_NODE_SPACING_RAD`)."""
    have = np.atleast_1d(np.asarray(have_mu, float))
    need = np.atleast_1d(np.asarray(need_mu, float))
    tol = 1e-9
    if have.size == 1:
        return need.size == 1 and abs(float(have[0]) - float(need[0])) <= tol
    if not (have[0] <= need[0] + tol and have[-1] >= need[-1] - tol):
        return False
    if need.size == 1:
        return True
    return _largest_step_rad(have) <= max(_largest_step_rad(need), BETA_NODE_SPACING_RAD) * (1 + 1e-6)


def beta_covers(grid, beta_mu, beta_slab_m=None, polarization: float | None = None) -> bool:
    """Whether ``grid``'s exact single-scattering coefficient (:class:`mitsuspray.medium.VoxelGrid`
    ``beta``) spans the ascending cosines ``beta_mu`` (its angles' range, on nodes no farther
    apart than those of ``beta_mu``) and the grid layers that overlap ``beta_slab_m`` (the
    scene-frame ``e_normal`` range of the sheet, m; None: every layer), for the sheet
    polarisation ``polarization`` (rad, None: unpolarised). False without one."""
    beta, have = getattr(grid, "beta", None), getattr(grid, "beta_mu", None)
    if beta is None or have is None:
        return False
    pol = getattr(grid, "beta_polarization", None)
    if (pol is None) != (polarization is None) or (pol is not None and abs(float(pol) - float(polarization)) > 1e-12):
        return False
    if not beta_angles_cover(have, beta_mu):
        return False
    k0, k1 = slab_layers(grid, beta_slab_m)
    g0 = int(getattr(grid, "beta_k0", 0))
    return g0 <= k0 and g0 + int(beta.shape[1]) >= k1


def _grid_arrays(grid):
    """Render layout (axes s, a, n) of a :class:`mitsuspray.medium.VoxelGrid` (stored
    (nz, ny, nx) = (n, a, s)): (sigma_t, sigma_s_k, lower (3,) m, voxel edge m)."""
    sig_t = np.transpose(np.asarray(grid.sigma_t, np.float32), (2, 1, 0))
    sig_s = np.transpose(np.asarray(grid.sigma_s_by_class, np.float32), (0, 3, 2, 1))
    return sig_t, sig_s, np.asarray(grid.lower, float), float(grid.voxel_size_m)


def prepare(cloud: ParcelCloud, scene=None, *, geometry=None, grid=None, optics=None,
            voxel_m: float | None = None, acceptance_half_angle_rad: float | None = None,
            exact_single: bool = True) -> RenderInputs:
    """Check the inputs and build geometry, optics and the voxel medium (no Mitsuba).

    Parameters
    ----------
    cloud : the snapshot (ParcelCloud).
    scene : SceneSpec, a path to a scene TOML, or None (the paper's scene).
    geometry : a SceneGeometry from ``place(scene, cloud)`` (built if None).
    grid : a prebuilt :class:`mitsuspray.medium.VoxelGrid` (else ``voxelize`` builds one: the
        whole cloud, the scene's [grid] kernel and resolution).
    optics : an OpticsTable (built from the cloud and the scene if None).
    voxel_m : voxel edge, m (overrides the scene's [grid] voxel_size_mm).
    acceptance_half_angle_rad : half angle of the cone of ray directions about each pixel's
        chief ray (a lens aperture), rad; widens the range of scattering angles of the exact
        single-scattering grid (:func:`single_scattering_mu_nodes`). None (default): the
        scene's camera (:func:`mitsuspray.scene.camera_acceptance_half_angle_rad`; 0 for a
        pinhole), the cone its renders need.
    exact_single : deposit the exact per-droplet single-scattering coefficient
        ``beta(theta) = sum n dC_sca/dOmega(theta) / V`` (each parcel's own diameter, the
        sheet's polarisation) on the sheet slab, at the camera's scattering angles; the
        integrator's order-1 term then uses it instead of the size classes (which remain for
        the higher orders); added to a prebuilt ``grid`` that lacks it. False: size classes.
    """
    t0 = time.perf_counter()
    scene = scene_mod.as_scene(scene)
    if not isinstance(cloud, ParcelCloud):
        raise RenderError(f"render needs a ParcelCloud, got {type(cloud).__name__}")
    cloud.require_nonempty("render")
    if geometry is None:
        geometry = scene_mod.place(scene, cloud)
    t1 = time.perf_counter()
    if optics is None:
        optics = build_optics(scene, cloud)
    t2 = time.perf_counter()
    beta_kw = {}
    if acceptance_half_angle_rad is None:
        acceptance_half_angle_rad = scene_mod.camera_acceptance_half_angle_rad(scene.camera)
    if exact_single:
        n_c = float(geometry.to_scene(np.asarray(geometry.sheet_center, float)[None])[0, 2])
        w = float(scene.sheet.half_extent_m)
        beta_kw = {"beta_mu": single_scattering_mu_nodes(geometry, acceptance_half_angle_rad),
                   "beta_slab_m": (n_c - w, n_c + w),
                   "polarization": scene.sheet.polarization_angle_rad}
    if grid is None:
        grid = voxelize(cloud, optics, geometry, voxel_size_m=voxel_m, **beta_kw)
    elif (exact_single and hasattr(grid, "sigma_s_by_class")
          and not beta_covers(grid, beta_kw["beta_mu"], beta_kw["beta_slab_m"], beta_kw["polarization"])):
        grid = single_scattering_grid(cloud, grid, geometry, **beta_kw)  # a shared grid (pipeline): add beta to it
    sig_t, sig_s_k, lo, h = _grid_arrays(grid)
    h = np.broadcast_to(np.asarray(h, float), (3,)).astype(float)
    t3 = time.perf_counter()
    if not (np.isfinite(sig_t).all() and np.isfinite(sig_s_k).all()):
        raise RenderError(f"{cloud.source}: non-finite extinction in the voxel grid")
    if float(sig_s_k.sum(dtype=np.float64)) <= 0:
        raise RenderError(f"{cloud.source}: the droplets scatter nothing (sum of sigma_s is 0)")

    inp = inputs_from_arrays(geometry, scene, sig_t, sig_s_k, lo, h, optics, cloud=cloud)
    inp.grid = grid
    beta = getattr(grid, "beta", None)
    if beta is not None:
        # (P, nk, ny, nx) -> render layout (P, s, a, n-slab), per scene unit like sigma_t
        inp.medium.set_beta(np.transpose(beta, (0, 3, 2, 1)) * SCENE_UNIT_M, grid.beta_mu,
                            int(grid.beta_k0))
        inp.grid_info["single_scattering"] = {
            "exact_per_droplet": True, "n_angles": int(len(grid.beta_mu)),
            "mu_range": [float(grid.beta_mu[0]), float(grid.beta_mu[-1])],
            "slab_layers": [int(grid.beta_k0), int(grid.beta_k0 + beta.shape[1])],
            "nbytes": int(beta.nbytes)}
    else:
        inp.grid_info["single_scattering"] = {"exact_per_droplet": False}
    inp.grid_info["kernel"] = grid.kernel
    inp.grid_info["voxel_stats"] = plain_json(getattr(grid, "stats", {}))
    inp.seconds.update({"place": t1 - t0, "optics": t2 - t1, "voxels": t3 - t2})
    return inp


def inputs_from_arrays(geometry, scene, sigma_t, sigma_s_k, lower_m, voxel_m, optics,
                       cloud: ParcelCloud | None = None) -> RenderInputs:
    """RenderInputs from explicit grids (SI units) in the scene frame of ``geometry``.

    sigma_t : (n_s, n_a, n_n) 1/m, axes along e_sheet, e_axis, e_normal; sigma_s_k : (K, ...)
    1/m; lower_m : (3,) scene-frame coordinates (m, relative to geometry.origin) of the grid's
    lower corner; voxel_m : voxel edge(s), m; optics : anything with ``mu`` (M,), ``phase``
    (K, M), ``n_bins`` and ``truncation_deg`` (an OpticsTable). For tests and studies with
    hand-made media; :func:`prepare` uses it after depositing the parcels.
    """
    sig_t = np.asarray(sigma_t, np.float32)
    sig_s_k = np.asarray(sigma_s_k, np.float32)
    if sig_s_k.ndim == 3:
        sig_s_k = sig_s_k[None]
    lo = np.asarray(lower_m, float)
    h = np.broadcast_to(np.asarray(voxel_m, float), (3,)).astype(float)
    if cloud is None:
        cloud = ParcelCloud(position=np.zeros((0, 3)), diameter=np.zeros(0), count=np.zeros(0),
                            source="<arrays>")
    R = geometry.rotation
    shape = np.array(sig_t.shape)
    center_frame = lo + 0.5 * shape * h  # scene-frame coordinates of the grid centre
    center_m = geometry.to_world(center_frame)
    u = SCENE_UNIT_M
    mu = np.asarray(optics.mu, float)
    medium = MediumData(
        sigma_t=sig_t * u, sigma_s_k=sig_s_k * u, phase=np.asarray(optics.phase, float), mu=mu,
        corner=-0.5 * shape * h / u, e_sheet=[1, 0, 0], e_axis=[0, 1, 0], e_normal=[0, 0, 1],
        voxel=h / u)
    sp = scene.sheet
    to_mi = lambda p: ((np.asarray(p, float) - center_m) @ R.T) / u  # noqa: E731
    lo_a, hi_a = geometry.sheet_axial_range_m
    gauss = sp.profile == "gaussian"
    sheet = SheetData(
        center=to_mi(geometry.sheet_center), e_sheet=np.array([1.0, 0, 0]),
        e_normal=np.array([0, 0, 1.0]), e_axis=np.array([0, 1.0, 0]),
        irradiance_w_m2=float(sp.irradiance_W_m2), profile="gaussian" if gauss else "tophat",
        thickness=sp.thickness_m / u, sigma=(sp.gaussian_sigma_m / u) if gauss else 1.0,
        half_extent=sp.half_extent_m / u, axis_origin=to_mi(geometry.origin),
        axial_lo=lo_a / u, axial_hi=hi_a / u,
        far=float(10 * np.linalg.norm(shape * h) / u + 10 * geometry.camera_distance_m / u))
    tau_n = (sig_t.astype(np.float64) * h[2]).sum(axis=2)  # across the grid toward the camera
    tau_max = float(tau_n.max())
    info = {"shape": [int(v) for v in sig_t.shape], "voxel_m": [float(v) for v in h],
            "lower_frame_m": [float(v) for v in lo], "n_classes": int(optics.n_bins),
            "max_optical_depth_normal": tau_max,
            "max_optical_depth_sheet": float((sig_t.astype(np.float64) * h[0]).sum(axis=0).max()),
            # a robust "how dense does the camera look through": the columns holding droplets
            "p99_optical_depth_normal": float(np.percentile(tau_n[tau_n > 0], 99))
            if (tau_n > 0).any() else 0.0,
            }
    return RenderInputs(cloud=cloud, scene=scene, geometry=geometry, optics=optics,
                        medium=medium, sheet=sheet, grid_center_m=center_m, rotation=R,
                        grid_info=info, seconds={})

