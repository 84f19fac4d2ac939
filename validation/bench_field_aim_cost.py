"""The photon pass's time per photon with the aimed directions against without them: the
bundled 1 ms snapshot, the inputs the default render gives it at the scene's 192 x 320 px and
thin lens, 2^21 photons, the two settings in alternation, best of 3 each (the ratio is the
measure; the machine is shared).

    python validation/bench_field_aim_cost.py     -> results/field_aim_cost.{md,json}
"""

from __future__ import annotations

import json
import math
import os
from pathlib import Path

from mitsuspray import io, scene
from mitsuspray import engine as render
from mitsuspray.engine import ms_field
from mitsuspray.engine.camera import lens_half_angle_rad

OUT = Path(__file__).parent / "results"
PHOTONS, REPEAT, AIMS = 1 << 21, 3, (0.0, 0.1)


def main():
    load_start = os.getloadavg()
    spec = scene.default_scene()
    lens_tan = math.tan(lens_half_angle_rad(spec))
    inputs = render.prepare(io.read_snapshot(io.sample_case_path(), time=1e-3), spec)
    ms_field.field_image(inputs, inputs.grid, 320, 192, lens_tan, ms_field.FieldSettings(photons=10_000))  # compile
    best, records = {a: math.inf for a in AIMS}, {}
    for rep in range(REPEAT):
        for a in AIMS:
            _, info = ms_field.field_image(inputs, inputs.grid, 320, 192, lens_tan,
                                           ms_field.FieldSettings(photons=PHOTONS, seed=rep, aim=a))
            best[a] = min(best[a], info["seconds"]["photons"])
            records[a] = info["collisions_recorded"] / PHOTONS
    load = {"start": load_start, "end": os.getloadavg(), "cores": os.cpu_count()}
    ratio = best[0.1] / best[0.0]
    OUT.mkdir(exist_ok=True)
    res = {"photons": PHOTONS, "best_seconds": {str(a): best[a] for a in AIMS},
           "records_per_photon": {str(a): records[a] for a in AIMS}, "ratio": ratio, "load_average": load}
    (OUT / "field_aim_cost.json").write_text(json.dumps(res, indent=1))
    L = ["# The photon pass's cost of the aimed directions", "",
         "`python validation/bench_field_aim_cost.py`: the bundled 1 ms snapshot, 192 x 320 px, "
         f"{PHOTONS:.3g} photons, "
         f"aim 0 and 0.1 in alternation, best of {REPEAT}; load average {load['start'][0]:.1f} at the start, "
         f"{load['end'][0]:.1f} at the end ({load['cores']} cores).", "",
         "| aim | photon pass s | photons/s | records per photon |", "|---:|---:|---:|---:|"]
    L += [f"| {a:g} | {best[a]:.2f} | {PHOTONS / best[a]:.3g} | {records[a]:.1f} |" for a in AIMS]
    L += ["", f"Time per photon at aim 0.1 against aim 0: {ratio:.2f}x."]
    (OUT / "field_aim_cost.md").write_text("\n".join(L) + "\n")
    print("\n".join(L))


if __name__ == "__main__":
    main()
