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
    python validation/bench_field_scaling.py --parcels-only [--label TEXT]

``--parcels-only`` runs the parcel points alone: the pixel rows stay those of the json's last
full run, and the json's previous parcel rows are kept as ``parcels_before`` (with their
label), shown against the new ones in a before/after table. ``--label`` names the code
measured (e.g. a commit), stored with the rows; ``--note TEXT`` a sentence added to the md;
``--md-only [--note TEXT]`` writes the md again from the json.
"""

from __future__ import annotations

import json
import math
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


PIXEL_POINTS = [("pixels", 320), ("pixels", 512), ("pixels", 1024)]
PARCEL_POINTS = [("parcels", 10_000), ("parcels", 100_000), ("parcels", 1_000_000)]


def _run_points(points):
    rows = []
    for kind, value in points:
        p = subprocess.run([sys.executable, __file__, kind, str(value)], capture_output=True, text=True)
        lines = [ln for ln in p.stdout.splitlines() if ln.startswith("{")]
        if p.returncode or not lines:
            rows.append({"kind": kind, "value": value, "error": p.stderr[-2000:]})
        else:
            rows.append(json.loads(lines[-1]))
        print(rows[-1], flush=True)
    return rows


def _row_line(r):
    if "error" in r:
        return f"| {r['kind']} {r['value']} | failed: {r['error'].splitlines()[-1][:200]} |"
    nz = "-" if r["noise_per_px"] is None else f"{100 * r['noise_per_px']:.1f} %"
    return (f"| {r['kind']} | {r['parcels']} | {r['resolution'][0]}x{r['resolution'][1]} | "
            f"{r['seconds']:.1f} | {r['photon_seconds']:.1f} | {r['camera_pass_seconds']:.2f} | "
            f"{r['band_seconds']:.2f} | {r['voxel_mm']:.3f} | {r['occupied_voxels']} | {nz} | "
            f"{r['peak_mib']:.0f} |")


def _before_after(before, after):
    """The parcel rows of two runs side by side: seconds, the bands' seconds and share, peak memory."""
    old = {r["value"]: r for r in before["rows"] if "error" not in r}
    lines = ["| parcels | s per render before | after | bands s before | after | bands share before | after "
             "| peak MiB before | after |", "|---:|---:|---:|---:|---:|---:|---:|---:|---:|"]
    for r in after:
        b = old.get(r["value"])
        if b is None or "error" in r:
            continue
        lines.append(f"| {r['parcels']} | {b['seconds']:.1f} | {r['seconds']:.1f} | {b['band_seconds']:.2f} | "
                     f"{r['band_seconds']:.2f} | {100 * b['band_seconds'] / b['seconds']:.0f} % | "
                     f"{100 * r['band_seconds'] / r['seconds']:.0f} % | {b['peak_mib']:.0f} | {r['peak_mib']:.0f} |")
    return lines


def _load(x):
    return f"{x[0]:.1f}"


def _write_md(out):
    parcels_only = "parcels_before" in out
    label = out.get("label")
    rows = [r for r in out["rows"] if r["kind"] == "parcels"]
    what = "Parcels" if parcels_only else "Pixels: the bundled 1 ms snapshot, two seeds (noise: one render's " \
        "RMS relative per-pixel noise over the spray). Parcels"
    ph = sorted({int(r["photons"]) for r in out["rows"] if r.get("photons")})
    ph_txt = " / ".join(f"2^{int(round(math.log2(p)))}" if p & (p - 1) == 0 else f"{p}" for p in ph) or "?"
    lines = ["# The default render against pixel count and parcel count", "",
             f"`python validation/bench_field_scaling.py{' --parcels-only' if parcels_only else ''}`: the default "
             f"render (field estimator, {ph_txt} photons, 256 spp of single scattering, the scene's thin lens). "
             f"{what}: synthetic sprays shaped like the sample at 1 ms, 192 x 320 px. Each point in its "
             "own process after a compiling render; memory = the process's peak resident set. This "
             f"2-core machine, shared with other jobs (load average {_load(out['load_average_start'])} at the "
             f"start, {_load(out['load_average_end'])} at the end)" + (f"; code: {label}." if label else "."), ""]
    if parcels_only:
        pf = out["pixels_from"]
        lines += [f"The pixel rows are those of the last full run ({pf.get('label') or 'code of that run'}, load "
                  f"average {_load(pf['load_average_start'])} to {_load(pf['load_average_end'])}).", ""]
    lines += ["| points | parcels | pixels | s per render | photon pass s | camera pass s | bands s | "
              "voxel mm | occupied voxels | noise per px | peak MiB |",
              "|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|"]
    lines += [_row_line(r) for r in out["rows"]]
    if parcels_only:
        pb = out["parcels_before"]
        lines += ["", f"## Parcels: before ({pb.get('label') or 'the previous run'}, load average "
                  f"{_load(pb['load_average_start'])} to {_load(pb['load_average_end'])}) and after "
                  f"({label or 'this run'})", "",
                  "The seconds per render also move with the machine's load (the photon pass, which neither "
                  "run's code changes, shows by how much); the bands' seconds are the change.", ""]
        lines += _before_after(pb, rows)
    if out.get("note"):
        lines += ["", out["note"]]
    (OUT / "field_scaling.md").write_text("\n".join(lines) + "\n")


def main():
    args = sys.argv[1:]
    if len(args) == 2 and not args[0].startswith("--"):
        _point(args[0], int(args[1]))
        return
    note = args[args.index("--note") + 1] if "--note" in args else None
    if "--md-only" in args:  # the md again from the json (with --note: a note added to both)
        out = json.loads((OUT / "field_scaling.json").read_text())
        if note is not None:
            out["note"] = note
            (OUT / "field_scaling.json").write_text(json.dumps(out, indent=1))
        _write_md(out)
        return
    parcels_only = "--parcels-only" in args
    label = args[args.index("--label") + 1] if "--label" in args else None
    prev = json.loads((OUT / "field_scaling.json").read_text()) if parcels_only else None
    load0 = os.getloadavg()
    rows = _run_points(PARCEL_POINTS if parcels_only else PIXEL_POINTS + PARCEL_POINTS)
    out = {"rows": rows, "load_average_start": load0, "load_average_end": os.getloadavg(), "label": label,
           "note": note}
    if parcels_only:
        pixel_rows = [r for r in prev["rows"] if r["kind"] == "pixels"]
        out["rows"] = pixel_rows + rows
        out["pixels_from"] = prev.get("pixels_from") or {
            k: prev.get(k) for k in ("label", "load_average_start", "load_average_end")}
        out["parcels_before"] = {"rows": [r for r in prev["rows"] if r["kind"] == "parcels"],
                                 **{k: prev.get(k) for k in ("label", "load_average_start", "load_average_end")}}
    OUT.mkdir(exist_ok=True)
    (OUT / "field_scaling.json").write_text(json.dumps(out, indent=1))
    _write_md(out)


if __name__ == "__main__":
    main()
