"""The field estimator's forward cone: how its orders >= 2 move with ``forward_cone_deg``, and
at what noise. The measurement behind keeping 10 deg, and the cone's share of the field's
remaining bias against the unbiased hybrid (results/field_bias.md: -0.3 to -0.5 % in total).

Inside the cone a droplet's scattering stays in the camera ray (extinction sigma_t - sigma_fwd,
valid where the radiance toward the camera varies little over the cone); outside it is
banded. The bundled sample at 0.25, 0.5 and 1 ms, orders >= 2 alone (``ms_field.field_image``),
the scene's 192 x 320 px, thin lens and voxels, two seeds of 2^22 photons per cone (the same
seeds for every cone, so the differences share part of their noise): total and worst 5-mm bin
against 10 deg, seed-to-seed total, noise per pixel (``analysis.pixel_noise``).

    python validation/study_field_cone.py     -> results/field_cone.{md,json}

Measured before the field's aimed directions existed: it runs the photon pass with ``aim=0.0``
so that it reproduces its results file.
"""

from __future__ import annotations

import json
import math
import os
from pathlib import Path

from mitsuspray import analysis, io, scene
from mitsuspray import engine as render
from mitsuspray.engine import ms_field
from mitsuspray.engine.camera import lens_half_angle_rad

from bench_field import bins

OUT = Path(__file__).parent / "results"
PHOTONS, SEEDS = 1 << 22, (0, 1)
CONES_DEG = (10.0, 2.5, 5.0, 15.0, 20.0)  # the default first: the others are against it


def main():
    load_start = os.getloadavg()
    spec = scene.default_scene()
    lens_half = lens_half_angle_rad(spec)
    rows = {}
    for t in (2.5e-4, 5e-4, 1e-3):
        inputs = render.prepare(io.read_snapshot(io.sample_case_path(), time=t), spec)
        px_mm = inputs.geometry.pixel_size_m * 1e3
        ims = {c: [ms_field.field_image(inputs, inputs.grid, 320, 192, math.tan(lens_half),
                                        ms_field.FieldSettings(photons=PHOTONS, seed=s, forward_cone_deg=c, aim=0.0))[0]
                   for s in SEEDS] for c in CONES_DEG}
        ref = 0.5 * (ims[10.0][0] + ims[10.0][1])
        snap = {}
        for c, (a, b) in ims.items():
            m = 0.5 * (a + b)
            _, worst, _ = bins(m, ref, px_mm)
            snap[f"{c:g}"] = {"total_vs_10deg": float(m.sum() / ref.sum() - 1), "worst_5mm_bin_vs_10deg": worst,
                              "seed_to_seed_total": float(a.sum() / b.sum() - 1),
                              "noise_per_px": analysis.pixel_noise(a, b)}
            print(f"{t * 1e3:g} ms, cone {c:g} deg: {snap[f'{c:g}']}", flush=True)
        rows[f"{t * 1e3:g} ms"] = snap
    load = {"start": load_start, "end": os.getloadavg(), "cores": os.cpu_count()}
    OUT.mkdir(exist_ok=True)
    (OUT / "field_cone.json").write_text(json.dumps({"rows": rows, "photons": PHOTONS, "seeds": list(SEEDS),
                                                     "lens_half_angle_deg": math.degrees(lens_half),
                                                     "load_average": load}, indent=1))
    L = ["# The field estimator's forward cone", "",
         "`python validation/study_field_cone.py`: the bundled sample, orders >= 2 alone (ms_field.field_image), "
         f"192 x 320 px, the scene's thin lens (acceptance half angle {math.degrees(lens_half):.2f} deg) and voxels, "
         f"seeds {SEEDS} of {PHOTONS:.3g} photons for every cone. Load average {load['start'][0]:.1f} at the start, "
         f"{load['end'][0]:.1f} at the end ({load['cores']} cores).", "",
         "| snapshot | cone (deg) | total against 10 deg | worst 5-mm bin against 10 deg | seed to seed (total) "
         "| noise per px |", "|---|---:|---:|---:|---:|---:|"]
    for snap, rs in rows.items():
        for c in sorted(rs, key=float):
            r = rs[c]
            L.append(f"| {snap} | {c} | {100 * r['total_vs_10deg']:+.2f} % | "
                     f"{100 * r['worst_5mm_bin_vs_10deg']:.2f} % | {100 * r['seed_to_seed_total']:+.2f} % | "
                     f"{100 * r['noise_per_px']:.2f} % |")
    (OUT / "field_cone.md").write_text("\n".join(L) + "\n")
    print("\n".join(L))


if __name__ == "__main__":
    main()
