"""Scene description (light sheet, camera, materials, grid, integrator) and its placement.

A :class:`SceneSpec` is read from a TOML file in ``scenes/`` (:func:`load_scene`) or is the
paper's experiment (:func:`default_scene`, ``scenes/paper_isooctane_10MPa.toml``). It is pure
data in SI units. :func:`place` puts it in world coordinates for one snapshot and returns a
:class:`SceneGeometry`, which every later stage (voxels, shortcut models, render, analysis)
uses for projections, camera rays and the light-sheet profile.

Scene frame (right-handed, all unit vectors in world coordinates)
-----------------------------------------------------------------
``e_sheet``  direction in which the light sheet travels (in the sheet plane, perpendicular to
             the spray axis);
``e_axis``   spray axis (injection direction);
``e_normal`` = ``e_sheet x e_axis``, the sheet normal, pointing from the sheet toward the camera.

Scene coordinates ``q = (s, a, n)`` of a world point ``p`` are
``q = R (p - origin)`` with the rows of ``R`` being ``e_sheet, e_axis, e_normal`` and
``origin`` the injector. The camera sits on the ``+e_normal`` side (for the default 90 deg
scattering angle) and looks along ``-e_normal``.

Image convention
----------------
Images are float arrays ``(rows, cols)``, row 0 at the top. ``+e_axis`` maps to ``+row`` (the
spray points down) and, for a non-mirrored view from the camera, ``+col`` is ``-e_sheet`` at 90
deg: **the light sheet enters from the right-hand edge of the image and travels to the left**.
Continuous pixel coordinates: pixel ``(i, j)`` covers ``[i, i+1) x [j, j+1)``; its centre is at
``(i + 0.5, j + 0.5)``. ``project`` returns continuous coordinates, so ``floor`` gives the pixel
index. ``injector_px`` is the continuous (row, col) position of the injector.

Units: metres, seconds, W/m^2 everywhere in the API; the TOML file uses the units named in each
key (``_mm``, ``_nm``, ``_K``, ``_Pa``, ``_s``, ``_W_m2``, ``_um``, ``_deg``).

Modules: :mod:`~mitsuspray.scene.spec` (the dataclasses, :class:`SceneError`),
:mod:`~mitsuspray.scene.parse` (TOML reading and validation, :func:`load_scene`) and
:mod:`~mitsuspray.scene.geometry` (:func:`place`, :class:`SceneGeometry`); every public name is
re-exported here.
"""

from __future__ import annotations

from mitsuspray.scene.geometry import SceneGeometry, apply_rotation, default_sheet_direction, place
from mitsuspray.scene.parse import (DEFAULT_SCENE_PATH, Section, as_scene, default_scene, load_scene, scene_from_dict,
    scenes_dir, with_overrides)
from mitsuspray.scene.spec import (CameraSpec, GridSpec, IntegratorSpec, LightSheetSpec, MaterialSpec, OpticsSpec,
    PlacementSpec, RenderSpec, SceneError, SceneSpec, camera_acceptance_half_angle_rad)

__all__ = [
    "SceneError", "LightSheetSpec", "CameraSpec", "MaterialSpec", "GridSpec", "OpticsSpec",
    "IntegratorSpec", "RenderSpec", "PlacementSpec", "SceneSpec", "SceneGeometry",
    "load_scene", "default_scene", "as_scene", "scene_from_dict", "with_overrides", "place",
    "DEFAULT_SCENE_PATH", "scenes_dir", "camera_acceptance_half_angle_rad",
    "Section", "default_sheet_direction", "apply_rotation",
]
