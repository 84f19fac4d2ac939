"""Orders >= 2 of the default render with and without the exact single-scattering grid.

The exact per-droplet coefficient beta is tabulated at the camera rays' scattering angles
only. Until the sheet integrator's next-event segments were restricted to the size classes,
orders >= 2 read beta at a clamped ~90 deg angle and lost most of the multiply scattered light
whenever the grid carried beta (the default). This check renders the bundled 0.25 ms sample
(48x80 px, same field of view, pinhole, 0.6-mm voxels) with the grid with and without beta at
orders 1, 2, 3 and all, and stock ``volpath`` (full Mie table, every order) as the
independent reference.

Run:  PYTHONPATH=. python validation/check_ms_beta_grid.py [--spp 64] [--spp-volpath 1024]
Writes ms_beta_grid.json / .md into validation/results/.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

RESULTS = Path(__file__).resolve().parent / "results"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--spp", type=int, default=64)
    ap.add_argument("--spp-volpath", type=int, default=1024)
    ap.add_argument("--out", default=str(RESULTS))
    ap.add_argument("--before", default=None,
                    help="ms_beta_grid.json of the same check run on the code before the fix "
                         "(shown as a column)")
    args = ap.parse_args(argv)
    from mitsuspray import engine as render
    from mitsuspray import scene as S
    from mitsuspray._llvm import import_mitsuba
    from mitsuspray.io import read_case, sample_case_path

    import_mitsuba("llvm_ad_mono")
    cloud = read_case(sample_case_path()).snapshot(0.25e-3)
    base = S.default_scene()
    fov = base.camera.field_of_view_m[0] * 1e3
    cols, rows = 48, 80
    sc = S.with_overrides(base, {"camera.resolution": [cols, rows], "camera.field_of_view_mm": fov,
                                 "camera.lens": "pinhole"})
    pa = (fov * 1e-3 / cols) ** 2
    res = {"snapshot": str(cloud.source), "time_s": 0.25e-3, "resolution": [cols, rows],
           "voxel_mm": 0.6, "spp": args.spp, "spp_volpath": args.spp_volpath, "rows": []}
    for exact in (False, True):
        inp = render.prepare(cloud, sc, voxel_m=0.6e-3, exact_single=exact)
        runs = [("orders 1", {"max_scattering_order": 1}), ("orders 1-2", {"max_scattering_order": 2}),
                ("orders 1-3", {"max_scattering_order": 3}), ("every order", {})]
        if not exact:
            runs.append(("volpath, every order", {"method": "volpath"}))
        for name, kw in runs:
            t0 = time.perf_counter()
            spp = args.spp_volpath if kw.get("method") == "volpath" else args.spp
            img = render.render_snapshot(None, inputs=inp, spp=spp, seed=1, **kw).image
            row = {"beta_grid": exact, "orders": name, "total": float(img.sum() * pa),
                   "seconds": time.perf_counter() - t0}
            res["rows"].append(row)
            print(row, flush=True)
    out = Path(args.out)
    (out / "ms_beta_grid.json").write_text(json.dumps(res, indent=2))
    L = ["# Orders >= 2 with and without the exact single-scattering grid (validation/check_ms_beta_grid.py)",
         "", f"Bundled sample 0.25 ms, {cols}x{rows} px (same field of view), pinhole, 0.6-mm voxels, "
         f"{args.spp} spp (volpath {args.spp_volpath} spp); image integral, m^2 x W/sr per unit sheet "
         "irradiance.", ""]
    before = {}
    if args.before:
        before = {(r["beta_grid"], r["orders"]): r["total"]
                  for r in json.loads(Path(args.before).read_text())["rows"]}
        L += [f"'before the fix': the same check on the parent commit ({Path(args.before).name}).", ""]
    L += ["| grid | orders | total | before the fix |", "|---|---|---:|---:|"]
    for r in res["rows"]:
        b = before.get((r["beta_grid"], r["orders"]))
        L.append(f"| {'with beta' if r['beta_grid'] else 'classes only'} | {r['orders']} | {r['total']:.4g} | "
                 f"{'-' if b is None else f'{b:.4g}'} |")
    (out / "ms_beta_grid.md").write_text("\n".join(L) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
