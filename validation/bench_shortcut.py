"""Benchmark: parcels per second of each shortcut model on 10^6 parcels (paper's scene).

Target: every shortcut model runs on 1e6 parcels in about a second on the 2-core
development machine.  As a baseline measured in the same run, ``numpy.histogram2d`` of the
same projected positions (the least any image-producing model must do) is timed too, and each
model's time is reported as a ratio to it.

    PYTHONPATH=. python validation/bench_shortcut.py [--parcels 1000000] [--repeat 3]

The eq12 rows are also run with the compiled (numba) kernels switched off -- the KD-tree
isolated-parcel filter and numpy sorts (``neighbours.kdtree_path()``), i.e. the code before
the cell-list filter -- and the filter mask, radius and image of both paths are compared.

Writes validation/results/bench_shortcut.json and prints a table.  Each model is timed on
its second and later calls (best of ``--repeat``): the Mie P(D) table of eq12 and the optics
table are cached across snapshots; their one-off build time is reported separately, as is the
voxel grid of ``incoherent`` (the render needs the same grid, so the pipeline builds it once
per snapshot).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import time
from pathlib import Path

import numpy as np

from mitsuspray import scene as _scene
from mitsuspray.models import eq12, incoherent, neighbours, raw
from mitsuspray.synthetic import synthetic_spray


def best_of(fn, repeat):
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return min(times), times


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--parcels", type=int, default=1_000_000)
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--out", default=str(Path(__file__).parent / "results" / "bench_shortcut.json"))
    args = ap.parse_args(argv)

    n = args.parcels
    cloud = synthetic_spray(n, penetration_m=0.05, seed=1)
    scene = _scene.default_scene()
    geo = _scene.place(scene, cloud)
    res = {"parcels": n, "image_shape": list(geo.image_shape), "machine": platform.processor() or platform.machine(),
           "python": platform.python_version(), "cpu_count": os.cpu_count(),
           "load_average_1min_at_start": os.getloadavg()[0], "models": {}}

    def baseline():
        r, c = geo.project(cloud.position)
        rows, cols = geo.image_shape
        np.histogram2d(r, c, bins=(rows, cols), range=((0, rows), (0, cols)))

    t_base, _ = best_of(baseline, args.repeat)
    res["baseline_histogram2d_s"] = t_base

    t0 = time.perf_counter()
    eq12.eq12_image(cloud, geo)  # first call builds the P(D) Mie table
    res["eq12_first_call_s"] = time.perf_counter() - t0

    runs = {"raw": lambda: raw.raw_image(cloud, geo),
            "eq12": lambda: eq12.eq12_image(cloud, geo)}
    try:
        from mitsuspray import optics
        from mitsuspray import medium as voxels
        from mitsuspray.optics import cache

        with cache.settings(enabled=False):  # the one-off computation, not a cache read
            optics.clear_cross_section_cache()
            t0 = time.perf_counter()
            table = optics.build_optics(scene, cloud)
            res["optics_table_s"] = time.perf_counter() - t0
        t0 = time.perf_counter()
        optics.build_optics(scene, cloud)  # what a later snapshot/process pays (disk cache)
        res["optics_table_from_cache_s"] = time.perf_counter() - t0
        t0 = time.perf_counter()
        grid = voxels.voxelize(cloud, table, geo)
        res["voxel_grid_s"] = time.perf_counter() - t0
        res["voxel_grid_shape"] = list(np.shape(grid.sigma_t))
        runs["incoherent"] = lambda: incoherent.incoherent_image(cloud, geo, table, grid)
    except ImportError as exc:  # voxels not available
        res["incoherent_skipped"] = str(exc)

    # eq12 parts, to see where the time goes.
    p = eq12.Eq12Params()
    res["eq12_filter_radius_m"] = neighbours.isolated_parcel_mask(
        cloud.position, p.filter_radius_m, p.filter_min_neighbours, p.filter_radius_factor, return_radius=True)[1]
    runs["eq12:isolated_filter"] = lambda: neighbours.isolated_parcel_mask(
        cloud.position, p.filter_radius_m, p.filter_min_neighbours, p.filter_radius_factor)

    # The previous code path, measured in the same run: KD-tree filter and numpy sorts
    # (what runs without numba), by switching the compiled kernels off.
    def without_kernels(fn):
        def call():
            with neighbours.kdtree_path():
                return fn()
        return call

    runs["eq12 (KD-tree filter, numpy sorts)"] = without_kernels(runs["eq12"])
    runs["eq12:isolated_filter (KD-tree)"] = without_kernels(runs["eq12:isolated_filter"])
    fast = neighbours.isolated_parcel_mask(cloud.position, p.filter_radius_m, p.filter_min_neighbours,
                                         p.filter_radius_factor, return_radius=True)
    slow = without_kernels(lambda: neighbours.isolated_parcel_mask(
        cloud.position, p.filter_radius_m, p.filter_min_neighbours, p.filter_radius_factor,
        return_radius=True))()
    res["eq12_filter_same_mask_and_radius_as_kdtree"] = bool(
        np.array_equal(fast[0], slow[0]) and fast[1] == slow[1])
    res["eq12_filter_isolated_parcels"] = int(fast[0].sum())
    res["eq12_same_image_as_kdtree_path"] = bool(np.array_equal(
        eq12.eq12_image(cloud, geo), without_kernels(lambda: eq12.eq12_image(cloud, geo))()))
    # Interleaved rounds (every model once per round), best of --repeat: load changes hit all.
    rounds = {name: [] for name in runs}
    for _ in range(args.repeat):
        for name, fn in runs.items():
            t0 = time.perf_counter()
            fn()
            rounds[name].append(time.perf_counter() - t0)
    for name, all_t in rounds.items():
        t = min(all_t)
        res["models"][name] = {"seconds": t, "all_seconds": all_t, "parcels_per_s": n / t,
                               "ratio_to_histogram2d": t / t_base}
    res["eq12_speedup_over_kdtree_path"] = (res["models"]["eq12 (KD-tree filter, numpy sorts)"]["seconds"]
                                            / res["models"]["eq12"]["seconds"])
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    res["load_average_1min_at_end"] = os.getloadavg()[0]
    tmp = out.with_suffix(".json.tmp")
    tmp.write_text(json.dumps(res, indent=2))
    tmp.replace(out)
    res["load_average_1min_at_end"] = os.getloadavg()[0]
    print(f"{n} parcels, image {geo.image_shape}; baseline numpy.histogram2d {t_base:.3f} s; "
          f"load average {res['load_average_1min_at_start']:.1f} -> {res['load_average_1min_at_end']:.1f} "
          f"on {os.cpu_count()} cores")
    print(f"{'model':<38s}{'seconds':>10s}{'parcels/s':>14s}{'x baseline':>12s}")
    for name, r in res["models"].items():
        print(f"{name:<38s}{r['seconds']:>10.3f}{r['parcels_per_s']:>14.3g}{r['ratio_to_histogram2d']:>12.1f}")
    print(f"eq12 speed-up over the KD-tree path: {res['eq12_speedup_over_kdtree_path']:.2f}x; "
          f"same filter mask and radius: {res['eq12_filter_same_mask_and_radius_as_kdtree']}, "
          f"same image: {res['eq12_same_image_as_kdtree_path']}")
    for k in ("eq12_first_call_s", "optics_table_s", "optics_table_from_cache_s", "voxel_grid_s"):
        if k in res:
            print(f"{k}: {res[k]:.3f}")
    return res


if __name__ == "__main__":
    main()
