"""The ECN liquid lengths: the diffuse back-illumination (DBI) render and the raw-CFD PLV.

``dbi`` (no image): the ECN liquid length (PLV 0.2e-3 mm^3/mm^2) of the diffuse
back-illumination render (:func:`mitsuspray.engine.dbi.render_dbi`); its tau image is not
compared with radiance images. All DBI lengths (both thresholds, Beer-Lambert models) go to
the snapshot result's ``metadata["dbi"]``, to ``dbi.csv`` and the report's DBI section.
``validate`` gives a scene without ``[backlight]`` its default one (:data:`VALIDATE_BACKLIGHT`);
elsewhere such a row carries the error that says so.
``raw_plv`` (no image): the raw-CFD PLV liquid length (0.2e-3 mm^3/mm^2) on the same line of
sight and pixels (from the same ``render_dbi`` call when the scene has ``[backlight]``).

Per snapshot folder the DBI render writes ``dbi_tau.npy`` and ``dbi.png`` (:func:`dbi_figure`).
"""

from __future__ import annotations

import io
import math
from pathlib import Path

import numpy as np

from mitsuspray import _lazy
from mitsuspray import scene as _scene
from mitsuspray._files import atomic_savefig, atomic_write_bytes
from mitsuspray._text import num as _num
from mitsuspray.analysis import LIQUID_LENGTH_RULE
from mitsuspray.analysis import cfd as cfd_metrics
from mitsuspray.engine import dbi as _dbi
from mitsuspray.engine.dbi import DBIResult
from mitsuspray.models.registry import NO_IMAGE, ModelSpec, ReportTable, register
from mitsuspray.models.sets import VOXEL_PARCELS

plt = _lazy.pyplot()

__all__ = ["ECN_PLV_THRESHOLD", "VALIDATE_BACKLIGHT", "dbi_figure", "dbi_table_row"]

#: ECN liquid-length threshold of the ``dbi``/``raw_plv`` rows, mm^3 of liquid per mm^2.
ECN_PLV_THRESHOLD = 0.2e-3

#: The back-light ``validate`` gives the ``dbi`` row when the scene has no ``[backlight]``
#: (scene keys, file units; chosen, not from a publication): a 300 mm Lambertian diffuser
#: 500 mm behind the spray on the camera axis (collection half-angle 16.7 deg; it fills the
#: lens cone of every pixel of the paper scene for either camera projection), 32 paths per
#: pixel. A scene's own ``[backlight]`` replaces it; the report states which was used.
VALIDATE_BACKLIGHT = {"backlight.source_diameter_mm": 300.0, "backlight.source_distance_mm": 500.0,
                      "backlight.spp": 32}
_KEY = "dbi"  # this module's entry in the snapshot context's shared state and the result metadata


def _liquid_crop_mm(result: DBIResult):
    """((x0, x1), (y_bottom, y_top)) in mm around the pixels with Beer-Lambert tau > 0.01
    (the liquid), with margins; None when there is none."""
    rows, cols = np.nonzero(result.tau_beer_lambert > 0.01)
    if rows.size == 0:
        return None
    x0, x1, y1, y0 = result.geometry.image_extent_mm()  # (left, right, bottom, top)
    ny, nx = result.tau.shape
    px, py = (x1 - x0) / nx, (y1 - y0) / ny
    half = max(abs(x0 + (cols.min() - 1) * px), abs(x0 + (cols.max() + 2) * px), 5.0) * 1.6
    bottom = y0 + (rows.max() + 1) * py
    return (-half, half), (y0 + 1.15 * (bottom - y0), y0)


def dbi_figure(result: DBIResult, path) -> str:
    """Save a PNG of the rendered tau, the Beer-Lambert tau and the raw-CFD PLV.

    Side by side in mm from the injector, with the ECN liquid lengths marked.

    Parameters
    ----------
    result : DBIResult
        A DBI render.
    path : str or os.PathLike
        Output PNG (written atomically).

    Returns
    -------
    str
        ``path``.
    """
    g = result.geometry
    ext = g.image_extent_mm()
    vmax = float(max(result.tau.max(), result.tau_beer_lambert.max(), 1e-6))  # one scale: the ratio shows
    fig, ax = plt.subplots(1, 3, figsize=(11, 6.5), constrained_layout=True)
    for a, img, title in ((ax[0], result.tau, "rendered tau (DBI render)"),
                          (ax[1], result.tau_beer_lambert, "Beer-Lambert tau (full C_ext)")):
        im = a.imshow(img, extent=ext, cmap="magma", vmin=0, vmax=vmax)
        a.set_title(title)
        fig.colorbar(im, ax=a, shrink=0.7, label="tau")
    ll = result.metrics.get("liquid_length_m", {})
    for a, key in ((ax[0], "dbi_render"), (ax[1], "beer_lambert_full")):
        for t, ls in zip(sorted(ll.get(key, {})), ("--", ":")):
            v = ll[key][t]
            if np.isfinite(v):
                a.axhline(v * 1e3, color="c", ls=ls, lw=1, label=f"LL {t * 1e3:g}e-3: {v * 1e3:.1f} mm")
    ax[0].legend(loc="lower right", fontsize=7)
    ax[1].legend(loc="lower right", fontsize=7)
    raw = result.raw_plv
    if raw is not None:
        p = raw.pixel_size_m * 1e3
        r_ext = (raw.lateral_min_m * 1e3, raw.lateral_min_m * 1e3 + raw.image.shape[1] * p,
                 raw.axial_min_m * 1e3 + raw.image.shape[0] * p, raw.axial_min_m * 1e3)
        im = ax[2].imshow(raw.image, extent=r_ext, cmap="viridis")
        ax[2].set_xlim(ext[0], ext[1])
        ax[2].set_ylim(ext[2], ext[3])
        fig.colorbar(im, ax=ax[2], shrink=0.7, label="PLV, mm^3/mm^2")
        for t, ls in zip(sorted(raw.penetration_m), ("--", ":")):
            v = raw.penetration_m[t]
            if np.isfinite(v):
                ax[2].axhline(v * 1e3, color="r", ls=ls, lw=1, label=f"LL {t * 1e3:g}e-3: {v * 1e3:.1f} mm")
        ax[2].legend(loc="lower right", fontsize=7)
    ax[2].set_title("raw-CFD PLV")
    crop = _liquid_crop_mm(result)
    for a in ax:
        a.set_xlabel("lateral, mm")
        if crop is not None:
            a.set_xlim(*crop[0])
            a.set_ylim(*crop[1])
    ax[0].set_ylabel("axial distance from the injector, mm")
    fig.suptitle("DBI, collection half-angle "
                 f"{math.degrees(result.collection_half_angle_rad):.1f} deg; dashed / dotted: ECN liquid "
                 "length at PLV 0.2e-3 / 2e-3 mm^3/mm^2")
    atomic_savefig(fig, path)
    plt.close(fig)
    return str(path)


def _dbi_result(cloud, geometry, ctx) -> DBIResult:
    """The snapshot's DBI render, made once for ``dbi`` and ``raw_plv``."""
    state = ctx.shared.setdefault(_KEY, {})
    if "result" not in state:
        # the pipeline's spp (validate's --spp), when given, replaces [backlight] spp: recorded
        # as the settings' spp_from = "argument" in the metadata
        res = _dbi.render_dbi(cloud, geometry.scene, spp=ctx.full_spp, seed=ctx.seed)
        state.update(result=res, spp=res.metadata["spp"], summary=_dbi.dbi_metrics(res))
    return state["result"]


def _length(cloud, geometry, model, ctx) -> float:
    """ECN liquid length (PLV 0.2e-3 mm^3/mm^2) of ``dbi`` / ``raw_plv``, m."""
    if model == "raw_plv" and geometry.scene.backlight is None:
        raw = cfd_metrics.projected_liquid_volume(cloud, line_of_sight=geometry.camera_dir,
                                                  pixel_size_m=geometry.pixel_size_m,
                                                  origin=geometry.origin, axis=geometry.e_axis)
        return float(raw.penetration_m[ECN_PLV_THRESHOLD])
    key = "dbi_render" if model == "dbi" else "raw_cfd_plv"
    return float(_dbi_result(cloud, geometry, ctx).metrics["liquid_length_m"][key][ECN_PLV_THRESHOLD])


def _row(model):
    def run(cloud, geometry, ctx):
        ll = _length(cloud, geometry, model, ctx)
        state = ctx.shared.get(_KEY, {})
        row = {"penetration_m": ll, "boundary_found": bool(np.isfinite(ll)),
               "threshold": ECN_PLV_THRESHOLD, "threshold_rule": LIQUID_LENGTH_RULE,
               "spp": state.get("spp", 0) if model == "dbi" else 0}
        edge = state.get("result") is not None and state["result"].metrics.get(
            "liquid_length_frame_limited", {}).get(ECN_PLV_THRESHOLD, False)
        if model == "dbi" and edge:  # the liquid runs past the frame: the last pixel centre
            row["flag"] = "liquid length at the frame edge (a lower bound)"
        return row
    return run


def _metadata(ctx) -> dict:
    state = ctx.shared.get(_KEY, {})
    return {_KEY: state["summary"]} if "summary" in state else {}


def _outputs(ctx, folder: Path, save_images: bool) -> dict:
    """``dbi_tau.npy`` (with ``save_images``) and ``dbi.png`` of the snapshot's DBI render."""
    state = ctx.shared.get(_KEY, {})
    if "result" not in state or state.get("written"):
        return {}
    out = {}
    if save_images:
        buf = io.BytesIO()
        np.save(buf, np.asarray(state["result"].tau, dtype=np.float64), allow_pickle=False)
        atomic_write_bytes(folder / "dbi_tau.npy", buf.getvalue())
        out["dbi_tau"] = folder / "dbi_tau.npy"
    out["dbi_figure"] = Path(dbi_figure(state["result"], folder / "dbi.png"))
    state["written"] = True  # dbi and raw_plv share the render: its files are written once
    return out


def _validate_scene(scene):
    """``validate``'s scene for the DBI row: the scene's own when it has ``[backlight]``, else
    the same scene with :data:`VALIDATE_BACKLIGHT` added (the side-scatter scene keeps its sheet
    checks and its lens)."""
    if scene.backlight is not None:
        return None
    dbi_scene = _scene.with_overrides(scene, VALIDATE_BACKLIGHT)
    note = ("validate's default back-light (the scene has no [backlight]): "
            + ", ".join(f"{k.split('.')[1]} = {v:g}" for k, v in VALIDATE_BACKLIGHT.items()))
    return dbi_scene, note


def _table_rows(study) -> list[dict]:
    dbi = study.result.metadata.get(_KEY)
    return [] if dbi is None else [dbi_table_row(study.result.time_s, dbi, study.reference_row)]


def dbi_table_row(time_s: float, dbi: dict, reference_row: dict | None) -> dict:
    """One snapshot's DBI numbers for ``dbi.csv`` and the report: the Mie-image penetration of
    the reference render next to the ECN liquid lengths (mm) at both thresholds of the DBI
    render, the Beer-Lambert models and the raw-CFD PLV, and the mean tau of each
    (``dbi`` = :func:`mitsuspray.engine.dbi.dbi_metrics`).

    Parameters
    ----------
    time_s : float
        The snapshot's time. [s]
    dbi : dict
        :func:`mitsuspray.engine.dbi.dbi_metrics` of its DBI render.
    reference_row : dict or None
        The reference render's result row (its ``penetration_m``).

    Returns
    -------
    dict
        One row of ``dbi.csv`` (lengths in mm).
    """
    pen = np.nan if reference_row is None else reference_row.get("penetration_m", np.nan)
    row = {"time_s": float(time_s), "mie_penetration_mm": float(pen) * 1e3,
           "collection_half_angle_deg": dbi.get("collection_half_angle_deg", np.nan)}
    for key, name in (("dbi_render", "dbi"), ("dbi_render_full_cext", "dbi_full_cext"),
                      ("beer_lambert_corrected", "beer_lambert_corrected"),
                      ("beer_lambert_full", "beer_lambert_full"), ("raw_cfd_plv", "raw_plv")):
        ll = dbi.get("liquid_length_mm", {}).get(key, {})
        for thr in sorted(ll, key=float):
            row[f"{name}_ll_{float(thr):g}_mm"] = float(ll[thr])
    for k in ("mean_tau_render", "mean_tau_beer_lambert", "mean_tau_corrected",
              "plv_coefficient_per_mm", "plv_coefficient_full_cext_per_mm"):
        row[k] = dbi.get(k, np.nan)
    return row


def _dbi_section(dbi_rows, files, notes) -> list[str]:
    backlight_note = notes.get("dbi_scene", "the scene's own [backlight]")
    L = ["## ECN liquid length from the back-lit (DBI) view\n"]
    r0 = dbi_rows[0]
    L.append(f"Back-light: {backlight_note}. The same camera looks through the spray at the diffuser "
             f"(collection half-angle {_num(r0['collection_half_angle_deg'], '.2f')} deg); tau = "
             "-ln(I/I0) is rendered through the same voxels and Mie optics, converted to projected "
             "liquid volume with the snapshot's collection-angle-corrected cross section "
             f"(k_ext {_num(r0['plv_coefficient_per_mm'], '.4g')} /mm; full C_ext "
             f"{_num(r0['plv_coefficient_full_cext_per_mm'], '.4g')} /mm), and read at the ECN "
             "thresholds 0.2e-3 and 2e-3 mm^3/mm^2. Next to it: the Mie-image penetration of the "
             "converged side-scatter render (5 % rule above), the raw-CFD PLV, and the DBI tau "
             "converted with the full C_ext (what ignoring the forward-scattered light gives). "
             "`dbi.csv` has every column, including the Beer-Lambert models.\n")
    L.append("| t (ms) | Mie penetration (mm) | DBI LL 0.2e-3 (mm) | DBI LL 2e-3 (mm) | raw-CFD PLV LL "
             "0.2e-3 (mm) | raw-CFD PLV LL 2e-3 (mm) | DBI LL 0.2e-3, full C_ext (mm) | mean tau "
             "DBI / Beer-Lambert |")
    L.append("|---:|---:|---:|---:|---:|---:|---:|---:|")
    for r in dbi_rows:
        ratio = (r["mean_tau_render"] / r["mean_tau_beer_lambert"]
                 if r.get("mean_tau_beer_lambert") else float("nan"))
        L.append(f"| {r['time_s'] * 1e3:.3f} | {_num(r['mie_penetration_mm'], '.2f')} | "
                 f"{_num(r.get('dbi_ll_0.0002_mm', np.nan), '.2f')} | "
                 f"{_num(r.get('dbi_ll_0.002_mm', np.nan), '.2f')} | "
                 f"{_num(r.get('raw_plv_ll_0.0002_mm', np.nan), '.2f')} | "
                 f"{_num(r.get('raw_plv_ll_0.002_mm', np.nan), '.2f')} | "
                 f"{_num(r.get('dbi_full_cext_ll_0.0002_mm', np.nan), '.2f')} | {_num(ratio, '.3f')} |")
    L.append("")
    d_ll = np.array([r.get("dbi_ll_0.0002_mm", np.nan) - r["mie_penetration_mm"] for r in dbi_rows], float)
    d_raw = np.array([r.get("dbi_ll_0.0002_mm", np.nan) - r.get("raw_plv_ll_0.0002_mm", np.nan)
                      for r in dbi_rows], float)
    d_full = np.array([r.get("dbi_full_cext_ll_0.0002_mm", np.nan) - r.get("dbi_ll_0.0002_mm", np.nan)
                       for r in dbi_rows], float)
    tau_ratio = np.array([r["mean_tau_render"] / r["mean_tau_beer_lambert"] if r.get("mean_tau_beer_lambert")
                          else np.nan for r in dbi_rows], float)
    if np.isfinite(d_ll).any():
        L.append(f"The DBI liquid length (0.2e-3) is {_num(np.nanmin(d_ll), '+.2f')} to "
                 f"{_num(np.nanmax(d_ll), '+.2f')} mm from the Mie-image penetration and "
                 f"{_num(np.nanmin(d_raw), '+.2f')} to {_num(np.nanmax(d_raw), '+.2f')} mm from the raw-CFD "
                 f"PLV one; the rendered tau is {_num(np.nanmin(tau_ratio), '.2f')}-"
                 f"{_num(np.nanmax(tau_ratio), '.2f')} x the Beer-Lambert tau with the full C_ext (forward-"
                 "scattered light reaches the camera), and converting it with the full C_ext moves the "
                 f"liquid length by {_num(np.nanmin(d_full), '+.2f')} to {_num(np.nanmax(d_full), '+.2f')} mm.\n")
    if "dbi_figure" in files:
        L.append(f"![dbi]({Path(files['dbi_figure']).name})\n")
        L.append("Rendered tau, Beer-Lambert tau with the full C_ext and the raw-CFD PLV at the image "
                 "time; lines: liquid lengths at 0.2e-3 (dashed) and 2e-3 (dotted) mm^3/mm^2.\n")
    return L


register(ModelSpec(
    "dbi", _row("dbi"), NO_IMAGE, "render", "DBI liquid length (PLV 0.2e-3)",
    "ECN liquid length (PLV 0.2e-3 mm^3/mm^2) of the diffuse back-illumination render "
    "(scenes with [backlight]): tau = -ln(I/I0) through the same voxels and Mie optics, "
    "PLV = tau / k_ext with the collection-angle-corrected cross section",
    sets={"validate", "demo"}, analysis=None, color="tab:blue", marker="X", order=120,
    linestyle="-.", parcels=VOXEL_PARCELS, headline=False, ranked=False, metadata=_metadata,
    outputs=_outputs, validate_scene=_validate_scene,
    tables=(ReportTable("dbi.csv", _table_rows, _dbi_section, figure="dbi.png"),)))
register(ModelSpec(
    "raw_plv", _row("raw_plv"), NO_IMAGE, "cfd", "raw CFD PLV liquid length (0.2e-3)",
    "ECN liquid length (PLV 0.2e-3 mm^3/mm^2) of the raw CFD projected liquid volume",
    sets={"validate", "demo"}, analysis=None, color="0.6", marker="x", linestyle="-.", order=130,
    headline=False, ranked=False, metadata=_metadata, outputs=_outputs))
