"""The hybrid multiple-scattering estimator against the camera-side walk: two seeds each.

For each snapshot (the bundled sample at 0.25, 0.5 and 1 ms and the dense synthetic spray of
study_ms_truncation.py) the default render (thin lens f/2.8, full Mie phase, every order) is
made with ``[integrator] estimator = "camera"`` and with the hybrid at both
``forward_chain`` values (2, 3 and 4; the table marks the one "auto" takes), two seeds each, at
``--res`` (default: the scene's own pixels) and ``--spp`` (and ``--photons`` for the hybrid,
default: the scene's photons per camera sample): the seed-to-seed spread of the total, of the
worst 5-mm axial bin and of the penetration, the seconds per render, and the ratio of the
default hybrid's and the walk's means (each the mean of its two seeds; with the spread of that
ratio expected from the seeds). Writes ms_hybrid.json / .md in validation/results.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from study_ms_truncation import _axial_bins, _compare, _snapshots  # noqa: E402

RESULTS = Path(__file__).resolve().parent / "results"


def main(argv=None) -> int:
    from mitsuspray import engine as render
    from mitsuspray import scene as S
    from mitsuspray.analysis import ImageFrame, analyse_image

    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--res", type=int, nargs=2, default=None, metavar=("COLS", "ROWS"),
                    help="image size over the same field of view (default: the scene's own)")
    ap.add_argument("--spp", type=int, default=256)
    ap.add_argument("--photons", type=float, default=None, help="hybrid photons (default: the scene's)")
    ap.add_argument("--synthetic", type=int, default=20000)
    ap.add_argument("--only", default=None)
    ap.add_argument("--out", default=str(RESULTS))
    args = ap.parse_args(argv)
    base = S.default_scene()
    cols, rows = args.res if args.res else base.camera.resolution
    sc = S.with_overrides(base, {"camera.resolution": [cols, rows],
                                 "camera.field_of_view_mm": base.camera.field_of_view_m[0] * 1e3})
    photons = int(args.photons) if args.photons else \
        round(args.spp * rows * cols * sc.integrator.light_photons_per_sample)
    snaps = _snapshots(args.synthetic)
    if args.only:
        snaps = [x for x in snaps if x[0] in set(args.only.split(","))]
    res = {"resolution": [cols, rows], "spp": args.spp, "photons": photons,
           "forward_cone_deg": sc.integrator.forward_cone_deg, "rows": []}
    for label, cloud in snaps:
        inp = render.prepare(cloud, sc, acceptance_half_angle_rad=render.lens_half_angle_rad(sc))
        out = {}
        auto = render.driver.forward_chain(inp)  # the default ("auto") for this snapshot
        for est in ("camera", "hybrid N=2", "hybrid N=3", "hybrid N=4"):
            imgs, secs = [], []
            inp_e = inp if est == "camera" else dataclasses.replace(
                inp, scene=S.with_overrides(sc, {"integrator.forward_chain": int(est[-1])}))
            for seed in (1, 2):
                r = render.render_snapshot(None, inputs=inp_e, spp=args.spp, seed=seed,
                                           estimator=est.split()[0], light_photons=photons)
                imgs.append(r.image)
                secs.append(r.seconds)
                geo = r.geometry
            pen = analyse_image(imgs[0], ImageFrame.from_geometry(geo), smooth_px=2.0).penetration_m
            c = _compare(imgs[1], imgs[0], geo, pen)
            out[est] = {"seconds_per_render": float(np.mean(secs)), **c,
                        "forward_chain": r.metadata["integrator"]["forward_chain"],
                        "total": float(0.5 * (imgs[0].sum() + imgs[1].sum())),
                        "bins": [float(v) for v in _axial_bins(0.5 * (imgs[0] + imgs[1]), geo)]}
            print(label, est, out[est]["total_ratio"], out[est]["worst_bin_dev"],
                  out[est]["penetration_dev"], out[est]["seconds_per_render"], flush=True)
        hy = out[f"hybrid N={auto}"]
        ratio = hy["total"] / out["camera"]["total"]
        # spread expected of the ratio of the two 2-seed means, from each one's seed difference
        se = math.hypot(hy["total_ratio"] - 1, out["camera"]["total_ratio"] - 1) / 2
        res["rows"].append({"label": label, **out, "hybrid_over_camera": ratio,
                            "hybrid_over_camera_se": se, "auto_chain": auto,
                            "p99_optical_depth_normal": inp.grid_info["p99_optical_depth_normal"],
                            "n2_over_n3": out["hybrid N=2"]["total"] / out["hybrid N=3"]["total"],
                            "n4_over_n3": out["hybrid N=4"]["total"] / out["hybrid N=3"]["total"]})
        print(label, "hybrid / camera", ratio, "+-", se, flush=True)
    outdir = Path(args.out)
    (outdir / "ms_hybrid.json").write_text(json.dumps(res, indent=2))
    L = [f"# Hybrid estimator against the camera-side walk ({cols}x{rows} px, {args.spp} spp, "
         f"hybrid {photons:.3g} photons, forward cone {res['forward_cone_deg']:g} deg; "
         "validation/study_ms_hybrid.py)", "",
         "Two seeds per estimator; thin lens f/2.8 (the default render). N = the hybrid's "
         "`forward_chain` (the walk keeps the paths whose last N scatterings are forward); "
         "(default) marks what \"auto\" takes; depth = 99th percentile of the grid's optical "
         "depth toward the camera (what \"auto\" reads). Efficiency = "
         "1 / (seed difference^2 x seconds).", "",
         "| snapshot | estimator | s / render | seed 2 / seed 1 total | worst 5-mm bin | "
         "penetration dev. | efficiency total / bin |", "|---|---|---:|---:|---:|---:|---:|"]
    for r in res["rows"]:
        for est in [k for k in r if k.startswith(("camera", "hybrid")) and isinstance(r[k], dict)]:
            o = r[est]
            name = est + (" (default)" if est == f"hybrid N={r['auto_chain']}" else "")
            e_t = 1 / max((o["total_ratio"] - 1) ** 2, 1e-12) / o["seconds_per_render"]
            e_b = 1 / max(o["worst_bin_dev"] ** 2, 1e-12) / o["seconds_per_render"]
            L.append(f"| {r['label']} (depth {r['p99_optical_depth_normal']:.1f}) | "
                     f"{name} | {o['seconds_per_render']:.1f} | "
                     f"{o['total_ratio']:.4f} | {o['worst_bin_dev']:+.2%} | "
                     f"{o['penetration_dev']:+.2%} | {e_t:.3g} / {e_b:.3g} |")
    L += ["", "| snapshot | default hybrid / camera (means of two seeds) | expected spread | "
          "hybrid N=2 / N=3 | hybrid N=4 / N=3 |", "|---|---:|---:|---:|---:|"]
    for r in res["rows"]:
        L.append(f"| {r['label']} | {r['hybrid_over_camera']:.4f} | {r['hybrid_over_camera_se']:.4f} | "
                 f"{r['n2_over_n3']:.4f} | {r['n4_over_n3']:.4f} |")
    (outdir / "ms_hybrid.md").write_text("\n".join(L) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
