"""What a finer default voxel would cost: the default render of the bundled sample at the
automatic voxel size and at 0.2 mm (within ~1 % / 2 % of 0.15 mm, voxel_convergence_split.md),
warm, one render each, in one run.

    python validation/bench_voxel_cost.py     -> results/voxel_cost.{md,json}
"""

from __future__ import annotations

import json
import os
import time
from pathlib import Path

from mitsuspray import io, scene
from mitsuspray import engine as render

OUT = Path(__file__).parent / "results"


def main():
    load_start = os.getloadavg()
    base = scene.default_scene()
    rows = []
    for t in (2.5e-4, 5e-4, 1e-3):
        cloud = io.read_snapshot(io.sample_case_path(), time=t)
        render.render_snapshot(cloud, base, spp=4, light_photons=10_000)  # compile, warm the caches
        for vox in (None, 0.2):
            spec = base if vox is None else scene.with_overrides(base, {"grid.voxel_size_mm": vox})
            t0 = time.perf_counter()
            r = render.render_snapshot(cloud, spec, seed=0)
            dt = time.perf_counter() - t0
            f = r.metadata["integrator"]["field"]
            g = r.metadata.get("grid", {})
            rows.append({"time_ms": t * 1e3, "voxel": "auto" if vox is None else f"{vox:g} mm",
                         "voxel_mm": float(g["voxel_m"][0]) * 1e3 if "voxel_m" in g else None,
                         "shape": g.get("shape"), "render_s": dt, "photon_pass_s": f["seconds"]["photons"],
                         "bands_s": f["seconds"]["bands"], "occupied_voxels": f["occupied_voxels"]})
            print(rows[-1], flush=True)
    OUT.mkdir(exist_ok=True)
    load = {"start": load_start, "end": os.getloadavg(), "cores": os.cpu_count()}
    (OUT / "voxel_cost.json").write_text(json.dumps({"rows": rows, "load_average": load}, indent=1))
    L = ["# Cost of a finer default voxel", "",
         "`python validation/bench_voxel_cost.py`: the default render (256 spp, 2^22 photons) of the bundled "
         f"sample, 320 x 192 px, warm, one render each ({load['cores']} cores; 1-min load average "
         f"{load['start'][0]:.1f} at the start, {load['end'][0]:.1f} at the end).", "",
         "| snapshot | voxel | edge (mm) | grid | occupied voxels | render s | photon pass s | bands s |",
         "|---|---|---:|---|---:|---:|---:|---:|"]
    for r in rows:
        shape = "x".join(str(v) for v in (r["shape"] or []))
        L.append(f"| {r['time_ms']:g} ms | {r['voxel']} | {r['voxel_mm']:.3f} | {shape} | "
                 f"{r['occupied_voxels']} | {r['render_s']:.1f} | {r['photon_pass_s']:.1f} | {r['bands_s']:.1f} |")
    (OUT / "voxel_cost.md").write_text("\n".join(L) + "\n")


if __name__ == "__main__":
    main()
