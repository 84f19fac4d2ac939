"""Scene description as data: the dataclasses of a scene (light sheet, camera, materials, grid,
optics, integrator, render, placement) in SI units, and the error a bad scene raises.

A :class:`SceneSpec` is built by :mod:`mitsuspray.scene.parse` from a TOML file and placed in
world coordinates by :mod:`mitsuspray.scene.geometry`; see :mod:`mitsuspray.scene` for the
scene frame and image convention.
"""

from __future__ import annotations

import copy
import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from mitsuspray.optics import materials
from mitsuspray.scene.lens import camera_acceptance_half_angle_rad
from mitsuspray.scene.sensor import SensorSpec

__all__ = [
    "SceneError", "LightSheetSpec", "CameraSpec", "MaterialSpec", "GridSpec", "OpticsSpec",
    "IntegratorSpec", "RenderSpec", "PlacementSpec", "SceneSpec", "camera_acceptance_half_angle_rad",
]


class SceneError(ValueError):
    """A scene description that cannot be used (names the file and the dotted key)."""



@dataclass(frozen=True)
class LightSheetSpec:
    """The light sheet.

    Attributes
    ----------
    thickness_m : sheet thickness across its plane, m. For ``profile="tophat"`` the full
        width; for ``"gaussian"`` the full width at half maximum (``thickness_definition=
        "fwhm"``) or the full 1/e^2 width (``"1/e2"``).
    profile : ``"tophat"`` or ``"gaussian"`` (irradiance versus distance from the sheet plane).
    height_m : extent of the sheet along the spray axis, m (hard edges).
    axial_center_m : position of the middle of that extent along the spray axis, measured from
        the injector, m; ``None``: the middle of the camera's field of view.
    direction : propagation direction in world coordinates (must be perpendicular to the spray
        axis); ``None``: chosen perpendicular to the axis (see :func:`default_sheet_direction`).
    offset_m : position of the sheet plane along ``e_normal`` relative to the spray axis, m
        (0: the sheet goes through the axis).
    irradiance_W_m2 : peak irradiance incident on the spray (before any extinction), W/m^2.
    polarization : ``"none"`` (unpolarised), ``"perpendicular"`` or ``"parallel"`` (electric
        field perpendicular / parallel to the scattering plane of light scattered toward the
        camera), or an angle in degrees between the field and that plane (paper eq. 2).
    """

    thickness_m: float = 1.0e-3
    profile: str = "tophat"
    thickness_definition: str = "fwhm"
    height_m: float = 0.10
    axial_center_m: float | None = None
    direction: tuple[float, float, float] | None = None
    offset_m: float = 0.0
    irradiance_W_m2: float = 1.0
    polarization: str | float = "none"

    @property
    def polarization_angle_rad(self) -> float | None:
        """Angle between the electric field and the scattering plane, rad; None if unpolarised."""
        p = self.polarization
        if isinstance(p, str):
            return {"none": None, "perpendicular": math.pi / 2, "parallel": 0.0}[p]
        return math.radians(float(p))

    @property
    def gaussian_sigma_m(self) -> float:
        """Standard deviation of the Gaussian profile, m (also defined for a top-hat: NaN)."""
        if self.profile != "gaussian":
            return float("nan")
        if self.thickness_definition == "fwhm":
            return self.thickness_m / (2.0 * math.sqrt(2.0 * math.log(2.0)))
        return self.thickness_m / 4.0  # full 1/e^2 width = 4 sigma

    @property
    def half_extent_m(self) -> float:
        """Distance from the sheet plane beyond which the irradiance is zero (top-hat) or below
        3.7e-6 of the peak (Gaussian, 5 sigma), m. Integrators sample within this slab."""
        if self.profile == "tophat":
            return 0.5 * self.thickness_m
        return 5.0 * self.gaussian_sigma_m

    @property
    def effective_thickness_m(self) -> float:
        """Integral of the normalised profile across the sheet, m (top-hat: thickness; Gaussian:
        sqrt(2 pi) sigma). Sheet power per unit height = irradiance x effective thickness."""
        if self.profile == "tophat":
            return self.thickness_m
        return math.sqrt(2.0 * math.pi) * self.gaussian_sigma_m

    def profile_weight(self, s_m) -> np.ndarray:
        """Normalised profile (peak 1) at signed distance ``s_m`` from the sheet plane, m."""
        s = np.asarray(s_m, dtype=float)
        if self.profile == "tophat":
            return (np.abs(s) <= 0.5 * self.thickness_m).astype(float)
        sig = self.gaussian_sigma_m
        w = np.exp(-0.5 * (s / sig) ** 2)
        return np.where(np.abs(s) <= self.half_extent_m, w, 0.0)


@dataclass(frozen=True)
class CameraSpec:
    """The camera.

    Attributes
    ----------
    scattering_angle_deg : angle between the sheet's propagation direction and the direction
        from the sheet to the camera (90: camera perpendicular to the sheet).
    resolution : (cols, rows) pixels.
    pixel_size_m : size of one pixel in the object plane (the sheet), m (square pixels).
    projection : ``"telecentric"`` (orthographic) or ``"perspective"`` (pinhole).
    distance_m : distance from the sheet plane to the camera (pinhole or lens for perspective;
        where the telecentric rays start), m.
    lens : ``"thin"`` (a thin lens focused on the sheet mid-plane: each pixel averages the
        radiance over the object-side acceptance cone, see
        :func:`camera_acceptance_half_angle_rad`) or ``"pinhole"`` (one ray per image point:
        no aperture, no depth of field).
    f_number, aperture_diameter_m : lens aperture (exclusive). With ``lens = "thin"`` they set
        the acceptance cone; with ``"pinhole"`` they are recorded only.
    focal_length_m : focal length of the lens, m (with ``distance_m`` it gives the
        magnification, M = f / (distance - f)); None when ``magnification`` was given.
    exposure_s : exposure time, s (recorded; radiance does not depend on it).
    injector_in_frame : (col_fraction, row_fraction) of the image width/height, from the
        top-left corner, where the injector appears.
    magnification : image/object magnification of the lens (image size over object size);
        with ``sensor_pixel_m`` it also sizes the pixels, with a field of view it describes the
        lens only. sensor_pixel_m : as given in the file (None when the field of view was).
    """

    scattering_angle_deg: float = 90.0
    resolution: tuple[int, int] = (192, 320)
    pixel_size_m: float = 0.3e-3
    projection: str = "telecentric"
    distance_m: float = 0.5
    f_number: float | None = 2.8
    aperture_diameter_m: float | None = None
    exposure_s: float | None = None
    injector_in_frame: tuple[float, float] = (0.5, 0.03)
    magnification: float | None = 10.0 / 57.6
    sensor_pixel_m: float | None = None
    lens: str = "thin"
    focal_length_m: float | None = None

    @property
    def lens_magnification(self) -> float | None:
        """Image/object magnification of the lens: ``magnification`` or f / (distance - f)."""
        if self.magnification is not None:
            return float(self.magnification)
        if self.focal_length_m is not None:
            return self.focal_length_m / (self.distance_m - self.focal_length_m)
        return None

    @property
    def image_shape(self) -> tuple[int, int]:
        """(rows, cols)."""
        return (int(self.resolution[1]), int(self.resolution[0]))

    @property
    def field_of_view_m(self) -> tuple[float, float]:
        """(width, height) of the field of view in the object plane, m."""
        return (self.resolution[0] * self.pixel_size_m, self.resolution[1] * self.pixel_size_m)


@dataclass(frozen=True)
class MaterialSpec:
    """A fuel or ambient: name known to :mod:`mitsuspray.optics.materials` (or a label when
    ``index`` is given), temperature, pressure. ``index``: a user refractive-index law
    (:class:`mitsuspray.optics.index_law.IndexLaw`, from ``[fuel.index]`` / ``[ambient.index]``)
    that replaces the built-in table."""

    name: str
    temperature_K: float = 293.15
    pressure_Pa: float | None = None
    index: Any = None

    def refractive_index(self, wavelength_m: float) -> complex:
        """Complex index of this material at ``wavelength_m`` (m, vacuum)."""
        if self.index is not None:
            return complex(self.index(wavelength_m, self.temperature_K, self.pressure_Pa))
        kw = {"temperature_K": self.temperature_K}
        if self.pressure_Pa is not None:
            kw["pressure_Pa"] = self.pressure_Pa
        return complex(materials.complex_refractive_index(self.name, wavelength_m, **kw))


@dataclass(frozen=True)
class GridSpec:
    """Voxel grid options (see :mod:`mitsuspray.medium`).

    voxel_size_m : cubic voxel edge, m; None = automatic (from the pixel size and the parcel
        spacing, enlarged to respect the limits).
    resolution : (nx, ny, nz) along (e_sheet, e_axis, e_normal); None = from voxel_size_m.
    max_voxels, memory_limit_bytes : refuse (explicit size) or coarsen (automatic size) grids
        above these limits, checked before anything is allocated.
    kernel : ``"auto"`` (default: ``"gaussian"`` where the box's median width spans more than
        two pixels, else ``"cic"``, :func:`mitsuspray.medium.deposit.auto_kernel`),
        ``"gaussian"`` (an isotropic truncated Gaussian of the variance of a box of the
        smoothing length; a camera sees no squares), ``"cic"`` (cloud-in-cell, that box;
        trilinear weights to the 8 nearest voxel centres when it is one voxel) or ``"ngp"``
        (nearest grid point).
    n_size_bins : number of droplet-size classes (they serve the higher scattering orders;
        single scattering is exact per droplet).
    size_class_edges : ``"log"`` (log-spaced over the snapshot's range) or ``"light"`` (equal
        shares of the snapshot's n C_sca per class), see :mod:`mitsuspray.optics`.
    smoothing_length : width of the box a parcel's droplets are spread over (``"cic"``; the
        ``"gaussian"`` kernel has its variance), independent of the voxel size: ``"auto"``
        (one length from the median parcel spacing), ``"local"`` (per parcel, from the parcel density of its nearest
        neighbours), ``"voxel"`` (one voxel wide) or a length in m; see
        :func:`mitsuspray.medium.smoothing_lengths`.
    """

    voxel_size_m: float | None = None
    resolution: tuple[int, int, int] | None = None
    max_voxels: int = 64_000_000
    memory_limit_bytes: int = 2 * 1024**3
    kernel: str = "auto"
    n_size_bins: int = 8
    size_class_edges: str = "log"
    smoothing_length: str | float = "auto"


@dataclass(frozen=True)
class OpticsSpec:
    """Mie optics tabulation options (see :mod:`mitsuspray.optics`).

    n_mu : points of the uniform mu = cos(theta) grid of the phase tables: an odd integer in
        101..2000001, or ``"auto"`` (the default): 100001, raised where a recorded quantity
        depends on the forward peak's shape, to 16 cells across the first diffraction lobe
        (``3.83 / x`` rad) of the snapshot's largest droplet when the DBI acceptance's inner
        edge ``|theta_src - theta_L|`` or the truncation angle lies within two lobes, and to
        4 cells inside the truncation angle; rounded up to k * 50000 + 1, capped at 2000001
        with a warning (:func:`mitsuspray.optics.build.auto_n_mu`). The count used is in the
        render metadata (``optics.n_mu``, with ``optics.n_mu_rule``: what limited it).
    sub_diameters : most distinct diameters per size class whose mixture is evaluated exactly
        at the snapshot's own diameters (a class with more gets this many equal-light groups;
        without droplet counts: midpoints averaged per bin), see :mod:`mitsuspray.optics`.
    forward_truncation_deg : delta-M style forward-peak truncation angle, deg (0 = off).
    """

    n_mu: int | str = "auto"
    sub_diameters: int = 512
    forward_truncation_deg: float = 0.0


@dataclass(frozen=True)
class IntegratorSpec:
    """Monte Carlo integrator options.

    method : ``"sheet"`` (the sheet-sampling integrator) or ``"volpath"`` (stock Mitsuba).
    spp, seed : samples per pixel and seed.
    max_scattering_order : most scattering events per path (1 = single scattering).
    roulette_order : from this order on, a path continues with a fixed probability (0.9)
        and carries 1/probability (Russian roulette: unbiased).
    sheet_lobe_fraction : share of the one-sample MIS mixture that samples each new path
        direction about the direction toward the sheet's source (the rest follows the local
        phase function); 0 = plain phase sampling.
    estimator : how orders >= 2 are estimated: ``"field"`` (the default: the light scattered
        more than once as a field over the voxels, estimated once by light tracing and imaged by
        a deterministic camera pass, :mod:`mitsuspray.engine.ms_field`), ``"hybrid"`` (the
        unbiased check, light tracing
        from the sheet for every path with a scattering outside the camera's forward cone
        among its last ``forward_chain``, the camera-side walk for the rest) or ``"camera"``
        (the camera-side walk for every path).
    light_photons_per_sample : photons the hybrid estimator traces from the sheet per camera
        sample (pixels x ``spp`` x this many in all, at least 1024 x ``spp``), so that the time of the two
        parts keeps its ratio at any resolution: the camera part's noise in an axial profile
        falls with its total sample count, the light part's with its photon count.
    forward_cone_deg : half angle, deg, of the forward cone that splits the paths between the
        two estimators of ``"hybrid"`` (each path is counted once: unbiased for any angle); for
        ``"field"``, the cone about the camera direction whose scattering is kept in the camera
        ray instead of being banded (see :mod:`mitsuspray.engine.ms_field`).
    field_photons_per_spp : photons the ``"field"`` estimator traces from the sheet per sample
        per pixel of its single-scattering pass (``spp`` x this many; its noise falls as
        1/sqrt of the photons, independent of the pixel count).
    field_band_deg : width of the angular bands of the ``"field"`` estimator's last
        scattering toward the camera, deg.
    field_aim : probability, in [0, 0.5], that the ``"field"`` estimator's photon pass draws a
        scattering's direction toward the camera (uniformly in angle between the forward cone
        and ``field_aim_deg`` from the direction toward the camera) rather than from the
        droplet's phase function, the weight corrected (unbiased for any value; 0: the phase
        function alone; see :mod:`mitsuspray.engine.ms_field`).
    field_aim_deg : outer angle of that aimed cone, deg (above ``forward_cone_deg``).
    forward_chain : 2, 3, 4 or ``"auto"``: the hybrid leaves to the camera-side walk the paths
        whose last ``forward_chain`` scatterings all lie in the forward cone (the light tracer
        connects the rest through up to ``forward_chain - 1`` forward scatterings). ``"auto"``:
        4 where the 99th percentile of the grid's optical depth toward the camera reaches
        :data:`mitsuspray.engine.driver.LONG_CHAIN_CAMERA_DEPTH`, else 2 (the cheaper one where
        little light reaches the camera through forward chains).
    """

    method: str = "sheet"
    spp: int = 256
    seed: int = 0
    max_scattering_order: int = 256
    roulette_order: int = 16
    sheet_lobe_fraction: float = 0.5
    estimator: str = "field"
    light_photons_per_sample: float = 0.0625
    forward_cone_deg: float = 10.0
    forward_chain: int | str = "auto"
    field_photons_per_spp: int = 16384
    field_band_deg: float = 1.0
    field_aim: float = 0.1
    field_aim_deg: float = 60.0

    @property
    def max_depth(self) -> int:
        """Mitsuba ``max_depth`` for a camera path with this many scattering events (+1 for the
        emitter connection)."""
        return self.max_scattering_order + 1


@dataclass(frozen=True)
class RenderSpec:
    """Render options that are not the integrator's: the ``render_quick`` sample count."""

    quick_spp: int = 16


@dataclass(frozen=True)
class PlacementSpec:
    """Overrides of the snapshot's injector position and spray axis (world coordinates)."""

    origin_m: tuple[float, float, float] | None = None
    axis: tuple[float, float, float] | None = None


@dataclass(frozen=True)
class SceneSpec:
    """A complete scene. ``raw`` holds the (validated) TOML tree it came from."""

    wavelength_m: float = 650e-9
    sheet: LightSheetSpec = field(default_factory=LightSheetSpec)
    camera: CameraSpec = field(default_factory=CameraSpec)
    fuel: MaterialSpec = field(default_factory=lambda: MaterialSpec("isooctane", 293.15))
    ambient: MaterialSpec = field(default_factory=lambda: MaterialSpec("air", 293.15, 1.0e5))
    grid: GridSpec = field(default_factory=GridSpec)
    optics: OpticsSpec = field(default_factory=OpticsSpec)
    integrator: IntegratorSpec = field(default_factory=IntegratorSpec)
    render: RenderSpec = field(default_factory=RenderSpec)
    placement: PlacementSpec = field(default_factory=PlacementSpec)
    backlight: Any = None  # mitsuspray.scene.backlight.BacklightSpec of a DBI scene, else None
    sensor: SensorSpec = field(default_factory=SensorSpec)
    name: str = "scene"
    description: str = ""
    source: str = "<memory>"
    raw: dict = field(default_factory=dict, compare=False, repr=False)

    # -- materials (through mitsuspray.optics.materials) --
    def n_medium(self) -> float:
        """Real refractive index of the ambient at the scene's wavelength."""
        return float(np.real(self.ambient.refractive_index(self.wavelength_m)))

    def n_droplet(self) -> complex:
        """Refractive index of the fuel at the scene's wavelength (complex allowed)."""
        return self.fuel.refractive_index(self.wavelength_m)

    def relative_index(self) -> complex:
        """m = n_drop / n_ambient (the ambient is non-absorbing)."""
        return complex(self.n_droplet() / self.n_medium())

    def to_dict(self) -> dict:
        """Plain dict of the scene (its validated TOML tree plus resolved SI values) for JSON."""
        return {"name": self.name, "source": self.source, "toml": copy.deepcopy(self.raw),
                "wavelength_m": self.wavelength_m,
                "pixel_size_m": self.camera.pixel_size_m,
                "image_shape": list(self.camera.image_shape)}
