"""The camera lens's object-side acceptance cone (a thin lens focused on the sheet).

Imports nothing of the package, so :mod:`mitsuspray.scene` (through its ``[backlight]``
section, :mod:`mitsuspray.scene.backlight`) and the renderers share one formula without a cycle.
"""

from __future__ import annotations

import math

__all__ = ["camera_acceptance_half_angle_rad"]


def camera_acceptance_half_angle_rad(spec) -> float:
    """Object-side acceptance half-angle of the camera, rad (0 for ``lens = "pinhole"``).

    A thin lens focused on the sheet, f-number N, magnification M (image/object):
    ``tan(a) = 1 / (2 N (1 + 1/M))`` (entrance pupil f/N seen from the object distance
    f (1 + 1/M)). With ``aperture_diameter`` A instead: ``tan(a) = A / (2 distance)``.

    Parameters
    ----------
    spec : a :class:`mitsuspray.scene.SceneSpec` or its :class:`mitsuspray.scene.CameraSpec`.
    """
    cam = getattr(spec, "camera", spec)
    if cam.lens != "thin":
        return 0.0
    if cam.f_number is not None:
        m = cam.lens_magnification
        return math.atan(1.0 / (2.0 * cam.f_number * (1.0 + 1.0 / m)))
    return math.atan(cam.aperture_diameter_m / (2.0 * cam.distance_m))
