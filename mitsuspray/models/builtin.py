"""The built-in models, each declared once (see :mod:`mitsuspray.models.registry`).

=============== ========== ========================================================
``raw_mass99``  no image   raw CFD: axial distance holding 99 % of the liquid mass
                           (:func:`mitsuspray.cfd_metrics.liquid_penetration`).
``raw``         relative   :func:`mitsuspray.shortcut.raw_image` (mass per pixel).
``eq12``        relative   :func:`mitsuspray.shortcut.eq12_image` (the paper's eq. 12).
``incoherent``  absolute   :func:`mitsuspray.shortcut.incoherent_image` (single scattering).
``incoherent_fwd`` absolute :func:`mitsuspray.diffusion.forward_lobe_image`: ``incoherent`` with
                           the forward lobe (10 deg) kept in the beam (delta-M extinction).
``incoherent_ms`` absolute :func:`mitsuspray.diffusion.incoherent_ms_image`: single scattering
                           with the forward lobe (10 deg) kept in the beam plus an order-by-order
                           P1 transport estimate of the multiply scattered light, same voxel grid.
``render_ss``   absolute   :func:`mitsuspray.render.render_snapshot` with single scattering only
                           (``integrator.max_scattering_order = 1``, :data:`SS_OVERRIDES`) at
                           ``integrator.spp``, on the same optics and grid: the image without the
                           multiply scattered light, which is what a SLIPI measurement
                           (structured laser illumination planar imaging; Berrocal et al. 2008,
                           Kristensson et al. 2011) approximates.
``render_quick`` absolute  the ``render`` physics at ``render.quick_spp``.
``render``      absolute   the converged reference: the conventional planar Mie image -- every
                           scattering order (Russian roulette), the full Mie phase function and
                           the scene's camera lens -- at ``integrator.spp``.
``eq12_n``      relative   diagnostic: eq. 12 with I = gamma P n (incoherent count scaling)
                           instead of sqrt(gamma P (n^2/2 + n)); opt-in except in validate.
``dbi``         no image   validate/demo, scenes with ``[backlight]``: the ECN liquid length (PLV
                           0.2e-3 mm^3/mm^2) of the diffuse back-illumination render
                           (:func:`mitsuspray.dbi.render_dbi`); its tau image is not compared
                           with radiance images. All DBI lengths (both thresholds,
                           Beer-Lambert models) go to ``SnapshotResult.metadata["dbi"]`` and
                           the report's DBI table. ``validate`` gives a scene without
                           ``[backlight]`` its default one (``report.VALIDATE_BACKLIGHT``);
                           elsewhere such a row carries the error that says so.
``raw_plv``     no image   validate/demo: the raw-CFD PLV liquid length (0.2e-3 mm^3/mm^2) on
                           the same line of sight and pixels (from the same ``render_dbi`` call
                           when the scene has ``[backlight]``).
=============== ========== ========================================================

The registration order is the order of result rows and reports.
"""

from __future__ import annotations

import time
from dataclasses import replace

import numpy as np

from .. import cfd_metrics, dbi, render
from .. import diffusion as _diffusion
from .._checks import SEED_LIMIT
from .. import optics as _optics
from .. import scene as _scene
from . import shortcut as _shortcut
from .. import voxels as _voxels
from .registry import ABSOLUTE, NO_IMAGE, RELATIVE, ModelSpec, register

__all__ = ["SS_OVERRIDES", "REMOVED_MODELS", "optics_and_grid"]

#: Scene overrides (dotted keys, file units) of ``render_ss``: single scattering only; optics,
#: grid and geometry are those of ``render``.
SS_OVERRIDES = {"integrator.max_scattering_order": 1}
#: Model names that no longer exist, with what replaced them (the pipeline's error message).
REMOVED_MODELS = {"render_ms": "render is the multiple-scattering render now (full phase "
                               "function, every order); render_ss is single scattering"}


def optics_and_grid(cloud, geometry, ctx):
    """The optics table and voxel grid shared by ``incoherent`` and the renders, built once per
    snapshot and kept in ``ctx``. ``ctx["prep_seconds"]`` is the build time, which the pipeline
    adds to the ``seconds`` of every model that used them (``ctx["used_prep"]``), so each
    model's time is what it costs alone."""
    if "grid" not in ctx:
        t0 = time.perf_counter()
        ctx["optics"] = _optics.build_optics(geometry.scene, cloud)
        ctx["grid"] = _voxels.voxelize(cloud, ctx["optics"], geometry)
        ctx["prep_seconds"] = time.perf_counter() - t0
    ctx["used_prep"] = True
    return ctx["optics"], ctx["grid"]


def _seed(sc, ctx) -> int:
    seed = ctx.get("seed")
    return int(sc.integrator.seed if seed is None else seed)


def _render(cloud, geometry, ctx, *, spp: int, seed: int, grid, opt, meta_key: str, extra_meta=None,
            **kw):
    res = render.render_snapshot(cloud, geometry.scene, spp=int(spp), seed=seed, geometry=geometry,
                                 grid=grid, optics=opt, **kw)
    ctx.setdefault("render_meta", {})[meta_key] = {**res.metadata, **(extra_meta or {})}
    return np.asarray(res.image, dtype=np.float64), int(res.spp)


def _run_render_quick(cloud, geometry, ctx):
    sc = geometry.scene
    spp = ctx.get("quick_spp")
    opt, grid = optics_and_grid(cloud, geometry, ctx)
    spp = sc.render.quick_spp if spp is None else spp
    # seed + 1: independent of the reference's samples, so its error is not understated
    return _render(cloud, geometry, ctx, spp=spp, seed=(_seed(sc, ctx) + 1) % SEED_LIMIT, grid=grid,
                   opt=opt, meta_key="quick")


def _run_render(cloud, geometry, ctx):
    sc = geometry.scene
    spp = ctx.get("full_spp")
    opt, grid = optics_and_grid(cloud, geometry, ctx)  # the same grid as ``incoherent``
    return _render(cloud, geometry, ctx, spp=sc.integrator.spp if spp is None else spp,
                   seed=_seed(sc, ctx), grid=grid, opt=opt, meta_key="full")


def _run_render_unbiased(cloud, geometry, ctx):
    sc = geometry.scene
    spp = ctx.get("full_spp")
    opt, grid = optics_and_grid(cloud, geometry, ctx)
    return _render(cloud, geometry, ctx, spp=sc.integrator.spp if spp is None else spp,
                   seed=_seed(sc, ctx), grid=grid, opt=opt, meta_key="unbiased", estimator="hybrid")


def _run_render_ss(cloud, geometry, ctx):
    sc = _scene.with_overrides(geometry.scene, SS_OVERRIDES)
    spp = ctx.get("full_spp")
    opt, grid = optics_and_grid(cloud, geometry, ctx)  # only integrator keys differ from render
    return _render(cloud, replace(geometry, scene=sc), ctx,
                   spp=sc.integrator.spp if spp is None else spp, seed=_seed(sc, ctx), grid=grid,
                   opt=opt, meta_key="ss", extra_meta={"overrides": dict(SS_OVERRIDES)})


def _run_raw_mass99(cloud, geometry, ctx):
    fraction = ctx.get("mass_fraction", 0.99)
    origin, axis = geometry.origin, geometry.e_axis
    pen = float(cfd_metrics.liquid_penetration(cloud, fraction, origin=origin, axis=axis))
    try:
        cone = float(cfd_metrics.cone_angle_from_parcels(cloud, origin=origin, axis=axis))
    except ValueError:  # too few parcels near half the penetration: no cone angle, still a row
        cone = float("nan")
    return {"penetration_m": pen, "cone_angle_deg": cone, "boundary_found": bool(np.isfinite(pen)),
            "threshold_rule": f"mass{fraction:g}"}


def _run_raw(cloud, geometry, ctx):
    return _shortcut.raw_image(cloud, geometry), None


def _run_eq12(cloud, geometry, ctx):
    return _shortcut.eq12_image(cloud, geometry, ctx.get("eq12_params")), None


def _run_eq12_n(cloud, geometry, ctx):
    params = replace(ctx.get("eq12_params") or _shortcut.Eq12Params(), scaling="incoherent")
    return _shortcut.eq12_image(cloud, geometry, params), None


def _run_incoherent(cloud, geometry, ctx):
    opt, grid = optics_and_grid(cloud, geometry, ctx)
    return _shortcut.incoherent_image(cloud, geometry, opt, grid), None


def _run_incoherent_fwd(cloud, geometry, ctx):
    opt, grid = optics_and_grid(cloud, geometry, ctx)
    return _diffusion.forward_lobe_image(cloud, geometry, opt, grid), None


def _run_incoherent_ms(cloud, geometry, ctx):
    opt, grid = optics_and_grid(cloud, geometry, ctx)
    return _diffusion.incoherent_ms_image(cloud, geometry, opt, grid), None


#: ECN liquid-length threshold of the ``dbi``/``raw_plv`` rows, mm^3 of liquid per mm^2.
ECN_PLV_THRESHOLD = 0.2e-3


def _dbi_length(cloud, geometry, model, ctx):
    """ECN liquid length (PLV 0.2e-3 mm^3/mm^2) of ``dbi`` / ``raw_plv``, m."""
    scene = geometry.scene
    if model == "raw_plv" and scene.backlight is None:
        raw = cfd_metrics.projected_liquid_volume(cloud, line_of_sight=geometry.camera_dir,
                                                  pixel_size_m=geometry.pixel_size_m,
                                                  origin=geometry.origin, axis=geometry.e_axis)
        return float(raw.penetration_m[ECN_PLV_THRESHOLD])
    if "dbi_result" not in ctx:
        res = dbi.render_dbi(cloud, scene, spp=ctx.get("full_spp"), seed=ctx.get("seed"))
        ctx["dbi_result"] = res
        ctx["dbi_spp"] = res.metadata["spp"]
        ctx["dbi_summary"] = dbi.dbi_metrics(res)
    key = "dbi_render" if model == "dbi" else "raw_cfd_plv"
    return float(ctx["dbi_result"].metrics["liquid_length_m"][key][ECN_PLV_THRESHOLD])


def _dbi_row(model):
    def run(cloud, geometry, ctx):
        ll = _dbi_length(cloud, geometry, model, ctx)
        row = {"penetration_m": ll, "boundary_found": bool(np.isfinite(ll)),
               "threshold": ECN_PLV_THRESHOLD, "threshold_rule": "ecn_plv_mm3_per_mm2",
               "spp": ctx.get("dbi_spp", 0) if model == "dbi" else 0}
        edge = ctx.get("dbi_result") is not None and ctx["dbi_result"].metrics.get(
            "liquid_length_frame_limited", {}).get(ECN_PLV_THRESHOLD, False)
        if model == "dbi" and edge:  # the liquid runs past the frame: the last pixel centre
            row["flag"] = "liquid length at the frame edge (a lower bound)"
        return row
    return run


_DEFAULTS = frozenset({"pipeline", "validate", "demo"})
_FAST = frozenset({"batch", "shortcut"})
_VOXEL_PARCELS = "all (voxel grid)"

for _spec in (
    ModelSpec("raw_mass99", _run_raw_mass99, NO_IMAGE, "cfd", "raw CFD, 99 % mass",
              "axial distance holding 99 % of the liquid mass (no image)", analysis=None,
              sets=_DEFAULTS | _FAST, color="0.35", linestyle="--"),
    ModelSpec("raw", _run_raw, RELATIVE, "shortcut", "raw (mass image)", "liquid mass per pixel",
              sets=_DEFAULTS | _FAST, color="tab:brown", marker="s"),
    ModelSpec("eq12", _run_eq12, RELATIVE, "shortcut", "eq. 12 (paper)",
              "the paper's eq. 12, I = sqrt(gamma P(D) (n^2/2 + n)); gamma = gamma_step^k for k "
              "parcels in front in the same pixel (default step 0.9); P(D) = C_sca p(90 deg) from Mie",
              sets=_DEFAULTS | _FAST, color="tab:red", marker="o",
              parcels="all but isolated ones (default: fewer than 2 others within 3 median spacings)"),
    ModelSpec("incoherent", _run_incoherent, ABSOLUTE, "shortcut", "incoherent single scattering",
              "n C_sca p(theta) E_sheet exp(-tau_sheet - tau_cam), tau from the render's voxel grid; "
              "absolute radiance", sets=_DEFAULTS | _FAST, color="tab:green", marker="^",
              parcels="lit by the sheet scatter; all shelter"),
    ModelSpec("incoherent_fwd", _run_incoherent_fwd, ABSOLUTE, "shortcut",
              "single scattering, forward lobe in the beam",
              "incoherent single scattering with the light scattered within 10 deg of the forward "
              "direction kept in the beam (delta-M extinction along the sheet and camera paths); "
              "absolute radiance", sets=_DEFAULTS | _FAST, color="darkgoldenrod", marker=">",
              parcels="lit by the sheet scatter; all shelter"),
    ModelSpec("incoherent_ms", _run_incoherent_ms, ABSOLUTE, "shortcut",
              "incoherent + diffusion (multiple scattering)",
              "single scattering with the forward lobe (10 deg, delta-M) kept in the beam along the "
              "sheet and camera paths, plus the multiply scattered light transported order by order "
              "(flux-limited P1, orders 1-4 streamed, the rest diffused) "
              "on the voxel grid coarsened 3x, seen through the grid's transmittance; absolute radiance",
              sets=_DEFAULTS | _FAST, color="tab:olive", marker="<",
              parcels="lit by the sheet scatter once; all scatter the diffuse light and shelter"),
    ModelSpec("render_ss", _run_render_ss, ABSOLUTE, "render", "render, single scattering (SLIPI-like)",
              "the same render with single scattering only (what a SLIPI measurement approximates)",
              sets=_DEFAULTS, color="tab:purple", marker="P", linestyle="--", parcels=_VOXEL_PARCELS),
    ModelSpec("render_quick", _run_render_quick, ABSOLUTE, "render", "render (quick)",
              "the render's physics (every scattering order, full Mie phase, the scene's lens) with few "
              "samples per pixel (scene key render.quick_spp)", sets=_DEFAULTS, color="tab:cyan",
              marker="v", parcels=_VOXEL_PARCELS, headline=False),
    ModelSpec("render", _run_render, ABSOLUTE, "render", "render (converged)",
              "Mitsuba render of the voxelised medium (sheet-sampling integrator): every scattering "
              "order, full Mie phase function, the scene's camera lens; single scattering exact per "
              "droplet, orders >= 2 as a field estimated once (integrator.field_photons_per_spp) and imaged "
              "deterministically: the reference", sets=_DEFAULTS, reference=True,
              color="black", marker="D", parcels=_VOXEL_PARCELS),
    ModelSpec("render_unbiased", _run_render_unbiased, ABSOLUTE, "render", "render (unbiased hybrid)",
              "the render's physics estimated without a field: light tracing from the sheet and the "
              "camera-side walk, unbiased, noisy per pixel (the check the field estimator is held "
              "against; integrator.estimator = \"hybrid\")", sets=set(), color="tab:gray", marker="d",
              parcels=_VOXEL_PARCELS, headline=False),
    ModelSpec("eq12_n", _run_eq12_n, RELATIVE, "shortcut", "eq. 12 with n scaling",
              "eq. 12 with I = gamma P(D) n (incoherent count scaling), all else equal",
              sets={"validate", "demo"}, color="tab:pink", marker="o", linestyle=":",
              parcels="as eq12"),
    ModelSpec("dbi", _dbi_row("dbi"), NO_IMAGE, "render", "DBI liquid length (PLV 0.2e-3)",
              "ECN liquid length (PLV 0.2e-3 mm^3/mm^2) of the diffuse back-illumination render "
              "(scenes with [backlight]): tau = -ln(I/I0) through the same voxels and Mie optics, "
              "PLV = tau / k_ext with the collection-angle-corrected cross section",
              sets={"validate", "demo"}, analysis=None, color="tab:blue", marker="X",
              linestyle="-.", parcels=_VOXEL_PARCELS, headline=False),
    ModelSpec("raw_plv", _dbi_row("raw_plv"), NO_IMAGE, "cfd", "raw CFD PLV liquid length (0.2e-3)",
              "ECN liquid length (PLV 0.2e-3 mm^3/mm^2) of the raw CFD projected liquid volume",
              sets={"validate", "demo"}, analysis=None, color="0.6", marker="x", linestyle="-.",
              headline=False),
):
    register(_spec)
del _spec
