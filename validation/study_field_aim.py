"""The field estimator's aimed directions: how the photon pass's noise and time move with
``aim`` (the probability of drawing a scattering's direction toward the camera, uniformly in
angle from the forward cone to ``aim_deg``, weight-corrected) and ``aim_deg``. The measurement
behind the defaults (aim 0.1, 60 deg).

Why it helps: orders >= 2 of the sample come mostly from flights 10-45 deg from the direction
toward the camera, where the band coefficients are largest and the phase function, from a
flight along the sheet, sends few photons (a scratch split by bands at 1 ms, 2^21 photons:
10-45 deg held 60 % of the light and about 75 % of the variance).

The bundled sample at 0.25, 0.5 and 1 ms, orders >= 2 alone (``ms_field.field_image``), the
scene's 192 x 320 px, thin lens and voxels, two seeds of 2^21 photons per setting (the same
seeds for every setting): noise per pixel (``analysis.pixel_noise``), photon-pass seconds (the
faster seed), the photons a noise needs against aim 0 (noise ratio squared, at equal
photons), the time it needs (that times the photon-pass time ratio), and the two-seed mean's
total and worst 5-mm bin against aim 0 (the estimator is unbiased for any aim: these bound
its bias together with the seed-to-seed total).

    python validation/study_field_aim.py     -> results/field_aim.{md,json}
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
PHOTONS, SEEDS = 1 << 21, (0, 1)
#: (aim, aim_deg): none first (the others are against it), then the default and its neighbours
CASES = ((0.0, 60.0), (0.1, 60.0), (0.05, 60.0), (0.2, 60.0), (0.1, 30.0), (0.1, 45.0), (0.1, 90.0))


def main():
    load_start = os.getloadavg()
    spec = scene.default_scene()
    lens_tan = math.tan(lens_half_angle_rad(spec))
    rows = {}
    for t in (2.5e-4, 5e-4, 1e-3):
        inputs = render.prepare(io.read_snapshot(io.sample_case_path(), time=t), spec)
        px_mm = inputs.geometry.pixel_size_m * 1e3
        snap, ref = {}, None
        for aim, deg in CASES:
            ims, secs = [], []
            for s in SEEDS:
                im, info = ms_field.field_image(inputs, inputs.grid, 320, 192, lens_tan,
                                                ms_field.FieldSettings(photons=PHOTONS, seed=s, aim=aim, aim_deg=deg))
                ims.append(im)
                secs.append(info["seconds"]["photons"])
            m = 0.5 * (ims[0] + ims[1])
            r = {"aim": aim, "aim_deg": deg, "noise_per_px": analysis.pixel_noise(*ims),
                 "photon_seconds": min(secs), "seed_to_seed_total": float(ims[0].sum() / ims[1].sum() - 1)}
            if ref is None:
                ref, base = m, r
            r["photons_for_a_noise_vs_aim0"] = (r["noise_per_px"] / base["noise_per_px"]) ** 2
            r["time_for_a_noise_vs_aim0"] = (r["photons_for_a_noise_vs_aim0"] * r["photon_seconds"]
                                             / base["photon_seconds"])
            r["total_vs_aim0"] = float(m.sum() / ref.sum() - 1)
            r["worst_5mm_bin_vs_aim0"] = bins(m, ref, px_mm)[1]
            key = f"{aim:g} to {deg:g} deg"
            snap[key] = r
            print(f"{t * 1e3:g} ms, aim {key}: {r}", flush=True)
        rows[f"{t * 1e3:g} ms"] = snap
    load = {"start": load_start, "end": os.getloadavg(), "cores": os.cpu_count()}
    OUT.mkdir(exist_ok=True)
    (OUT / "field_aim.json").write_text(json.dumps({"rows": rows, "photons": PHOTONS, "seeds": list(SEEDS),
                                                    "load_average": load}, indent=1))
    L = ["# The field estimator's directions aimed toward the camera", "",
         "`python validation/study_field_aim.py`: the bundled sample, orders >= 2 alone (ms_field.field_image), "
         f"192 x 320 px, the scene's thin lens and voxels, seeds {SEEDS} of {PHOTONS:.3g} photons for every "
         "setting. 'photons' and 'time': what a given noise per pixel needs against aim 0 (noise ratio squared; "
         "times the photon pass's time ratio, the faster seed of each; < 1 is better). Totals and bins: the two "
         "seeds' mean against aim 0's, to compare with the seed-to-seed total. Load average "
         f"{load['start'][0]:.1f} at the start, {load['end'][0]:.1f} at the end ({load['cores']} cores).", "",
         "| snapshot | aim (to deg) | noise per px | photon pass s | photons for a noise | time for a noise "
         "| total vs aim 0 | worst 5-mm bin vs aim 0 | seed to seed (total) |",
         "|---|---|---:|---:|---:|---:|---:|---:|---:|"]
    for snap, rs in rows.items():
        for key, r in rs.items():
            L.append(f"| {snap} | {key} | {100 * r['noise_per_px']:.2f} % | {r['photon_seconds']:.2f} | "
                     f"{r['photons_for_a_noise_vs_aim0']:.2f} | {r['time_for_a_noise_vs_aim0']:.2f} | "
                     f"{100 * r['total_vs_aim0']:+.2f} % | {100 * r['worst_5mm_bin_vs_aim0']:.2f} % | "
                     f"{100 * r['seed_to_seed_total']:+.2f} % |")
    (OUT / "field_aim.md").write_text("\n".join(L) + "\n")
    print("\n".join(L))


if __name__ == "__main__":
    main()
