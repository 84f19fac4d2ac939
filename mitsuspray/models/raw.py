"""The raw-CFD models: what a CFD post-processor shows, no sheet and no optics.

``raw_mass99`` (no image): the axial distance holding 99 % of the liquid mass
(:func:`mitsuspray.analysis.cfd.liquid_penetration`), the paper's raw-CFD penetration.
``raw`` (relative image): every parcel visible, weighted by its liquid mass (kg per pixel).
"""

from __future__ import annotations

import numpy as np

from mitsuspray.analysis import cfd as cfd_metrics
from mitsuspray.models.projection import check_cloud, project_cloud, splat
from mitsuspray.models.registry import NO_IMAGE, RELATIVE, ModelSpec, register
from mitsuspray.models.sets import DEFAULTS, FAST
from mitsuspray.parcels import ParcelCloud

__all__ = ["raw_image"]


def raw_image(cloud: ParcelCloud, geometry, *, kernel: str = "bilinear") -> np.ndarray:
    """Liquid mass per pixel, every parcel visible: what a CFD post-processor shows.

    Parameters
    ----------
    cloud : ParcelCloud
        The snapshot (positions [m], diameters [m], droplet counts).
    geometry : mitsuspray.scene.SceneGeometry
        The placed scene (camera, sheet, optics of the scene).
    kernel : {"bilinear", "pixel"}, default "bilinear"
        Splatting kernel (module docstring).

    Returns
    -------
    numpy.ndarray
        (rows, cols) liquid mass ``n pi/6 d^3 rho_l`` summed per pixel. [kg per pixel]
    """
    check_cloud(cloud, "raw_image")
    shape = tuple(geometry.image_shape)
    if len(cloud) == 0:
        return np.zeros(shape)
    r, c, _ = project_cloud(geometry, cloud.position)
    return splat(r, c, cloud.parcel_mass, shape, kernel)


def _run_raw_mass99(cloud, geometry, ctx):
    fraction = ctx.mass_fraction
    origin, axis = geometry.origin, geometry.e_axis
    pen = float(cfd_metrics.liquid_penetration(cloud, fraction, origin=origin, axis=axis))
    try:
        cone = float(cfd_metrics.cone_angle_from_parcels(cloud, origin=origin, axis=axis))
    except ValueError:  # too few parcels near half the penetration: no cone angle, still a row
        cone = float("nan")
    return {"penetration_m": pen, "cone_angle_deg": cone, "boundary_found": bool(np.isfinite(pen)),
            "threshold_rule": f"mass{fraction:g}"}


def _run_raw(cloud, geometry, ctx):
    return raw_image(cloud, geometry), None


def _mass_share(cloud, geometry, large, ctx) -> float:
    m = cloud.parcel_mass
    return float(m[large].sum() / m.sum())


register(ModelSpec("raw_mass99", _run_raw_mass99, NO_IMAGE, "cfd", "raw CFD, 99 % mass",
                   "axial distance holding 99 % of the liquid mass (no image)", analysis=None,
                   sets=DEFAULTS | FAST, color="0.35", linestyle="--", order=10, marks_images=True))
register(ModelSpec("raw", _run_raw, RELATIVE, "shortcut", "raw (mass image)", "liquid mass per pixel",
                   sets=DEFAULTS | FAST, color="tab:brown", marker="s", order=20, signal_share=_mass_share))
