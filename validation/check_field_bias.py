"""The default render's field estimator against the unbiased hybrid on the bundled sample at
0.25, 0.5 and 1 ms (the scene's 320 x 192 px, thin lens): total, 5-mm axial bins, tip
penetration and cone angle; the field at 2 x 2^22 photons, the hybrid at 2 x 1024 spp.

    python validation/check_field_bias.py     -> results/field_bias.{md,json}
"""

from __future__ import annotations

import json
from pathlib import Path

from mitsuspray import analysis, io, scene
from mitsuspray import engine as render

from bench_field import bins

OUT = Path(__file__).parent / "results"


def main():
    spec = scene.default_scene()
    rows = {}
    for t in (2.5e-4, 5e-4, 1e-3):
        cloud = io.read_snapshot(io.sample_case_path(), time=t)
        geom = scene.place(spec, cloud)
        hyb = [render.render_snapshot(cloud, spec, seed=s, spp=1024, estimator="hybrid").image for s in (10, 11)]
        fld = [render.render_snapshot(cloud, spec, seed=s, spp=256, light_photons=1 << 22).image for s in (10, 11)]
        H, F = 0.5 * (hyb[0] + hyb[1]), 0.5 * (fld[0] + fld[1])
        worst, worst_strong, dev = bins(F, H, geom.pixel_size_m * 1e3)
        hworst, hworst_strong, _ = bins(hyb[0], hyb[1], geom.pixel_size_m * 1e3)
        mf, mh = (analysis.analyse_image(x, geom, smooth_px=2) for x in (F, H))
        rows[f"{t * 1e3:g} ms"] = {
            "total": float(F.sum() / H.sum() - 1), "worst_5mm_bin": worst,
            "worst_5mm_bin_above_5pct": worst_strong, "bins": dev,
            "hybrid_seed_to_seed_total": float(hyb[0].sum() / hyb[1].sum() - 1),
            "hybrid_seed_to_seed_worst_bin_above_5pct": hworst_strong,
            "penetration_dev": float(mf.penetration_m / mh.penetration_m - 1),
            "cone_angle_diff_deg": float(mf.cone_angle_deg - mh.cone_angle_deg)}
        print(t, rows[f"{t * 1e3:g} ms"], flush=True)
    OUT.mkdir(exist_ok=True)
    (OUT / "field_bias.json").write_text(json.dumps(rows, indent=1))
    lines = ["# Field estimator against the unbiased hybrid, bundled sample", "",
             "`python validation/check_field_bias.py`: the default render (field, 2 x 2^22 photons, "
             "256 spp of single scattering) against `render_unbiased` (hybrid, 2 x 1024 spp), 320 x 192 px, "
             "thin lens; the mean of two seeds each.", "",
             "| snapshot | total | worst 5-mm bin (> 5 % of the brightest) | hybrid seed to seed: total / worst bin "
             "| tip penetration | cone angle |", "|---|---:|---:|---:|---:|---:|"]
    lines += [f"| {k} | {100 * v['total']:+.2f} % | {100 * v['worst_5mm_bin_above_5pct']:.1f} % | "
              f"{100 * v['hybrid_seed_to_seed_total']:+.2f} % / "
              f"{100 * v['hybrid_seed_to_seed_worst_bin_above_5pct']:.1f} % | "
              f"{100 * v['penetration_dev']:+.2f} % | {v['cone_angle_diff_deg']:+.2f} deg |" for k, v in rows.items()]
    (OUT / "field_bias.md").write_text("\n".join(lines) + "\n")


if __name__ == "__main__":
    main()
