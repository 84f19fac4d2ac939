"""Benchmark: noise against time of the render physics on the bundled sample snapshot.

Measures, on this machine, in one run (ratios only mean something within one run: the machine
is shared):

1. Noise against render time at ``--res-eff`` pixels for
   ``default``  the reference ``render``: every order, full Mie phase, the hybrid estimator
                (light tracing from the sheet plus the camera-side walk for the paths that
                end in two forward scatterings);
   ``camera``   the same physics by the camera-side walk alone (``estimator = "camera"``, the
                previous default: MIS directions, the walk's source-lobe share only at vertices
                the sheet lights);
   ``single``   single scattering (``render_ss``);
   ``deltaM10`` orders 1-8 on delta-M 10 deg truncated optics (the earlier opt-in
                ``render_ms`` physics, rendered with today's integrator);
   ``nomis``    every order, full phase, plain phase sampling (``sheet_lobe_fraction = 0``);
   ``volpath``  stock Mitsuba volpath, every order (max_depth 257), full phase.
   All through a pinhole camera (volpath has no lens). Noise = RMS over the spray pixels of
   the per-pixel standard deviation from two renders with independent seeds, relative to the
   mean radiance there; the spray pixels are those above 5 % of the maximum of a converged
   single-scattering render. Efficiency = 1 / (noise^2 x render seconds), the seconds of the
   faster of the two renders (the first at a new sample count may compile kernels); the
   noise of the spray total is reported too.
2. The speed goal: a 512 x 512 render of the sample snapshot to <= 1 % relative noise in the
   spray in <= 30 s: the noise-time curves of the default, the camera-side walk and single
   scattering at 512 x 512 in the same run, the time to 1 % (measured or extrapolated as
   1/sqrt(t)) for four definitions of "noise in the spray": per pixel (RMS over the spray
   pixels), per 8 x 8-pixel block (blocks at least half spray pixels), in the worst
   5-mm axial bin and of the spray total (four seeds per point, the scene's own lens), and the
   spread of the measured tip penetration.

Writes validation/results/bench_render.json and bench_render.md and prints the tables.
Run:  PYTHONPATH=. python validation/bench_render.py [--quick]
"""

from __future__ import annotations

import argparse
import json
import platform
import time
from pathlib import Path

import numpy as np

from mitsuspray import engine as render
from mitsuspray.scene import default_scene, with_overrides

RESULTS = Path(__file__).resolve().parent / "results"


def _snapshot():
    try:
        from mitsuspray.io import sample_snapshot

        return sample_snapshot(), "mitsuspray.io.sample_snapshot() (bundled OpenFOAM case, 1 ms)"
    except (ImportError, FileNotFoundError):
        from mitsuspray.synthetic import synthetic_spray

        return synthetic_spray(20000), "synthetic_spray(20000) (bundled sample missing)"


def _noise(inputs, cfg, spp, mask, seeds=(1, 2)):
    """(relative per-pixel noise, seconds per render, mean over mask, error of that mean,
    relative noise of the spray total, per 8 x 8 block, in the worst 5-mm bin, of the
    penetration) from independent renders (one per seed; sample variances over the seeds)."""
    from mitsuspray.analysis import analyse_image

    imgs, secs, pens = [], [], []
    for s in seeds:
        r_last = render.render_snapshot(None, inputs=inputs, spp=spp, seed=s, **cfg)
        imgs.append(r_last.image)
        secs.append(r_last.seconds)
        pens.append(analyse_image(r_last.image, r_last.geometry).penetration_m)
    imgs = np.asarray(imgs)
    var = imgs.var(axis=0, ddof=1)  # unbiased per-pixel variance over the seeds
    mean = imgs.mean(axis=0)
    rel = float(np.sqrt(var[mask].mean()) / mean[mask].mean())
    tots = imgs[:, mask].sum(axis=1)
    tot = float(tots.std(ddof=1) / tots.mean())
    # 8 x 8-pixel blocks holding at least half spray pixels
    n = 8
    r, c = (mean.shape[0] // n) * n, (mean.shape[1] // n) * n
    blk = lambda x: x[:r, :c].reshape(r // n, n, c // n, n).sum(axis=(1, 3))  # noqa: E731
    keep = blk(mask.astype(float)) >= 0.5 * n * n
    bs = np.array([blk(a)[keep] for a in imgs])
    block = float(np.sqrt(bs.var(axis=0, ddof=1).mean()) / bs.mean(axis=0).mean()) if keep.any() else float("nan")
    # 5-mm axial bins of the spray pixels (the unit), worst bin holding >= 1 % of the light
    pb = np.array([_axial_bins(a * mask, r_last.geometry) for a in imgs])
    mb = pb.mean(axis=0)
    sel = mb > 0.01 * mb.sum()
    bin5 = float(np.max(pb.std(axis=0, ddof=1)[sel] / mb[sel])) if sel.any() else float("nan")
    pens = np.asarray(pens, float)
    pen = float(pens.std(ddof=1) / pens.mean()) if np.isfinite(pens).all() else float("nan")
    # seconds of the warm render (the first render at a new sample count may compile kernels)
    return (rel, float(min(secs)), float(mean[mask].mean()),
            float(np.sqrt(var[mask].mean() / len(seeds)) / np.sqrt(mask.sum())), tot, block, bin5, pen)


def _axial_bins(img, geo, bin_mm=5.0):
    """Sum of ``img`` in 5-mm bins of axial distance below the injector (image rows)."""
    axial_mm = (np.arange(img.shape[0]) + 0.5 - geo.injector_px[0]) * geo.pixel_size_m * 1e3
    idx = np.floor(axial_mm / bin_mm).astype(int)
    keep = idx >= 0
    return np.bincount(idx[keep], weights=img.sum(axis=1)[keep],
                       minlength=int(idx[keep].max()) + 1 if keep.any() else 0)


def _curve(inputs, name, cfg, spps, mask, seeds=(1, 2)):
    rows = []
    for spp in spps:
        rel, sec, mean, err, tot, block, bin5, pen = _noise(inputs, cfg, spp, mask, seeds)
        eff = 1.0 / (rel**2 * sec)
        rows.append({"spp": spp, "seconds": sec, "rel_noise": rel, "efficiency": eff,
                     "mean": mean, "mean_err": err, "total_rel_noise": tot,
                     "block8_rel_noise": block, "bin5_rel_noise": bin5,
                     "penetration_rel_noise": pen, "seeds": len(seeds),
                     "efficiency_total": 1.0 / (tot**2 * sec)})
        print(f"  {name:8s} spp={spp:6d}  t={sec:8.3f} s  noise={100 * rel:7.2f} %  "
              f"8x8={100 * block:6.2f} %  5mm={100 * bin5:6.2f} %  total={100 * tot:6.2f} %  "
              f"penetration={100 * pen:6.3f} %  1/(var t)={eff:10.4g}  "
              f"mean={mean:.5g}", flush=True)
    return rows


def _inputs(cloud, res, overrides=None):
    """The paper's scene at res x res pixels over a square field of view as large as the
    default frame's longer side (so the whole sample spray is in view)."""
    base = default_scene()
    fov_mm = max(base.camera.field_of_view_m) * 1e3
    sc = with_overrides(base, {"camera": {"resolution": [res, res], "field_of_view_mm": fov_mm},
                               **(overrides or {})})
    t0 = time.perf_counter()
    inp = render.prepare(cloud, sc)
    return inp, time.perf_counter() - t0


#: The previous default estimator: the camera-side walk alone.
CAMERA = {"estimator": "camera"}

#: The physics compared: (inputs overrides, render_snapshot keywords).
CONFIGS = {
    "default": ({}, {"lens": "pinhole"}),
    "camera": ({}, {"lens": "pinhole", **CAMERA}),
    "single": ({}, {"lens": "pinhole", "max_scattering_order": 1}),
    "deltaM10": ({"optics.forward_truncation_deg": 10.0},
                 {"lens": "pinhole", "max_scattering_order": 8, "roulette_order": 8}),
    "nomis": ({}, {"lens": "pinhole", "sheet_lobe_fraction": 0.0}),
    "volpath": ({}, {"lens": "pinhole", "method": "volpath"}),
}


#: The four readings of "noise in the spray" of the 512^2 goal: (curve key, label).
GOAL_DEFINITIONS = (("rel_noise", "pixel"), ("block8_rel_noise", "block8"),
                    ("bin5_rel_noise", "bin5"), ("total_rel_noise", "total"))


def _t_to_1pct(curve, key="rel_noise"):
    hit = [r for r in curve if r[key] <= 0.01]
    if hit:
        return hit[0]["seconds"], hit[0]["spp"], "measured"
    b = curve[-1]
    return float(b["seconds"] * (b[key] / 0.01) ** 2), None, "extrapolated as 1/sqrt(t)"


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--res-eff", type=int, default=96, help="resolution of the efficiency comparison")
    ap.add_argument("--quick", action="store_true", help="fewer sample counts (smoke run)")
    args = ap.parse_args(argv)
    cloud, what = _snapshot()
    print(f"snapshot: {what}: {cloud}")
    out = {"snapshot": what, "n_parcels": len(cloud), "quick": bool(args.quick),
           "machine": platform.platform(),
           "cpu_count": __import__("os").cpu_count(),
           "load_average_start": list(__import__("os").getloadavg())}

    # ---------------------------------------------------------------- 1. efficiency
    inp, t_prep = _inputs(cloud, args.res_eff)
    ref = render.render_snapshot(None, inputs=inp, spp=256, seed=99, max_scattering_order=1,
                                 lens="pinhole").image
    mask = ref > 0.05 * ref.max()
    print(f"efficiency at {args.res_eff}^2: {int(mask.sum())} spray pixels; grid {inp.grid_info['shape']}")
    spps = {"default": [4, 16, 64], "camera": [4, 16, 64], "single": [4, 16, 64], "deltaM10": [4, 16, 64],
            "nomis": [4, 16, 64], "volpath": [16, 64, 256]}
    if args.quick:
        spps = {k: v[:2] for k, v in spps.items()}
    curves = {}
    for name, (ov, cfg) in CONFIGS.items():
        i2 = inp if not ov else _inputs(cloud, args.res_eff, ov)[0]
        render.render_snapshot(None, inputs=i2, spp=1, seed=0, **cfg)  # compile kernels once
        curves[name] = _curve(i2, name, cfg, spps[name], mask)
    med = {k: float(np.median([r["efficiency"] for r in c])) for k, c in curves.items()}
    med_tot = {k: float(np.median([r["efficiency_total"] for r in c])) for k, c in curves.items()}
    out["efficiency"] = {"resolution": args.res_eff, "spray_pixels": int(mask.sum()),
                         "curves": curves, "median_efficiency": med,
                         "ratio_default_over": {k: med["default"] / v for k, v in med.items()},
                         "ratio_default_over_total": {k: med_tot["default"] / v for k, v in med_tot.items()},
                         "prepare_seconds": t_prep}
    for k, v in out["efficiency"]["ratio_default_over"].items():
        print(f"efficiency default / {k} = {v:.3g}")

    # ---------------------------------------------------------------- 2. 512^2 speed goal
    # the scene's own lens here (the reference as rendered), not the pinhole of section 1
    inp512, t_prep512 = _inputs(cloud, 512)
    out["lens_512"] = inp512.scene.camera.lens
    out["block8_mm_512"] = 8 * inp512.geometry.pixel_size_m * 1e3
    t1 = time.perf_counter()
    render.render_snapshot(None, inputs=inp512, spp=1, seed=0)
    t_compile = time.perf_counter() - t1  # the first render of the scene at 512^2
    ref512 = render.render_snapshot(None, inputs=inp512, spp=16, seed=77, max_scattering_order=1).image
    mask512 = ref512 > 0.05 * ref512.max()
    print(f"512^2 speed goal: {int(mask512.sum())} spray pixels")
    goal = {}
    seeds512 = (1, 2, 3, 4)
    for name, cfg, sp in (("default", {}, [16, 64, 128]),
                          ("camera", CAMERA, [4, 16, 64]),
                          ("single", {"max_scattering_order": 1}, [4, 16, 64])):
        if args.quick:
            sp = sp[:2]
        c = _curve(inp512, name, cfg, sp, mask512, seeds512)
        t_1pc, spp_1pc, how = _t_to_1pct(c)
        goal[name] = {"curve": c, "seconds_to_1pct_render": t_1pc, "spp_at_1pct": spp_1pc, "how": how}
        for key, label in GOAL_DEFINITIONS[1:]:
            t, _, how_k = _t_to_1pct(c, key)
            goal[name][f"seconds_to_1pct_{label}"] = t
            goal[name][f"how_{label}"] = how_k
        print(f"512^2 {name}: 1 % noise per pixel after {t_1pc:.1f} s of rendering ({how}); "
              f"8x8 blocks {goal[name]['seconds_to_1pct_block8']:.1f} s, worst 5-mm bin "
              f"{goal[name]['seconds_to_1pct_bin5']:.1f} s ({goal[name]['how_bin5']}), total "
              f"{goal[name]['seconds_to_1pct_total']:.2f} s")
    overhead = t_prep512 + t_compile
    verdict = {label: {"seconds": goal["default"][f"seconds_to_1pct_{label}" if label != "pixel" else
                                                  "seconds_to_1pct_render"] + overhead}
               for _, label in GOAL_DEFINITIONS}
    for v in verdict.values():
        v["met"] = bool(v["seconds"] <= 30.0)
    out["speed_goal_512"] = {**goal, "spray_pixels": int(mask512.sum()), "prepare_seconds": t_prep512,
                             "compile_seconds": t_compile, "seeds": len(seeds512),
                             "verdict": verdict,
                             "ratio_default_over_single_time_to_1pct":
                                 goal["default"]["seconds_to_1pct_render"] / goal["single"]["seconds_to_1pct_render"],
                             "goal_seconds": 30.0, "goal_met": verdict["pixel"]["met"]}
    out["load_average_end"] = list(__import__("os").getloadavg())
    for label, v in verdict.items():
        print(f"512^2 default, 1 % {label}: {v['seconds']:.1f} s with preparation and compilation "
              f"(goal 30 s: {'met' if v['met'] else 'NOT met'})")
    RESULTS.mkdir(parents=True, exist_ok=True)
    img = render.render_snapshot(None, inputs=inp512, spp=64, seed=78).image
    png, white = render.tone_map(img)
    import matplotlib.image as mpimg

    mpimg.imsave(RESULTS / "bench_render_512.png", png, cmap="gray", vmin=0, vmax=255)
    out["speed_goal_512"]["png"] = "bench_render_512.png (default render, 64 spp, tone map: " + render.TONE_MAP + ")"
    (RESULTS / "bench_render.json").write_text(json.dumps(out, indent=2))
    _write_md(out)
    return out


def _write_md(out):
    e = out["efficiency"]
    g = out["speed_goal_512"]
    lines = ["# Render benchmark: noise against time of the render physics", "",
             f"Snapshot: {out['snapshot']} ({out['n_parcels']} parcels); machine: {out['machine']}, "
             f"{out['cpu_count']} CPUs, shared with other jobs (load average {out['load_average_start'][0]:.1f} "
             f"at the start, {out['load_average_end'][0]:.1f} at the end): compare ratios within this "
             "run, not absolute seconds. Generated by `validation/bench_render.py`"
             + (" --quick: two sample counts per physics, each noise from two seeds only (single, "
                "noisy estimates; study_ms_variance.py measures the spread over many passes)."
                if out.get("quick") else "."), "",
             f"## Noise against time at {e['resolution']} x {e['resolution']} (pinhole camera for all)", "",
             "default = every order, full Mie phase, the hybrid estimator (light tracing from the "
             "sheet plus the camera-side walk for the paths ending in forward chains; the "
             "`render` model); camera = the same physics by the camera-side walk alone (the previous "
             "default); single = "
             "single scattering (`render_ss`); deltaM10 = orders 1-8 on delta-M 10 deg optics (the "
             "earlier `render_ms` physics); nomis = every order, full phase, plain phase sampling; "
             "volpath = stock Mitsuba, every order, full phase.",
             "Noise = RMS per-pixel standard deviation over the spray pixels (two seeds) / mean there; "
             "total = noise of the spray's total; efficiency = 1 / (noise^2 x render seconds), seconds of "
             "the warm one of the two renders.", "",
             "| physics | spp | seconds | rel. noise | 8x8 blocks | total noise | efficiency |",
             "|---|---:|---:|---:|---:|---:|---:|"]
    for name, c in e["curves"].items():
        for r in c:
            lines.append(f"| {name} | {r['spp']} | {r['seconds']:.3f} | {100 * r['rel_noise']:.2f} % | "
                         f"{100 * r['block8_rel_noise']:.2f} % | "
                         f"{100 * r['total_rel_noise']:.2f} % | {r['efficiency']:.4g} |")
    lines += ["", "Median efficiency of `default` over the others: " + ", ".join(
        f"{k} {v:.3g}x" for k, v in e["ratio_default_over"].items() if k != "default") + "; "
              "for the noise of the spray total: " + ", ".join(
        f"{k} {v:.3g}x" for k, v in e["ratio_default_over_total"].items() if k != "default") + ".",
              "Means over the spray (W m^-2 sr^-1, last point): " + ", ".join(
        f"{k} {c[-1]['mean']:.4g}" for k, c in e["curves"].items()) + ".", "",
              "## Speed goal: 512 x 512 to <= 1 % relative noise in the spray in <= 30 s", "",
              f"The scene's own lens ({out.get('lens_512', 'thin')}); {g.get('seeds', 2)} seeds per "
              "point, standard deviations over the seeds. Noise in the spray, four definitions: per "
              f"pixel (RMS over the spray pixels), per 8 x 8-pixel block ({out['block8_mm_512']:.2f} mm), "
              "in the worst 5-mm "
              "axial bin of the spray pixels (bins with >= 1 % of the light; the unit of the issue's "
              "noise targets), of the spray total; and the spread of the measured tip penetration "
              "(`analyse_image`, the default threshold).", "",
              "| physics | spp | seconds | per pixel | 8x8 blocks | worst 5-mm bin | total | penetration |",
              "|---|---:|---:|---:|---:|---:|---:|---:|"]
    for name in ("default", "camera", "single"):
        for r in g[name]["curve"]:
            lines.append(f"| {name} | {r['spp']} | {r['seconds']:.3f} | {100 * r['rel_noise']:.2f} % | "
                         f"{100 * r['block8_rel_noise']:.2f} % | {100 * r['bin5_rel_noise']:.2f} % | "
                         f"{100 * r['total_rel_noise']:.2f} % | {100 * r['penetration_rel_noise']:.3f} % |")
    lines += ["", "Rendering seconds to 1 % (measured where a point reached it, else extrapolated as "
              "1/sqrt(t) from the last point):", "",
              "| physics | per pixel | per 8x8 block | per 5-mm bin | in total |", "|---|---:|---:|---:|---:|"]
    for name in ("default", "camera", "single"):
        x = g[name]
        lines.append(f"| {name} | {x['seconds_to_1pct_render']:.4g} | {x['seconds_to_1pct_block8']:.4g} | "
                     f"{x['seconds_to_1pct_bin5']:.4g} | {x['seconds_to_1pct_total']:.3g} |")
    d = g["default"]
    lines += ["", f"Overhead of the default: preparation (optics + voxels) {g['prepare_seconds']:.2f} s, "
              f"first render of the scene (kernel compilation; later snapshots of the scene reuse the "
              f"kernels) {g['compile_seconds']:.2f} s.", "",
              "| default, 1 % ... | seconds with the overhead | goal 30 s |", "|---|---:|---|"]
    names = {"pixel": "per pixel", "block8": "per 8x8 block", "bin5": "in the worst 5-mm bin",
             "total": "of the spray total"}
    for label, v in g["verdict"].items():
        lines.append(f"| {names[label]} ({d['how'] if label == 'pixel' else d['how_' + label]}) | "
                     f"{v['seconds']:.4g} | {'met' if v['met'] else 'NOT met'} |")
    lines += ["", f"Single scattering: 1 % per pixel after {g['single']['seconds_to_1pct_render']:.2f} s "
              f"({g['single']['how']}); the default needs {g['ratio_default_over_single_time_to_1pct']:.3g}x "
              "as long.", ""]
    (RESULTS / "bench_render.md").write_text("\n".join(lines))


if __name__ == "__main__":
    main()
