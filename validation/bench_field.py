"""The field estimator (default render) against the unbiased hybrid: per-pixel noise, time,
bias in total and in 5-mm axial bins, on the bundled 1 ms snapshot with the scene's lens.

Noise: two seeds, RMS over the spray of (a - b) / (2 mean) x sqrt(2) (one render's relative
noise), spray = the 2-px-blurred mean above 5 % of its maximum (the measure of the camera-resolution
issue). Times are warm (kernels compiled by a first call) and share one run.

    python validation/bench_field.py [--quick]     -> results/field_estimator.{md,json}
"""

from __future__ import annotations

import argparse
import json
import os
import time
from pathlib import Path

import numpy as np
from scipy.ndimage import gaussian_filter

from mitsuspray import analysis, io, scene
from mitsuspray import engine as render

OUT = Path(__file__).parent / "results"


#: one render's RMS relative per-pixel noise over the spray from two seeds (also bench_field_scaling's)
noise = analysis.pixel_noise


def bins(a, ref, px_mm):
    nb = max(1, int(round(5.0 / px_mm)))
    ra, rr = a.sum(1), ref.sum(1)
    k = len(rr) // nb
    A, R = ra[:k * nb].reshape(k, nb).sum(1), rr[:k * nb].reshape(k, nb).sum(1)
    ok = R > 0.01 * R.max()
    dev = A[ok] / R[ok] - 1
    strong = R[ok] > 0.05 * R.max()
    return float(np.abs(dev).max()), float(np.abs(dev[strong]).max()), [float(v) for v in dev]


def run(cloud, spec, res, seed, **kw):
    t = time.perf_counter()
    r = render.render_snapshot(cloud, spec, seed=seed, resolution=res, **kw)
    return r.image, time.perf_counter() - t, r.metadata


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--quick", action="store_true", help="fewer configurations (a smoke run)")
    args = ap.parse_args()
    load_start = os.getloadavg()
    cloud = io.read_snapshot(io.sample_case_path(), time=1e-3)
    spec = scene.default_scene()
    run(cloud, spec, (64, 64), 0, spp=4, light_photons=10_000)  # compile the kernels
    run(cloud, spec, (64, 64), 0, spp=4, estimator="hybrid")
    rows = []
    photons = [1 << 20, 1 << 22] if args.quick else [1 << 20, 1 << 21, 1 << 22, 1 << 23]
    for res in [(320, 192), (512, 512), (1024, 1024)]:
        for ph in photons:
            if res == (1024, 1024) and ph != 1 << 22:
                continue
            (a, ta, meta), (b, tb, _) = (run(cloud, spec, res, s, spp=64, light_photons=ph) for s in (0, 1))
            f = meta["integrator"]["field"]
            rows.append({"estimator": "field", "resolution": list(res), "spp_single": 64, "photons": ph,
                         "noise_per_px": noise(a, b), "seconds": 0.5 * (ta + tb),
                         "photon_seconds": f["seconds"]["photons"],
                         "photons_per_s": ph / max(f["seconds"]["photons"], 1e-9),
                         "camera_pass_seconds": f["seconds"]["camera_pass"],
                         "band_seconds": f["seconds"]["bands"], "total": float(a.sum())})
            print(rows[-1], flush=True)
        if res != (1024, 1024):
            (a, ta, _), (b, tb, _) = (run(cloud, spec, res, s, spp=256, estimator="hybrid") for s in (0, 1))
            rows.append({"estimator": "hybrid", "resolution": list(res), "spp": 256,
                         "noise_per_px": noise(a, b), "seconds": 0.5 * (ta + tb), "total": float(a.sum())})
            print(rows[-1], flush=True)
    # bias at the scene's resolution: field (4M photons, 2 seeds) against the hybrid, 1024 spp x 2
    res = (320, 192)
    px_mm = spec.camera.field_of_view_m[0] * 1e3 / res[1]
    hyb = [run(cloud, spec, res, s, spp=1024 if not args.quick else 256, estimator="hybrid")[0] for s in (10, 11)]
    fld = [run(cloud, spec, res, s, spp=256, light_photons=1 << 22)[0] for s in (10, 11)]
    H, F = 0.5 * (hyb[0] + hyb[1]), 0.5 * (fld[0] + fld[1])
    worst, worst_strong, dev = bins(F, H, px_mm)
    hworst, hworst_strong, _ = bins(hyb[0], hyb[1], px_mm)
    mh = gaussian_filter(H, 2) > 0.05 * gaussian_filter(H, 2).max()
    geom = scene.place(spec, cloud)
    geom = render.rescaled_geometry(geom, res[0], res[1], geom.image_shape[1] / res[1])
    pen = [analysis.analyse_image(x, geom, smooth_px=2).penetration_m for x in (F, H)]
    bias = {"total": float(F.sum() / H.sum() - 1), "worst_5mm_bin": worst,
            "worst_5mm_bin_above_5pct": worst_strong, "bins": dev,
            "hybrid_seed_to_seed_total": float(hyb[0].sum() / hyb[1].sum() - 1),
            "hybrid_seed_to_seed_worst_bin": hworst, "hybrid_noise_per_px": noise(*hyb),
            "field_noise_per_px": noise(*fld), "spray_pixels": int(mh.sum()),
            "penetration_field_m": pen[0], "penetration_hybrid_m": pen[1],
            "penetration_dev": pen[0] / pen[1] - 1, "hybrid_spp": 1024 if not args.quick else 256}
    print(bias, flush=True)
    OUT.mkdir(exist_ok=True)
    load = {"start": load_start, "end": os.getloadavg(), "cores": os.cpu_count()}
    (OUT / "field_estimator.json").write_text(json.dumps({"rows": rows, "bias": bias, "load_average": load},
                                                         indent=1))
    lines = ["# The field estimator (default render) against the unbiased hybrid",
             "", "Bundled sample, 1 ms, the scene's thin lens; `python validation/bench_field.py`. "
             "Noise: RMS per-pixel relative noise of one render over the spray (two seeds). "
             f"Times warm, one run, this machine ({load['cores']} cores, shared with other jobs: "
             f"1-min load average {load['start'][0]:.1f} at the start, {load['end'][0]:.1f} at the end; "
             "photons/s is the photon pass's wall-clock rate under that load; the old-vs-new ratio "
             "of the kernels is in field_speed.md).", "",
             "| estimator | pixels | photons / spp | noise per px | s per render | photons/s (tracer) |",
             "|---|---|---:|---:|---:|---:|"]
    for r in rows:
        n = f"{r['photons']:.2e} + 64 spp" if r["estimator"] == "field" else f"{r['spp']} spp"
        pps = f"{r['photons_per_s']:.2e}" if r["estimator"] == "field" else ""
        lines.append(f"| {r['estimator']} | {r['resolution'][1]}x{r['resolution'][0]} | {n} | "
                     f"{100 * r['noise_per_px']:.1f} % | {r['seconds']:.1f} | {pps} |")
    lines += ["", f"Bias at 192x320 (field 2 x 4.2e6 photons against the hybrid 2 x {bias['hybrid_spp']} spp):",
              f"total {100 * bias['total']:+.2f} % "
              f"(hybrid seed to seed {100 * bias['hybrid_seed_to_seed_total']:+.2f} %), "
              f"worst 5-mm bin {100 * bias['worst_5mm_bin']:.1f} % "
              f"({100 * bias['worst_5mm_bin_above_5pct']:.1f} % among bins above 5 % of the brightest; "
              f"hybrid seed to seed {100 * bias['hybrid_seed_to_seed_worst_bin']:.1f} %), "
              f"tip penetration {100 * bias['penetration_dev']:+.2f} %.", ""]
    (OUT / "field_estimator.md").write_text("\n".join(lines) + "\n")


if __name__ == "__main__":
    main()
