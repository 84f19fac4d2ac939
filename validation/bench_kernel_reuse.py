"""Benchmark: kernel reuse across snapshots and the light tracer's photon order.

Measures, on this machine, in one process:

1. The first render (1 spp) of each of the bundled sample's three snapshots and a second
   render of each: with the grid's and the placements' values opaque, the first snapshot
   compiles the kernels and the later ones reuse them (a literal per grid recompiled the
   render for each new snapshot). Dr.Jit's on-disk kernel cache (``~/.drjit``) also serves
   later processes, so the first snapshot is fast too when the cache already holds it; the
   table says which kernels were compiled (cache misses) in each render.
2. The light tracer at 512 x 512 (2^20 photons, the 1 ms snapshot) with its photons sorted by
   start cell (the default) against the same draws unsorted, in interleaved pairs.

Writes validation/results/kernel_reuse.json / .md.
Run:  PYTHONPATH=. python validation/bench_kernel_reuse.py   (about 3 minutes on 2 cores)
"""

from __future__ import annotations

import json
import math
import time
import types
from pathlib import Path

import numpy as np

RESULTS = Path(__file__).resolve().parent / "results"


def _first_renders(out):
    from mitsuspray import engine as render
    from mitsuspray.io import sample_snapshot
    from mitsuspray.scene import default_scene

    sc = default_scene()
    inputs = {t: render.prepare(sample_snapshot(t), sc,
                                acceptance_half_angle_rad=render.lens_half_angle_rad(sc))
              for t in (0.00025, 0.0005, 0.001)}
    from mitsuspray._llvm import configure

    configure()  # picks the libLLVM before drjit loads
    import drjit as dr

    dr.set_flag(dr.JitFlag.KernelHistory, True)
    rows = []
    try:
        for t, inp in inputs.items():
            for rep in (0, 1):
                dr.kernel_history()  # clears it
                t0 = time.perf_counter()
                render.render_snapshot(None, inputs=inp, spp=1, seed=rep)
                sec = time.perf_counter() - t0
                hist = dr.kernel_history()
                misses = sum(1 for k in hist if k.get("operation_count", 0) > 500 and not k.get("cache_hit"))
                rows.append({"time_s": t, "render": rep + 1, "seconds": sec, "compiled_kernels": misses})
                print(rows[-1], flush=True)
    finally:
        dr.set_flag(dr.JitFlag.KernelHistory, False)
    out["first_renders"] = rows


def _photon_order(out, pairs=6):
    import mitsuspray.engine.plugins.light_tracer as lt
    from mitsuspray import engine as render
    from mitsuspray.engine.camera import camera_data

    import bench_render as B  # noqa: PLC0415  (same directory)

    cloud, _ = B._snapshot()
    inp, _ = B._inputs(cloud, 512)
    sc = inp.scene
    cam = camera_data(inp, 512, 512, math.tan(render.lens_half_angle_rad(sc)))
    cos_c = math.cos(math.radians(sc.integrator.forward_cone_deg))
    unsorted = types.SimpleNamespace(**{k: getattr(np, k) for k in dir(np) if not k.startswith("__")})
    unsorted.sort = lambda a: a  # the same draws in the order they were drawn

    def run(seed):
        t0 = time.perf_counter()
        lt.light_trace(inp.medium, inp.sheet, cam, n_photons=1 << 20, seed=seed, max_order=256,
                       cos_cut=cos_c, forward_chain=2)
        return time.perf_counter() - t0

    run(0)  # compiles
    times = {"sorted": [], "unsorted": []}
    try:
        for s in range(1, pairs + 1):
            lt.np = np
            times["sorted"].append(run(s))
            lt.np = unsorted
            times["unsorted"].append(run(s))
    finally:
        lt.np = np
    ratio = float(np.mean(times["unsorted"]) / np.mean(times["sorted"]))
    out["photon_order"] = {"pairs": pairs, "photons": 1 << 20, **times,
                           "mean_ratio_unsorted_over_sorted": ratio,
                           "pairs_sorted_faster": int(sum(a < b for a, b in zip(times["sorted"], times["unsorted"])))}
    print(out["photon_order"], flush=True)


def _write_md(out, path):
    L = ["# Kernel reuse and photon order (validation/bench_kernel_reuse.py)", "",
         "Machine shared with other jobs: compare within this run.", "",
         "## Renders of the bundled sample's snapshots in one process (1 spp)", "",
         "| snapshot (ms) | render | seconds | kernels compiled (> 500 operations, cache misses) |",
         "|---:|---:|---:|---:|"]
    for r in out["first_renders"]:
        L.append(f"| {r['time_s'] * 1e3:g} | {r['render']} | {r['seconds']:.2f} | {r['compiled_kernels']} |")
    p = out["photon_order"]
    L += ["", f"## Light tracer at 512 x 512, {p['photons']} photons, {p['pairs']} interleaved pairs", "",
          "sorted by start cell (s): " + ", ".join(f"{v:.2f}" for v in p["sorted"]),
          "", "unsorted (s): " + ", ".join(f"{v:.2f}" for v in p["unsorted"]), "",
          f"Mean unsorted / sorted: {p['mean_ratio_unsorted_over_sorted']:.3f}; sorted faster in "
          f"{p['pairs_sorted_faster']} of {p['pairs']} pairs.", ""]
    path.write_text("\n".join(L))


def main() -> int:
    import sys

    sys.path.insert(0, str(Path(__file__).resolve().parent))
    out = {}
    _first_renders(out)
    _photon_order(out)
    RESULTS.mkdir(parents=True, exist_ok=True)
    (RESULTS / "kernel_reuse.json").write_text(json.dumps(out, indent=2))
    _write_md(out, RESULTS / "kernel_reuse.md")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
