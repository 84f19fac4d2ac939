"""The render driver: passes, seeds, film memory check, result and metadata."""

from __future__ import annotations

import math
import os
import time
from dataclasses import dataclass, field

import numpy as np

from mitsuspray._version import __version__
from mitsuspray import _lazy
from mitsuspray import scene as scene_mod
from mitsuspray._checks import check_seed, pass_seed
from mitsuspray._files import plain_json
from mitsuspray._llvm import DEFAULT_VARIANT, configure, drjit as dr
from mitsuspray.parcels import ParcelCloud
from mitsuspray.engine.plugins import release_data
from mitsuspray.engine.plugins.light_tracer import light_trace
from mitsuspray.engine.camera import camera_data, lens_half_angle_rad, rescaled_geometry
from mitsuspray.engine.inputs import RADIANCE_UNIT, RenderError, RenderInputs, prepare
from mitsuspray.engine.ms_field import FieldSettings, field_image
from mitsuspray.engine.scene_dict import mitsuba_scene

tqdm = _lazy.load("tqdm")

__all__ = ["RenderResult", "render_snapshot", "FILM_BYTES_PER_PIXEL"]


@dataclass(eq=False)
class RenderResult:
    """A rendered image and how it was made.

    image : (rows, cols) float64 radiance, W m^-2 sr^-1 (see module docstring);
    seconds : wall time of the Mitsuba render passes (s); spp, seed : as rendered;
    metadata : JSON-friendly dict (scene, snapshot, integrator, grid, timings, versions, units).
    """

    image: np.ndarray
    seconds: float
    spp: int
    seed: int
    metadata: dict = field(default_factory=dict)
    geometry: object = None


def render_snapshot(cloud: ParcelCloud, scene=None, spp: int | None = None, seed: int | None = None,
                    progress: bool = False, geometry=None, grid=None, *, optics=None,
                    method: str | None = None, max_scattering_order: int | None = None,
                    resolution: tuple[int, int] | None = None, passes: int | None = None,
                    inputs: RenderInputs | None = None, variant: str = DEFAULT_VARIANT,
                    single_scattering: bool = True, roulette_order: int | None = None,
                    sheet_lobe_fraction: float | None = None,
                    lens: str | None = None, integrator_extra: dict | None = None,
                    estimator: str | None = None, light_photons: int | None = None) -> RenderResult:
    """Render ``cloud`` with ``scene`` (default: the paper's) as the camera records it.

    Parameters
    ----------
    spp, seed : samples per pixel and seed (default: the scene's [integrator] spp / seed).
    progress : show a tqdm progress bar over render passes.
    geometry, grid, optics : prebuilt SceneGeometry / voxel grid / OpticsTable (see prepare).
    method : "sheet" (default, the scene's [integrator] method) or "volpath" (stock reference).
    max_scattering_order : scattering events per path (default: the scene's
        ``[integrator] max_scattering_order``; 1 = single scattering).
    roulette_order, sheet_lobe_fraction : Russian-roulette start and MIS mixture share (default:
        the scene's ``[integrator]`` keys; see :class:`mitsuspray.scene.IntegratorSpec`).
    lens : ``"pinhole"`` or ``"thin"`` instead of the scene's ``camera.lens``.
    integrator_extra : further sheet-integrator properties (studies and benchmarks, e.g. the
        earlier estimator: ``{"walk_lobe_lit_only": False}``).
    single_scattering : include order 1 (False: orders >= 2 only, for studies).
    estimator : the scene's ``[integrator] estimator`` instead (``"hybrid"``: orders >= 2
        mostly by light tracing from the sheet, see
        :func:`mitsuspray.engine.plugins.light_tracer.light_trace`; ``"camera"``: all by the
        camera-side walk). Only the sheet method with orders >= 2 uses it.
    light_photons : photons the hybrid traces in all (default: ``spp`` x the scene's
        ``[integrator] light_photons_per_sample`` x pixels).
    resolution : (rows, cols) to render instead of the scene's (same field of view).
    passes : number of render passes the spp are split into (default: ~8 spp per pass with a
        progress bar, one pass otherwise). Each pass uses seed ``(seed * 1000003 + pass) mod 2**32``
        (:func:`mitsuspray._checks.pass_seed`); ``seed`` must lie in [0, 2**32).
    inputs : a RenderInputs from :func:`prepare` (skips steps 1-3 of the pipeline).

    Returns a :class:`RenderResult`; raises :class:`RenderError` for an all-zero or non-finite
    image instead of returning it.
    """
    configure()  # no usable libLLVM -> LLVMNotFoundError now, before optics and voxels are built
    check_seed(seed, "seed")  # a bad argument costs no optics or voxels
    if inputs is None:
        if scene is None:
            scene = scene_mod.default_scene()
        elif isinstance(scene, (str, os.PathLike)):
            scene = scene_mod.load_scene(scene)
        # the film is checked before optics and voxels are built, like the grid
        _check_film_memory(*(resolution if resolution is not None else scene.camera.image_shape),
                           scene)
        # the exact single-scattering coefficient must span the lens's cone of ray directions
        inputs = prepare(cloud, scene, geometry=geometry, grid=grid, optics=optics,
                         acceptance_half_angle_rad=lens_half_angle_rad(scene, lens))
    scene = inputs.scene
    isp = scene.integrator
    spp = int(spp if spp is not None else isp.spp)
    seed = check_seed(seed if seed is not None else isp.seed, "seed")
    method = method or isp.method
    if method not in ("sheet", "volpath"):
        raise RenderError(f"method must be 'sheet' or 'volpath', got {method!r}")
    order = int(max_scattering_order if max_scattering_order is not None else isp.max_scattering_order)
    if spp < 1:
        raise RenderError(f"spp must be >= 1, got {spp}")
    if order < 1:
        raise RenderError(f"integrator.max_scattering_order must be >= 1, got {order}")
    rr = int(roulette_order if roulette_order is not None else getattr(isp, "roulette_order", order))
    frac = float(sheet_lobe_fraction if sheet_lobe_fraction is not None
                 else getattr(isp, "sheet_lobe_fraction", 0.5))
    if rr < 1:
        raise RenderError(f"integrator.roulette_order must be >= 1, got {rr}")
    if not 0.0 <= frac < 1.0:
        raise RenderError(f"integrator.sheet_lobe_fraction must be in [0, 1), got {frac:g}")
    lens = lens or scene.camera.lens
    half_angle = lens_half_angle_rad(scene, lens)
    estimator = estimator or isp.estimator
    if estimator not in ("field", "hybrid", "camera"):
        raise RenderError(f"integrator.estimator must be 'field', 'hybrid' or 'camera', got {estimator!r}")
    rows_, cols_ = resolution if resolution is not None else inputs.geometry.image_shape
    n_photons = int(light_photons if light_photons is not None else
                    max(MIN_PHOTONS_PER_SPP * spp,
                        round(spp * rows_ * cols_ * getattr(isp, "light_photons_per_sample", 0.0625))))
    if n_photons < 1:
        raise RenderError(f"light_photons must be >= 1, got {n_photons}")
    hybrid = estimator == "hybrid" and method == "sheet" and order > 1
    field_ms = estimator == "field" and method == "sheet" and order > 1
    cone_deg = float(getattr(isp, "forward_cone_deg", 10.0))
    cos_cone = math.cos(math.radians(cone_deg))
    chain = None
    if hybrid:  # the walk keeps the paths ending in `chain` forward scatterings; its roulette
        # keeps a path with probability weight / first weight (the weight never grows: the
        # fixed survival's 1/0.9^k survivors were fireflies of 69 % in a 5-mm bin, dense spray)
        integrator_extra = {"forward_cone_cos": cos_cone, "rr_mode": "albedo",
                            "forward_vertices": forward_chain(inputs), **(integrator_extra or {})}
        chain = int(integrator_extra["forward_vertices"])
    if method == "volpath" and half_angle > 0:
        raise RenderError(f"{scene.source}: the stock volpath reference models a pinhole camera; "
                          "set camera.lens = \"pinhole\" to compare with it")
    if passes is None:
        passes = max(1, min(spp, math.ceil(spp / 8))) if progress else 1
    passes = max(1, min(int(passes), spp))
    base, extra = divmod(spp, passes)
    counts = [base + (1 if i < extra else 0) for i in range(passes)]
    sampler = "multijitter" if method == "sheet" else "independent"
    if sampler == "multijitter":  # Mitsuba rounds n up to a*ceil(n/a), a = floor(sqrt(n)):
        counts = [c for n in counts for c in _multijitter_split(n)]  # split to keep spp exact

    _check_film_memory(*(resolution if resolution is not None else inputs.geometry.image_shape),
                       scene)
    t0 = time.perf_counter()
    mi, mscene, keys = mitsuba_scene(inputs, method=method, spp=counts[0],
                                     max_scattering_order=1 if field_ms else order, variant=variant,
                                     resolution=resolution, single_scattering=single_scattering,
                                     sampler=sampler, roulette_order=rr, sheet_lobe_fraction=frac,
                                     lens_tan_half_angle=math.tan(half_angle),
                                     walk_lobe_fraction=0.4 * frac,
                                     integrator_extra=integrator_extra)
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
        ms, field_info = field_image(
            inputs, inputs.grid, image.shape[0], image.shape[1], math.tan(half_angle),
            FieldSettings(photons=int(light_photons if light_photons is not None else spp * isp.field_photons_per_spp),
                          forward_cone_deg=cone_deg, band_deg=float(isp.field_band_deg),
                          seed=pass_seed(seed, LIGHT_PASS), max_order=order))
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
        raise RenderError(
            f"{inputs.cloud.source}: the render is all zero: no lit droplet is seen by the "
            f"camera (coverage {inputs.geometry.coverage}); check the sheet position/height and "
            f"the camera's field of view in {scene.source}")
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
    geom = inputs.geometry
    if resolution is not None:
        geom = rescaled_geometry(geom, image.shape[0], image.shape[1],
                                  geom.image_shape[1] / image.shape[1])
    return RenderResult(image=image, seconds=seconds, spp=spp, seed=seed, metadata=meta,
                        geometry=geom)


#: ``[integrator] forward_chain = "auto"`` takes 4 (the light tracer's connections through up
#: to three forward scatterings) where the 99th percentile of the grid's optical depth toward
#: the camera (``grid_info["p99_optical_depth_normal"]``, the columns holding droplets) is at
#: least this, else 2: the light reaching the camera through forward chains grows with the
#: depth it looks through. Measured on two kinds of scene only, the bundled sample (3.3-6.8:
#: N = 3 cost more time for no less noise per 5-mm bin) and the dense spray (22-23: per 5-mm
#: bin N = 3 cut the noise several-fold against N = 2, N = 4 halved it again for 25 % more
#: time; validation/results/ms_hybrid.md); the threshold lies between.
LONG_CHAIN_CAMERA_DEPTH = 12.0


def forward_chain(inputs) -> int:
    """The hybrid's ``forward_chain`` for these inputs (the scene's key, "auto" resolved)."""
    chain = getattr(inputs.scene.integrator, "forward_chain", "auto")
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
                   "truncation_deg": float(inputs.optics.truncation_deg)},
        "seconds": {"render": kw["seconds"], "light_tracing": kw["light_seconds"],
                    "load_scene": kw["load_seconds"],
                    **{k: float(v) for k, v in inputs.seconds.items()}},
        "versions": {"mitsuba": mi.__version__, "drjit": dr.__version__,
                     "mitsuspray": __version__},
    }

