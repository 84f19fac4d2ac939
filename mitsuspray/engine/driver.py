"""The render driver: passes, seeds, film memory check, result and metadata."""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import numpy as np

from mitsuspray._version import __version__
from mitsuspray import _lazy
from mitsuspray import scene as scene_mod
from mitsuspray._checks import pass_seed
from mitsuspray._files import plain_json
from mitsuspray._llvm import configure, drjit as dr
from mitsuspray.parcels import ParcelCloud
from mitsuspray.engine.plugins import release_data
from mitsuspray.engine.plugins.light_tracer import light_trace
from mitsuspray.engine.camera import camera_data, lens_half_angle_rad, rescaled_geometry
from mitsuspray.engine.inputs import (RADIANCE_UNIT, RenderError, RenderInputs, beta_angles_cover, prepare,
                                      single_scattering_mu_nodes)
from mitsuspray.engine.ms_field import (FieldSettings, band_edges_rad, camera_pass_grid,
                                        check_last_scattering_bands_memory, field_image)
from mitsuspray.engine.scene_dict import load_mitsuba, mitsuba_scene
from mitsuspray.engine.settings import FIELD_MAX_CONE_DEG, MAX_PHOTONS, RenderSettings, RenderSettingsError

tqdm = _lazy.load("tqdm")

__all__ = ["RenderResult", "RenderSettings", "render_snapshot", "FILM_BYTES_PER_PIXEL"]


@dataclass(eq=False)
class RenderResult:
    """A rendered image and how it was made.

    image : (rows, cols) float64 radiance, W m^-2 sr^-1 (see module docstring);
    seconds : wall time of the Mitsuba render passes (s); spp, seed : as rendered;
    metadata : JSON-friendly dict (scene, snapshot, integrator, settings, grid, timings, versions,
    units); settings : the :class:`RenderSettings` it was rendered with.
    """

    image: np.ndarray
    seconds: float
    spp: int
    seed: int
    metadata: dict = field(default_factory=dict)
    geometry: object = None
    settings: RenderSettings | None = None


def render_snapshot(cloud: ParcelCloud, scene=None, settings: RenderSettings | None = None, *,
                    progress: bool = False, geometry=None, grid=None, optics=None,
                    inputs: RenderInputs | None = None, **overrides) -> RenderResult:
    """Render ``cloud`` with ``scene`` (default: the paper's) as the camera records it.

    Parameters
    ----------
    cloud, scene : the snapshot and the scene (a SceneSpec, a scene TOML path or None: the
        paper's); with ``inputs``, the scene is ``inputs.scene``.
    settings : a :class:`mitsuspray.engine.settings.RenderSettings` (default: the scene's,
        :meth:`RenderSettings.from_scene`).
    progress : show a tqdm progress bar over render passes.
    geometry, grid, optics : prebuilt SceneGeometry / voxel grid / OpticsTable (see prepare).
    inputs : a RenderInputs from :func:`prepare` (skips steps 1-3 of the pipeline).
    overrides : fields of :class:`RenderSettings` in place of those of ``settings`` (None:
        kept), e.g. ``spp``, ``seed``, ``method``, ``max_scattering_order``, ``resolution``
        (rows, cols), ``passes``, ``lens``, ``estimator``, ``light_photons``,
        ``roulette_order``, ``sheet_lobe_fraction``, ``single_scattering``, ``variant``,
        ``integrator_extra`` (see the class for each one's meaning and range). They are checked
        there, once, before optics and voxels are built. Each pass uses seed
        ``(seed * 1000003 + pass) mod 2**32`` (:func:`mitsuspray._checks.pass_seed`).

    Returns a :class:`RenderResult` (its ``settings``, and ``metadata["settings"]`` as a dict);
    raises :class:`RenderError` for an all-zero or non-finite image instead of returning it.
    """
    configure()  # no usable libLLVM -> LLVMNotFoundError now, before optics and voxels are built
    if settings is not None and not isinstance(settings, RenderSettings):
        raise TypeError(f"settings must be a RenderSettings, got {type(settings).__name__} "
                        "(spp, seed, ... are keywords)")
    if inputs is not None:
        if not isinstance(inputs, RenderInputs):
            raise TypeError(f"inputs must be a RenderInputs (from mitsuspray.engine.prepare), "
                            f"got {type(inputs).__name__}")
        given = [name for name, v in (("grid", grid), ("geometry", geometry), ("optics", optics)) if v is not None]
        if given:
            raise RenderError(f"render_snapshot: {', '.join(given)} and inputs= were both given; inputs already "
                              "holds its geometry, grid and optics (pass one or the other)")
        if cloud is not None and cloud is not inputs.cloud and len(inputs.cloud) and (
                len(cloud) != len(inputs.cloud) or str(cloud.source) != str(inputs.cloud.source)):
            raise RenderError(f"render_snapshot: the cloud ({cloud.source}, {len(cloud)} parcels) is not the one "
                              f"inputs= was prepared from ({inputs.cloud.source}, {len(inputs.cloud)} parcels)")
        scene = inputs.scene
    else:
        scene = scene_mod.as_scene(scene)
    # a bad argument costs no optics or voxels
    settings = (RenderSettings.from_scene(scene, **overrides) if settings is None
                else settings.with_overrides(**overrides))
    s = settings
    resolution = s.resolution
    # too many photons cost no optics or voxels either
    _light_pass_photons(s, scene, resolution if resolution is not None else scene.camera.image_shape)
    check_field_cone(s, scene)
    _check_variant(s.variant)
    if inputs is None:
        # the film is checked before optics and voxels are built, like the grid
        _check_film_memory(*(resolution if resolution is not None else scene.camera.image_shape),
                           scene)
        # the exact single-scattering coefficient must span the lens's cone of ray directions
        inputs = prepare(cloud, scene, geometry=geometry, grid=grid, optics=optics,
                         acceptance_half_angle_rad=lens_half_angle_rad(scene, s.lens))
    spp, seed, method, order, lens = s.spp, s.seed, s.method, s.max_scattering_order, s.lens
    rr, frac, estimator = s.roulette_order, s.sheet_lobe_fraction, s.estimator
    single_scattering, variant = s.single_scattering, s.variant
    integrator_extra = dict(s.integrator_extra) or None
    user_extra = tuple(sorted(s.integrator_extra))
    half_angle = lens_half_angle_rad(scene, lens)
    beta_mu = getattr(inputs.medium, "beta_mu", None) if getattr(inputs.medium, "beta", None) is not None else None
    if (single_scattering and beta_mu is not None
            and not beta_angles_cover(beta_mu, single_scattering_mu_nodes(inputs.geometry, half_angle))):
        # a pinhole's one angle would stand for every ray of the lens's cone
        raise RenderError(
            f"{scene.source}: inputs= holds the exact single scattering at {len(beta_mu)} scattering angle(s) "
            f"(cos {float(beta_mu[0]):.6f} .. {float(beta_mu[-1]):.6f}), which do not span the rays of lens = "
            f"{lens!r} (acceptance half angle {math.degrees(half_angle):.3g} deg); build them with "
            f"prepare(cloud, scene, acceptance_half_angle_rad=lens_half_angle_rad(scene, {lens!r}))")
    rows_, cols_ = resolution if resolution is not None else inputs.geometry.image_shape
    n_photons, field_photons = _light_pass_photons(s, scene, (rows_, cols_))
    hybrid = estimator == "hybrid" and method == "sheet" and order > 1
    field_ms = estimator == "field" and method == "sheet" and order > 1
    cone_deg = s.forward_cone_deg
    cos_cone = math.cos(math.radians(cone_deg))
    chain = None
    if hybrid:  # the walk keeps the paths ending in `chain` forward scatterings; its roulette
        # keeps a path with probability weight / first weight (the weight never grows: the
        # fixed survival's 1/0.9^k survivors were fireflies of 69 % in a 5-mm bin, dense spray)
        integrator_extra = {"forward_cone_cos": cos_cone, "rr_mode": "albedo",
                            "forward_vertices": forward_chain(inputs, s.forward_chain),
                            **(integrator_extra or {})}
        chain = int(integrator_extra["forward_vertices"])
    if method == "volpath" and half_angle > 0:
        raise RenderError(f"{scene.source}: the stock volpath reference models a pinhole camera; "
                          "set camera.lens = \"pinhole\" to compare with it")
    passes = s.passes
    if passes is None:
        passes = max(1, min(spp, math.ceil(spp / 8))) if progress else 1
    passes = min(passes, spp)
    base, extra = divmod(spp, passes)
    counts = [base + (1 if i < extra else 0) for i in range(passes)]
    # Mitsuba indexes one call's samples with 32-bit integers: a larger call crashes the process
    per_call = max(1, MAX_SAMPLES_PER_CALL // (int(rows_) * int(cols_)))
    counts = [min(per_call, n - k) for n in counts for k in range(0, n, per_call)]
    sampler = "multijitter" if method == "sheet" else "independent"
    if sampler == "multijitter":  # Mitsuba rounds n up to a*ceil(n/a), a = floor(sqrt(n)):
        counts = [c for n in counts for c in _multijitter_split(n)]  # split to keep spp exact

    _check_film_memory(*(resolution if resolution is not None else inputs.geometry.image_shape),
                       scene)
    if field_ms:  # the field's memory checked before the Mitsuba passes
        field_settings = FieldSettings(photons=field_photons, forward_cone_deg=cone_deg, band_deg=s.field_band_deg,
                                       seed=pass_seed(seed, LIGHT_PASS), max_order=order, aim=s.field_aim,
                                       aim_deg=s.field_aim_deg)
        camera_pass_grid(inputs, int(rows_), int(cols_), math.tan(half_angle), field_settings)
        if inputs.grid is not None and len(inputs.cloud):
            check_last_scattering_bands_memory(inputs.cloud, inputs.grid, band_edges_rad(cone_deg, s.field_band_deg),
                                               half_angle, scene.grid.memory_limit_bytes)
    t0 = time.perf_counter()
    mi, mscene, keys = mitsuba_scene(inputs, method=method, spp=counts[0],
                                     max_scattering_order=1 if field_ms else order, variant=variant,
                                     resolution=resolution, single_scattering=single_scattering,
                                     sampler=sampler, roulette_order=rr, sheet_lobe_fraction=frac,
                                     lens_tan_half_angle=math.tan(half_angle),
                                     walk_lobe_fraction=0.4 * frac,
                                     integrator_extra=integrator_extra, user_keys=user_extra)
    t_load = time.perf_counter() - t0
    acc = None
    bar = None
    if progress:
        bar = tqdm.tqdm(total=spp, unit="spp", desc="render", leave=False)
    t1 = time.perf_counter()
    try:
        for i, n in enumerate(counts if (single_scattering or not field_ms) else []):
            img = mi.render(mscene, seed=pass_seed(seed, i), spp=n)
            arr = np.array(img, dtype=np.float64)[..., 0] * n  # img is the mean of n samples
            acc = arr if acc is None else acc + arr
            if bar is not None:
                bar.update(n)
    finally:
        if bar is not None:
            bar.close()
        for k in keys:
            release_data(k)
    rows_f, cols_f = resolution if resolution is not None else inputs.geometry.image_shape
    image = acc / spp if acc is not None else np.zeros((int(rows_f), int(cols_f)))
    t_light = 0.0
    field_info = None
    if field_ms:  # orders >= 2 as a field, imaged deterministically (mitsuspray.engine.ms_field)
        t2 = time.perf_counter()
        ms, field_info = field_image(inputs, inputs.grid, image.shape[0], image.shape[1], math.tan(half_angle),
                                     field_settings)
        image = image + ms
        t_light = time.perf_counter() - t2
    if hybrid:  # the paths the camera-side walk left out, traced from the sheet (no roulette:
        # a photon's weight only falls, by the albedo, and a survivor's 1/0.9^k is a heavy tail)
        t2 = time.perf_counter()
        cam = camera_data(inputs, image.shape[0], image.shape[1], math.tan(half_angle))
        image = image + light_trace(inputs.medium, inputs.sheet, cam, n_photons=n_photons,
                                    seed=pass_seed(seed, LIGHT_PASS), max_order=order,
                                    cos_cut=cos_cone, variant=variant,
                                    forward_chain=chain)
        t_light = time.perf_counter() - t2
    seconds = time.perf_counter() - t1
    if not np.isfinite(image).all():
        raise RenderError(f"{inputs.cloud.source}: the render produced non-finite pixels")
    if float(image.max()) <= 0.0:
        crop = ""
        r0, c0 = inputs.geometry.image_shape
        if resolution is not None and int(resolution[0]) * c0 < r0 * int(resolution[1]):
            kept = resolution[0] * c0 / (resolution[1] * r0)
            crop = (f"; resolution {tuple(resolution)} keeps only the top {kept:.0%} of the {r0}x{c0} camera's "
                    "field of view (the pixel size follows the columns)")
        raise RenderError(
            f"{inputs.cloud.source}: the render is all zero: no lit droplet is seen by the "
            f"camera (coverage {inputs.geometry.coverage}); check the sheet position/height and "
            f"the camera's field of view in {scene.source}{crop}")
    meta = _metadata(inputs, mi, method=method, spp=spp, seed=seed, order=order, passes=len(counts),
                     seconds=seconds, load_seconds=t_load, variant=variant,
                     shape=image.shape, single_scattering=single_scattering,
                     roulette_order=rr, sheet_lobe_fraction=frac, lens=lens,
                     half_angle=half_angle, estimator=estimator if hybrid else "camera",
                     light_photons=n_photons if hybrid else 0,
                     forward_cone_deg=cone_deg if (hybrid or field_ms) else None, forward_chain=chain,
                     light_seconds=t_light)
    if field_ms:
        meta["integrator"]["estimator"] = "field"
        meta["integrator"]["field"] = field_info
    meta["settings"] = settings.to_dict()
    meta["settings_overrides"] = plain_json(settings.scene_overrides(scene))
    geom = inputs.geometry
    if resolution is not None:
        geom = rescaled_geometry(geom, image.shape[0], image.shape[1],
                                  geom.image_shape[1] / image.shape[1])
    return RenderResult(image=image, seconds=seconds, spp=spp, seed=seed, metadata=meta,
                        geometry=geom, settings=settings)


#: ``[integrator] forward_chain = "auto"`` takes 4 (the light tracer's connections through up
#: to three forward scatterings) where the 99th percentile of the grid's optical depth toward
#: the camera (``grid_info["p99_optical_depth_normal"]``, the columns holding droplets) is at
#: least this, else 2: the light reaching the camera through forward chains grows with the
#: depth it looks through. Measured on two kinds of scene only, the bundled sample (3.3-6.8:
#: N = 3 cost more time for no less noise per 5-mm bin) and the dense spray (22-23: per 5-mm
#: bin N = 3 cut the noise several-fold against N = 2, N = 4 halved it again for 25 % more
#: time; validation/results/ms_hybrid.md); the threshold lies between.
LONG_CHAIN_CAMERA_DEPTH = 12.0


def forward_chain(inputs, chain: int | str | None = None) -> int:
    """The hybrid's ``forward_chain`` for these inputs: ``chain`` (2, 3, 4 or "auto"; default
    the scene's ``[integrator] forward_chain``), "auto" resolved."""
    chain = inputs.scene.integrator.forward_chain if chain is None else chain
    if chain == "auto":
        tau = float(inputs.grid_info.get("p99_optical_depth_normal", 0.0) or 0.0)
        return 4 if tau >= LONG_CHAIN_CAMERA_DEPTH else 2
    return int(chain)


#: Fewest photons per spp the hybrid traces (a small image would otherwise get too few for
#: its axial profile).
MIN_PHOTONS_PER_SPP = 1024


#: Pass index whose seed (:func:`mitsuspray._checks.pass_seed`) the light tracer of the hybrid
#: estimator uses (above any camera pass count).
LIGHT_PASS = 1 << 24


#: Memory of the film and the render's working arrays per pixel, bytes: Mitsuba's film and
#: result tensor (float32) plus the float64 pass and sum images here. Measured peak resident
#: memory grows by about 40 B per pixel, independent of spp (validation/bench_render_memory.py,
#: validation/results/render_memory.md); 64 B leaves a margin.
FILM_BYTES_PER_PIXEL = 64


def _check_film_memory(rows: int, cols: int, scene) -> None:
    """Refuse a film whose memory exceeds the scene's ``[grid] memory_limit_MB`` (the same
    budget the voxel grid is checked against), before Mitsuba allocates it."""
    need = int(rows) * int(cols) * FILM_BYTES_PER_PIXEL
    limit = int(scene.grid.memory_limit_bytes)
    if need > limit:
        raise RenderError(
            f"{scene.source}: a {int(cols)}x{int(rows)} pixel film needs about {need / 2**20:.0f} MiB "
            f"for the film and the render's working arrays ({FILM_BYTES_PER_PIXEL} B per pixel), "
            f"above grid.memory_limit_MB = {limit / 2**20:.0f}; use a smaller camera.resolution "
            "or raise grid.memory_limit_MB")


def check_field_cone(s: RenderSettings, scene) -> None:
    """Refuse a forward cone over :data:`FIELD_MAX_CONE_DEG` where the field pass runs (estimator
    ``"field"``, method ``"sheet"``, orders > 1): it keeps the cone's scattering in the camera
    ray, an approximation biased beyond (validation/results/field_cone.md); the hybrid and
    single scattering take any cone in (0, 90)."""
    if (s.estimator == "field" and s.method == "sheet" and s.max_scattering_order > 1
            and s.forward_cone_deg > FIELD_MAX_CONE_DEG):
        raise RenderSettingsError(
            f"{scene.source}: forward_cone_deg (integrator.forward_cone_deg) must be an angle in "
            f"(0, {FIELD_MAX_CONE_DEG:g}] deg with estimator = 'field', got {s.forward_cone_deg!r}: the field keeps "
            "the cone's scattering in the camera ray, biased beyond (estimator = 'hybrid' takes up to 90)")
    if (s.estimator == "field" and s.method == "sheet" and s.max_scattering_order > 1 and s.field_aim > 0
            and s.field_aim_deg <= s.forward_cone_deg):
        raise RenderSettingsError(
            f"{scene.source}: field_aim_deg (integrator.field_aim_deg) must exceed forward_cone_deg = "
            f"{s.forward_cone_deg:g} deg where field_aim > 0, got {s.field_aim_deg!r} (the aimed directions lie "
            "between the two): raise field_aim_deg, or set field_aim = 0")


def _check_variant(variant: str) -> None:
    """Mitsuba set to ``variant`` now, so that a variant this machine lacks (or cannot run: a
    CUDA one without a GPU) is a :class:`RenderSettingsError` before optics and voxels."""
    try:
        load_mitsuba(variant)
    except (RuntimeError, ImportError) as exc:
        raise RenderSettingsError(f"variant must be a Mitsuba variant this machine runs, got {variant!r}: "
                                  f"{str(exc).strip().splitlines()[-1]}") from None


def _light_pass_photons(s: RenderSettings, scene, shape) -> tuple[int, int]:
    """Photons of the hybrid's and of the field's light pass for settings ``s`` on a ``shape``
    (rows, cols) image; a :class:`RenderSettingsError` where the one the render traces exceeds
    :data:`MAX_PHOTONS`."""
    rows, cols = (int(v) for v in shape)
    lp = s.light_photons
    hyb = int(lp if lp is not None else max(MIN_PHOTONS_PER_SPP * s.spp,
                                            round(s.spp * rows * cols * s.light_photons_per_sample)))
    fld = int(lp if lp is not None else s.spp * s.field_photons_per_spp)
    if s.method == "sheet" and s.max_scattering_order > 1 and s.estimator in ("hybrid", "field"):
        traced, how = ((hyb, "light_photons_per_sample x pixels") if s.estimator == "hybrid"
                       else (fld, "field_photons_per_spp"))
        if traced > MAX_PHOTONS:
            raise RenderSettingsError(
                f"{scene.source}: the light pass would trace {traced:.3g} photons (light_photons, or spp x {how}), "
                f"more than {MAX_PHOTONS:.3g} (about a day on a 2-core machine); use fewer")
    return hyb, fld


#: Most camera samples (spp x pixels) of one Mitsuba render call; more spp are split over passes.
MAX_SAMPLES_PER_CALL = 1 << 30


def _multijitter_count(n: int) -> int:
    """Sample count Mitsuba's multijitter sampler actually takes for a request of n."""
    a = max(1, math.isqrt(n))
    return a * math.ceil(n / a)


def _multijitter_split(n: int) -> list[int]:
    """Split n samples into passes whose counts multijitter keeps unchanged (sum exactly n)."""
    out = []
    while n > 0:
        c = n
        while _multijitter_count(c) != c:
            c -= 1
        out.append(c)
        n -= c
    return out


def _metadata(inputs, mi, **kw) -> dict:
    sc = inputs.scene
    cloud = inputs.cloud
    return {
        "units": RADIANCE_UNIT,
        "quantity": "radiance L = integral sigma_s p(theta) E T_sheet T_cam ds"
                    + ("" if kw["order"] == 1 else f" + orders 2..{kw['order']}"),
        "scene": {"name": sc.name, "source": str(sc.source), "spec": plain_json(sc.to_dict())},
        "snapshot": {"source": str(cloud.source), "time_s": float(cloud.time),
                     "n_parcels": int(len(cloud)), "n_droplets": float(cloud.n_droplets)},
        "integrator": {"method": kw["method"], "max_scattering_order": kw["order"],
                       "single_scattering_term": kw["single_scattering"],
                       "roulette_order": kw["roulette_order"],
                       "sheet_lobe_fraction": kw["sheet_lobe_fraction"],
                       "lens": kw["lens"],
                       "estimator": kw["estimator"], "light_photons": kw["light_photons"],
                       "forward_cone_deg": kw["forward_cone_deg"],
                       "forward_chain": kw["forward_chain"],
                       "acceptance_half_angle_deg": math.degrees(kw["half_angle"]),
                       "spp": kw["spp"], "seed": kw["seed"], "passes": kw["passes"],
                       "variant": kw["variant"]},
        "image_shape": [int(v) for v in kw["shape"]],
        "geometry": inputs.geometry.describe(),
        "grid": inputs.grid_info,
        "optics": {"n_bins": int(inputs.optics.n_bins), "n_mu": int(len(inputs.optics.mu)),
                   "n_mu_rule": dict(getattr(inputs.optics, "info", {}).get("n_mu_rule", {})),
                   "truncation_deg": float(inputs.optics.truncation_deg)},
        "seconds": {"render": kw["seconds"], "light_tracing": kw["light_seconds"],
                    "load_scene": kw["load_seconds"],
                    **{k: float(v) for k, v in inputs.seconds.items()}},
        "versions": {"mitsuba": mi.__version__, "drjit": dr.__version__,
                     "mitsuspray": __version__},
    }

