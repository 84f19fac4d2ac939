"""How much faster could the field estimator's photon pass get by its memory and its shelter
weight alone? A lower bound on its time, measured: the bundled 1 ms snapshot's photon pass
(``_field_kernels.trace_source`` on the inputs ``ms_field.field_image`` gives it at the scene's
192 x 320, thin lens), run as it is and with parts of its work taken away:

- ``one band``: every record reads one band's coefficients (the 170-band table, 44 MB for this
  snapshot, no longer missed in cache);
- ``no shelter``: the plain track length (no in-voxel transmittance weight: two exponentials
  per record fewer);
- both; and ``orders <= 2`` (each photon's first recorded flight only).

These are not estimators (their images are wrong); their times bound what a faster layout of
the bands or a cheaper shelter weight could gain. Alternating, best of ``--repeat``.

    python validation/bench_photon_pass_floor.py     -> results/photon_pass_floor.{md,json}

Measured before the field's aimed directions existed: it runs the photon pass with ``aim=0.0``
so that it reproduces its results file.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import time
from pathlib import Path

import numpy as np

from mitsuspray import io, scene
from mitsuspray import engine as render
from mitsuspray.engine import _field_kernels
from mitsuspray.engine import ms_field
from mitsuspray.engine.camera import lens_half_angle_rad

OUT = Path(__file__).parent / "results"
PHOTONS = 1 << 20
#: trace_source's positional arguments this bench changes
A_DTHETA, A_NBANDS, A_BETA, A_MAX_ORDER, A_OUT, A_SHELTER = 23, 24, 26, 27, 30, 32


class _Capture:
    """Stands in for the kernels module in ms_field and keeps trace_source's arguments."""

    args = None

    def __getattr__(self, name):
        if name != "trace_source":
            return getattr(_field_kernels, name)

        def trace(*a):
            self.args = a
            return _field_kernels.trace_source(*a)
        return trace


def variants(a):
    one = list(a)
    one[A_BETA] = np.ascontiguousarray(a[A_BETA][:1])
    one[A_NBANDS] = 1
    one[A_DTHETA] = 4.0  # every direction past the cone in band 0
    no_sh = list(a)
    no_sh[A_SHELTER] = False
    both = list(one)
    both[A_SHELTER] = False
    o2 = list(a)
    o2[A_MAX_ORDER] = 2
    return {"as it is": list(a), "one band": one, "no shelter": no_sh, "one band, no shelter": both,
            "orders <= 2": o2}


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--repeat", type=int, default=3)
    args = ap.parse_args()
    load_start = os.getloadavg()
    spec = scene.default_scene()
    cloud = io.read_snapshot(io.sample_case_path(), time=1e-3)
    inputs = render.prepare(cloud, spec)
    cap = _Capture()
    ms_field.fk = cap
    try:
        ms_field.field_image(inputs, inputs.grid, 320, 192, math.tan(lens_half_angle_rad(spec)),
                             ms_field.FieldSettings(photons=PHOTONS, seed=0, aim=0.0))
    finally:
        ms_field.fk = _field_kernels
    vs = variants(cap.args)
    best = {k: math.inf for k in vs}
    segs = {}
    for k, a in vs.items():  # compile each signature once
        a[A_OUT][:] = 0.0
        _field_kernels.trace_source(*a)
    for _ in range(args.repeat):
        for k, a in vs.items():
            a[A_OUT][:] = 0.0
            t = time.perf_counter()
            c = _field_kernels.trace_source(*a)
            best[k] = min(best[k], time.perf_counter() - t)
            segs[k] = int(c.sum())
    base = best["as it is"]
    rows = [{"variant": k, "seconds": best[k], "speedup": base / best[k], "records_per_photon": segs[k] / PHOTONS,
             "photons_per_s": PHOTONS / best[k]} for k in vs]
    load = {"start": load_start, "end": os.getloadavg(), "cores": os.cpu_count()}
    OUT.mkdir(exist_ok=True)
    (OUT / "photon_pass_floor.json").write_text(json.dumps({"rows": rows, "photons": PHOTONS,
                                                            "load_average": load}, indent=1))
    L = ["# The photon pass with parts of its work taken away (a bound on a faster layout)", "",
         f"`python validation/bench_photon_pass_floor.py`: the bundled 1 ms snapshot, {PHOTONS:.3g} photons, the "
         "inputs field_image gives the photon pass at 192 x 320 with the scene's thin lens; alternating, best of "
         f"{args.repeat}. Load average {load['start'][0]:.1f} at the start, {load['end'][0]:.1f} at the end "
         f"({load['cores']} cores). The variants are not estimators: only their times are a measure.", "",
         "| variant | s | speed-up | records per photon | photons/s |", "|---|---:|---:|---:|---:|"]
    L += [f"| {r['variant']} | {r['seconds']:.3f} | {r['speedup']:.2f} | {r['records_per_photon']:.1f} | "
          f"{r['photons_per_s']:.3g} |" for r in rows]
    L += ["", "The 10-s goal at 192 x 320 needs the pass {:.1f}x faster (results/field_target.md); "
          "without any band memory traffic or shelter weight it is {:.2f}x.".format(
              json.loads((OUT / "field_target.json").read_text())["rows"][0]["photon_seconds"] / 8.0,
              rows[3]["speedup"])]
    (OUT / "photon_pass_floor.md").write_text("\n".join(L) + "\n")
    print("\n".join(L))


if __name__ == "__main__":
    main()
