"""The camera in Mitsuba: lens acceptance, sensor dictionary, rescaled pixel counts."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np

from mitsuspray.engine.plugins.light_tracer import CameraData
from mitsuspray.scene import camera_acceptance_half_angle_rad
from mitsuspray.engine.inputs import SCENE_UNIT_M, RenderError, RenderInputs

__all__ = ["lens_half_angle_rad", "sensor_dict", "rescaled_geometry", "camera_data"]


def lens_half_angle_rad(scene, lens: str | None = None) -> float:
    """Object-side acceptance half angle of the scene's camera, rad (0 for ``"pinhole"``).

    ``lens`` overrides ``camera.lens`` (``"pinhole"`` or ``"thin"``); the thin lens's angle is
    :func:`mitsuspray.scene.camera_acceptance_half_angle_rad`."""
    cam = scene.camera
    lens = lens or cam.lens
    if lens not in ("pinhole", "thin"):
        raise RenderError(f"camera.lens must be 'pinhole' or 'thin', got {lens!r}")
    return camera_acceptance_half_angle_rad(replace(cam, lens=lens)) if lens == "thin" else 0.0


def sensor_dict(mi, inputs: RenderInputs, spp: int, rows: int, cols: int, sampler_type: str = "independent"):
    """Mitsuba sensor dictionary of the scene's camera for ``inputs`` (scene units, Mitsuba frame):
    ``orthographic`` for a telecentric camera, ``perspective`` otherwise, box pixel filter."""
    g = inputs.geometry
    u = SCENE_UNIT_M
    cam_dir = inputs.rotation @ g.camera_dir  # Mitsuba axes
    up = -(inputs.rotation @ g.e_row)  # image top is -e_row
    center = inputs.to_scene_units(g.image_center_world[None])[0]
    width = cols * g.pixel_size_m / u
    film = {"type": "hdrfilm", "width": int(cols), "height": int(rows),
            "rfilter": {"type": "box"}, "pixel_format": "luminance", "component_format": "float32"}
    sampler = {"type": sampler_type, "sample_count": int(spp)}
    T = mi.ScalarTransform4f
    if g.projection == "telecentric":
        # Rays start just outside the grid (distance does not matter for telecentric rays).
        # (from the image centre on the sheet mid-plane past the whole grid, wherever it is)
        reach = float(np.linalg.norm(inputs.medium.extent) + np.linalg.norm(center)) + 1.0
        origin = center + reach * cam_dir
        to_world = T().look_at(origin=origin.tolist(), target=center.tolist(), up=up.tolist()) @ \
            T().scale([0.5 * width, 0.5 * width, 1.0])
        return {"type": "orthographic", "to_world": to_world, "near_clip": 1e-3,
                "far_clip": 4 * reach, "film": film, "sampler": sampler}
    pos = inputs.to_scene_units(g.camera_position[None])[0]
    dist = g.camera_distance_m / u
    fov = math.degrees(2 * math.atan(0.5 * width / dist))
    return {"type": "perspective", "fov": fov, "fov_axis": "x",
            "to_world": T().look_at(origin=pos.tolist(), target=center.tolist(), up=up.tolist()),
            "near_clip": 1e-2, "far_clip": 4 * dist + 1e4, "film": film, "sampler": sampler}


def rescaled_geometry(g, rows, cols, scale):
    """The same camera with another pixel count: ``rows`` x ``cols`` pixels of ``scale`` times the
    pixel size of ``g`` (a SceneGeometry)."""
    return replace(g, image_shape=(int(rows), int(cols)), pixel_size_m=g.pixel_size_m * scale,
                   injector_px=(g.injector_px[0] / scale, g.injector_px[1] / scale))


def camera_data(inputs: RenderInputs, rows: int | None = None, cols: int | None = None,
                lens_tan_half_angle: float = 0.0):
    """The scene's camera in the Mitsuba frame and scene units, for the light tracer
    (:class:`mitsuspray.engine.plugins.light_tracer.CameraData`); ``rows`` x ``cols`` pixels over the
    same field of view (default: the scene's)."""
    g = inputs.geometry
    if rows is not None and cols is not None and (int(rows), int(cols)) != tuple(g.image_shape):
        g = rescaled_geometry(g, rows, cols, g.image_shape[1] / int(cols))
    R = inputs.rotation
    u = SCENE_UNIT_M
    to_sc = lambda p: inputs.to_scene_units(np.asarray(p, float)[None])[0]  # noqa: E731
    return CameraData(projection=g.projection, shape=tuple(int(v) for v in g.image_shape),
                      pixel_size=g.pixel_size_m / u, image_origin=to_sc(g.image_origin),
                      e_col=R @ g.e_col, e_row=R @ g.e_row, camera_dir=R @ g.camera_dir,
                      camera_position=to_sc(g.camera_position),
                      camera_distance=g.camera_distance_m / u,
                      lens_tan=float(lens_tan_half_angle))
