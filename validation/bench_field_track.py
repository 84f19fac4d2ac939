"""The field estimator's photon pass with two fluence estimators along each flight, in one run:
``"collision"`` (the default: each flight's own track up to its next collision) against
``"expected"`` (the expected track along the whole line to the grid's exit), on the bundled
sample at 0.25, 0.5 and 1 ms, the scene's 320 x 192 px and thin lens.

Per estimator: the orders >= 2 image's per-pixel noise (two seeds, analysis.pixel_noise), the
photon pass's seconds and segments recorded per photon; and the two estimators' mean images
against each other: total, 5-mm axial bins and the RMS per-pixel difference. The two share the
seeds and so the photons' paths (the estimators differ only in what a flight records): their
difference is the estimators' own noise plus any bias, and bounds the bias from above.

    python validation/bench_field_track.py     -> results/field_track.{md,json}

Measured before the field's aimed directions existed: it runs the photon pass with ``aim=0.0``
so that it reproduces its results file.
"""

from __future__ import annotations

import json
import math
import os
from pathlib import Path

import numpy as np
from scipy.ndimage import gaussian_filter

from mitsuspray import analysis, io, scene
from mitsuspray import engine as render
from mitsuspray.engine.ms_field import FieldSettings, field_image

from bench_field import bins

OUT = Path(__file__).parent / "results"
PHOTONS = 1 << 21
SEEDS = (3, 4)


def main():
    load_start = os.getloadavg()
    spec = scene.default_scene()
    half = render.lens_half_angle_rad(spec)
    rows = {}
    for t in (2.5e-4, 5e-4, 1e-3):
        cloud = io.read_snapshot(io.sample_case_path(), time=t)
        inp = render.prepare(cloud, spec, acceptance_half_angle_rad=half)
        r, c = inp.geometry.image_shape
        field_image(inp, inp.grid, r, c, math.tan(half), FieldSettings(photons=1000))  # compile
        res = {}
        for track in ("expected", "collision", "expected", "collision"):  # interleaved: load drifts
            for s in SEEDS:
                img, info = field_image(inp, inp.grid, r, c, math.tan(half),
                                        FieldSettings(photons=PHOTONS, seed=s, track=track, aim=0.0))
                d = res.setdefault(track, {"images": {}, "seconds": [], "segments": []})
                d["images"][s] = img
                d["seconds"].append(info["seconds"]["photons"])
                d["segments"].append(info["collisions_recorded"] / PHOTONS)
        out = {}
        for track, d in res.items():
            a, b = (d["images"][s] for s in SEEDS)
            out[track] = {"noise_per_px": analysis.pixel_noise(a, b),
                          "photon_seconds": float(np.median(d["seconds"])),
                          "segments_per_photon": float(np.mean(d["segments"]))}
        E = 0.5 * sum(res["expected"]["images"].values())
        C = 0.5 * sum(res["collision"]["images"].values())
        k = (gaussian_filter(E, 2) > 0.05 * gaussian_filter(E, 2).max()) & (E > 0)
        rms = float(np.sqrt(np.mean(((C - E)[k] / E[k]) ** 2)))
        worst, worst_strong, _ = bins(C, E, inp.geometry.pixel_size_m * 1e3)
        e, cl = out["expected"], out["collision"]
        rows[f"{t * 1e3:g} ms"] = {
            **{f"{tr}_{key}": v for tr, o in out.items() for key, v in o.items()},
            "time_ratio_expected_over_collision": e["photon_seconds"] / cl["photon_seconds"],
            "efficiency_ratio": (e["noise_per_px"] ** 2 * e["photon_seconds"])
            / (cl["noise_per_px"] ** 2 * cl["photon_seconds"]),
            "total_collision_vs_expected": float(C.sum() / E.sum() - 1),
            "worst_5mm_bin_above_5pct": worst_strong, "rms_px_difference": rms}
        print(t, rows[f"{t * 1e3:g} ms"], flush=True)
    OUT.mkdir(exist_ok=True)
    load = {"start": load_start, "end": os.getloadavg(), "cores": os.cpu_count()}
    (OUT / "field_track.json").write_text(json.dumps({"rows": rows, "photons": PHOTONS, "load_average": load},
                                                     indent=1))
    lines = ["# The photon pass's fluence estimator: the flight's own track against the expected track", "",
             f"`python validation/bench_field_track.py`: orders >= 2 of the bundled sample (the field estimator's "
             f"image, 320 x 192 px, thin lens), {PHOTONS} photons, two seeds per estimator, one run "
             f"({load['cores']} cores; 1-min load average {load['start'][0]:.1f} at the start, "
             f"{load['end'][0]:.1f} at the end). Efficiency = noise^2 x photon-pass seconds (lower is better); "
             "ratio > 1: the collision track is the cheaper for the same noise.", "",
             "| snapshot | noise per px: expected / collision | photon pass s: expected / collision | "
             "segments per photon | efficiency ratio | total (collision vs expected) | worst 5-mm bin | "
             "RMS per px difference |", "|---|---:|---:|---:|---:|---:|---:|---:|"]
    for key, v in rows.items():
        lines.append(
            f"| {key} | {100 * v['expected_noise_per_px']:.2f} / {100 * v['collision_noise_per_px']:.2f} % | "
            f"{v['expected_photon_seconds']:.2f} / {v['collision_photon_seconds']:.2f} | "
            f"{v['expected_segments_per_photon']:.1f} / {v['collision_segments_per_photon']:.1f} | "
            f"{v['efficiency_ratio']:.2f} | {100 * v['total_collision_vs_expected']:+.2f} % | "
            f"{100 * v['worst_5mm_bin_above_5pct']:.2f} % | {100 * v['rms_px_difference']:.2f} % |")
    lines += ["", "Both are unbiased estimators of the same voxel field, and share the photons' paths "
              "(the same seeds): the difference columns bound the bias of one against the other. "
              "The default is `collision` (`FieldSettings.track`)."]
    (OUT / "field_track.md").write_text("\n".join(lines) + "\n")


if __name__ == "__main__":
    main()
