"""The renders: the camera's physics through Mitsuba (:mod:`mitsuspray.engine`).

``render`` -- the converged reference: the conventional planar Mie image, every scattering
order (Russian roulette), the full Mie phase function and the scene's camera lens, at
``integrator.spp``. ``render_quick`` -- the same physics at ``render.quick_spp``.
``render_ss`` -- single scattering only (``integrator.max_scattering_order = 1``,
:data:`SS_OVERRIDES`) at ``integrator.spp`` on the same optics and grid: the image without the
multiply scattered light, which is what a SLIPI measurement (structured laser illumination
planar imaging; Berrocal et al. 2008, Kristensson et al. 2011) approximates.
``render_unbiased`` -- the render's physics without the field estimator (light tracing from the
sheet and the camera-side walk; ``integrator.estimator = "hybrid"``), opt-in.

Every render's metadata goes to the snapshot result's ``metadata["render"]`` under its key
(``full``, ``quick``, ``ss``, ``unbiased``).
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from mitsuspray import engine as _engine
from mitsuspray import scene as _scene
from mitsuspray._checks import SEED_LIMIT
from mitsuspray.models.registry import ABSOLUTE, ModelSpec, register
from mitsuspray.models.sets import DEFAULTS, VOXEL_PARCELS

__all__ = ["SS_OVERRIDES", "REMOVED_MODELS"]

#: Scene overrides (dotted keys, file units) of ``render_ss``: single scattering only; optics,
#: grid and geometry are those of ``render``.
SS_OVERRIDES = {"integrator.max_scattering_order": 1}
#: Model names that no longer exist, with what replaced them (the pipeline's error message).
REMOVED_MODELS = {"render_ms": "render is the multiple-scattering render now (full phase "
                               "function, every order); render_ss is single scattering"}
_META = "render"  # the key of the renders' metadata in the snapshot result


def _seed(sc, ctx) -> int:
    return int(sc.integrator.seed if ctx.seed is None else ctx.seed)


def _render(cloud, geometry, ctx, *, spp: int, seed: int, meta_key: str, extra_meta=None, **kw):
    opt, grid = ctx.optics_and_grid(cloud, geometry)  # the same grid as ``incoherent``
    res = _engine.render_snapshot(cloud, geometry.scene, spp=int(spp), seed=seed, geometry=geometry,
                                  grid=grid, optics=opt, **kw)
    ctx.shared.setdefault(_META, {})[meta_key] = {**res.metadata, **(extra_meta or {})}
    return np.asarray(res.image, dtype=np.float64), int(res.spp)


def _full_spp(sc, ctx) -> int:
    return sc.integrator.spp if ctx.full_spp is None else ctx.full_spp


def _run_render_quick(cloud, geometry, ctx):
    sc = geometry.scene
    spp = sc.render.quick_spp if ctx.quick_spp is None else ctx.quick_spp
    # seed + 1: independent of the reference's samples, so its error is not understated
    return _render(cloud, geometry, ctx, spp=spp, seed=(_seed(sc, ctx) + 1) % SEED_LIMIT, meta_key="quick")


def _run_render(cloud, geometry, ctx):
    sc = geometry.scene
    return _render(cloud, geometry, ctx, spp=_full_spp(sc, ctx), seed=_seed(sc, ctx), meta_key="full")


def _run_render_unbiased(cloud, geometry, ctx):
    sc = geometry.scene
    return _render(cloud, geometry, ctx, spp=_full_spp(sc, ctx), seed=_seed(sc, ctx), meta_key="unbiased",
                   estimator="hybrid")


def _run_render_ss(cloud, geometry, ctx):
    sc = _scene.with_overrides(geometry.scene, SS_OVERRIDES)  # only integrator keys differ from render
    return _render(cloud, replace(geometry, scene=sc), ctx, spp=_full_spp(sc, ctx), seed=_seed(sc, ctx),
                   meta_key="ss", extra_meta={"overrides": dict(SS_OVERRIDES)})


def _metadata(ctx) -> dict:
    return {_META: ctx.shared.get(_META, {})}


for _spec in (
    ModelSpec("render_ss", _run_render_ss, ABSOLUTE, "render", "render, single scattering (SLIPI-like)",
              "the same render with single scattering only (what a SLIPI measurement approximates)",
              sets=DEFAULTS, color="tab:purple", marker="P", linestyle="--", parcels=VOXEL_PARCELS, order=70,
              metadata=_metadata),
    ModelSpec("render_quick", _run_render_quick, ABSOLUTE, "render", "render (quick)",
              "the render's physics (every scattering order, full Mie phase, the scene's lens) with few "
              "samples per pixel (scene key render.quick_spp)", sets=DEFAULTS, color="tab:cyan",
              marker="v", parcels=VOXEL_PARCELS, headline=False, order=80, metadata=_metadata),
    ModelSpec("render", _run_render, ABSOLUTE, "render", "render (converged)",
              "Mitsuba render of the voxelised medium (sheet-sampling integrator): every scattering "
              "order, full Mie phase function, the scene's camera lens; single scattering exact per "
              "droplet, orders >= 2 as a field estimated once (integrator.field_photons_per_spp) and imaged "
              "deterministically: the reference", sets=DEFAULTS, reference=True,
              color="black", marker="D", parcels=VOXEL_PARCELS, order=90, metadata=_metadata),
    ModelSpec("render_unbiased", _run_render_unbiased, ABSOLUTE, "render", "render (unbiased hybrid)",
              "the render's physics estimated without a field: light tracing from the sheet and the "
              "camera-side walk, unbiased, noisy per pixel (the check the field estimator is held "
              "against; integrator.estimator = \"hybrid\")", sets=set(), color="tab:gray", marker="d",
              parcels=VOXEL_PARCELS, headline=False, order=100, metadata=_metadata),
):
    register(_spec)
del _spec
