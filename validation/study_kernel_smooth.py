"""The isotropic "gaussian" deposition kernel against the box ("cic") of the same physical
width, with the default render (field estimator): on the bundled sample at 0.25, 0.5 and 1 ms,
at the scene's 320 x 192 px (0.3 mm; both kernels on the same 0.39 mm voxels) and at
512 x 512 px (0.1125 mm; the gaussian kernel's automatic voxel follows the pixels down to
max(2 px, kernel sigma), the box keeps the parcel-spacing voxel).

Per case: total, 5-mm axial bins (> 5 % of the brightest), tip penetration and cone angle of
the mean of two seeds, gaussian / cic - 1, next to the seed-to-seed spread; seconds, voxels and
per-pixel noise of each; crops of the 1 ms images at 512 x 512 (results/kernel_smooth_512.png).

    python validation/study_kernel_smooth.py     -> results/kernel_smooth.{md,json,png}
"""

from __future__ import annotations

import json
import os
import time
from pathlib import Path

import numpy as np
from PIL import Image

from mitsuspray import analysis, io, scene
from mitsuspray import engine as render

from bench_field import bins, noise as _noise

OUT = Path(__file__).parent / "results"


def _bins(a, b, px_mm):
    return bins(a, b, px_mm)[1]  # the worst of the 5-mm bins above 5 % of the brightest


def _crop(img, size=128):
    r, c = np.nonzero(img > 0.02 * img.max())
    r0, c0 = int(r.min()), int(0.5 * (c.min() + c.max())) - size // 2
    v = np.clip(img / np.percentile(img[img > 0], 99.5), 0, 1) ** 0.5
    return (255 * v[r0:r0 + size, c0:c0 + size]).astype(np.uint8)


def main():
    load0 = os.getloadavg()
    base = scene.default_scene()
    rows, crops = {}, {}
    for t in (2.5e-4, 5e-4, 1e-3):
        cloud = io.read_snapshot(io.sample_case_path(), time=t)
        for res in ((192, 320), (512, 512)):
            out = {}
            for k in ("cic", "gaussian"):
                spec = scene.with_overrides(base, {"grid.kernel": k, "camera.resolution": list(res)})
                imgs, secs = [], []
                for seed in (0, 1):
                    t0 = time.perf_counter()
                    r = render.render_snapshot(cloud, spec, seed=seed)
                    secs.append(time.perf_counter() - t0)
                    imgs.append(r.image)
                geom = r.geometry
                out[k] = {"imgs": imgs, "seconds": float(np.mean(secs)), "geom": geom,
                          "voxel_mm": 1e3 * float(np.mean(r.metadata["grid"]["voxel_m"])),
                          "shape": list(r.metadata["grid"]["shape"]),
                          "occupied": int(r.metadata["integrator"]["field"]["occupied_voxels"])}
            g, c = (0.5 * (out[k]["imgs"][0] + out[k]["imgs"][1]) for k in ("gaussian", "cic"))
            geom = out["cic"]["geom"]
            px_mm = geom.pixel_size_m * 1e3
            ag, ac = (analysis.analyse_image(x, geom, smooth_px=2) for x in (g, c))
            key = f"{t * 1e3:g} ms {res[1]}x{res[0]}"
            rows[key] = {
                "total": float(g.sum() / c.sum() - 1),
                "worst_bin": _bins(g, c, px_mm),
                "seed_total_cic": float(out["cic"]["imgs"][0].sum() / out["cic"]["imgs"][1].sum() - 1),
                "seed_worst_bin_cic": _bins(*out["cic"]["imgs"], px_mm),
                "penetration": float(ag.penetration_m / ac.penetration_m - 1),
                "cone_angle_deg": float(ag.cone_angle_deg - ac.cone_angle_deg),
                **{f"{k}_{q}": out[k][q] for k in out for q in ("seconds", "voxel_mm", "shape", "occupied")},
                **{f"{k}_noise": _noise(*out[k]["imgs"]) for k in out}}
            print(key, rows[key], flush=True)
            if t == 1e-3 and res == (512, 512):
                crops = {k: _crop(out[k]["imgs"][0]) for k in out}
    OUT.mkdir(exist_ok=True)
    (OUT / "kernel_smooth.json").write_text(json.dumps(
        {"rows": rows, "load_average_start": load0, "load_average_end": os.getloadavg()}, indent=1))
    if crops:
        a, b = (Image.fromarray(crops[k]).resize((384, 384), Image.NEAREST) for k in ("cic", "gaussian"))
        w = Image.new("L", (384 * 2 + 8, 384))
        w.paste(a, (0, 0))
        w.paste(b, (392, 0))
        w.save(OUT / "kernel_smooth_512.png")
    lines = ["# Isotropic gaussian against box (cic) deposition kernel, default render", "",
             "`python validation/study_kernel_smooth.py`: bundled sample, the default render (field "
             "estimator), mean of seeds 0 and 1, gaussian / cic - 1 (same physical width: equal variance). "
             "At 320 x 192 both kernels use the parcel-spacing voxel; at 512 x 512 the gaussian kernel's "
             "automatic voxel is max(2 px, kernel sigma). Seconds: one render, this 2-core machine shared "
             f"with other jobs (load average {load0[0]:.1f} at the start, {os.getloadavg()[0]:.1f} at the end).",
             "", "| snapshot, pixels | total | worst 5-mm bin | cic seed to seed: total / worst bin | "
             "tip penetration | cone angle | voxel mm (cic / gaussian) | occupied voxels | noise per px | s |",
             "|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|"]
    for k, v in rows.items():
        lines.append(
            f"| {k} | {100 * v['total']:+.2f} % | {100 * v['worst_bin']:.2f} % | "
            f"{100 * v['seed_total_cic']:+.2f} % / {100 * v['seed_worst_bin_cic']:.2f} % | "
            f"{100 * v['penetration']:+.2f} % | {v['cone_angle_deg']:+.2f} deg | "
            f"{v['cic_voxel_mm']:.3f} / {v['gaussian_voxel_mm']:.3f} | "
            f"{v['cic_occupied']} / {v['gaussian_occupied']} | "
            f"{100 * v['cic_noise']:.1f} / {100 * v['gaussian_noise']:.1f} % | "
            f"{v['cic_seconds']:.1f} / {v['gaussian_seconds']:.1f} |")
    lines += ["", "`kernel_smooth_512.png`: the 1 ms render at 512 x 512 px, the first 128 x 128 px (14 mm) "
              "from the spray tip, box kernel (left) and gaussian kernel (right), square-root scale.", ""]
    (OUT / "kernel_smooth.md").write_text("\n".join(lines))


if __name__ == "__main__":
    main()
