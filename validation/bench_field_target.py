"""The default render at the photon counts a 1 %-per-pixel image needs, measured directly: the
bundled 1 ms snapshot, the scene's thin lens and voxels (``resolution=``), 256 spp of single
scattering, two seeds per point, warm. Each point starts from a photon count and, while its
noise is above 1 %, reruns with the count scaled by (noise / 0.95 %)^2 (at most three tries;
every try is kept).

    python validation/bench_field_target.py     -> results/field_target.{md,json}
"""

from __future__ import annotations

import json
import math
import os
import time
from pathlib import Path

from mitsuspray import analysis, io, scene
from mitsuspray import engine as render

OUT = Path(__file__).parent / "results"
#: (pixels (rows, cols), first photon count, goal seconds): the camera-resolution targets, 1 %
#: per pixel at the scene's 192 x 320 in 10 s, at 512 x 512 in 30 s and at 1024 x 1024 in 60 s
POINTS = [((320, 192), 4_194_304, 10.0), ((512, 512), 6_000_000, 30.0), ((1024, 1024), 6_000_000, 60.0)]
GOAL_NOISE, TRIES = 0.01, 3


def main():
    load_start = os.getloadavg()
    cloud = io.read_snapshot(io.sample_case_path(), time=1e-3)
    spec = scene.default_scene()
    rows = []
    for res, photons, goal in POINTS:
        render.render_snapshot(cloud, spec, resolution=res, spp=4, light_photons=10_000)  # warm
        for _ in range(TRIES):
            ims, secs, photon_s = [], [], []
            for s in (0, 1):
                t0 = time.perf_counter()
                r = render.render_snapshot(cloud, spec, seed=s, resolution=res, spp=256, light_photons=photons)
                secs.append(time.perf_counter() - t0)
                photon_s.append(r.metadata["integrator"]["field"]["seconds"]["photons"])
                ims.append(r.image)
            noise = analysis.pixel_noise(*ims)
            rows.append({"resolution": list(res), "photons": photons, "spp_single": 256, "goal_seconds": goal,
                         "noise_per_px": noise, "seconds": sum(secs) / 2,
                         "photon_seconds": sum(photon_s) / 2, "photons_per_s": photons / (sum(photon_s) / 2)})
            print(rows[-1], flush=True)
            if noise <= GOAL_NOISE:
                break
            photons = int(math.ceil(photons * (noise / (0.95 * GOAL_NOISE)) ** 2))
    OUT.mkdir(exist_ok=True)
    load = {"start": load_start, "end": os.getloadavg(), "cores": os.cpu_count()}
    (OUT / "field_target.json").write_text(json.dumps({"rows": rows, "load_average": load}, indent=1))
    L = ["# The default render at the photons 1 % per pixel needs", "",
         "`python validation/bench_field_target.py`: the bundled 1 ms snapshot, the scene's thin lens and voxels, "
         "256 spp of single scattering, two seeds per point (noise: one render's RMS relative per-pixel noise over "
         f"the spray, analysis.pixel_noise), warm, one run ({load['cores']} cores; 1-min load average "
         f"{load['start'][0]:.1f} at the start, {load['end'][0]:.1f} at the end).", "",
         "| pixels | photons | noise per px | s per render (goal) | photon pass s | photons/s |",
         "|---|---:|---:|---:|---:|---:|"]
    for r in rows:
        L.append(f"| {r['resolution'][1]}x{r['resolution'][0]} | {r['photons']:.3g} | "
                 f"{100 * r['noise_per_px']:.2f} % | {r['seconds']:.1f} ({r['goal_seconds']:g}) | "
                 f"{r['photon_seconds']:.1f} | {r['photons_per_s']:.3g} |")
    (OUT / "field_target.md").write_text("\n".join(L) + "\n")


if __name__ == "__main__":
    main()
