"""Diagnostics of the validation study: where a model's image differs from the render
(dense core, edge, tip) and which droplet sizes carry the light."""

from __future__ import annotations

import numpy as np

from mitsuspray import analysis as _analysis
from mitsuspray import models as _models

__all__ = ["region_ratios", "size_shares"]


# ---------------------------------------------------------------------- diagnostics
def _best_scale(a: np.ndarray, b: np.ndarray) -> float:
    """Least-squares factor s minimising ||s a - b|| (shortcut images are proportional)."""
    aa = float(np.vdot(a, a))
    return float(np.vdot(a, b) / aa) if aa > 0 else float("nan")


def region_ratios(image: np.ndarray, reference: np.ndarray, frame, ref_measurement,
                  core_fraction: float = 0.5, tip_fraction: float = 0.8) -> dict:
    """Where an image's light sits compared with the reference render.

    Regions from the reference: ``spray`` = its analysed spray region; ``core`` = spray pixels
    brighter than ``core_fraction`` x its maximum (the dense core); ``tip`` = spray pixels beyond
    ``tip_fraction`` x its penetration along the axis; ``edge`` = the rest of the spray.
    The image is scaled so that it holds as much light inside the render's spray region as the
    render does (``scale``; shortcut images are only proportional).  Then for each region the
    ratio sum(scaled image) / sum(render) there: 1 = right, > 1 the model puts too much of its
    light there, < 1 too little.  ``outside`` = scaled light outside the render's spray / the
    render's light inside it (light where the render sees no spray, e.g. parcels outside the
    sheet).  ``lsq_scale`` is the least-squares factor s minimising ||s image - render||;
    ``total_ratio`` = sum(render) / sum(image) (for an absolute model:
    how much more light the render has in total).
    """
    fr = _analysis.ImageFrame.coerce(frame)
    a = np.asarray(image, float)
    b = np.asarray(reference, float)
    out = {"lsq_scale": _best_scale(a, b),
           "total_ratio": float(b.sum() / a.sum()) if a.sum() > 0 else float("nan")}
    nan = float("nan")
    if ref_measurement is None or not ref_measurement.found:
        return out | {"scale": nan, "core": nan, "edge": nan, "tip": nan, "outside": nan}
    spray = _analysis.spray_mask(b, ref_measurement.threshold, "largest")
    sa_in = float(a[spray].sum())
    sb_in = float(b[spray].sum())
    if sa_in <= 0 or sb_in <= 0:
        return out | {"scale": nan, "core": nan, "edge": nan, "tip": nan, "outside": nan}
    s = sb_in / sa_in
    out["scale"] = s
    rows, cols = np.mgrid[0:b.shape[0], 0:b.shape[1]] + 0.5
    axial = ((rows - fr.injector_px[0]) * fr.axis_px[0] + (cols - fr.injector_px[1]) * fr.axis_px[1]) * fr.pixel_size_m
    core = spray & (b >= core_fraction * b.max())
    tip = spray & (axial >= tip_fraction * ref_measurement.penetration_m)
    edge = spray & ~core & ~tip
    sa = s * a
    for name, reg in (("core", core), ("edge", edge), ("tip", tip)):
        denom = float(b[reg].sum())
        out[name] = float(sa[reg].sum() / denom) if denom > 0 else nan
    out["outside"] = float(sa[~spray].sum() / sb_in)
    return out


def size_shares(cloud, geometry, models, ctx=None, top_fraction: float = 0.1) -> dict:
    """Share of each model's signal carried by the largest droplets.

    Parameters
    ----------
    cloud : ParcelCloud
        The snapshot.
    geometry : mitsuspray.scene.SceneGeometry
        The placed scene.
    models : sequence of str
        The models asked about; those with a ``signal_share`` hook answer.
    ctx : mitsuspray.models.SnapshotContext, optional
        The pipeline's options (e.g. eq. 12's parameters).
    top_fraction : float, default 0.1
        "Large" = the parcels whose diameter is in this top fraction of the snapshot's.

    Returns
    -------
    dict
        ``d32_m`` [m], ``large_threshold_m`` [m], ``large_parcel_fraction`` and, per model,
        the share of its signal the large parcels carry (e.g. mass for the raw image, the
        render's single-scattering weighting for the incoherent one). Shows how strongly each
        model favours big drops.
    """
    d_cut = float(np.quantile(cloud.diameter, 1.0 - top_fraction))
    big = cloud.diameter >= d_cut
    out = {"d32_m": cloud.d32, "large_threshold_m": d_cut, "large_parcel_fraction": float(big.mean())}
    ctx = _models.SnapshotContext() if ctx is None else ctx
    for spec in _models.specs():
        if spec.name in models and spec.signal_share is not None:
            out[spec.name] = spec.signal_share(cloud, geometry, big, ctx)
    return out
