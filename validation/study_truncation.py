"""What delta-M forward-peak truncation costs: phase tables, g, and single-scattering images.

Truncation at angle theta_t (mitsuspray.optics.truncate) moves the fraction f of each size
class's scattering that lies inside the cone theta < theta_t (above a flat top) into the
unscattered beam: p -> p*, C_sca -> (1 - f) C_sca, C_ext -> C_ext - f C_sca. It is exact for
the scattering outside the cone by construction, so what it changes is

1. the phase table inside the cone and the asymmetry parameter g (measured per class: f, the
   mean angle of the removed light, g of the truncated table and the delta-M reconstruction
   g_rec = f + (1 - f) g*);
2. extinction: light diffracted into the cone is no longer removed from the sheet or from the
   camera ray. In a single-scattering image this brightens sheltered parts of the spray (the
   image below with ``incoherent_image``); in a multiple-scattering render that light would
   come back anyway, approximately, as forward-scattered light that stays in the sheet. How
   well "approximately" holds is estimated by the lateral escape length: light deflected by
   the removed light's mean angle <theta> leaves a sheet of thickness t after ~ t / (2 tan
   <theta>) of travel, to be compared with the spray's width along the sheet.

Run:  PYTHONPATH=. python validation/study_truncation.py [--synthetic N] [--out DIR]
Writes study_truncation.json / .md / .png into validation/results/ (default).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ANGLES_DEG = (0.5, 1.0, 2.0, 5.0, 10.0, 20.0)


def _atomic_write(path: Path, data: bytes) -> None:
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=path.name, suffix=".tmp")
    with os.fdopen(fd, "wb") as fh:
        fh.write(data)
    os.replace(tmp, path)


def _removed_mean_angle(table, k: int) -> float:
    """Energy-weighted mean angle (rad) of the light the truncation removes from class k."""
    mu = table.mu
    full = table.phase_full[k]
    mu_t = math.cos(math.radians(table.truncation_deg))
    sel = mu >= mu_t
    p_t = np.interp(mu_t, mu, full)
    excess = np.clip(full[sel] - p_t, 0.0, None)
    th = np.arccos(np.clip(mu[sel], -1, 1))
    w = excess
    if w.sum() <= 0:
        return 0.0
    return float(np.trapezoid(th * w, mu[sel]) / np.trapezoid(w, mu[sel]))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--synthetic", type=int, default=0,
                    help="use synthetic_spray(N) instead of the bundled sample snapshot")
    ap.add_argument("--out", default=str(Path(__file__).resolve().parent / "results"))
    args = ap.parse_args(argv)

    from mitsuspray import optics as opt
    from mitsuspray.analysis import analyse_image
    from mitsuspray.scene import default_scene, place
    from mitsuspray.models.incoherent import incoherent_image
    from mitsuspray.medium import voxelize

    scene = default_scene()
    if args.synthetic:
        from mitsuspray.synthetic import synthetic_spray

        cloud = synthetic_spray(args.synthetic)
    else:
        from mitsuspray.io import sample_snapshot

        cloud = sample_snapshot()
    geom = place(scene, cloud)
    t0 = time.perf_counter()
    full = opt.build_optics(scene, cloud)
    t_build = time.perf_counter() - t0
    grid_full = voxelize(cloud, full, geom)
    img_full = incoherent_image(cloud, geom, full, grid_full)
    meas_full = analyse_image(img_full, geom)
    spray_mask = img_full > 0.01 * img_full.max()

    # width of the spray along the sheet (for the escape-length comparison): 5-95 % of n d^2
    q = geom.to_scene(cloud.position)
    w = cloud.count * cloud.diameter**2
    order = np.argsort(q[:, 0])
    cw = np.cumsum(w[order]) / w.sum()
    s5, s95 = np.interp([0.05, 0.95], cw, q[order, 0])
    spray_width = float(s95 - s5)
    t_sheet = scene.sheet.effective_thickness_m

    rows = []
    per_class = []
    for ang in ANGLES_DEG:
        tr = opt.truncate(full, ang)
        grid = voxelize(cloud, tr, geom, voxel_size_m=grid_full.voxel_size_m)
        img = incoherent_image(cloud, geom, tr, grid)
        meas = analyse_image(img, geom)
        ratio = img[spray_mask].sum() / img_full[spray_mask].sum()
        rel_l1 = np.abs(img - img_full)[spray_mask].sum() / img_full[spray_mask].sum()
        # scattering-weighted (whole cloud) mean f and g error
        k = full.bin_index(cloud.diameter)
        _, cs = full.parcel_cross_sections(cloud.diameter, truncated=False)
        wk = np.bincount(k, weights=cloud.count * cs, minlength=full.n_bins)
        wk = wk / wk.sum()
        g_rec = tr.trunc_fraction + (1 - tr.trunc_fraction) * tr.g_table
        th_rm = np.array([_removed_mean_angle(tr, j) for j in range(full.n_bins)])
        esc = np.where(th_rm > 0, t_sheet / (2 * np.tan(np.maximum(th_rm, 1e-12))), np.inf)
        rows.append({
            "truncation_deg": ang,
            "f_mean_weighted": float((wk * tr.trunc_fraction).sum()),
            "g_full_weighted": float((wk * full.g_table).sum()),
            "g_truncated_weighted": float((wk * tr.g_table).sum()),
            "g_deltaM_reconstruction_error_max": float(np.abs(g_rec - full.g_table).max()),
            "removed_light_mean_angle_deg_weighted": float(np.degrees((wk * th_rm).sum())),
            "sheet_escape_length_mm_min": float(1e3 * esc.min()),
            "image_sum_ratio_truncated_over_full": float(ratio),
            "image_rel_L1_difference": float(rel_l1),
            "penetration_full_mm": 1e3 * float(meas_full.penetration_m),
            "penetration_truncated_mm": 1e3 * float(meas.penetration_m),
            "max_tau_sheet_full": grid_full.max_optical_depths()["along_sheet"],
            "max_tau_sheet_truncated": grid.max_optical_depths()["along_sheet"],
        })
        per_class.append({"truncation_deg": ang, "f": [float(v) for v in tr.trunc_fraction],
                          "g_truncated": [float(v) for v in tr.g_table],
                          "removed_mean_angle_deg": [float(v) for v in np.degrees(th_rm)]})

    result = {
        "snapshot": cloud.source, "n_parcels": len(cloud), "scene": scene.source,
        "optics_build_seconds": t_build, "n_mu": int(len(full.mu)),
        "class_edges_um": [1e6 * float(v) for v in full.edges_m],
        "g_full_per_class": [float(v) for v in full.g_table],
        "g_mie_per_class": [float(v) for v in full.g],
        "norm_error_per_class": [float(v) for v in full.norm_error],
        "spray_width_along_sheet_mm": 1e3 * spray_width,
        "sheet_effective_thickness_mm": 1e3 * t_sheet,
        "rows": rows, "per_class": per_class,
    }
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    _atomic_write(out / "study_truncation.json", json.dumps(result, indent=2).encode())

    lines = [
        "# Forward-peak truncation: what it costs (validation/study_truncation.py)", "",
        f"Snapshot: `{cloud.source}` ({len(cloud)} parcels); scene `{Path(scene.source).name}`; "
        f"{full.n_bins} size classes {full.edges_m[0] * 1e6:.2f}-{full.edges_m[-1] * 1e6:.1f} um, "
        f"{len(full.mu)}-point mu tables (built in {t_build:.1f} s). Spray width along the sheet "
        f"(5-95 % of n d^2): {1e3 * spray_width:.1f} mm; sheet thickness {1e3 * t_sheet:.2f} mm.",
        "", "Untruncated tables: g per class " + ", ".join(f"{v:.4f}" for v in full.g_table)
        + " (Mie: " + ", ".join(f"{v:.4f}" for v in full.g) + ").", "",
        "| theta_t (deg) | f (C_sca-weighted) | g full -> truncated | max g_rec error | "
        "mean angle removed (deg) | min sheet escape (mm) | single-scatter image sum ratio | "
        "image rel. L1 | penetration full / trunc (mm) |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        lines.append(
            f"| {r['truncation_deg']:g} | {r['f_mean_weighted']:.4f} | {r['g_full_weighted']:.4f} -> "
            f"{r['g_truncated_weighted']:.4f} | {r['g_deltaM_reconstruction_error_max']:.2e} | "
            f"{r['removed_light_mean_angle_deg_weighted']:.3f} | {r['sheet_escape_length_mm_min']:.1f} | "
            f"{r['image_sum_ratio_truncated_over_full']:.4f} | {r['image_rel_L1_difference']:.4f} | "
            f"{r['penetration_full_mm']:.2f} / {r['penetration_truncated_mm']:.2f} |")
    lines += ["", "Reading: the image columns are single scattering (`incoherent_image`) with the "
              "truncated extinction; the difference is the forward-diffracted light that a "
              "multiple-scattering render would return approximately, as long as the removed "
              "light stays in the sheet across the spray (escape length >> spray width).", ""]
    _atomic_write(out / "study_truncation.md", "\n".join(lines).encode())

    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        fig, ax = plt.subplots(1, 2, figsize=(10, 4))
        dc = 1e6 * full.diameter_m
        for pc in per_class:
            ax[0].semilogx(dc, pc["f"], "o-", label=f"{pc['truncation_deg']:g} deg")
        ax[0].set_xlabel("class centre diameter (um)")
        ax[0].set_ylabel("truncated fraction f")
        ax[0].legend(fontsize=8)
        ax[0].set_title("fraction of scattering moved to the forward beam")
        ax[1].plot([r["truncation_deg"] for r in rows],
                   [r["image_sum_ratio_truncated_over_full"] for r in rows], "o-",
                   label="single-scatter image sum ratio")
        ax[1].plot([r["truncation_deg"] for r in rows],
                   [1 + r["image_rel_L1_difference"] for r in rows], "s--",
                   label="1 + image rel. L1 difference")
        ax[1].set_xlabel("truncation angle (deg)")
        ax[1].set_title("single-scattering image, truncated vs full")
        ax[1].legend(fontsize=8)
        fig.tight_layout()
        fd, tmp = tempfile.mkstemp(dir=out, suffix=".png")
        os.close(fd)
        fig.savefig(tmp, dpi=110)
        os.replace(tmp, out / "study_truncation.png")
    except ImportError:  # pragma: no cover
        pass
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    sys.exit(main())
