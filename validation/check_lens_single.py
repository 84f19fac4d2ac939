"""The thin lens's single scattering against the aperture average of tilted pinhole views.

A telecentric thin lens focused on the sheet sees each point over the directions of its
aperture; the in-plane tilt of a uniform disk of half angle a follows the semicircle law, so
its single-scattering image (totals and axial bins; defocus only moves light within them) is
the Gauss-Chebyshev (second kind) average of pinhole renders with the camera tilted about the
spray axis to scattering angles 90 deg + x. The bundled snapshots, the scene's f/2.8 lens,
one seed, 128 spp; also the chief ray alone (the pinhole at 90 deg), which is what a table
stored at one angle gave every ray of the cone.

    python validation/check_lens_single.py     -> results/lens_single.{md,json}
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np

from mitsuspray import io, scene
from mitsuspray import engine as render

OUT = Path(__file__).parent / "results"
N_TILTS = 9
SPP = 128
ROWS_PER_BIN = 17  # 5.1 mm at the scene's 0.3 mm pixels


def bins(img):
    p = img.sum(axis=1)
    return p[:len(p) // ROWS_PER_BIN * ROWS_PER_BIN].reshape(-1, ROWS_PER_BIN).sum(axis=1)


def main():
    base = scene.default_scene()
    a = math.degrees(render.lens_half_angle_rad(base))
    i = np.arange(1, N_TILTS + 1)
    tilt = a * np.cos(i * np.pi / (N_TILTS + 1))
    w = np.sin(i * np.pi / (N_TILTS + 1)) ** 2
    w /= w.sum()
    kw = dict(spp=SPP, seed=1, max_scattering_order=1)
    rows = {}
    for t_ms in (0.25, 0.5, 1.0):
        cloud = io.read_snapshot(io.sample_case_path(), time=t_ms * 1e-3)
        lens = render.render_snapshot(cloud, base, **kw).image
        views = [render.render_snapshot(cloud, scene.with_overrides(
            base, {"camera.lens": "pinhole", "camera.scattering_angle_deg": 90.0 + x}), **kw).image for x in tilt]
        avg = sum(wi * v for wi, v in zip(w, views))
        bl, ba, bc = bins(lens), bins(avg), bins(views[N_TILTS // 2])
        lit = ba > 0.01 * ba.max()
        rows[f"{t_ms:g} ms"] = {
            "lens_vs_average_total": float(lens.sum() / avg.sum() - 1),
            "lens_vs_average_worst_bin": float(np.max(np.abs(bl[lit] / ba[lit] - 1))),
            "chief_vs_average_total": float(bc.sum() / ba.sum() - 1),
            "chief_vs_average_bins": (bc[lit] / ba[lit] - 1).tolist(),
            "views_total_relative_to_90deg": {f"{90 + x:.3f}": float(v.sum() / views[N_TILTS // 2].sum())
                                              for x, v in zip(tilt, views)}}
        print(t_ms, rows[f"{t_ms:g} ms"]["lens_vs_average_total"], rows[f"{t_ms:g} ms"]["chief_vs_average_total"],
              flush=True)
    OUT.mkdir(exist_ok=True)
    (OUT / "lens_single.json").write_text(json.dumps({"half_angle_deg": a, "tilts": N_TILTS, "spp": SPP,
                                                      "rows": rows}, indent=1))
    L = ["# Thin-lens single scattering against the aperture average of tilted pinhole views", "",
         f"`python validation/check_lens_single.py`: the bundled sample, the scene's lens (half angle {a:.2f} deg), "
         f"{SPP} spp, seed 1; the Gauss-Chebyshev average of {N_TILTS} pinhole renders tilted across the aperture; "
         "5.1-mm axial bins above 1 % of the brightest. The chief ray alone is the pinhole at 90 deg.", "",
         "| snapshot | lens vs average: total | worst bin | chief ray vs average: total | its bins (min .. max) |",
         "|---|---:|---:|---:|---:|"]
    for t, r in rows.items():
        b = np.array(r["chief_vs_average_bins"])
        L.append(f"| {t} | {100 * r['lens_vs_average_total']:+.2f} % | {100 * r['lens_vs_average_worst_bin']:.2f} % | "
                 f"{100 * r['chief_vs_average_total']:+.2f} % | {100 * b.min():+.1f} .. {100 * b.max():+.1f} % |")
    (OUT / "lens_single.md").write_text("\n".join(L) + "\n")
    print("\n".join(L))


if __name__ == "__main__":
    main()
