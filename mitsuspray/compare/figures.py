"""Figures of :func:`mitsuspray.compare.compare` (matplotlib is imported when a figure is drawn).

``images_figure``: one row per measurement time, the measurement's ensemble average first and
then every model's image on the measurement's pixel grid, each scaled to its own 99.5th
percentile (models are proportional; the measurement is in counts).  The measurement's boundary
(cyan) is drawn on every panel, each model's own boundary in orange, the injector as a white +.

``penetration_figure``: tip penetration and cone angle against time; the measurement as points
with +-2u error bars and a band of +-1 shot-to-shot standard deviation, each model as a line.
"""

from __future__ import annotations

import textwrap
from pathlib import Path

import numpy as np

from mitsuspray import _lazy
from mitsuspray._files import atomic_path

plt = _lazy.pyplot()

__all__ = ["MEAS_COLOR", "MODEL_COLOR", "images_figure", "penetration_figure"]

MEAS_COLOR = "#00d5ff"
MODEL_COLOR = "#ff8c00"


def images_figure(result, cal, path) -> Path:
    times = sorted(result.images)
    sources = ["measurement"] + [s for s in result.images[times[0]] if s != "measurement"]
    rows, cols = result.images[times[0]]["measurement"].shape
    px_mm = cal.pixel_size_m * 1e3
    aspect = rows / cols
    w = max(2.1 * len(sources), 4.5)
    h = 2.1 * aspect * len(times) + 0.8
    fig, axes = plt.subplots(len(times), len(sources), figsize=(w, h), squeeze=False,
                             layout="constrained")
    extent = (0, cols * px_mm, rows * px_mm, 0)
    for i, t in enumerate(times):
        m_meas = result.measurements[t]["measurement"]
        for j, src in enumerate(sources):
            ax = axes[i, j]
            img = result.images[t].get(src)
            if img is None:
                ax.axis("off")
                continue
            white = float(np.percentile(img, 99.5)) or float(img.max()) or 1.0
            ax.imshow(np.clip(img / white, 0, 1), cmap="gray", extent=extent, vmin=0, vmax=1,
                      interpolation="nearest")
            mm = result.measurements[t].get(src)
            if src != "measurement" and mm is not None and mm.found:
                c = mm.contour_px
                ax.plot(c[:, 1] * px_mm, c[:, 0] * px_mm, color=MODEL_COLOR, lw=0.9)
            if m_meas.found:
                c = m_meas.contour_px
                ax.plot(c[:, 1] * px_mm, c[:, 0] * px_mm, color=MEAS_COLOR, lw=0.9,
                        ls="-" if src == "measurement" else "--")
            ax.plot(cal.injector_px[1] * px_mm, cal.injector_px[0] * px_mm, "+", color="white", ms=6)
            ax.set_xlim(0, cols * px_mm)
            ax.set_ylim(rows * px_mm, 0)
            ax.set_xticks([])
            ax.set_yticks([])
            if i == 0:
                ax.set_title(src, fontsize=9)
            if j == 0:
                ax.set_ylabel(f"t = {t * 1e3:.3g} ms", fontsize=9)
    title = ("boundaries: measurement cyan (dashed on the model panels), each model orange; "
             "+ the stated injector; each panel scaled to its 99.5th percentile")
    fig.suptitle("\n".join(textwrap.wrap(title, int(w * 13))), fontsize=8)
    path = Path(path)
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=110, format="png")
    plt.close(fig)
    return path


def penetration_figure(result, path) -> Path:
    rows = result.rows
    meas = sorted((r for r in rows if r["source"] == "measurement"), key=lambda r: r["time_s"])
    t = np.array([r["time_s"] for r in meas]) * 1e3
    fig, axes = plt.subplots(1, 2, figsize=(10, 4))
    sources = list(dict.fromkeys(r["source"] for r in rows if r["source"] != "measurement"))
    cycle = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    color = {src: cycle[k % len(cycle)] for k, src in enumerate(sources)}
    for ax, key, u, s, scale, label in (
            (axes[0], "penetration_m", "penetration_u_m", "penetration_shot_std_m", 1e3, "tip penetration (mm)"),
            (axes[1], "cone_angle_deg", "cone_angle_u_deg", "cone_angle_shot_std_deg", 1.0, "cone angle (deg)")):
        y = np.array([r[key] for r in meas]) * scale
        uu = np.array([r[u] for r in meas]) * scale
        ss = np.array([r[s] for r in meas]) * scale
        ss = np.where(np.isfinite(ss), ss, 0.0)
        ax.fill_between(t, y - ss, y + ss, color="0.8", label="measurement ± 1 shot std")
        ax.errorbar(t, y, yerr=2 * uu, fmt="o", color="k", capsize=3, label="measurement (average) ± 2u", zorder=5)
        for src in sources:
            sr = sorted((r for r in rows if r["source"] == src), key=lambda r: r["time_s"])
            x = np.array([r["time_s"] * 1e3 for r in sr])
            v = np.array([r[key] * scale for r in sr])
            ax.plot(x, v, "-", marker=".", color=color[src], label=src)
            edge = np.array(["image edge" in str(r["flag"]) for r in sr])
            if edge.any() and key == "penetration_m":  # tip at the frame edge: the penetration is a lower bound
                ax.plot(x[edge], v[edge], "^", mfc="none", color=color[src], ms=8)
        edge_m = np.array(["image edge" in str(r["flag"]) for r in meas])
        if edge_m.any() and key == "penetration_m":
            ax.plot(t[edge_m], y[edge_m], "^", mfc="none", color="k", ms=10,
                    label="tip at image edge (lower bound)")
        ax.set_xlabel("time after start of injection (ms)")
        ax.set_ylabel(label)
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=7)
    axes[1].set_title("raw_mass99: angle from the parcels, not an image boundary", fontsize=8)
    fig.tight_layout()
    path = Path(path)
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=110, format="png")
    plt.close(fig)
    return path
