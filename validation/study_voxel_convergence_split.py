"""Where the default render's voxel dependence comes from: single scattering (exact per droplet,
through the voxelised extinction) and orders >= 2 (the field) apart, from 0.3 to 0.1 mm voxels
on the bundled sample.

Single scattering alone (``max_scattering_order = 1``, 1024 spp, two seeds) at 0.3, 0.2, 0.15
and 0.1 mm; the full default render (2^22 photons, 256 spp, two seeds) at 0.3, 0.2 and
0.15 mm, its orders >= 2 as the full render minus the single scattering of the same voxels;
and at 0.15 mm the deposition kernel widened so that kernel and voxel together have the 0.3 mm
grid's variance (width^2 + h^2 equal): the test of whether the dependence is the kernel's
smoothing or the voxelisation itself. Totals and 5-mm axial bins (above 5 % of the brightest)
against the finest voxels of each part.

    python validation/study_voxel_convergence_split.py [--times-ms 0.25 0.5 1]
        -> results/voxel_convergence_split.{md,json}
"""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path

import numpy as np

from mitsuspray import io, scene
from mitsuspray import engine as render

from study_voxel_convergence_field import profile as axial_bins

OUT = Path(__file__).parent / "results"
SS_VOXELS = (0.3, 0.2, 0.15, 0.1)
FULL_VOXELS = (0.3, 0.2, 0.15)
SEEDS = (10, 11)


def profile(img, geom):
    """5-mm axial bins, then the total."""
    return np.append(axial_bins(img, max(1, int(round(5.0 / (geom.pixel_size_m * 1e3))))), img.sum())


def against(p, ref):
    strong = ref[:-1] > 0.05 * ref[:-1].max()
    b = p[:-1][strong] / ref[:-1][strong] - 1
    return {"total": float(p[-1] / ref[-1] - 1), "first_bin": float(b[0]),
            "worst_bin": float(b[np.argmax(np.abs(b))]), "bins": b.tolist()}


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--times-ms", type=float, nargs="+", default=[0.25, 0.5, 1.0])
    args = ap.parse_args()
    base = scene.default_scene()
    rows = {}
    for t_ms in args.times_ms:
        cloud = io.read_snapshot(io.sample_case_path(), time=t_ms * 1e-3)
        width = float(render.prepare(cloud, scene.with_overrides(base, {"grid.voxel_size_mm": 0.3}))
                      .grid.stats["kernel_width_median_m"]) * 1e3
        ss, full, seed_spread = {}, {}, {}
        for vox in SS_VOXELS:
            spec = scene.with_overrides(base, {"grid.voxel_size_mm": vox})
            geom = scene.place(spec, cloud)
            ims = [render.render_snapshot(cloud, spec, seed=s, spp=1024, max_scattering_order=1).image
                   for s in SEEDS]
            ss[vox] = np.mean([profile(x, geom) for x in ims], axis=0)
            print(t_ms, "ss", vox, ss[vox][-1], flush=True)
        cases = [(v, width, f"{v:g}") for v in FULL_VOXELS]
        cases.append((0.15, math.sqrt(width ** 2 + 0.3 ** 2 - 0.15 ** 2), "0.15 widened"))
        for vox, w, key in cases:
            spec = scene.with_overrides(base, {"grid.voxel_size_mm": vox, "grid.smoothing_length_mm": w})
            geom = scene.place(spec, cloud)
            ims = [render.render_snapshot(cloud, spec, seed=s, light_photons=1 << 22).image for s in SEEDS]
            full[key] = np.mean([profile(x, geom) for x in ims], axis=0)
            seed_spread[key] = float(ims[0].sum() / ims[1].sum() - 1)
            print(t_ms, "full", key, full[key][-1], flush=True)
        ms = {k: full[k] - ss[float(k.split()[0])] for k in full}
        rows[f"{t_ms:g} ms"] = {
            "kernel_width_mm": width,
            "single": {f"{v:g}": against(ss[v], ss[min(SS_VOXELS)]) for v in SS_VOXELS},
            "single_share_at_0.15": float(ss[0.15][-1] / full["0.15"][-1]),
            "multiple": {k: against(ms[k], ms["0.15"]) for k in ms},
            "full": {k: against(full[k], full["0.15"]) for k in full},
            "full_seed_to_seed_total": seed_spread}
        write(rows)


def write(rows):
    OUT.mkdir(exist_ok=True)
    (OUT / "voxel_convergence_split.json").write_text(json.dumps(rows, indent=1))
    L = ["# Voxel dependence of the default render, single and multiple scattering apart", "",
         "`python validation/study_voxel_convergence_split.py`: bundled sample, 320 x 192 px, the "
         "scene's lens. Single scattering: 1024 spp x 2 seeds, against 0.1 mm. Orders >= 2: the full "
         "default render (2^22 photons, 256 spp, 2 seeds) minus the single scattering of the same voxels, "
         "against 0.15 mm; '0.15 widened': the deposition kernel widened at 0.15 mm to the 0.3 mm grid's "
         "kernel-plus-voxel variance. Bins: 5-mm axial bins above 5 % of the brightest.", "",
         "| snapshot | part | voxel | total | first 5-mm bin | worst 5-mm bin |", "|---|---|---:|---:|---:|---:|"]
    for t, r in rows.items():
        for part in ("single", "multiple", "full"):
            for v, d in r[part].items():
                L.append(f"| {t} | {part} | {v} mm | {100 * d['total']:+.2f} % | {100 * d['first_bin']:+.2f} % | "
                         f"{100 * d['worst_bin']:+.2f} % |")
        L.append(f"| {t} | (single scattering's share of the light at 0.15 mm: "
                 f"{100 * r['single_share_at_0.15']:.1f} %; kernel width {r['kernel_width_mm']:.3f} mm; "
                 "full render seed to seed: "
                 + ", ".join(f"{k} {100 * v:+.2f} %" for k, v in r["full_seed_to_seed_total"].items()) + ") | | | | |")
    (OUT / "voxel_convergence_split.md").write_text("\n".join(L) + "\n")


if __name__ == "__main__":
    main()
