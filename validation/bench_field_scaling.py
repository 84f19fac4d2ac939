"""The default render (field estimator) against pixel count and parcel count: seconds, peak
memory and per-pixel noise.

Pixels: the bundled 1 ms snapshot at the scene's 192 x 320 px and at 512 x 512 and 1024 x 1024
(the scene's field-of-view width, square frames), two seeds each (noise as in bench_field.py).
Parcels: synthetic sprays shaped like the sample at 1 ms (validation/bench_scaling.py's
chunked_synthetic_spray) with 1e4, 1e5 and 1e6 parcels at 192 x 320 px, one seed.

Every point runs in its own process: a small render first compiles the kernels, then the
measured ones; memory is the process's peak resident set (VmHWM) over the whole point (the
cloud, optics, grid and render together), since the render is what the point adds.

    python validation/bench_field_scaling.py     -> results/field_scaling.{md,json}
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
OUT = HERE / "results"
sys.path.insert(0, str(HERE))


def _point(kind: str, value: int) -> None:
    from bench_field import noise  # noqa: PLC0415  (inside the subprocess only)
    from bench_scaling import chunked_synthetic_spray, peak_mib, sample_shape  # noqa: PLC0415

    from mitsuspray import engine as render  # noqa: PLC0415
    from mitsuspray import io, scene  # noqa: PLC0415

    base = scene.default_scene()
    if kind == "pixels":
        cloud = io.read_snapshot(io.sample_case_path(), time=1e-3)
        res = [192, 320] if value == 320 else [value, value]
        seeds = (0, 1)
    else:
        cloud = chunked_synthetic_spray(value, sample_shape())
        res = [192, 320]
        seeds = (0,)
    spec = scene.with_overrides(base, {"camera.resolution": res})
    render.render_snapshot(io.read_snapshot(io.sample_case_path(), time=2.5e-4),
                           scene.with_overrides(base, {"camera.resolution": [48, 80]}),
                           spp=4, light_photons=10_000)  # compile the kernels
    imgs, secs, meta = [], [], None
    for s in seeds:
        t0 = time.perf_counter()
        r = render.render_snapshot(cloud, spec, seed=s)
        secs.append(time.perf_counter() - t0)
        imgs.append(r.image)
        meta = r.metadata
    f = meta["integrator"]["field"]
    print(json.dumps({
        "kind": kind, "value": value, "resolution": res, "parcels": len(cloud),
        "seconds": float(np.mean(secs)), "photons": f["photons"],
        "photon_seconds": f["seconds"]["photons"], "camera_pass_seconds": f["seconds"]["camera_pass"],
        "band_seconds": f["seconds"]["bands"], "occupied_voxels": f["occupied_voxels"],
        "grid_shape": meta["grid"]["shape"], "voxel_mm": 1e3 * float(np.mean(meta["grid"]["voxel_m"])),
        "noise_per_px": noise(*imgs) if len(imgs) == 2 else None,
        "peak_mib": peak_mib(), "load_avg_1min": os.getloadavg()[0]}), flush=True)


def main():
    if len(sys.argv) == 3:
        _point(sys.argv[1], int(sys.argv[2]))
        return
    load0 = os.getloadavg()
    rows = []
    for kind, value in [("pixels", 320), ("pixels", 512), ("pixels", 1024),
                        ("parcels", 10_000), ("parcels", 100_000), ("parcels", 1_000_000)]:
        p = subprocess.run([sys.executable, __file__, kind, str(value)], capture_output=True, text=True)
        lines = [ln for ln in p.stdout.splitlines() if ln.startswith("{")]
        if p.returncode or not lines:
            rows.append({"kind": kind, "value": value, "error": p.stderr[-2000:]})
        else:
            rows.append(json.loads(lines[-1]))
        print(rows[-1], flush=True)
    OUT.mkdir(exist_ok=True)
    out = {"rows": rows, "load_average_start": load0, "load_average_end": os.getloadavg()}
    (OUT / "field_scaling.json").write_text(json.dumps(out, indent=1))
    lines = ["# The default render against pixel count and parcel count", "",
             "`python validation/bench_field_scaling.py`: the default render (field estimator, 2^21 "
             "photons, 256 spp of single scattering, the scene's thin lens). Pixels: the bundled 1 ms "
             "snapshot, two seeds (noise: one render's RMS relative per-pixel noise over the spray). "
             "Parcels: synthetic sprays shaped like the sample at 1 ms, 192 x 320 px. Each point in its "
             "own process after a compiling render; memory = the process's peak resident set. This "
             "2-core machine, shared with other jobs (load average "
             f"{load0[0]:.1f} at the start, {out['load_average_end'][0]:.1f} at the end).", "",
             "| points | parcels | pixels | s per render | photon pass s | camera pass s | bands s | "
             "voxel mm | occupied voxels | noise per px | peak MiB |",
             "|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|"]
    for r in rows:
        if "error" in r:
            lines.append(f"| {r['kind']} {r['value']} | failed: {r['error'].splitlines()[-1][:200]} |")
            continue
        nz = "-" if r["noise_per_px"] is None else f"{100 * r['noise_per_px']:.1f} %"
        lines.append(f"| {r['kind']} | {r['parcels']} | {r['resolution'][0]}x{r['resolution'][1]} | "
                     f"{r['seconds']:.1f} | {r['photon_seconds']:.1f} | {r['camera_pass_seconds']:.2f} | "
                     f"{r['band_seconds']:.2f} | {r['voxel_mm']:.3f} | {r['occupied_voxels']} | {nz} | "
                     f"{r['peak_mib']:.0f} |")
    (OUT / "field_scaling.md").write_text("\n".join(lines) + "\n")


if __name__ == "__main__":
    main()
