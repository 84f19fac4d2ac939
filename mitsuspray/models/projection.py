"""Projection of parcels onto the scene's camera and splatting into pixels: what the image
models that do not render (``raw``, ``eq12``, ``incoherent``) share.

Splatting: each parcel's weight goes to the pixels around its projected position with bilinear
(tent, 2x2 pixel) weights (``kernel="bilinear"``, default; the total is conserved), or all into
the pixel that contains it (``kernel="pixel"``).  Pixel coordinates follow
``SceneGeometry.project``: pixel ``[i, j]`` covers ``[i, i+1) x [j, j+1)``.
"""

from __future__ import annotations

import numpy as np

from mitsuspray.parcels import ParcelCloud

__all__ = ["ShortcutError", "project_cloud", "splat", "check_cloud", "camera_scattering_angle_rad", "scene_of"]


class ShortcutError(ValueError):
    """Bad input to a shortcut model (names the argument and the bound)."""


def project_cloud(geometry, points: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Continuous pixel coordinates and depth of world points.

    Parameters
    ----------
    geometry : mitsuspray.scene.SceneGeometry
        The placed scene (camera, sheet, optics of the scene).
    points : array_like
        (N, 3) world points. [m]

    Returns
    -------
    row, col : numpy.ndarray
        (N,) continuous pixel coordinates (:meth:`mitsuspray.scene.SceneGeometry.project`).
        [px]
    depth : numpy.ndarray
        (N,) distance along the viewing direction, growing away from the camera. [m]
    """
    r, c, d = geometry.project(np.asarray(points, dtype=np.float64), depth=True)
    return np.asarray(r, float), np.asarray(c, float), np.asarray(d, float)


def splat(row: np.ndarray, col: np.ndarray, weight: np.ndarray, shape: tuple[int, int],
          kernel: str = "bilinear") -> np.ndarray:
    """Accumulate ``weight`` at continuous pixel positions into a (rows, cols) image.

    Parameters
    ----------
    row, col : numpy.ndarray
        (N,) continuous pixel coordinates; pixel ``[i, j]`` covers ``[i, i+1) x [j, j+1)``. [px]
    weight : numpy.ndarray
        (N,) weights, any unit.
    shape : (int, int)
        (rows, cols) of the image.
    kernel : {"bilinear", "pixel"}, default "bilinear"
        ``"pixel"``: into the pixel containing the point. ``"bilinear"``: tent weights over the
        2x2 pixel centres around it (sum conserved for points whose 2x2 neighbourhood is in
        the image; the part falling outside the frame is dropped, as a camera would).

    Returns
    -------
    numpy.ndarray
        (rows, cols) float64 image, unit of ``weight`` per pixel.
    """
    rows, cols = int(shape[0]), int(shape[1])
    img = np.zeros(rows * cols)
    w = np.asarray(weight, dtype=np.float64)
    if kernel == "pixel":
        i = np.floor(row).astype(np.int64)
        j = np.floor(col).astype(np.int64)
        ok = (i >= 0) & (i < rows) & (j >= 0) & (j < cols)
        img += np.bincount(i[ok] * cols + j[ok], weights=w[ok], minlength=rows * cols)
        return img.reshape(rows, cols)
    if kernel != "bilinear":
        raise ShortcutError(f"kernel must be 'bilinear' or 'pixel', got {kernel!r}")
    r = row - 0.5
    c = col - 0.5
    i0 = np.floor(r).astype(np.int64)
    j0 = np.floor(c).astype(np.int64)
    fr = r - i0
    fc = c - j0
    for di, dj, ww in ((0, 0, (1 - fr) * (1 - fc)), (0, 1, (1 - fr) * fc),
                       (1, 0, fr * (1 - fc)), (1, 1, fr * fc)):
        i = i0 + di
        j = j0 + dj
        ok = (i >= 0) & (i < rows) & (j >= 0) & (j < cols)
        img += np.bincount(i[ok] * cols + j[ok], weights=(w * ww)[ok], minlength=rows * cols)
    return img.reshape(rows, cols)


def check_cloud(cloud: ParcelCloud, name: str) -> None:
    """Refuse anything but a :class:`~mitsuspray.parcels.ParcelCloud`.

    Parameters
    ----------
    cloud : object
        What the model was given.
    name : str
        The model's function, named in the message.

    Raises
    ------
    ShortcutError
        ``cloud`` is not a ParcelCloud.
    """
    if not isinstance(cloud, ParcelCloud):
        raise ShortcutError(f"{name}: cloud must be a ParcelCloud, got {type(cloud).__name__}")



def camera_scattering_angle_rad(geometry) -> float:
    """The camera's scattering angle of a placed scene.

    Parameters
    ----------
    geometry : mitsuspray.scene.SceneGeometry
        The placed scene (or any object with ``scattering_angle_rad`` or
        ``scattering_angle_deg``).

    Returns
    -------
    float
        The angle between the sheet's direction and the direction to the camera; pi/2 when
        the geometry states none. [rad]
    """
    ang = getattr(geometry, "scattering_angle_rad", None)
    if ang is None and getattr(geometry, "scattering_angle_deg", None) is not None:
        ang = np.radians(geometry.scattering_angle_deg)
    return float(np.pi / 2 if ang is None else ang)



def scene_of(geometry, who: str = "incoherent_image"):
    """The scene spec of a placed scene.

    Parameters
    ----------
    geometry : mitsuspray.scene.SceneGeometry
        The placed scene.
    who : str
        The function that needs it, named in the message.

    Returns
    -------
    mitsuspray.scene.SceneSpec
        ``geometry.scene``.

    Raises
    ------
    ShortcutError
        The geometry carries no scene (then the optics must be passed).
    """
    spec = getattr(geometry, "scene", None)
    if spec is None:
        raise ShortcutError(f"{who}: pass optics= (an OpticsTable) or a geometry placed from a scene")
    return spec
