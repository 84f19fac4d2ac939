"""What moves the worst 2-mm block of check_per_size_blocks.py at 0.25 ms (the spray's edge 11 mm
below the injector, where the field reads +7 % against the per-size reference): orders >= 2 by
``ms_field.field_image`` on the same 48-size cloud, 192 x 320 px, the scene's lens and voxels,
two seeds of 2^22 photons per variant, that block and the RMS over the strong blocks against
the default settings.

    python validation/study_edge_block.py     -> results/edge_block.{md,json}
"""

from __future__ import annotations

import json
import math
import os
from pathlib import Path

import numpy as np

from mitsuspray import io, scene
from mitsuspray import engine as render
from mitsuspray.engine import ms_field
from mitsuspray.engine.camera import lens_half_angle_rad

from check_per_size_blocks import SEEDS, blocks, per_size_cloud

OUT = Path(__file__).parent / "results"
VARIANTS = (("default", {}), ("no shelter weight", {"shelter": False}), ("trilinear emission", {"trilinear": True}),
            ("unaligned camera pass", {"align": False}), ("5 deg forward cone", {"forward_cone_deg": 5.0}),
            ("0.5 deg bands", {"band_deg": 0.5}), ("32 lens points", {"lens_points": 32}),
            ("4 x 4 footprint", {"footprint": 4}), ("no aimed directions", {"aim": 0.0}))


def main():
    load_start = os.getloadavg()
    d = json.loads((OUT / "per_size_blocks.json").read_text())["rows"]["0.25 ms"]["render"]
    dev_map = np.array([[np.nan if v is None else v for v in row] for row in d["deviation_map"]])
    r, c = np.unravel_index(np.nanargmax(np.abs(dev_map)), dev_map.shape)
    strong = ~np.isnan(dev_map)
    cloud, _ = per_size_cloud(io.read_snapshot(io.sample_case_path(), time=2.5e-4))
    spec = scene.default_scene()
    inputs = render.prepare(cloud, spec)
    lens_tan = math.tan(lens_half_angle_rad(spec))
    base, rows = None, []
    for name, kw in VARIANTS:
        m = 0.5 * sum(blocks(ms_field.field_image(inputs, inputs.grid, 320, 192, lens_tan,
                                                  ms_field.FieldSettings(photons=1 << 22, seed=s, **kw))[0])
                      for s in SEEDS)
        base = m if base is None else base
        rows.append({"variant": name, "settings": kw, "worst_block": float(m[r, c] / base[r, c] - 1),
                     "rms_strong_blocks": float(np.sqrt(np.mean((m[strong] / base[strong] - 1) ** 2))),
                     "total": float(m.sum() / base.sum() - 1)})
        print(rows[-1], flush=True)
    load = {"start": load_start, "end": os.getloadavg(), "cores": os.cpu_count()}
    res = {"block": [int(r), int(c)], "render_deviation": float(dev_map[r, c]), "rows": rows, "load_average": load}
    (OUT / "edge_block.json").write_text(json.dumps(res, indent=1))
    L = ["# What moves the field's worst per-size block at 0.25 ms", "",
         f"`python validation/study_edge_block.py`: block ({r}, {c}) of per_size_blocks.md (the render "
         f"{100 * dev_map[r, c]:+.1f} % against the per-size reference there), orders >= 2 of the 48-size cloud, "
         f"two seeds of 2^22 photons per variant; load average {load['start'][0]:.1f} / {load['end'][0]:.1f}.", "",
         "| variant | that block | RMS over the strong blocks | total |", "|---|---:|---:|---:|"]
    L += [f"| {x['variant']} | {100 * x['worst_block']:+.2f} % | {100 * x['rms_strong_blocks']:.2f} % | "
          f"{100 * x['total']:+.2f} % |" for x in rows]
    (OUT / "edge_block.md").write_text("\n".join(L) + "\n")
    print("\n".join(L))


if __name__ == "__main__":
    main()
