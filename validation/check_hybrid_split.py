"""Checks behind the hybrid estimator's ``forward_chain`` and the 1 ms truncation bin.

1. ``forward_chain`` N = 2 and N = 3 against stock volpath on the forward-peaked test box of
   tests/engine/test_light_tracer.py (HG g = 0.7 / 0.95 classes, albedo 0.95): telecentric with 30 deg
   and 3 deg cones (orders 1-6, 12 volpath seeds), perspective with a 10 deg cone (orders 1-5,
   48 volpath seeds); 8 hybrid seeds each at 64 spp.
2. The dense synthetic spray (study_ms_truncation.py) at the scene's resolution, N = 2: the
   camera-side walk's share alone (paths ending in two forward scatterings) and the light
   tracer's part alone, two seeds each: their share of the light and their seed-to-seed
   difference per 5-mm bin (relative to the whole image's bin).
3. The sample at 1 ms: order 1 alone under delta-M 1 deg against the full table, per 5-mm bin,
   and order 1's share of each bin (the truncation study's +10 % bin is 35-40 mm).
4. The dense synthetic spray at its default N = 3: the walk's and the light tracer's parts
   alone, four seeds each: their share, their standard deviation per 5-mm bin over the seeds
   and their seconds (where N = 3's per-bin noise came from: the walk's part).
5. The dense synthetic spray, whole renders at N = 3 and N = 4, four seeds each: the standard
   deviation of the total and per 5-mm bin over the seeds, the mean and the seconds (what made
   "auto" take N = 4 there).

Run:  PYTHONPATH=. python validation/check_hybrid_split.py [--only 1,2,3,4,5]
Writes hybrid_split.json / .md in validation/results (about 30 minutes on 2 cores); a run of
some parts keeps the other parts' results from the file.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))
sys.path.insert(0, str(HERE.parent / "tests" / "engine"))  # test_light_tracer and its helpers
RESULTS = HERE / "results"


def _box(out):
    from test_light_tracer import _inputs, _volpath, _z_chi2

    from mitsuspray import engine as render

    for proj, cone, order, n_vol in (("telecentric", 30.0, 6, 12), ("telecentric", 3.0, 6, 12),
                                     ("perspective", 10.0, 5, 48)):
        imgs = {}
        for chain in (2, 3):
            inp = _inputs(proj, albedo=0.95, g=(0.7, 0.95), seed=4, cone=cone, chain=chain)
            imgs[chain] = np.array([render.render_snapshot(None, inputs=inp, spp=64, seed=s,
                                                           max_scattering_order=order).image
                                    for s in range(8)])
        vol = _volpath(inp, order, seeds=range(100, 100 + n_vol))
        row = {"projection": proj, "cone_deg": cone, "orders": order, "volpath_seeds": n_vol}
        for chain in (2, 3):
            z, chi2, ratio = _z_chi2(imgs[chain], vol)
            m = imgs[chain].mean(axis=(1, 2))
            row[f"N{chain}"] = {"over_volpath": ratio, "z": z, "chi2_16_blocks": chi2,
                                "seed_sd_of_mean": float(m.std(ddof=1) / m.mean() / math.sqrt(len(m)))}
        z, chi2, ratio = _z_chi2(imgs[3], imgs[2])
        row["N3_over_N2"] = {"ratio": ratio, "z": z}
        out["box"].append(row)
        print(row, flush=True)


def _dense(out):
    from study_ms_truncation import _axial_bins, _snapshots

    from mitsuspray import engine as render
    from mitsuspray import scene as S
    from mitsuspray._checks import pass_seed
    from mitsuspray.engine.plugins.light_tracer import light_trace
    from mitsuspray.engine.camera import camera_data
    from mitsuspray.engine.driver import LIGHT_PASS

    sc = S.with_overrides(S.default_scene(), {"integrator.forward_chain": 2})
    cloud = [c for label, c in _snapshots(20000) if label == "dense synthetic"][0]
    inp = render.prepare(cloud, sc, acceptance_half_angle_rad=render.lens_half_angle_rad(sc))
    cos_c = math.cos(math.radians(sc.integrator.forward_cone_deg))
    rows, cols = inp.geometry.image_shape
    cam = camera_data(inp, rows, cols, math.tan(render.lens_half_angle_rad(sc)))
    walk, light = [], []
    for seed in (1, 2):
        r = render.render_snapshot(None, inputs=inp, spp=256, seed=seed, estimator="camera",
                                   single_scattering=False,
                                   integrator_extra={"forward_cone_cos": cos_c, "rr_mode": "albedo",
                                                     "forward_vertices": 2})
        walk.append(_axial_bins(r.image, r.geometry))
        img = light_trace(inp.medium, inp.sheet, cam, seed=pass_seed(seed, LIGHT_PASS),
                          n_photons=round(256 * rows * cols * sc.integrator.light_photons_per_sample),
                          max_order=sc.integrator.max_scattering_order, cos_cut=cos_c, forward_chain=2)
        light.append(_axial_bins(img, r.geometry))
        o1 = render.render_snapshot(None, inputs=inp, spp=256, seed=seed, max_scattering_order=1)
        if seed == 1:
            single = _axial_bins(o1.image, o1.geometry)
    tot = walk[0] + light[0] + single
    sel = tot > 0.01 * tot.sum()
    tot = np.where(tot > 0, tot, 1.0)  # bins left out by sel
    out["dense"] = {
        "walk_share_total": float(walk[0].sum() / tot.sum()),
        "walk_share_bins": [float(v) for v in (walk[0] / tot)[sel]],
        "walk_seed_diff_bins": [float(v) for v in ((walk[1] - walk[0]) / tot)[sel]],
        "light_seed_diff_bins": [float(v) for v in ((light[1] - light[0]) / tot)[sel]]}
    print(out["dense"], flush=True)


def _dense3(out, seeds=(1, 2, 3, 4)):
    import time

    from study_ms_truncation import _axial_bins, _snapshots

    from mitsuspray import engine as render
    from mitsuspray import scene as S
    from mitsuspray._checks import pass_seed
    from mitsuspray.engine.plugins.light_tracer import light_trace
    from mitsuspray.engine.camera import camera_data
    from mitsuspray.engine.driver import LIGHT_PASS

    sc = S.default_scene()
    cloud = [c for label, c in _snapshots(20000) if label == "dense synthetic"][0]
    inp = render.prepare(cloud, sc, acceptance_half_angle_rad=render.lens_half_angle_rad(sc))
    chain = 3  # the default there before N = 4 (part 5)
    cos_c = math.cos(math.radians(sc.integrator.forward_cone_deg))
    rows, cols = inp.geometry.image_shape
    cam = camera_data(inp, rows, cols, math.tan(render.lens_half_angle_rad(sc)))
    n_ph = round(256 * rows * cols * sc.integrator.light_photons_per_sample)
    walk, light, t_walk, t_light = [], [], [], []
    for seed in seeds:
        t0 = time.perf_counter()
        r = render.render_snapshot(None, inputs=inp, spp=256, seed=seed, estimator="camera",
                                   single_scattering=False,
                                   integrator_extra={"forward_cone_cos": cos_c, "rr_mode": "albedo",
                                                     "forward_vertices": chain})
        t_walk.append(time.perf_counter() - t0)
        walk.append(_axial_bins(r.image, r.geometry))
        t0 = time.perf_counter()
        img = light_trace(inp.medium, inp.sheet, cam, seed=pass_seed(seed, LIGHT_PASS), n_photons=n_ph,
                          max_order=sc.integrator.max_scattering_order, cos_cut=cos_c, forward_chain=chain)
        t_light.append(time.perf_counter() - t0)
        light.append(_axial_bins(img, r.geometry))
    o1 = render.render_snapshot(None, inputs=inp, spp=256, seed=1, max_scattering_order=1)
    single = _axial_bins(o1.image, o1.geometry)
    walk, light = np.array(walk), np.array(light)
    tot = walk.mean(0) + light.mean(0) + single
    sel = tot > 0.01 * tot.sum()
    sd = lambda a: [float(v) for v in (a.std(0, ddof=1) / np.where(tot > 0, tot, 1.0))[sel]]  # noqa: E731
    out["dense3"] = {"forward_chain": chain, "seeds": len(seeds), "photons": n_ph,
                     "walk_share_total": float(walk.mean(0).sum() / tot.sum()),
                     "order1_share_total": float(single.sum() / tot.sum()),
                     "walk_sd_bins": sd(walk), "light_sd_bins": sd(light), "sum_sd_bins": sd(walk + light),
                     "walk_seconds": float(np.median(t_walk)), "light_seconds": float(np.median(t_light))}
    print(out["dense3"], flush=True)


def _dense_n34(out, seeds=(1, 2, 3, 4)):
    import time

    from study_ms_truncation import _axial_bins, _snapshots

    from mitsuspray import engine as render
    from mitsuspray import scene as S

    cloud = [c for label, c in _snapshots(20000) if label == "dense synthetic"][0]
    res = {}
    for chain in (3, 4):
        sc = S.with_overrides(S.default_scene(), {"integrator.forward_chain": chain})
        inp = render.prepare(cloud, sc, acceptance_half_angle_rad=render.lens_half_angle_rad(sc))
        bins, secs = [], []
        for seed in seeds:
            t0 = time.perf_counter()
            r = render.render_snapshot(None, inputs=inp, spp=256, seed=seed)
            secs.append(time.perf_counter() - t0)
            bins.append(_axial_bins(r.image, r.geometry))
        bins = np.array(bins)
        mb = bins.mean(0)
        sel = mb > 0.01 * mb.sum()
        tot = bins.sum(1)
        res[chain] = {"seconds": float(np.median(secs)), "mean_total": float(tot.mean()),
                      "total_sd": float(tot.std(ddof=1) / tot.mean()),
                      "bin_sd": [float(v) for v in bins.std(0, ddof=1)[sel] / mb[sel]]}
    se = math.hypot(res[3]["total_sd"], res[4]["total_sd"]) / math.sqrt(len(seeds))
    out["dense_n34"] = {"seeds": len(seeds), "N3": res[3], "N4": res[4],
                        "n4_over_n3": res[4]["mean_total"] / res[3]["mean_total"], "ratio_se": se}
    print(out["dense_n34"], flush=True)


def _tail(out):
    from study_ms_truncation import _axial_bins, _snapshots

    from mitsuspray import engine as render
    from mitsuspray import scene as S

    base = S.default_scene()
    cloud = [c for label, c in _snapshots(20000) if label == "sample 1 ms"][0]
    bins = {}
    for ang in (0.0, 1.0):
        sc = S.with_overrides(base, {"optics.forward_truncation_deg": ang}) if ang else base
        inp = render.prepare(cloud, sc, acceptance_half_angle_rad=render.lens_half_angle_rad(sc))
        r = render.render_snapshot(None, inputs=inp, spp=64, seed=1, max_scattering_order=1)
        bins[ang] = _axial_bins(r.image, r.geometry)
        if ang == 0.0:
            full = render.render_snapshot(None, inputs=inp, spp=256, seed=1)
            total = _axial_bins(full.image, full.geometry)
    m = min(len(total), len(bins[0.0]))
    sel = total[:m] > 0.01 * total[:m].sum()
    idx = np.nonzero(sel)[0]
    out["tail_1ms"] = {"bins_mm": [[5.0 * i, 5.0 * i + 5.0] for i in idx],
                       "share_of_light": [float(v) for v in total[idx] / total.sum()],
                       "order1_share": [float(v) for v in bins[0.0][idx] / total[idx]],
                       "order1_deltaM1_over_full": [float(v) for v in bins[1.0][idx] / bins[0.0][idx]],
                       "order1_total_deltaM1_over_full": float(bins[1.0].sum() / bins[0.0].sum())}
    print(out["tail_1ms"], flush=True)


def _write_md(out, path):
    L = ["# Hybrid split checks (validation/check_hybrid_split.py)", ""]
    if out["box"]:
        L += ["## forward_chain N = 2 and 3 against stock volpath (forward-peaked test box)", "",
              "| projection | cone | orders | volpath seeds | N=2 / volpath (z) | N=3 / volpath (z) | "
              "N=3 / N=2 (z) | hybrid seed sd of mean N=2 / N=3 |", "|---|---:|---:|---:|---:|---:|---:|---:|"]
        for r in out["box"]:
            L.append(f"| {r['projection']} | {r['cone_deg']:g} deg | {r['orders']} | {r['volpath_seeds']} | "
                     f"{r['N2']['over_volpath']:.4f} ({r['N2']['z']:+.2f}) | "
                     f"{r['N3']['over_volpath']:.4f} ({r['N3']['z']:+.2f}) | "
                     f"{r['N3_over_N2']['ratio']:.4f} ({r['N3_over_N2']['z']:+.2f}) | "
                     f"{r['N2']['seed_sd_of_mean']:.2%} / {r['N3']['seed_sd_of_mean']:.2%} |")
        L.append("")
    if "dense" in out:
        d = out["dense"]
        f = lambda v: ", ".join(f"{x:+.1%}" for x in v)  # noqa: E731
        L += ["## Dense synthetic spray, N = 2: the walk's share and each part's noise", "",
              f"The walk's share (paths ending in two forward scatterings): {d['walk_share_total']:.1%} "
              f"of the light; per 5-mm bin {', '.join(f'{x:.1%}' for x in d['walk_share_bins'])}.",
              f"Seed-to-seed difference per bin, relative to the whole bin: walk part {f(d['walk_seed_diff_bins'])}; "
              f"light-tracer part {f(d['light_seed_diff_bins'])}.", ""]
    if "dense3" in out:
        d = out["dense3"]
        f = lambda v: ", ".join(f"{x:.2%}" for x in v)  # noqa: E731
        L += [f"## Dense synthetic spray, N = {d['forward_chain']}: each part's noise per 5-mm bin", "",
              f"Walk's share {d['walk_share_total']:.1%}, order 1's {d['order1_share_total']:.1%}, the light "
              f"tracer's the rest ({d['photons']} photons). Standard deviation over {d['seeds']} seeds per bin, "
              "relative to the whole bin (two seeds differ by ~1.13x this on average):", "",
              f"- walk part ({d['walk_seconds']:.1f} s per render): {f(d['walk_sd_bins'])}",
              f"- light-tracer part ({d['light_seconds']:.1f} s): {f(d['light_sd_bins'])}",
              f"- both: {f(d['sum_sd_bins'])}", ""]
    if "dense_n34" in out:
        d = out["dense_n34"]
        L += [f"## Dense synthetic spray: whole renders at N = 3 and N = 4, {d['seeds']} seeds each", "",
              "| N | s / render | total sd | worst bin sd | per-bin sd (5-mm bins) |", "|---:|---:|---:|---:|---|"]
        for n in (3, 4):
            r = d[f"N{n}"]
            L.append(f"| {n} | {r['seconds']:.1f} | {r['total_sd']:.2%} | {max(r['bin_sd']):.2%} | "
                     + ", ".join(f"{v:.2%}" for v in r["bin_sd"]) + " |")
        L += ["", f"Mean total, N = 4 / N = 3: {d['n4_over_n3']:.4f} (standard error from the seeds "
              f"{d['ratio_se']:.4f}).", ""]
    if "tail_1ms" in out:
        t = out["tail_1ms"]
        L += ["## Sample 1 ms: order 1 under delta-M 1 deg, per 5-mm bin", "",
              "| bin (mm) | share of the light | order 1's share | order 1, delta-M 1 deg / full |",
              "|---|---:|---:|---:|"]
        for b, s, o, q in zip(t["bins_mm"], t["share_of_light"], t["order1_share"],
                              t["order1_deltaM1_over_full"], strict=True):
            L.append(f"| {b[0]:g}-{b[1]:g} | {s:.1%} | {o:.1%} | {q:.4f} |")
        L += ["", f"Order 1 in total, delta-M 1 deg / full: {t['order1_total_deltaM1_over_full']:.4f}.", ""]
    path.write_text("\n".join(L))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--only", default="1,2,3,4,5",
                    help="comma-separated parts (1 box, 2 dense N = 2, 3 tail, 4 dense N = 3 split, "
                         "5 dense N = 3 / 4)")
    ap.add_argument("--out", default=str(RESULTS))
    args = ap.parse_args(argv)
    parts = set(args.only.split(","))
    outdir = Path(args.out)
    old = outdir / "hybrid_split.json"
    out = json.loads(old.read_text()) if old.is_file() else {}  # the parts not run stay
    out.setdefault("box", [])
    if "1" in parts:
        out["box"] = []
        _box(out)
    if "2" in parts:
        _dense(out)
    if "3" in parts:
        _tail(out)
    if "4" in parts:
        _dense3(out)
    if "5" in parts:
        _dense_n34(out)
    (outdir / "hybrid_split.json").write_text(json.dumps(out, indent=2))
    _write_md(out, outdir / "hybrid_split.md")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
