"""Render a spray snapshot as the camera sees it: droplet medium, light sheet, camera in Mitsuba.

The only package (with :mod:`mitsuspray.engine.plugins`) that imports Mitsuba, always through
:func:`mitsuspray._llvm.import_mitsuba` (which picks a libLLVM Dr.Jit can use).

Pipeline
--------
1. :func:`prepare`: place the scene for the cloud (:func:`mitsuspray.scene.place`), build the
   size classes and Mie tables (:func:`mitsuspray.optics.build_optics`), deposit the parcels
   on a voxel grid aligned with the scene frame (grid axis 0 along ``e_sheet``, 1 along
   ``e_axis``, 2 along ``e_normal``) -- all checked *before* Mitsuba is touched: an empty
   cloud, a cloud outside the view or the sheet, a grid beyond ``[grid] max_voxels`` /
   ``memory_limit_MB`` raise :class:`RenderError` (a ``ValueError``) or the scene's own
   ``SceneError``.
   (:func:`mitsuspray.medium.voxelize`)
2. :func:`mitsuba_scene`: a Mitsuba scene dictionary with the sensor (``orthographic`` for a
   telecentric camera, ``perspective`` otherwise; box pixel filter, so a pixel is the mean
   radiance over its footprint), the ``sheet_emitter``, and a ``cube`` with a null BSDF bounding
   a ``heterogeneous`` medium (``gridvolume``s with nearest-voxel lookup, the ``size_phase``
   phase function). The integrator is ``sheet_integrator`` (default) or stock ``volpath``
   (reference), both reading the same grid.
3. :func:`render_snapshot` renders with a :class:`RenderSettings` (the scene's
   ``[integrator]`` and ``camera.lens``, some replaced by the caller, checked once when built;
   :mod:`mitsuspray.engine.settings`) in passes (progress bar), averages them, refuses an
   all-zero or non-finite image, and returns a :class:`RenderResult`.
   :func:`save_render` writes EXR + PNG preview + JSON sidecar atomically.

Units and conventions
---------------------
Image: float64 (rows, cols), row 0 at the top, spray pointing down (+e_axis -> +row),
pixel [i, j] covering continuous coordinates [i, i+1) x [j, j+1) of ``SceneGeometry.project``.
Value: radiance toward the camera, W m^-2 sr^-1, for the sheet's peak irradiance
``[sheet] irradiance_W_m2`` (W/m^2). Single scattering is::

    L = \u222b sigma_s(x) p(x, theta) E(x) T_sheet(x) T_cam(x) ds

(sigma_s 1/m, p 1/sr, E W/m^2, T dimensionless), with ``sigma_s p`` the exact per-droplet
``sum n dC_sca/dOmega / V`` at the camera's scattering angles (:func:`prepare`,
``exact_single``; validation/results/single_exact.md); higher orders (``max_scattering_order`` > 1,
the default: every order, Russian roulette from ``[integrator] roulette_order``) add the
radiance of light scattered more than once, with the full Mie phase function of the size
classes (see ``plugins/sheet_integrator.py``). On the bundled sample orders >= 2 carry most
of the light (validation/results/ms_truncation.md). With ``camera.lens = "thin"`` (default)
each pixel averages the radiance over the lens's object-side acceptance cone
(:func:`mitsuspray.scene.camera_acceptance_half_angle_rad`); stock ``volpath`` takes the
pinhole only. The Mitsuba scene is built in millimetres
centred on the grid (x = e_sheet, y = e_axis, z = e_normal): Mitsuba offsets spawned rays by
~1e-4 (1 + |p|) scene units, which in metres is 0.1 mm, enough to bias stock ``volpath``
across a sheet a few mm thick by several per cent (validation/results/docstring_measurements.md).
Radiance is invariant under the change of length unit (sigma ds is dimensionless).
"""

from __future__ import annotations

from mitsuspray.io.images import TONE_MAP, tone_map, write_exr, write_png_preview
from mitsuspray.engine.camera import lens_half_angle_rad, rescaled_geometry, sensor_dict
from mitsuspray.engine.driver import FILM_BYTES_PER_PIXEL, RenderResult, render_snapshot
from mitsuspray.engine.inputs import (BETA_NODE_SPACING_RAD, RADIANCE_UNIT, SCENE_UNIT_M, RenderError, RenderInputs,
    beta_covers, inputs_from_arrays, prepare, single_scattering_mu_nodes)
from mitsuspray.engine.output import read_exr, save_render
from mitsuspray.engine.scene_dict import load_mitsuba, mitsuba_scene
from mitsuspray.engine.settings import DBISettings, RenderSettings, RenderSettingsError

__all__ = ["SCENE_UNIT_M", "RADIANCE_UNIT", "RenderError", "RenderInputs", "BETA_NODE_SPACING_RAD",
           "single_scattering_mu_nodes", "beta_covers", "prepare", "inputs_from_arrays", "load_mitsuba", "sensor_dict",
           "mitsuba_scene", "rescaled_geometry", "lens_half_angle_rad", "RenderResult", "render_snapshot",
           "FILM_BYTES_PER_PIXEL", "save_render", "read_exr", "TONE_MAP", "tone_map", "write_exr",
           "write_png_preview", "RenderSettings", "DBISettings", "RenderSettingsError"]
