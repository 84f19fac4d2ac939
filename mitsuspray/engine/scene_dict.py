"""The Mitsuba scene of a render: Mitsuba with the plugins, and the scene dictionary."""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from mitsuspray._llvm import DEFAULT_VARIANT, import_mitsuba
from mitsuspray.engine.plugins import register_all, register_data, release_data
from mitsuspray.engine.camera import rescaled_geometry, sensor_dict
from mitsuspray.engine.inputs import RenderError, RenderInputs

__all__ = ["load_mitsuba", "mitsuba_scene"]


def load_mitsuba(variant: str = DEFAULT_VARIANT):
    """Mitsuba set to ``variant`` (through :func:`mitsuspray._llvm.import_mitsuba`) with the
    package's plugins registered."""
    mi = import_mitsuba(variant)
    register_all(mi)
    return mi


def mitsuba_scene(inputs: RenderInputs, *, method: str = "sheet", spp: int = 16,
                  max_scattering_order: int = 1, variant: str = DEFAULT_VARIANT,
                  resolution: tuple[int, int] | None = None, single_scattering: bool = True,
                  sampler: str | None = None, roulette_order: int | None = None,
                  sheet_lobe_fraction: float = 0.5, lens_tan_half_angle: float = 0.0,
                  walk_lobe_fraction: float | None = None, integrator_extra: dict | None = None,
                  user_keys: tuple = ()):
    """Load the Mitsuba scene for ``inputs``; returns (mi, scene, keys).

    ``method``: "sheet" (the sheet-sampling integrator) or "volpath" (stock Mitsuba volumetric
    path tracer on the same medium, emitter and camera: the reference). ``max_scattering_order``
    counts scattering events per path (1 = single scattering = Mitsuba max_depth 2).
    ``resolution`` (rows, cols) overrides the scene's image size (same field of view).
    ``sampler``: Mitsuba sampler; default "multijitter" (stratified pixel positions, any
    sample count) for the sheet integrator, whose remaining noise is the pixel-footprint
    variation, and "independent" for volpath. ``integrator_extra``: further properties of the
    sheet integrator (studies: ``next_event_segments``, ``diagnostics``, ...); ``user_keys``:
    those of them the caller's settings gave (an unknown one is a RenderError naming it).
    """
    if sampler is None:
        sampler = "multijitter" if method == "sheet" else "independent"
    mi = load_mitsuba(variant)
    med = inputs.medium
    mkey = register_data(med)
    skey = register_data(inputs.sheet)
    rows, cols = resolution if resolution is not None else inputs.geometry.image_shape
    if resolution is not None:  # same field of view, other pixel count
        g = inputs.geometry
        scale = g.image_shape[1] / cols
        inputs = replace(inputs, geometry=rescaled_geometry(g, rows, cols, scale))
    max_depth = int(max_scattering_order) + 1
    if method == "sheet":
        integ = {"type": "sheet_integrator", "medium_key": mkey, "sheet_key": skey,
                 "max_depth": max_depth, "single_scattering": bool(single_scattering),
                 "sheet_lobe_fraction": float(sheet_lobe_fraction),
                 "lens_tan_half_angle": float(lens_tan_half_angle)}
        if roulette_order is not None:
            integ["rr_depth"] = int(roulette_order)
        if walk_lobe_fraction is not None:
            integ["walk_lobe_fraction"] = float(walk_lobe_fraction)
        integ.update(integrator_extra or {})
    elif method == "volpath":
        integ = {"type": "volpath", "max_depth": max_depth, "rr_depth": 1000}
    else:
        raise RenderError(f"integrator method must be 'sheet' or 'volpath', got {method!r}")
    ext = med.extent
    T = mi.ScalarTransform4f

    def vol(a):  # my axes (s, a, n) -> VolumeGrid (z, y, x) = (n, a, s) with x fastest
        arr = np.ascontiguousarray(np.transpose(a, (2, 1, 0))[..., None].astype(np.float32))
        return {"type": "gridvolume", "grid": mi.VolumeGrid(arr), "filter_type": "nearest",
                "to_world": T().translate(med.corner.tolist()) @ T().scale(ext.tolist())}

    scene_dict = {
        "type": "scene",
        "integrator": integ,
        "sensor": sensor_dict(mi, inputs, spp, rows, cols, sampler),
        "sheet": {"type": "sheet_emitter", "data_key": skey},
    }
    if method == "sheet":  # the sheet integrator reads the grid itself: no Mitsuba medium copy
        try:
            return mi, mi.load_dict(scene_dict), (mkey, skey)
        except RuntimeError as exc:
            why = " ".join(line.strip() for line in str(exc).splitlines() if line.strip())
            named = [k for k in user_keys if f'"{k}"' in why]
            if "unreferenced propert" not in why or not named:
                raise
            release_data(mkey)
            release_data(skey)
            raise RenderError(f"integrator_extra {named}: the sheet integrator has no such properties "
                              f"({why[-300:]})") from None
    sig_t = med.sigma_t
    alb = np.where(sig_t > 0, med.sigma_s / np.where(sig_t > 0, sig_t, 1.0), 0.0)
    scene_dict.update({
        "medium_box": {
            "type": "cube",
            "to_world": T().scale((0.5 * ext).tolist()),
            "bsdf": {"type": "null"},
            "interior": {"type": "heterogeneous", "sigma_t": vol(sig_t), "albedo": vol(np.clip(alb, 0, 1)),
                         "scale": 1.0, "phase": {"type": "size_phase", "data_key": mkey}},
        },
    })
    return mi, mi.load_dict(scene_dict), (mkey, skey)
