"""``incoherent``: the deterministic single-scattering limit of the render.

Droplets scatter incoherently, so a parcel gives ``n C_sca(D) p(theta; D) E_sheet(x)
exp(-tau_sheet(x) - tau_cam(x))``; tau from the same voxel grid the render uses
(:mod:`mitsuspray.medium`). Only parcels the sheet illuminates scatter (E_sheet > 0); all
parcels shelter (through the grid). Absolute: radiance W m^-2 sr^-1 = sum over the parcels in
a pixel / the pixel's object-plane area. The Mie quantities follow Bohren & Huffman [1]_.

References
----------
.. [1] C. F. Bohren and D. R. Huffman, *Absorption and Scattering of Light by Small
       Particles*, Wiley, New York, 1983.
"""

from __future__ import annotations

import numpy as np

from mitsuspray._text import num as _num
from mitsuspray._text import pct as _pct
from mitsuspray import medium as _medium
from mitsuspray import optics as _optics
from mitsuspray.models.projection import camera_scattering_angle_rad, check_cloud, project_cloud, scene_of, splat
from mitsuspray.models.registry import ABSOLUTE, ModelSpec, register
from mitsuspray.models.sets import DEFAULTS, FAST
from mitsuspray.parcels import ParcelCloud

__all__ = ["incoherent_image", "INCOHERENT_MAX_EXACT"]


#: Most distinct lit diameters for which ``incoherent`` evaluates exact Mie per droplet; beyond,
#: a cached table of as many sizes uniform in x (its error on sums:
#: validation/results/single_exact.md), so 1e6-parcel snapshots stay fast.
INCOHERENT_MAX_EXACT = 1 << 16

def incoherent_image(cloud: ParcelCloud, geometry, optics=None, grid=None, *,
                     kernel: str = "bilinear", sheltering: bool = True, return_parts: bool = False):
    """Single-scattering radiance image, droplets scattering incoherently.

    Parameters
    ----------
    cloud : ParcelCloud
        The snapshot (positions [m], diameters [m], droplet counts).
    geometry : mitsuspray.scene.SceneGeometry
        The placed scene (camera, sheet, optics of the scene).
    optics : mitsuspray.optics.OpticsTable, optional
        The render's optics (built from the scene and the cloud if None); ``C_sca p(theta)``
        per parcel is its own droplets' exact Mie ``dC_sca/dOmega`` at the camera angle
        (:func:`mitsuspray.optics.droplet_scattering`, the sheet's polarisation, untruncated),
        as the render's single-scattering term uses it.
    grid : mitsuspray.medium.VoxelGrid, optional
        The render's voxel grid (built if None and ``sheltering``).
    kernel : {"bilinear", "pixel"}, default "bilinear"
        Splatting kernel (module docstring).
    sheltering : bool, default True
        False sets both optical depths to zero (the optically thin limit).
    return_parts : bool, default False
        Also return a dict of parts, the same keys for every cloud (empty or unlit too):
        ``lit`` ((N,) bool) and, per lit parcel, ``tau_sheet``, ``tau_cam``, ``c_sca`` [m^2],
        ``p`` [sr^-1] and ``weight`` (its term of the sum below, before the division by the
        pixel area).

    Returns
    -------
    numpy.ndarray
        (rows, cols) radiance per unit sheet irradiance. [W m^-2 sr^-1 per W m^-2]
    parts : dict
        Only with ``return_parts``.

    Notes
    -----
    Per lit parcel (``E_sheet > 0``): ``n C_sca(D) p(theta; D) E_sheet(x) exp(-tau_sheet(x))
    exp(-tau_cam(x))``, summed per pixel and divided by the pixel's object-plane area
    ``pixel_size_m**2``; ``tau_sheet`` from where the sheet enters the grid to the parcel,
    ``tau_cam`` from the parcel to the grid's camera side.
    """
    check_cloud(cloud, "incoherent")
    shape = tuple(geometry.image_shape)
    if len(cloud) == 0:
        return (np.zeros(shape), _no_lit_parts(np.zeros(0, dtype=bool))) if return_parts else np.zeros(shape)
    pos = cloud.position
    E = np.asarray(geometry.sheet_irradiance(pos), dtype=np.float64)
    lit = E > 0.0
    if optics is None:
        optics = _optics.build_optics(scene_of(geometry), cloud)
    if not lit.any():
        return (np.zeros(shape), _no_lit_parts(lit)) if return_parts else np.zeros(shape)
    pos_l = pos[lit]
    d_l = cloud.diameter[lit]
    mu_cam = float(np.cos(camera_scattering_angle_rad(geometry)))
    spec = getattr(geometry, "scene", None)
    pol = None if spec is None else spec.sheet.polarization_angle_rad
    # Each droplet's own dC_sca/dOmega at the camera angle (and the sheet's polarisation), as
    # the render's single-scattering grid deposits it; untruncated (C_sca* p* = C_sca p outside
    # any truncation cone).
    src = optics if isinstance(optics, _optics.OpticsTable) else scene_of(geometry)
    _, c_sca, dcs = _optics.droplet_scattering(src, d_l, [mu_cam], pol, max_exact=INCOHERENT_MAX_EXACT)
    p = dcs[:, 0] / c_sca
    tau_s = np.zeros(len(pos_l))
    tau_c = np.zeros(len(pos_l))
    if sheltering:
        if grid is None:
            grid = _medium.voxelize(cloud, optics, geometry)
        tau_s = np.asarray(_medium.optical_depth_to_sheet_entry(grid, pos_l), dtype=np.float64)
        tau_c = np.asarray(_medium.optical_depth_to_camera(grid, pos_l), dtype=np.float64)
    w = cloud.count[lit] * np.asarray(c_sca) * p * E[lit] * np.exp(-(tau_s + tau_c))
    r, c, _ = project_cloud(geometry, pos_l)
    img = splat(r, c, w, shape, kernel) / float(geometry.pixel_size_m) ** 2
    if return_parts:
        return img, {"lit": lit, "tau_sheet": tau_s, "tau_cam": tau_c, "c_sca": np.asarray(c_sca), "p": p,
                     "weight": w}
    return img


def _no_lit_parts(lit: np.ndarray) -> dict:
    """incoherent_image's parts when no parcel is lit: the per-lit-parcel arrays are empty."""
    empty = np.zeros(0)
    return {"lit": lit, "tau_sheet": empty, "tau_cam": empty.copy(), "c_sca": empty.copy(),
            "p": empty.copy(), "weight": empty.copy()}


def _findings(summary, reference) -> list[str]:
    rg = summary.get("incoherent")
    if rg is None:
        return []
    out = [f"**Physically based single scattering:** `incoherent` (n C_sca p, extinction from the voxel "
           f"grid) has NRMSE {_num(rg['nrmse_mean'])} and penetration deviation {_pct(rg['abs_dev_mean'])}."]
    if not np.isfinite(rg.get("region_total_ratio", np.nan)):
        return out
    return out + [f"**Absolute level:** the render holds {rg['region_total_ratio']:.3g} x the total radiance of "
            f"`incoherent` (mean over snapshots; least-squares factor {rg['region_lsq_scale']:.3g}, lower "
            "because the render's voxel deposition blurs the parcel-sharp `incoherent` image). "
            "`incoherent` is single scattering only; the render adds every higher order when "
            "`[integrator] max_scattering_order` > 1 (the default; `render_ss` is its "
            "single-scattering part) and places the scatterers through the voxel grid's deposited sigma_s "
            "(the scene's deposition kernel, constant per voxel) instead of at the exact parcel positions."]


def _single_scattering_share(cloud, geometry, large, ctx) -> float:
    _, parts = incoherent_image(cloud, geometry, return_parts=True)
    lit, w = parts["lit"], parts["weight"]
    return float(w[large[lit]].sum() / w.sum()) if w.sum() > 0 else float("nan")


def _run_incoherent(cloud, geometry, ctx):
    opt, grid = ctx.optics_and_grid(cloud, geometry)
    return incoherent_image(cloud, geometry, opt, grid), None


register(ModelSpec(
    "incoherent", _run_incoherent, ABSOLUTE, "shortcut", "incoherent single scattering",
    "n C_sca p(theta) E_sheet exp(-tau_sheet - tau_cam), tau from the render's voxel grid; "
    "absolute radiance", sets=DEFAULTS | FAST, color="tab:green", marker="^", order=40,
    parcels="lit by the sheet scatter; all shelter", findings=_findings,
    signal_share=_single_scattering_share))
