"""The photon pass's shelter threshold: voxels thinner than ``SHELTER_MIN_DEPTH`` toward the
camera record the plain track length. Against the exact weight everywhere (threshold 0): the
field image's total, worst 5-mm bin and per-pixel RMS difference (same photons and seed) and
the photon pass's seconds (alternating, two runs each), bundled sample at 0.25 and 1 ms, the
scene's 320 x 192 px, 2^21 photons.

    python validation/check_shelter_threshold.py     -> results/shelter_threshold.{md,json}

Measured before the field's aimed directions existed: it runs the photon pass with ``aim=0.0``
so that it reproduces its results file.
"""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np

from mitsuspray import engine as render
from mitsuspray import io, scene
from mitsuspray.engine import _field_kernels as fk
from mitsuspray.engine.ms_field import FieldSettings, field_image

from bench_field import bins

OUT = Path(__file__).parent / "results"


def main():
    default = fk.SHELTER_MIN_DEPTH
    rows = {}
    load0 = os.getloadavg()
    for t in (2.5e-4, 1e-3):
        cloud = io.read_snapshot(io.sample_case_path(), time=t)
        inp = render.prepare(cloud, scene.default_scene())
        r, c = inp.geometry.image_shape
        field_image(inp, inp.grid, r, c, 0.02, FieldSettings(photons=20000))  # compile
        img, secs = {}, {default: [], 0.0: []}
        for thr in (default, 0.0, default, 0.0):
            fk.SHELTER_MIN_DEPTH = thr
            img[thr], info = field_image(inp, inp.grid, r, c, 0.02, FieldSettings(photons=1 << 21, seed=3, aim=0.0))
            secs[thr].append(info["seconds"]["photons"])
        fk.SHELTER_MIN_DEPTH = default
        a, b = img[default], img[0.0]
        worst = bins(a, b, inp.geometry.pixel_size_m * 1e3)[1]
        lit = b > 0.05 * b.max()
        rows[f"{t * 1e3:g} ms"] = {
            "total": float(a.sum() / b.sum() - 1), "worst_bin": worst,
            "pixel_rms": float(np.sqrt(np.mean(((a - b)[lit] / b[lit]) ** 2))),
            "photon_seconds_threshold": secs[default], "photon_seconds_exact": secs[0.0]}
        print(t, rows[f"{t * 1e3:g} ms"], flush=True)
    OUT.mkdir(exist_ok=True)
    (OUT / "shelter_threshold.json").write_text(json.dumps(
        {"threshold": default, "rows": rows, "load_average": [load0, os.getloadavg()]}, indent=1))
    lines = ["# The photon pass's shelter threshold", "",
             f"`python validation/check_shelter_threshold.py`: SHELTER_MIN_DEPTH = {default:g} against 0 "
             "(the exact weight in every voxel), same photons (2^21) and seed, the field image alone, "
             "bundled sample, 320 x 192 px; photon-pass seconds of two alternating runs each on this "
             f"2-core machine (load average {load0[0]:.1f} at the start).", "",
             "| snapshot | total | worst 5-mm bin | per-pixel RMS | photon pass s (threshold / exact) |",
             "|---|---:|---:|---:|---:|"]
    for k, v in rows.items():
        th, ex = v["photon_seconds_threshold"], v["photon_seconds_exact"]
        lines.append(f"| {k} | {100 * v['total']:+.4f} % | {100 * v['worst_bin']:.4f} % | "
                     f"{100 * v['pixel_rms']:.3f} % | {' / '.join(f'{x:.2f}' for x in th)} vs "
                     f"{' / '.join(f'{x:.2f}' for x in ex)} |")
    (OUT / "shelter_threshold.md").write_text("\n".join(lines) + "\n")


if __name__ == "__main__":
    main()
