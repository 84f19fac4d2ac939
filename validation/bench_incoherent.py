"""Benchmark: the ``incoherent`` shortcut's time per snapshot, as a ratio to a baseline.

Times :func:`mitsuspray.models.INC.incoherent_image` (optics table and voxel grid prebuilt, as
the pipeline shares them with the render; best of ``--repeat`` after one warm-up call, which
builds any cached Mie table) on the bundled sample at 1 ms (5000 parcels) and on a synthetic
spray of ``--parcels`` parcels, with ``numpy.histogram2d`` of the same projected positions as
the baseline measured in the same run. ``--tag`` names the run, so the numbers of another
version of the code (e.g. the one before exact per-droplet dC_sca/dOmega, run with PYTHONPATH
pointing at it) sit next to the current ones in validation/results/bench_incoherent.json.

    PYTHONPATH=. python validation/bench_incoherent.py [--parcels 1000000] [--tag current]
"""

from __future__ import annotations

import argparse
import json
import os
import time
from pathlib import Path

import numpy as np

from mitsuspray import optics, scene as _scene
from mitsuspray.models import incoherent as INC
from mitsuspray import medium as voxels
from mitsuspray.io import sample_snapshot
from mitsuspray.synthetic import synthetic_spray

OUT = Path(__file__).resolve().parent / "results" / "bench_incoherent.json"


def best_of(fn, n):
    ts = []
    for _ in range(n):
        t0 = time.perf_counter()
        fn()
        ts.append(time.perf_counter() - t0)
    return min(ts)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--parcels", type=int, default=1_000_000)
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--tag", default="current")
    args = ap.parse_args(argv)
    scene = _scene.default_scene()
    run = {"load_average_1min_at_start": os.getloadavg()[0], "cases": {}}
    for name, cloud in (("sample 1 ms", sample_snapshot(1e-3)),
                        (f"synthetic {args.parcels}", synthetic_spray(args.parcels, axis=(0.0, -1.0, 0.0)))):
        geo = _scene.place(scene, cloud)
        table = optics.build_optics(scene, cloud)
        grid = voxels.voxelize(cloud, table, geo)

        def baseline():
            r, c = geo.project(cloud.position)
            rows, cols = geo.image_shape
            np.histogram2d(r, c, bins=(rows, cols), range=((0, rows), (0, cols)))

        def model():
            return INC.incoherent_image(cloud, geo, table, grid)

        t0 = time.perf_counter()
        img = model()
        first = time.perf_counter() - t0
        t_base = best_of(baseline, args.repeat)
        t_model = best_of(model, args.repeat)
        run["cases"][name] = {"parcels": len(cloud), "first_call_s": first, "seconds": t_model,
                              "baseline_histogram2d_s": t_base, "ratio_to_histogram2d": t_model / t_base,
                              "image_sum": float(img.sum())}
        print(f"[{args.tag}] {name}: {t_model:.3f} s (first call {first:.2f} s), "
              f"{t_model / t_base:.1f} x histogram2d, image sum {img.sum():.5g}", flush=True)
    data = json.loads(OUT.read_text()) if OUT.exists() else {}
    data[args.tag] = run
    OUT.parent.mkdir(exist_ok=True)
    OUT.write_text(json.dumps(data, indent=2))


if __name__ == "__main__":
    main()
