"""Reading and validating scene files: TOML -> :class:`~mitsuspray.scene.spec.SceneSpec`.

One file: one parse function per scene section, all through the same typed :class:`Section`
accessor, so every error is phrased the same way.

:func:`load_scene` reads a file of ``scenes/`` (or any path), :func:`scene_from_dict` validates a
parsed tree, :func:`with_overrides` applies dotted-key overrides and :func:`as_scene` turns any
scene argument (None, path, name, SceneSpec) into a SceneSpec. Every error is a
:class:`~mitsuspray.scene.spec.SceneError` naming the file and the dotted key (:class:`Section`).
The TOML file uses the units named in each key (``_mm``, ``_nm``, ``_K``, ``_Pa``, ``_s``,
``_W_m2``, ``_um``, ``_deg``).
"""

from __future__ import annotations

import copy
import math
import os
import tomllib
from pathlib import Path
from typing import Any

import numpy as np

from mitsuspray._checks import MAX_SPP
from mitsuspray.optics import materials
from mitsuspray.scene.backlight import parse_backlight
from mitsuspray.optics.index_law import IndexLawError, parse_index_law
from mitsuspray.optics.mie import ABS_M_MAX, RE_M_MIN
from mitsuspray.scene.sensor import parse_sensor_section
from mitsuspray.scene.spec import (CameraSpec, GridSpec, IntegratorSpec, LightSheetSpec, MaterialSpec, OpticsSpec,
    PlacementSpec, RenderSpec, SceneError, SceneSpec, camera_acceptance_half_angle_rad)

__all__ = ["Section", "load_scene", "default_scene", "as_scene", "scene_from_dict", "with_overrides",
           "DEFAULT_SCENE_PATH", "scenes_dir"]


def scenes_dir() -> Path:
    """Directory of the bundled scene files (``scenes/`` next to the package)."""
    here = Path(__file__).resolve().parent.parent  # mitsuspray/
    for cand in (here.parent / "scenes", here / "data" / "scenes"):
        if cand.is_dir():
            return cand
    return here.parent / "scenes"


DEFAULT_SCENE_PATH = scenes_dir() / "paper_isooctane_10MPa.toml"


class Section:
    """Typed, bounds-checked access to one TOML table; unknown keys are errors."""

    def __init__(self, data: Any, dotted: str, source: str, kind: str = "scene"):
        self.dotted = dotted
        self.source = source
        self.kind = kind  # what the file is, for messages ("scene", "measurement")
        if data is None:
            data = {}
        if not isinstance(data, dict):
            raise SceneError(f"{source}: [{dotted}] must be a table, got {type(data).__name__}")
        self.data = data
        self.used: set[str] = set()

    def _name(self, key: str) -> str:
        return f"{self.dotted}.{key}" if self.dotted else key

    def err(self, key: str, msg: str) -> SceneError:
        return SceneError(f"{self.source}: {self._name(key)} {msg}")

    def has(self, key: str) -> bool:
        return key in self.data

    def get(self, key: str, default=None):
        self.used.add(key)
        return self.data.get(key, default)

    def number(self, key: str, default, *, gt=None, ge=None, lt=None, le=None, integer=False,
               allow_none=False):
        if key not in self.data:
            self.used.add(key)
            return default
        v = self.get(key)
        if v is None and allow_none:
            return None
        if isinstance(v, bool) or not isinstance(v, (int, float)):
            raise self.err(key, f"must be a number, got {v!r}")
        if integer:
            if isinstance(v, float):
                if not v.is_integer():
                    raise self.err(key, f"must be an integer, got {v!r}")
                v = int(v)
        else:
            v = float(v)
        if not math.isfinite(v):
            raise self.err(key, f"must be finite, got {v!r}")
        if gt is not None and not v > gt:
            raise self.err(key, f"must be > {gt:g}, got {v:g}")
        if ge is not None and not v >= ge:
            raise self.err(key, f"must be >= {ge:g}, got {v:g}")
        if lt is not None and not v < lt:
            raise self.err(key, f"must be < {lt:g}, got {v:g}")
        if le is not None and not v <= le:
            raise self.err(key, f"must be <= {le:g}, got {v:g}")
        return v

    def choice(self, key: str, default: str, options: tuple[str, ...]) -> str:
        v = self.get(key, default)
        if not isinstance(v, str) or v.lower() not in options:
            raise self.err(key, f"must be one of {', '.join(repr(o) for o in options)}, got {v!r}")
        return v.lower()

    def string(self, key: str, default: str) -> str:
        v = self.get(key, default)
        if not isinstance(v, str) or not v.strip():
            raise self.err(key, f"must be a non-empty string, got {v!r}")
        return v

    def vector(self, key: str, n: int, default=None, *, positive=False, integer=False,
               unit=False):
        if key not in self.data:
            self.used.add(key)
            return default
        v = self.get(key)
        if not isinstance(v, (list, tuple)) or len(v) != n or any(
                isinstance(x, bool) or not isinstance(x, (int, float)) for x in v):
            raise self.err(key, f"must be a list of {n} numbers, got {v!r}")
        if integer:
            if any(isinstance(x, float) and not x.is_integer() for x in v):
                raise self.err(key, f"must hold integers, got {v!r}")
            out = tuple(int(x) for x in v)
        else:
            out = tuple(float(x) for x in v)
        if not all(math.isfinite(x) for x in out):
            raise self.err(key, f"must be finite, got {v!r}")
        if positive and any(x <= 0 for x in out):
            raise self.err(key, f"must be > 0 in every component, got {v!r}")
        if unit and math.sqrt(sum(x * x for x in out)) == 0:
            raise self.err(key, "must not be the zero vector")
        return out

    def done(self, subsections: tuple[str, ...] = ()) -> None:
        unknown = sorted(set(self.data) - self.used - set(subsections))
        if unknown:
            known = sorted(self.used)
            raise SceneError(
                f"{self.source}: unknown {self.kind} key {self._name(unknown[0])!r}"
                + (f" (and {len(unknown) - 1} more)" if len(unknown) > 1 else "")
                + f"; known keys here: {', '.join(known)}")


_SECTIONS = ("wavelength", "placement", "sheet", "camera", "fuel", "ambient", "grid", "optics",
             "integrator", "render", "backlight", "sensor")


def _parse_wavelength(top: Section, src: str) -> float:
    if top.has("wavelength_nm") and "wavelength" in top.data:
        raise SceneError(f"{src}: give the wavelength once: wavelength_nm or [wavelength] nm")
    if "wavelength" in top.data:
        sec = Section(top.data["wavelength"], "wavelength", src)
        nm = sec.number("nm", 650.0, gt=0)
        sec.done()
    else:
        nm = top.number("wavelength_nm", 650.0, gt=0)
    if not 100.0 <= nm <= 20000.0:
        raise SceneError(f"{src}: wavelength {nm:g} nm is outside 100..20000 nm")
    return nm * 1e-9


def _parse_sheet(sec: Section) -> LightSheetSpec:
    d = LightSheetSpec()
    thickness = sec.number("thickness_mm", d.thickness_m * 1e3, gt=0) * 1e-3
    profile = sec.choice("profile", d.profile, ("tophat", "gaussian"))
    tdef = sec.choice("thickness_definition", d.thickness_definition, ("fwhm", "1/e2"))
    if sec.has("thickness_definition") and profile == "tophat":
        raise sec.err("thickness_definition", "applies only to profile = 'gaussian'")
    height = sec.number("height_mm", d.height_m * 1e3, gt=0) * 1e-3
    center = sec.number("axial_center_mm", None, allow_none=True)
    direction = sec.vector("direction", 3, None, unit=True)
    offset = sec.number("offset_mm", 0.0) * 1e-3
    # <= 1e20 W/m^2 (a 1 J, 10 ns pulse on 1 mm^2 is 1e14): radiance must stay in float32
    irr = sec.number("irradiance_W_m2", d.irradiance_W_m2, gt=0, le=MAX_IRRADIANCE_W_M2)
    pol = sec.get("polarization", "none")
    if isinstance(pol, str):
        if pol.lower() not in ("none", "perpendicular", "parallel"):
            raise sec.err("polarization", "must be 'none', 'perpendicular', 'parallel' or an "
                          f"angle in degrees, got {pol!r}")
        pol = pol.lower()
    elif isinstance(pol, bool) or not isinstance(pol, (int, float)) or not math.isfinite(pol):
        raise sec.err("polarization", f"must be a string or an angle in degrees, got {pol!r}")
    else:
        pol = float(pol)
    sec.done()
    return LightSheetSpec(
        thickness_m=thickness, profile=profile, thickness_definition=tdef, height_m=height,
        axial_center_m=None if center is None else center * 1e-3, direction=direction,
        offset_m=offset, irradiance_W_m2=irr, polarization=pol)


#: Farthest perspective camera, in field-of-view widths: beyond it the rays are parallel to
#: within 0.03 deg (telecentric is the same camera), and far beyond it Mitsuba's float32 ray
#: origins lose the voxels (the image goes wrong with no error).
MAX_PERSPECTIVE_DISTANCE_FOV = 1000.0


#: Longest ``camera.exposure_s`` (the bound of ``sensor.exposure_s``), s.
MAX_EXPOSURE_S = 10.0


#: Largest sheet irradiance, W/m^2: far above any pulsed laser sheet, and low enough that the
#: radiance (float32 in Mitsuba, ~1e-4 of the irradiance per sr and less) cannot overflow.
MAX_IRRADIANCE_W_M2 = 1e20


def _parse_camera(sec: Section) -> CameraSpec:
    d = CameraSpec()
    angle = sec.number("scattering_angle_deg", 90.0, gt=0, lt=180)
    res = sec.vector("resolution", 2, d.resolution, positive=True, integer=True)
    if max(res) > 16384:
        raise sec.err("resolution", f"must be <= 16384 pixels per side, got {list(res)}")
    fov = sec.get("field_of_view_mm", None)
    mag = sec.number("magnification", None, gt=0, allow_none=True)
    spix = sec.number("sensor_pixel_um", None, gt=0, allow_none=True)
    focal = sec.number("focal_length_mm", None, gt=0, allow_none=True)
    projection = sec.choice("projection", "telecentric", ("telecentric", "perspective"))
    lens = sec.choice("lens", d.lens, ("pinhole", "thin"))
    dist = sec.number("distance_mm", d.distance_m * 1e3, gt=0) * 1e-3
    if mag is not None and focal is not None:
        raise sec.err("focal_length_mm", "and camera.magnification are exclusive (the focal "
                      "length and camera.distance_mm fix the magnification)")
    lens_mag = mag
    if focal is not None:
        if not dist > focal * 1e-3:
            raise sec.err("focal_length_mm", f"= {focal:g} cannot focus on the sheet at "
                          f"camera.distance_mm = {dist * 1e3:g}: a real image needs distance > "
                          "focal length")
        lens_mag = focal * 1e-3 / (dist - focal * 1e-3)
    fov_pixel = None
    if fov is not None:
        if isinstance(fov, (int, float)) and not isinstance(fov, bool):
            if not (math.isfinite(fov) and fov > 0):
                raise sec.err("field_of_view_mm", f"must be > 0, got {fov!r}")
            fov_pixel = float(fov) * 1e-3 / res[0]
        else:
            w, h = sec.vector("field_of_view_mm", 2, None, positive=True)
            fov_pixel = w * 1e-3 / res[0]
            if abs(h * 1e-3 / res[1] - fov_pixel) > 1e-6 * fov_pixel:
                raise sec.err("field_of_view_mm", f"{[w, h]} with resolution {list(res)} gives "
                              "non-square pixels; give the width only or matching values")
    if spix is not None:
        if lens_mag is None:
            raise sec.err("sensor_pixel_um", "needs camera.magnification (or focal_length_mm "
                          "with distance_mm) too: pixel = sensor pixel / magnification")
        pixel = spix * 1e-6 / lens_mag
        if fov_pixel is not None and abs(pixel / fov_pixel - 1) > 0.01:
            key = "focal_length_mm" if focal is not None else "magnification"
            raise sec.err(key, f"= {focal if focal is not None else mag:g} cannot form the stated "
                          f"field of view: {res[0]} sensor pixels of {spix:g} um at magnification "
                          f"{lens_mag:.4g} see {res[0] * pixel * 1e3:.4g} mm, camera."
                          f"field_of_view_mm gives {res[0] * fov_pixel * 1e3:.4g} mm")
    elif fov_pixel is not None:
        pixel = fov_pixel
    elif mag is not None and fov is None and focal is None and "magnification" in sec.data:
        raise sec.err("magnification", "needs sensor_pixel_um too (pixel = sensor pixel / "
                      "magnification), or camera.field_of_view_mm")
    else:
        pixel = d.pixel_size_m
    fnum = sec.number("f_number", None, allow_none=True)
    apd = sec.number("aperture_diameter_mm", None, allow_none=True)
    if fnum is not None and apd is not None:
        raise sec.err("f_number", "and aperture_diameter_mm are exclusive")
    if apd is not None and not apd > 0:
        raise sec.err("aperture_diameter_mm", f"= {apd:g} is a closed aperture: no light reaches "
                      "the sensor (for a camera without aperture use camera.lens = \"pinhole\")")
    if fnum is not None and not fnum >= 0.5:
        raise sec.err("f_number", f"= {fnum:g} is not an aperture a lens in air can have (f/0 "
                      "would be an infinite aperture; the limit is f/0.5)")
    if fnum is None and apd is None:
        fnum = d.f_number
    if lens_mag is None and mag is None and focal is None:
        lens_mag = d.magnification
    if lens == "thin" and fnum is not None and lens_mag is None:
        raise sec.err("lens", "= \"thin\" with f_number needs camera.magnification or "
                      "focal_length_mm (with distance_mm) for the acceptance cone")
    # <= 10 s, as sensor.exposure_s: 1e300 ran the render and then failed in numpy's Poisson
    exp = sec.number("exposure_s", None, gt=0, le=MAX_EXPOSURE_S, allow_none=True)
    inj = sec.vector("injector_in_frame", 2, d.injector_in_frame)
    sec.done()
    fov_w = res[0] * pixel
    if projection == "perspective" and dist < 2 * fov_w:
        raise sec.err("distance_mm", f"= {dist * 1e3:g} is closer than twice the field of view "
                      f"width ({fov_w * 1e3:g} mm); the camera would sit inside the spray")
    if projection == "perspective" and dist > MAX_PERSPECTIVE_DISTANCE_FOV * fov_w:
        raise sec.err("distance_mm", f"= {dist * 1e3:g} is more than {MAX_PERSPECTIVE_DISTANCE_FOV:g}"
                      f" times the field of view width ({fov_w * 1e3:g} mm): the rays are parallel"
                      " to within 0.03 deg there and single-precision positions so far away lose"
                      " the voxels; use camera.projection = \"telecentric\"")
    spec = CameraSpec(
        scattering_angle_deg=angle, resolution=(int(res[0]), int(res[1])), pixel_size_m=pixel,
        projection=projection, distance_m=dist, f_number=fnum,
        aperture_diameter_m=None if apd is None else apd * 1e-3, exposure_s=exp,
        injector_in_frame=(float(inj[0]), float(inj[1])),
        magnification=None if focal is not None else lens_mag,
        sensor_pixel_m=None if spix is None else spix * 1e-6, lens=lens,
        focal_length_m=None if focal is None else focal * 1e-3)
    if lens == "thin" and camera_acceptance_half_angle_rad(spec) >= math.radians(30):
        raise sec.err("f_number" if fnum is not None else "aperture_diameter_mm",
                      f"gives an acceptance half-angle of "
                      f"{math.degrees(camera_acceptance_half_angle_rad(spec)):.1f} deg; the thin-lens "
                      "model (paraxial cone about the camera direction) is valid below 30 deg")
    return spec



def _parse_material(sec: Section, default: MaterialSpec) -> MaterialSpec:
    law = None
    if "index" in sec.data:
        try:
            law = parse_index_law(sec.data["index"], f"{sec.dotted}.index")
        except IndexLawError as exc:
            raise SceneError(f"{sec.source}: {exc}") from None
        if sec.dotted == "ambient" and (law.k != 0.0 or any(law.table_k)):
            raise SceneError(f"{sec.source}: ambient.index: an absorbing ambient (k > 0) is "
                             "not supported by the Mie optics; give k = 0")
    name = sec.string("name", "user-defined" if law is not None else default.name).lower()
    temp = sec.number("temperature_K", default.temperature_K, gt=0, le=2000)
    pres = sec.number("pressure_Pa", default.pressure_Pa, gt=0, allow_none=True)
    if pres is not None and pres > 1e9:
        raise sec.err("pressure_Pa", f"must be <= 1e9, got {pres:g}")
    sec.done(subsections=("index",))
    if sec.dotted == "fuel" and law is None and name in GAS_MATERIALS:
        raise sec.err("name", f"= {name!r} is a gas: the droplets must be a liquid "
                      f"(one of {', '.join(m for m in materials.MATERIALS if m not in GAS_MATERIALS)}, "
                      "or [fuel.index])")
    return MaterialSpec(name=name, temperature_K=temp, pressure_Pa=pres, index=law)


#: Materials of :data:`mitsuspray.optics.materials.MATERIALS` that are gases (ambients only).
GAS_MATERIALS = ("air", "nitrogen")


#: Smallest ``[grid] memory_limit_MB``: 1 MiB (a 128x128 film; a tiny grid).
MIN_MEMORY_LIMIT_MB = 1.0


def _parse_grid(sec: Section) -> GridSpec:
    d = GridSpec()
    vs = sec.get("voxel_size_mm", "auto")
    if isinstance(vs, str):
        if vs.lower() != "auto":
            raise sec.err("voxel_size_mm", f"must be a number of mm or 'auto', got {vs!r}")
        voxel = None
    else:
        voxel = sec.number("voxel_size_mm", None, gt=0) * 1e-3
    res = sec.vector("resolution", 3, None, positive=True, integer=True)
    if res is not None and voxel is not None:
        raise sec.err("resolution", "and voxel_size_mm are exclusive")
    maxv = sec.number("max_voxels", d.max_voxels, gt=0, integer=True)
    # >= 1 MiB: below it no grid or film fits, and the budget would read "= 0" in messages
    mem = sec.number("memory_limit_MB", d.memory_limit_bytes / 2**20, ge=MIN_MEMORY_LIMIT_MB)
    kernel = sec.choice("kernel", d.kernel, ("auto", "cic", "gaussian", "ngp"))
    nb = sec.number("n_size_bins", d.n_size_bins, ge=1, le=255, integer=True)
    edges = sec.choice("size_class_edges", d.size_class_edges, ("log", "light"))
    sm = sec.get("smoothing_length_mm", d.smoothing_length)
    if isinstance(sm, str):
        if sm.lower() not in ("auto", "local", "voxel"):
            raise sec.err("smoothing_length_mm", f"must be 'auto', 'local', 'voxel' or a length "
                          f"in mm, got {sm!r}")
        sm = sm.lower()
    else:
        sm = sec.number("smoothing_length_mm", None, gt=0) * 1e-3
    if sm != "voxel" and kernel == "ngp" and sec.has("smoothing_length_mm"):
        raise sec.err("smoothing_length_mm", "needs grid.kernel = 'cic' (the nearest-grid-point "
                      "kernel puts a parcel into one voxel); use 'voxel' or kernel = 'cic'")
    sec.done()
    if res is not None and math.prod(res) > maxv:
        raise sec.err("resolution", f"{list(res)} has {math.prod(res)} voxels, above "
                      f"grid.max_voxels = {maxv}")
    return GridSpec(voxel_size_m=voxel, resolution=res, max_voxels=int(maxv),
                    memory_limit_bytes=int(mem * 2**20), kernel=kernel, n_size_bins=int(nb),
                    size_class_edges=edges, smoothing_length=sm)


def _parse_optics(sec: Section) -> OpticsSpec:
    d = OpticsSpec()
    n_mu = sec.get("n_mu", d.n_mu)
    if isinstance(n_mu, str):
        if n_mu.strip().lower() != "auto":
            raise sec.err("n_mu", f"must be an integer in 101..2000001 or 'auto', got {n_mu!r}")
        n_mu = "auto"
    else:
        n_mu = int(sec.number("n_mu", d.n_mu, ge=101, le=2_000_001, integer=True))
    sub = sec.number("sub_diameters", d.sub_diameters, ge=1, le=1024, integer=True)
    tr = sec.get("forward_truncation_deg", 0.0)
    if isinstance(tr, str) and tr.lower() == "none":
        tr = 0.0
    elif isinstance(tr, str):
        raise sec.err("forward_truncation_deg", f"must be an angle in degrees or 'none', got {tr!r}")
    else:
        tr = sec.number("forward_truncation_deg", 0.0, ge=0, lt=90)
    # the table's cosines are uniform on [-1, 1]: its last cell ends at 1 - 2/(n-1) ("auto"
    # gives the truncation angle cells of its own)
    if tr > 0 and n_mu != "auto":
        smallest = math.degrees(math.acos(1.0 - 2.0 / (int(n_mu) - 1)))
        if tr <= smallest:
            raise sec.err("forward_truncation_deg", f"= {tr:g} lies inside the last cell of the "
                          f"optics.n_mu = {int(n_mu)} table, whose smallest angle is "
                          f"{smallest:.3g} deg; use a larger angle, 0 for none, or more points")
    sec.done()
    return OpticsSpec(n_mu=n_mu, sub_diameters=int(sub), forward_truncation_deg=float(tr))


def _parse_integrator(sec: Section) -> IntegratorSpec:
    d = IntegratorSpec()
    method = sec.choice("method", d.method, ("sheet", "volpath"))
    spp = sec.number("spp", d.spp, ge=1, le=MAX_SPP, integer=True)
    seed = sec.number("seed", d.seed, ge=0, lt=2**32, integer=True)
    order = sec.get("max_scattering_order", d.max_scattering_order)
    if isinstance(order, (int, float)) and not isinstance(order, bool) and order < 1:
        raise sec.err("max_scattering_order", f"must be >= 1 (1 = single scattering), got {order!r}")
    order = sec.number("max_scattering_order", d.max_scattering_order, ge=1, le=100_000,
                       integer=True)
    rr = sec.number("roulette_order", d.roulette_order, ge=1, integer=True)
    frac = sec.number("sheet_lobe_fraction", d.sheet_lobe_fraction, ge=0, lt=1)
    est = sec.choice("estimator", d.estimator, ("field", "hybrid", "camera"))
    photons = sec.number("light_photons_per_sample", d.light_photons_per_sample, gt=0, le=1 << 20)
    cone = sec.number("forward_cone_deg", d.forward_cone_deg, gt=0, lt=90)
    chain = sec.get("forward_chain", d.forward_chain)
    if chain != "auto":
        if isinstance(chain, bool) or not isinstance(chain, (int, float)) or chain not in (2, 3, 4):
            raise sec.err("forward_chain", f"must be \"auto\", 2, 3 or 4, got {chain!r}")
        chain = int(chain)
    f_photons = sec.number("field_photons_per_spp", d.field_photons_per_spp, ge=1, le=1 << 24, integer=True)
    f_band = sec.number("field_band_deg", d.field_band_deg, ge=0.05, le=10)
    f_aim = sec.number("field_aim", d.field_aim, ge=0, le=0.5)
    f_aim_deg = sec.number("field_aim_deg", d.field_aim_deg, gt=0, le=180)
    sec.done()
    return IntegratorSpec(method=method, spp=int(spp), seed=int(seed),
                          max_scattering_order=int(order), roulette_order=int(rr),
                          sheet_lobe_fraction=float(frac), estimator=est,
                          light_photons_per_sample=float(photons), forward_cone_deg=float(cone),
                          forward_chain=chain, field_photons_per_spp=int(f_photons),
                          field_band_deg=float(f_band), field_aim=float(f_aim),
                          field_aim_deg=float(f_aim_deg))


def _check_materials(source: str, wavelength_m: float, fuel: MaterialSpec,
                     ambient: MaterialSpec) -> None:
    """Ask mitsuspray.optics.materials for both indices now, so an unknown name or a temperature
    outside a liquid's data range is reported with its scene key, not at render time."""
    for key, spec in (("fuel", fuel), ("ambient", ambient)):
        if spec.index is not None:
            try:
                spec.refractive_index(wavelength_m)
            except IndexLawError as exc:
                raise SceneError(f"{source}: {exc}") from None
            continue
        kw = {"temperature_K": spec.temperature_K}
        if spec.pressure_Pa is not None:
            kw["pressure_Pa"] = spec.pressure_Pa
        try:
            materials.refractive_index(spec.name, wavelength_m, **kw)
        except (ValueError, KeyError) as exc:
            raise SceneError(f"{source}: {key}.name = {spec.name!r} at {spec.temperature_K:g} K, "
                             f"{wavelength_m * 1e9:g} nm: {exc}") from None
    n_f = complex(fuel.refractive_index(wavelength_m))
    n_a = float(np.real(ambient.refractive_index(wavelength_m)))
    m = n_f / n_a
    key = "fuel.index" if fuel.index is not None else "fuel.name"
    def fmt(z):
        return f"{z.real:.6g}" + (f" + {z.imag:.3g}i" if z.imag else "")

    at = f"at {wavelength_m * 1e9:g} nm: m = n_fuel / n_ambient = {fmt(n_f)} / {n_a:.6g} = {fmt(m)}"
    if abs(m - 1) < MIN_INDEX_CONTRAST:  # C_sca ~ |m - 1|^2: nothing a camera could record
        raise SceneError(f"{source}: {key}: the droplets do not scatter {at}, the ambient's own "
                         "index; check fuel.index / fuel.name against ambient")
    if m.real < RE_M_MIN:  # the Mie core refuses it at render time, naming neither file nor key
        raise SceneError(f"{source}: {key}: Re m = {m.real:.4g} {at}, below the Mie core's limit "
                         f"Re m >= {RE_M_MIN:g}")
    if abs(m) > ABS_M_MAX:
        raise SceneError(f"{source}: {key}: |m| = {abs(m):.4g} {at}, above the Mie core's limit "
                         f"|m| <= {ABS_M_MAX:g}")


#: Smallest |m - 1| of a scene (the droplets' index contrast with the ambient): the scattering
#: cross section falls as |m - 1|^2, so below this the image is ~1e-12 of a fuel spray's.
MIN_INDEX_CONTRAST = 1e-6


def scene_from_dict(data: dict, source: str = "<dict>") -> SceneSpec:
    """Validate a scene tree (as read from TOML) and build a :class:`SceneSpec`.

    Raises :class:`SceneError` naming ``source`` and the dotted key for unknown keys and
    impossible values.
    """
    if not isinstance(data, dict):
        raise SceneError(f"{source}: a scene must be a table")
    top = Section(data, "", source)
    name = top.string("name", Path(source).stem if source not in ("<dict>", "<memory>") else "scene")
    desc = top.get("description", "")
    if not isinstance(desc, str):
        raise top.err("description", "must be a string")
    wl = _parse_wavelength(top, source)
    sec = lambda k: Section(data.get(k), k, source)  # noqa: E731

    pl = sec("placement")
    origin = pl.vector("origin_m", 3, None)
    axis = pl.vector("axis", 3, None, unit=True)
    pl.done()
    sheet = _parse_sheet(sec("sheet"))
    camera = _parse_camera(sec("camera"))
    fuel = _parse_material(sec("fuel"), MaterialSpec("isooctane", 293.15))
    ambient = _parse_material(sec("ambient"), MaterialSpec("air", 293.15, 1.0e5))
    grid = _parse_grid(sec("grid"))
    optics = _parse_optics(sec("optics"))
    integ = _parse_integrator(sec("integrator"))
    rs = sec("render")
    quick = rs.number("quick_spp", RenderSpec().quick_spp, ge=1, le=MAX_SPP, integer=True)
    rs.done()
    backlight = None
    if "backlight" in data:
        backlight = parse_backlight(sec("backlight"), camera)
    sensor = parse_sensor_section(sec("sensor"), camera)  # camera counts and noise (mitsuspray.instrument.sensor)
    top.done(subsections=_SECTIONS)
    _check_materials(source, wl, fuel, ambient)
    if sheet.direction is not None and axis is not None:
        a = np.asarray(axis) / np.linalg.norm(axis)
        s = np.asarray(sheet.direction) / np.linalg.norm(sheet.direction)
        if abs(float(a @ s)) > 1e-3:
            raise SceneError(f"{source}: sheet.direction {list(sheet.direction)} is not "
                             f"perpendicular to placement.axis {list(axis)} (cos = {a @ s:.4f})")
    return SceneSpec(
        wavelength_m=wl, sheet=sheet, camera=camera, fuel=fuel, ambient=ambient, grid=grid,
        optics=optics, integrator=integ, render=RenderSpec(quick_spp=int(quick)),
        placement=PlacementSpec(origin_m=origin, axis=axis), backlight=backlight, sensor=sensor,
        name=name,
        description=desc,
        source=source, raw=copy.deepcopy(data))


def load_scene(path: str | Path | None = None, overrides: dict | None = None) -> SceneSpec:
    """Read a scene TOML file (``None``: the paper's default scene).

    ``overrides`` maps dotted keys to values in the file's units, e.g.
    ``{"camera.resolution": [128, 128], "integrator.spp": 16}``; they are validated like the
    file's own keys.
    """
    path = Path(path) if path is not None else DEFAULT_SCENE_PATH
    if not path.is_file():
        raise SceneError(f"scene file {str(path)!r} does not exist")
    try:
        with open(path, "rb") as fh:
            data = tomllib.load(fh)
    except tomllib.TOMLDecodeError as exc:
        raise SceneError(f"{path}: not valid TOML ({exc})") from None
    except UnicodeDecodeError as exc:
        raise SceneError(f"{path}: not a text file in UTF-8 (byte {exc.start}: {exc.reason}); "
                         "expected a scene TOML file") from None
    if overrides:
        data = _apply_overrides(data, overrides)
    return scene_from_dict(data, str(path))


def default_scene() -> SceneSpec:
    """The paper's experiment, ``scenes/paper_isooctane_10MPa.toml``."""
    return load_scene(DEFAULT_SCENE_PATH)


def as_scene(scene) -> SceneSpec:
    """A scene argument as a :class:`SceneSpec`: ``None`` is the paper's scene, a path is read
    with :func:`load_scene`, a SceneSpec is returned as it is; anything else is a SceneError."""
    if scene is None:
        return default_scene()
    if isinstance(scene, (str, os.PathLike)):
        return load_scene(scene)
    if isinstance(scene, SceneSpec):
        return scene
    raise SceneError(f"scene must be a SceneSpec, a scene TOML path or None, got {type(scene).__name__}")


def _apply_overrides(data: dict, overrides: dict) -> dict:
    data = copy.deepcopy(data)
    for key, value in overrides.items():
        parts = key.split(".")
        node = data
        for p in parts[:-1]:
            node = node.setdefault(p, {})
            if not isinstance(node, dict):
                raise SceneError(f"override {key!r}: {p!r} is not a table")
        node[parts[-1]] = value
    return data


def with_overrides(scene: SceneSpec, overrides: dict) -> SceneSpec:
    """A copy of ``scene`` with dotted-key overrides (file units) applied and re-validated."""
    return scene_from_dict(_apply_overrides(scene.raw, overrides), scene.source)


# --------------------------------------------------------------------------- geometry
