"""The field's camera-pass footprint quadrature and the sample's first 5-mm bin.

The camera pass samples each pixel at footprint x footprint points. With the pixels as large
as the voxels (the sample's 0.3 mm) and 2 x 2 points, each voxel column is sampled at 2
points per axis whose offset from the voxel's edges depends on how the pixel grid falls on
the voxel grid: the image of every voxel moves by up to a quarter voxel (here +0.07 mm along
the axis, computed from the grid corner and the image origin), which moves light across a 5-mm
bin edge where the profile is steep (the nozzle's dense core). This script measures orders >= 2
of the field at footprint 2, 4, 8 (the same photons: same seeds) against the hybrid (orders
>= 2), 5-mm bins, the mean over two seeds ± its standard error, and the camera pass's time;
the footprint pass (``align=False``): the aligned one, the default now, does not depend on it.

    python validation/study_field_footprint.py   -> results/field_footprint.{md,json}

Measured before the field's aimed directions existed: it runs the photon pass with ``aim=0.0``
so that it reproduces its results file.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np

from mitsuspray import io, scene
from mitsuspray import engine as render
from mitsuspray.engine.ms_field import FieldSettings, field_image

from study_field_shelter import compare

OUT = Path(__file__).parent / "results"
FOOTPRINTS = (2, 4, 8)


def main():
    spec = scene.default_scene()
    half = render.lens_half_angle_rad(spec, "thin")
    seeds = (10, 11)
    rows = {}
    for t in (2.5e-4, 5e-4):
        cloud = io.read_snapshot(io.sample_case_path(), time=t)
        inp = render.prepare(cloud, spec, acceptance_half_angle_rad=half)
        r_, c_ = inp.geometry.image_shape
        nb = max(1, int(round(5.0 / (inp.geometry.pixel_size_m * 1e3))))
        H = [render.render_snapshot(cloud, spec, inputs=inp, seed=s, spp=512, estimator="hybrid",
                                    single_scattering=False).image for s in seeds]
        ss = np.zeros_like(H[0])
        out = {}
        for fp in FOOTPRINTS:
            res = [field_image(inp, inp.grid, r_, c_, math.tan(half), FieldSettings(photons=1 << 22, seed=s,
                                                                                     footprint=fp, align=False,
                                                                                     aim=0.0))
                   for s in seeds]
            cmp = compare([x[0] for x in res], H, ss, nb)["ms"]
            out[str(fp)] = {"bins": cmp["bins"][:6], "bins_err": cmp["bins_err"][:6], "total": cmp["total"],
                            "total_err": cmp["total_err"],
                            "camera_pass_s": float(np.mean([x[1]["seconds"]["camera_pass"] for x in res]))}
            print(t, fp, np.round(100 * np.array(cmp["bins"][:6]), 2), flush=True)
        rows[f"{t * 1e3:g} ms"] = out
    OUT.mkdir(exist_ok=True)
    (OUT / "field_footprint.json").write_text(json.dumps(rows, indent=1))
    lines = ["# Field camera-pass footprint and the first 5-mm bin", "",
             "`python validation/study_field_footprint.py`: orders >= 2 of the field (2^22 photons, the same "
             "two seeds at every footprint, the in-voxel shelter on) against the hybrid (512 spp, two seeds), "
             "bundled sample, 320 x 192 px (0.3 mm pixels and voxels); mean over seeds ± standard error. "
             "Camera pass seconds on 2 shared, loaded cores.", "",
             "| snapshot | footprint | first 5-mm bin | second | third | total | camera pass s |",
             "|---|---:|---:|---:|---:|---:|---:|"]
    for t, out in rows.items():
        for fp, r in out.items():
            b = [f"{100 * v:+.2f} ± {100 * e:.2f} %" for v, e in zip(r["bins"][:3], r["bins_err"][:3])]
            lines.append(f"| {t} | {fp} x {fp} | {b[0]} | {b[1]} | {b[2]} | "
                         f"{100 * r['total']:+.2f} ± {100 * r['total_err']:.2f} % | {r['camera_pass_s']:.2f} |")
    (OUT / "field_footprint.md").write_text("\n".join(lines) + "\n")


if __name__ == "__main__":
    main()
