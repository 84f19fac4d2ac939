"""Figures of the validation study: penetration vs time (the paper's Fig. 5), the images
side by side with their boundaries (Fig. 4), the time/accuracy Pareto plot and the headline
figure. matplotlib is imported when a figure is drawn."""

from __future__ import annotations

import textwrap
from pathlib import Path
from typing import Sequence

import numpy as np

from mitsuspray import _lazy
from mitsuspray import models as _models
from mitsuspray._files import atomic_path
from mitsuspray.analysis import LIQUID_LENGTH_RULE

plt = _lazy.load("matplotlib.pyplot")

__all__ = ["figure_penetration", "figure_images", "figure_pareto", "figure_headline"]


def _style(model: str) -> dict:
    return _models.get(model).style


def _sqrt_display(img: np.ndarray) -> np.ndarray:
    """Figures show images max-normalised on a square-root scale (faint tips stay visible)."""
    top = float(img.max()) if img.size else 0.0
    return np.sqrt(img / top) if top > 0 else img


def _savefig(fig, path: Path) -> Path:
    try:
        with atomic_path(path) as tmp:
            fig.savefig(tmp, dpi=110, bbox_inches="tight", format="png")
    finally:
        plt.close(fig)
    return path


# ------------------------------------------------------------------------------ figures
def _ms(t):
    return np.asarray(t, float) * 1e3


def figure_penetration(rows: Sequence[dict], path, reference: str | None = None) -> Path:
    """Penetration vs time for all models (Fig. 5a) and deviation from the reference (Fig. 5b;
    default: the registry's reference)."""
    reference = _models.reference() if reference is None else reference
    fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(11, 4.2))
    models = list(dict.fromkeys(r["model"] for r in rows))
    for model in models:
        rs = sorted((r for r in rows if r["model"] == model), key=lambda r: r["time_s"])
        t = _ms([r["time_s"] for r in rs])
        pen = np.array([r["penetration_m"] for r in rs], float) * 1e3
        st = _style(model)
        ax1.plot(t, pen, ms=4, **st)
        liquid_length = all(r.get("threshold_rule") == LIQUID_LENGTH_RULE for r in rs)
        if model != reference and not liquid_length:
            dev = np.array([r.get("penetration_dev", np.nan) for r in rs], float) * 100
            if np.isfinite(dev).any():
                ax2.plot(t, dev, ms=4, **st)
    ax1.set_xlabel("time after start of injection (ms)")
    ax1.set_ylabel("tip penetration / ECN liquid length (mm)")
    ax1.set_title("(a) penetration of every model (DBI / PLV: liquid length)")
    ax1.grid(alpha=0.3)
    ax1.legend(fontsize=8)
    ax2.axhline(0, color="k", lw=0.8)
    for lim in (10, 20):
        ax2.axhspan(-lim, lim, color="0.5", alpha=0.08)
    ax2.set_xlabel("time after start of injection (ms)")
    ax2.set_ylabel(f"deviation from {reference} (%)")
    ax2.set_title(f"(b) (model - {reference}) / {reference}; bands ±10 %, ±20 %")
    ax2.grid(alpha=0.3)
    return _savefig(fig, Path(path))


def _crop_limits(result, margin: float = 1.15):
    """(xlim, ylim) in mm around every model's spray boundary, or None (whole frame)."""
    geo = result.geometry
    p = geo.pixel_size_m * 1e3
    r0, c0 = geo.injector_px
    lat, ax_, ax0 = [], [], []
    for m in result.measurements.values():
        if m.found and len(m.contour_px):
            c = m.contour_px[np.isfinite(m.contour_px[:, 0])]
            lat.append(np.abs(c[:, 1] - c0).max() * p)
            ax_.append((c[:, 0] - r0).max() * p)
            ax0.append((c[:, 0] - r0).min() * p)
    if not lat:
        return None
    ext = geo.image_extent_mm()
    bottom = min(margin * max(ax_) + 2.0, ext[2])
    top = max(min(min(ax0) - 5.0, 0.0), ext[3])  # the injector (0) or above the spray's start
    top = max(top, ext[3])
    span = bottom - top
    half = max(margin * max(lat), 0.3 * span, 5.0)  # keep panels from getting too narrow
    return (max(-half, ext[0]), min(half, ext[1])), (bottom, top)


def _show(ax, img, geometry, title, meas=None, mass_pen=None, crop=None):
    ext = geometry.image_extent_mm()
    ax.imshow(_sqrt_display(img), cmap="gray", extent=ext, vmin=0, vmax=1,
              interpolation="nearest")
    if meas is not None and meas.found and len(meas.contour_px):
        p = geometry.pixel_size_m * 1e3
        r0, c0 = geometry.injector_px
        ax.plot((meas.contour_px[:, 1] - c0) * p, (meas.contour_px[:, 0] - r0) * p, "-", color="tab:orange", lw=0.7)
        ax.axhline(meas.penetration_m * 1e3, color="tab:orange", lw=0.8)
    if mass_pen is not None and np.isfinite(mass_pen):
        ax.axhline(mass_pen * 1e3, color="tab:cyan", lw=0.8, ls="--")
    if crop is not None:
        ax.set_xlim(*crop[0])
        ax.set_ylim(*crop[1])
    ax.set_title(title, fontsize=9)
    ax.set_xlabel("lateral (mm)", fontsize=8)
    ax.tick_params(labelsize=7)


def figure_images(result, path, mass_pen=None) -> Path:
    """The models' images side by side (Fig. 4): max-normalised, square-root grey scale, with
    the spray boundary (orange), tip (orange line) and raw-CFD 99 %-mass penetration (cyan dashes)."""
    names = list(result.images)
    n = len(names)
    crop = _crop_limits(result)
    fig, axes = plt.subplots(1, n, figsize=(2.3 * n, 5.0), squeeze=False)
    for ax, name in zip(axes[0], names):
        m = result.measurements.get(name)
        pen = "no boundary" if m is None or not m.found else f"{m.penetration_m * 1e3:.1f} mm"
        _show(ax, result.images[name], result.geometry,
              # labels wrapped to the panel's width (2.3 in at 9 pt: ~24 characters)
              "\n".join(textwrap.wrap(_models.get(name).label, 24) + [pen]), m, mass_pen, crop)
    axes[0][0].set_ylabel("axial distance from injector (mm)", fontsize=8)
    fig.suptitle(f"t = {result.time_s * 1e3:.3f} ms after start of injection; each image scaled to its "
                 "maximum, sqrt grey scale\norange: boundary and tip; cyan dashes: raw CFD 99 % mass penetration",
                 fontsize=10)
    fig.tight_layout(rect=(0, 0, 1, 0.88))
    return _savefig(fig, Path(path))


def _pareto_front(x, y):
    order = np.argsort(x)
    best = np.inf
    keep = []
    for i in order:
        if y[i] < best:
            keep.append(i)
            best = y[i]
    return keep


def figure_pareto(summary: dict, path, reference: str | None = None) -> Path:
    """Speed against error: time per snapshot vs |penetration error|, NRMSE and 1 - SSIM."""
    reference = _models.reference() if reference is None else reference
    models = [m for m in summary if m != reference and np.isfinite(summary[m]["seconds"])
              and not summary[m].get("liquid_length")]  # ECN liquid lengths are no image model
    fig, axes = plt.subplots(1, 3, figsize=(13, 4.8))
    for ax, key, lab in zip(axes, ("abs_dev_mean", "nrmse_mean", "one_minus_ssim"),
                            ("mean |penetration deviation| (%)", "image NRMSE (max-normalised)", "1 - SSIM")):
        xs, ys, names = [], [], []
        for m in models:
            x = summary[m]["seconds"]
            y = summary[m].get(key, np.nan)
            if key == "abs_dev_mean":
                y = y * 100
            if not np.isfinite(y):
                continue
            st = _style(m)
            ax.plot([x], [y], ls="", marker=st["marker"] or "x", color=st["color"], ms=8, label=st["label"])
            ax.annotate(m, (x, y), textcoords="offset points", xytext=(5, 4), fontsize=8)
            xs.append(x)
            ys.append(y)
            names.append(m)
        if xs:
            k = _pareto_front(np.array(xs), np.array(ys))
            ax.plot(np.array(xs)[k], np.array(ys)[k], color="0.6", lw=1, zorder=0, label="Pareto front")
        ax.set_xscale("log")
        ax.margins(x=0.25, y=0.15)  # room for the point labels at the top and the right
        floor = {"nrmse_mean": "seed_to_seed_nrmse_mean", "one_minus_ssim": "seed_to_seed_ssim_mean",
                 "abs_dev_mean": "seed_to_seed_penetration_abs_dev_mean"}[key]
        f = summary.get(reference, {}).get(floor, np.nan)
        f = 1 - f if key == "one_minus_ssim" else 100 * f if key == "abs_dev_mean" else f
        if np.isfinite(f):  # the reference against itself with another seed
            ax.axhline(f, color="k", lw=0.8, ls="--", label="reference seed-to-seed")
        if reference in summary and np.isfinite(summary[reference]["seconds"]):
            ax.axvline(summary[reference]["seconds"], color="k", lw=0.8, ls=":")
            ax.annotate(_models.get(reference).label, (summary[reference]["seconds"], ax.get_ylim()[1]), fontsize=7,
                        rotation=90, va="top", ha="right")
        ax.set_xlabel("time per snapshot (s, 2-core CPU)")
        ax.set_ylabel(lab)
        ax.grid(alpha=0.3, which="both")
    # below the panels: inside one it hid points
    handles, labels = axes[0].get_legend_handles_labels()
    fig.legend(handles, labels, loc="lower center", ncol=5, fontsize=7, frameon=False)
    fig.suptitle("speed against error, relative to the converged render (dotted: its own time; dashed: "
                 "its own seed-to-seed floor)", fontsize=10)
    fig.tight_layout(rect=(0, 0.12, 1, 0.94))
    return _savefig(fig, Path(path))


def figure_headline(result, rows, path, mass_pen=None, reference: str | None = None) -> Path:
    """README figure: the render with each model's boundary, and penetration vs time (the
    models whose registry entry has ``headline``)."""
    reference = _models.reference() if reference is None else reference
    base = reference if reference in result.images else next(iter(result.images))
    img = result.images[base]
    geo = result.geometry
    fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(11, 5), gridspec_kw={"width_ratios": [1, 1.3]})
    ext = geo.image_extent_mm()
    ax1.imshow(_sqrt_display(img), cmap="magma", extent=ext, interpolation="nearest")
    p = geo.pixel_size_m * 1e3
    r0, c0 = geo.injector_px
    for name, m in result.measurements.items():
        if not m.found or not _models.get(name).headline:
            continue
        st = _style(name)
        colour = "white" if name == base else st["color"]  # the base image is dark: its own line white
        ax1.plot((m.contour_px[:, 1] - c0) * p, (m.contour_px[:, 0] - r0) * p, "-", lw=0.8, color=colour)
        ax1.axhline(m.penetration_m * 1e3, color=colour, lw=1,
                    label=f"{st['label']}: {m.penetration_m * 1e3:.1f} mm")
    if mass_pen is not None and np.isfinite(mass_pen):
        ax1.axhline(mass_pen * 1e3, color="0.6", ls="--", lw=1, label=f"raw CFD 99 % mass: {mass_pen * 1e3:.1f} mm")
    crop = _crop_limits(result)
    if crop is not None:
        ax1.set_xlim(*crop[0])
        ax1.set_ylim(*crop[1])
    ax1.set_title(f"{base} (sqrt tone map), t = {result.time_s * 1e3:.2f} ms; boundaries and tips", fontsize=9)
    ax1.set_xlabel("lateral (mm)")
    ax1.set_ylabel("axial distance from injector (mm)")
    ax1.legend(fontsize=7, loc="upper center", bbox_to_anchor=(0.5, -0.12), ncol=2, frameon=False)
    models = list(dict.fromkeys(r["model"] for r in rows))
    for model in models:
        if not _models.get(model).headline:
            continue
        rs = sorted((r for r in rows if r["model"] == model), key=lambda r: r["time_s"])
        st = _style(model)
        ax2.plot(_ms([r["time_s"] for r in rs]), np.array([r["penetration_m"] for r in rs]) * 1e3, ms=4, **st)
    ax2.set_xlabel("time after start of injection (ms)")
    ax2.set_ylabel("tip penetration (mm)")
    ax2.grid(alpha=0.3)
    ax2.legend(fontsize=8)
    ax2.set_title("penetration: raw CFD vs image-based models", fontsize=9)
    return _savefig(fig, Path(path))
