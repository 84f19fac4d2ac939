"""Voxel convergence of the default render (field estimator): total and 5-mm axial bins from
0.3 to 0.15 mm voxels on the bundled sample, against the finest.

The default render (single scattering by the sheet integrator, orders >= 2 by the field) at
each voxel size and snapshot, the same seeds at every voxel size; each number is the mean over
the seeds of the ratio to the finest voxels minus 1, ± its standard error from the seed-to-seed
spread (the renders at different voxels are independent). Pixels fixed (the scene's 320 x 192).
validation/study_voxel_convergence.py measured the old, noisier render.

    python validation/study_voxel_convergence_field.py [--quick] [--voxels 0.3 0.2 0.15]
        [--times-ms 0.25 0.5 1] [--append]
        -> results/voxel_convergence_field.{md,json}
"""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path

import numpy as np

from mitsuspray import io, scene
from mitsuspray import engine as render

OUT = Path(__file__).parent / "results"


def profile(img, nb):
    r = img.sum(1)
    k = len(r) // nb
    return r[:k * nb].reshape(k, nb).sum(1)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--quick", action="store_true", help="fewer photons and spp (a smoke run)")
    ap.add_argument("--voxels", type=float, nargs="+", default=[0.3, 0.2, 0.15])
    ap.add_argument("--times-ms", type=float, nargs="+", default=[0.25, 0.5, 1.0])
    ap.add_argument("--seeds", type=int, default=2)
    ap.add_argument("--append", action="store_true", help="keep the snapshots of the last run's json")
    args = ap.parse_args()
    photons, spp = (1 << 20, 64) if args.quick else (1 << 22, 256)
    seeds = tuple(range(10, 10 + args.seeds))
    last = OUT / "voxel_convergence_field.json"
    rows = json.loads(last.read_text())["rows"] if args.append and last.exists() else {}
    for t_ms in args.times_ms:
        cloud = io.read_snapshot(io.sample_case_path(), time=t_ms * 1e-3)
        prof = {}
        for vox in args.voxels:
            spec = scene.with_overrides(scene.default_scene(), {"grid.voxel_size_mm": vox})
            geom = scene.place(spec, cloud)
            nb = max(1, int(round(5.0 / (geom.pixel_size_m * 1e3))))
            ims = [render.render_snapshot(cloud, spec, seed=s, spp=spp, light_photons=photons).image
                   for s in seeds]
            prof[vox] = np.array([np.append(profile(x, nb), x.sum()) for x in ims])  # bins, total
        ref = prof[min(args.voxels)]
        mref = ref.mean(0)
        strong = mref[:-1] > 0.05 * mref[:-1].max()
        out = {}
        for vox, p in prof.items():
            m = p.mean(0)
            se = p.std(0, ddof=1) / math.sqrt(len(p))
            sr = ref.std(0, ddof=1) / math.sqrt(len(ref))
            with np.errstate(invalid="ignore", divide="ignore"):  # bins beyond the spray: 0 / 0
                dev = m / mref - 1
                err = (m / mref) * np.hypot(se / m, sr / mref) if vox != min(args.voxels) else se / m
            b = dev[:-1][strong]
            i = int(np.argmax(np.abs(b)))
            out[f"{vox:g}"] = {"total": float(dev[-1]), "total_err": float(err[-1]),
                               "bins": dev[:-1][strong].tolist(), "bins_err": err[:-1][strong].tolist(),
                               "worst_bin": float(b[i]), "worst_bin_err": float(err[:-1][strong][i]),
                               "first_bin": float(dev[0]), "first_bin_err": float(err[0])}
            print(t_ms, vox, out[f"{vox:g}"]["total"], out[f"{vox:g}"]["worst_bin"], flush=True)
        rows[f"{t_ms:g} ms"] = out
        write(rows, args, photons, spp, seeds)


def write(rows, args, photons, spp, seeds):
    OUT.mkdir(exist_ok=True)
    (OUT / "voxel_convergence_field.json").write_text(json.dumps(
        {"photons": photons, "spp": spp, "seeds": list(seeds), "rows": rows}, indent=1))
    fine = min(args.voxels)
    lines = ["# Voxel convergence of the default render (field estimator)", "",
             f"`python validation/study_voxel_convergence_field.py{' --quick' if args.quick else ''}`: "
             f"the default render ({photons} photons, {spp} spp of single scattering), {len(seeds)} seeds "
             f"per voxel size, bundled sample, 320 x 192 px; each value against the {fine:g} mm render, the "
             "mean over seeds ± its standard error (for the finest voxels: its own seed spread). Worst bin: "
             "of the 5-mm bins above 5 % of the brightest.", "",
             "| snapshot | voxel | total | first 5-mm bin | worst 5-mm bin |", "|---|---:|---:|---:|---:|"]
    for t, out in rows.items():
        for vox, r in out.items():
            lines.append(f"| {t} | {vox} mm | {100 * r['total']:+.2f} ± {100 * r['total_err']:.2f} % | "
                         f"{100 * r['first_bin']:+.2f} ± {100 * r['first_bin_err']:.2f} % | "
                         f"{100 * r['worst_bin']:+.2f} ± {100 * r['worst_bin_err']:.2f} % |")
    (OUT / "voxel_convergence_field.md").write_text("\n".join(lines) + "\n")


if __name__ == "__main__":
    main()
