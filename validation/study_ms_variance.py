"""Where the variance of the multiple-scattering render comes from.

Renders the default physics (every order, full Mie phase, thin lens) one sample per pixel per
pass, with the sheet integrator's ``diagnostics`` AOVs: order 1, order 2 through the phase
component and through the source-lobe component of the next-event mixture, orders 3-4, 5-16,
17+. For each channel: its share of the mean, its share of the per-sample variance (the sum of
per-pixel sample variances over the spray pixels), the share of that variance carried by the
largest 0.1 % of the samples (a heavy tail), and the same split by 5-mm axial bin (core vs tip).

Run:  PYTHONPATH=. python validation/study_ms_variance.py [--res COLS ROWS] [--passes N] [--spp N]
Writes ms_variance.json / .md into validation/results/.
"""

from __future__ import annotations

import argparse
import json
import math
import time
from pathlib import Path

import numpy as np

RESULTS = Path(__file__).resolve().parent / "results"
CHANNELS = ("o1", "o2_phase", "o2_lobe", "o3_4", "o5_16", "o17up")


def samples(inputs, res, passes, extra=None, seed0=1, spp=1):
    """(passes, rows, cols, channels) estimates of ``spp`` samples each and the render
    seconds."""
    from mitsuspray import engine as render
    from mitsuspray.engine.plugins import release_data

    sc = inputs.scene
    isp = sc.integrator
    half = render.lens_half_angle_rad(sc)
    cols, rows = res
    mi, msc, keys = render.mitsuba_scene(
        inputs, spp=spp, max_scattering_order=isp.max_scattering_order, resolution=(rows, cols),
        roulette_order=isp.roulette_order, sheet_lobe_fraction=isp.sheet_lobe_fraction,
        walk_lobe_fraction=0.4 * isp.sheet_lobe_fraction, lens_tan_half_angle=math.tan(half),
        integrator_extra={"diagnostics": True, **(extra or {})})
    out = []
    mi.render(msc, seed=10**6, spp=spp)  # compile
    # CPU seconds of this process (all its threads): the machine is shared, wall time is not
    # a fair measure of cost between variants run at different loads
    t0 = time.process_time()
    for i in range(passes):
        out.append(np.array(mi.render(msc, seed=seed0 + i, spp=spp), dtype=np.float64))
    sec = time.process_time() - t0
    for k in keys:
        release_data(k)
    return np.stack(out), sec


def analyse(S, axial_mm, spp=1):
    """Mean / variance shares per channel, tail share, per 5-mm bin (pass estimates of
    ``spp`` samples: variances scaled to one sample)."""
    tot = S[..., 0]
    ch = S[..., 1:]
    mean_img = tot.mean(axis=0)
    spray = mean_img > 0.02 * np.percentile(mean_img, 99.5)
    res = {"n_spray_px": int(spray.sum()), "channels": {}}
    var_tot = tot.var(axis=0)[spray].sum()
    res["total_rel_sample_sd"] = float(math.sqrt(spp * var_tot / spray.sum()) / mean_img[spray].mean())
    for j, name in enumerate(CHANNELS):
        c = ch[..., j]
        v = c.var(axis=0)
        x = c[:, spray].ravel()
        thr = np.quantile(x, 0.999)
        dev = (x - x.mean()) ** 2
        tail = float(dev[x > thr].sum() / max(dev.sum(), 1e-300))
        res["channels"][name] = {
            "mean_share": float(c.mean(axis=0)[spray].sum() / mean_img[spray].sum()),
            "var_share": float(v[spray].sum() / var_tot),
            "top0.1pct_var_share": tail,
            "max_over_mean": float(x.max() / max(x.mean(), 1e-300))}
    # per 5-mm axial bin: relative standard error of the bin total per sample
    idx = np.floor(axial_mm / 5.0).astype(int)
    bins = []
    prof = tot.sum(axis=2)  # (passes, rows)
    for b in np.unique(idx[idx >= 0]):
        rsel = idx == b
        bt = prof[:, rsel].sum(axis=1)
        if bt.mean() <= 0.01 * prof.sum(axis=1).mean():
            continue
        row = {"bin_mm": [5 * int(b), 5 * int(b) + 5], "light_share": float(bt.mean() / prof.sum(axis=1).mean()),
               "rel_sd_1spp": float(math.sqrt(spp) * bt.std() / bt.mean())}
        for j, name in enumerate(CHANNELS):
            cb = ch[..., j].sum(axis=2)[:, rsel].sum(axis=1)
            row[name] = {"mean_share": float(cb.mean() / bt.mean()), "var_share": float(cb.var() / bt.var())}
        bins.append(row)
    res["bins"] = bins
    T = tot.sum(axis=(1, 2))
    res["total_rel_sd_1spp"] = float(math.sqrt(spp) * T.std() / T.mean())
    # worst bin's relative standard error at the scene's spp
    res["worst_bin_rel_sd_1spp"] = max(b["rel_sd_1spp"] for b in bins)
    return res


def cases(which):
    from mitsuspray import engine as render
    from mitsuspray import scene as S
    from mitsuspray.io import read_case, sample_case_path
    from mitsuspray.synthetic import synthetic_spray

    base = S.default_scene()
    out = []
    if "sample" in which:
        case = read_case(sample_case_path())
        t = min(case.times, key=lambda v: abs(v - 1e-3))
        out.append(("sample 1 ms", render.prepare(case.snapshot(t), base)))
    if "dense" in which:
        cl = synthetic_spray(20000, penetration_m=0.05, liquid_mass_kg=3.9e-6, seed=1)
        out.append(("dense synthetic", render.prepare(cl, base)))
    return out


#: The estimators compared: the default and the earlier default (the walk's source-lobe
#: mixture at every vertex, lit by the sheet or not).
CONFIGS = {"default": {}, "previous": {"walk_lobe_lit_only": False}}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--res", type=int, nargs=2, default=(96, 160), metavar=("COLS", "ROWS"))
    ap.add_argument("--passes", type=int, default=32)
    ap.add_argument("--spp", type=int, default=8, help="samples per pixel of each pass")
    ap.add_argument("--only", default="sample,dense")
    ap.add_argument("--configs", default="default,previous")
    ap.add_argument("--extra", default=None, help="JSON: integrator properties of one extra config")
    ap.add_argument("--out", default=str(RESULTS))
    args = ap.parse_args(argv)
    configs = {k: CONFIGS[k] for k in args.configs.split(",") if k}
    if args.extra:
        configs["extra"] = json.loads(args.extra)
    res = {"resolution": list(args.res), "passes": args.passes, "spp_per_pass": args.spp,
           "configs": configs, "cases": []}
    for label, inp in cases(args.only.split(",")):
        g = inp.geometry
        cols, rows = args.res
        px_m = g.pixel_size_m * g.image_shape[1] / cols
        inj_row = g.injector_px[0] * rows / g.image_shape[0]
        axial_mm = ((np.arange(rows) + 0.5) - inj_row) * px_m * 1e3
        for cname, extra in configs.items():
            S, sec = samples(inp, args.res, args.passes, extra, spp=args.spp)
            r = {"label": label, "config": cname, "seconds_per_sample_pass": sec / args.passes / args.spp,
                 **analyse(S, axial_mm, args.spp)}
            # efficiency: 1 / (variance of one sample x its CPU time), pixel / total / worst bin
            t1 = r["seconds_per_sample_pass"]
            r["efficiency_pixel"] = 1.0 / (r["total_rel_sample_sd"] ** 2 * t1)
            r["efficiency_total"] = 1.0 / (r["total_rel_sd_1spp"] ** 2 * t1)
            r["efficiency_worst_bin"] = 1.0 / (r["worst_bin_rel_sd_1spp"] ** 2 * t1)
            res["cases"].append(r)
            print(label, cname, f"t1 {t1:.3g} pix {r['total_rel_sample_sd']:.3f} "
                  f"tot {r['total_rel_sd_1spp']:.4f} bin {r['worst_bin_rel_sd_1spp']:.3f} | " + " ".join(
                      f"{n}:{c['mean_share']:.2f}/{c['var_share']:.2f}/{c['top0.1pct_var_share']:.2f}"
                      for n, c in r["channels"].items()), flush=True)
    out = Path(args.out)
    if args.extra is None:
        (out / "ms_variance.json").write_text(json.dumps(res, indent=2))
        _write_md(res, out / "ms_variance.md")
    return res


def _write_md(res, path):
    cols, rows = res["resolution"]
    L = ["# Where the variance of the multiple-scattering render comes from "
         "(validation/study_ms_variance.py)", "",
         f"{cols}x{rows} px, thin lens f/2.8 (the default render), {res['passes']} passes of "
         f"{res['spp_per_pass']} spp (multijitter within a pass); standard deviations are per "
         "sample (pass spread x sqrt(spp per pass)), relative to the mean; seconds are CPU "
         "seconds of the process per 1-spp pass (the machine is shared: wall time is not "
         "comparable between runs). At N spp the relative standard error is sd / sqrt(N) "
         "(two seeds differ by sqrt(2) times that).", "",
         "Estimators: " + "; ".join(f"{k} = {v or 'the render default'}" for k, v in res["configs"].items())
         + ".", "",
         "| snapshot | estimator | CPU s / spp | sd per pixel | sd of total | sd of worst 5-mm bin "
         "| se at 256 spp: total, worst bin | efficiency pixel / total / bin |",
         "|---|---|---:|---:|---:|---:|---:|---:|"]
    for r in res["cases"]:
        L.append(f"| {r['label']} | {r['config']} | {r['seconds_per_sample_pass']:.3g} | "
                 f"{r['total_rel_sample_sd']:.3f} | {r['total_rel_sd_1spp']:.4f} | "
                 f"{r['worst_bin_rel_sd_1spp']:.3f} | {100 * r['total_rel_sd_1spp'] / 16:.2f} %, "
                 f"{100 * r['worst_bin_rel_sd_1spp'] / 16:.2f} % | {r['efficiency_pixel']:.3g} / "
                 f"{r['efficiency_total']:.3g} / {r['efficiency_worst_bin']:.3g} |")
    L += ["", "## Shares by order and next-event component (per-pixel sample variance over the spray)", "",
          "mean / variance / share of that variance in the largest 0.1 % of the one-pass "
          "estimates (a heavy tail: fireflies).", "",
          "| snapshot | estimator | " + " | ".join(CHANNELS) + " |", "|---|---|" + "---:|" * len(CHANNELS)]
    for r in res["cases"]:
        L.append(f"| {r['label']} | {r['config']} | " + " | ".join(
            f"{c['mean_share']:.2f} / {c['var_share']:.2f} / {c['top0.1pct_var_share']:.2f}"
            for c in (r["channels"][n] for n in CHANNELS)) + " |")
    L += ["", "## Per 5-mm axial bin (default estimator): light share, sd per sample, variance "
          "share of each channel", ""]
    for r in res["cases"]:
        if r["config"] != "default":
            continue
        L += [f"### {r['label']}", "", "| bin (mm) | light | sd | " + " | ".join(CHANNELS) + " |",
              "|---|---:|---:|" + "---:|" * len(CHANNELS)]
        for b in r["bins"]:
            L.append(f"| {b['bin_mm'][0]}-{b['bin_mm'][1]} | {b['light_share']:.3f} | {b['rel_sd_1spp']:.3f} | "
                     + " | ".join(f"{b[n]['var_share']:.2f}" for n in CHANNELS) + " |")
        L.append("")
    path.write_text("\n".join(L) + "\n")


if __name__ == "__main__":
    main()
