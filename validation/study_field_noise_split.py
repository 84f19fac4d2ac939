"""Where the default render's per-pixel noise sits: by brightness over the spray, single
scattering against orders >= 2, and orders 2 and 3 against the rest. The measurement behind
keeping the photon pass analog (no splitting toward dim regions), the single scattering at 256
spp, and not stratifying the photons' first scattering (order 2 carries a small part of the
noise).

The bundled 1 ms snapshot at the scene's 192 x 320, 2^22 photons and 256 spp, two seeds; each
seed rendered once in full and once as single scattering alone (same seed and samples, so the
difference is the orders >= 2). Relative noise ``(a - b) / (sqrt 2 m)`` per pixel over the
spray (the pixels of :func:`mitsuspray.analysis.pixel_noise`), in bands of the blurred mean's
fraction of its maximum, and each band's share of the mean square.

    python validation/study_field_noise_split.py     -> results/field_noise_split.{md,json}

Measured before the field's aimed directions existed: it runs the photon pass with ``aim=0.0``
so that it reproduces its results file.
"""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np
from scipy import ndimage

import math

from mitsuspray import analysis, io, scene
from mitsuspray import engine as render
from mitsuspray.engine import ms_field
from mitsuspray.engine.camera import lens_half_angle_rad

OUT = Path(__file__).parent / "results"
PHOTONS, SPP, SEEDS = 1 << 22, 256, (0, 1)
BANDS = (0.05, 0.1, 0.2, 0.4, 0.7, 1.0 + 1e-9)


def main():
    load_start = os.getloadavg()
    cloud = io.read_snapshot(io.sample_case_path(), time=1e-3)
    spec = scene.default_scene()
    full, single = [], []
    for s in SEEDS:
        full.append(render.render_snapshot(cloud, spec, seed=s, spp=SPP, light_photons=PHOTONS).image)
        single.append(render.render_snapshot(cloud, spec, seed=s, spp=SPP, max_scattering_order=1).image)
    m = 0.5 * (full[0] + full[1])
    blur = ndimage.gaussian_filter(m, 2.0)
    spray = (blur > 0.05 * blur.max()) & (m > 0)
    frac = blur / blur.max()

    def rel(a, b):
        return ((a - b) / (np.sqrt(2.0) * np.where(m > 0, m, 1.0)))[spray]

    r_full = rel(*full)
    r_single = rel(*single)
    r_multi = rel(full[0] - single[0], full[1] - single[1])
    f = frac[spray]
    bands = []
    for lo, hi in zip(BANDS[:-1], BANDS[1:]):
        sel = (f >= lo) & (f < hi)
        bands.append({"from": lo, "to": min(hi, 1.0), "pixels": int(sel.sum()),
                      "noise_per_px": float(np.sqrt(np.mean(r_full[sel] ** 2))),
                      "share_of_mean_square": float(np.sum(r_full[sel] ** 2) / np.sum(r_full ** 2))})
    inputs = render.prepare(cloud, spec)
    lens_tan = math.tan(lens_half_angle_rad(spec))
    cut = {o: [ms_field.field_image(inputs, inputs.grid, m.shape[0], m.shape[1], lens_tan,
                                    ms_field.FieldSettings(photons=PHOTONS, seed=s, max_order=o, aim=0.0))[0]
                     for s in SEEDS]
           for o in (2, 3, 256)}
    mf = 0.5 * (cut[256][0] + cut[256][1])
    sel = spray & (mf > 0)

    def part(a, b):  # noise of a (one render) relative to the uncut field's mean, RMS over the spray
        return float(np.sqrt(np.mean((((a - b) / np.sqrt(2.0)) / mf[sel]) ** 2)))

    orders = []
    for o in (2, 3):
        a, b = cut[o][0][sel], cut[o][1][sel]
        orders.append({"orders": f"2..{o}", "share_of_light": float((a + b).sum() / (2 * mf[sel].sum())),
                       "noise_per_px": part(a, b)})
        a2, b2 = cut[256][0][sel] - a, cut[256][1][sel] - b
        orders.append({"orders": f"{o + 1}..", "share_of_light": float((a2 + b2).sum() / (2 * mf[sel].sum())),
                       "noise_per_px": part(a2, b2)})
    orders.append({"orders": "2..", "share_of_light": 1.0, "noise_per_px": part(cut[256][0][sel], cut[256][1][sel])})
    res = {"noise_per_px": analysis.pixel_noise(*full), "orders": orders,
           "single_part_per_px": float(np.sqrt(np.mean(r_single ** 2))),
           "multiple_part_per_px": float(np.sqrt(np.mean(r_multi ** 2))),
           "single_share_of_light": float(sum(x[spray].sum() for x in single) / sum(x[spray].sum() for x in full)),
           "bands": bands, "photons": PHOTONS, "spp": SPP,
           "load_average": {"start": load_start, "end": os.getloadavg()}}
    OUT.mkdir(exist_ok=True)
    (OUT / "field_noise_split.json").write_text(json.dumps(res, indent=1))
    L = ["# Where the default render's per-pixel noise sits", "",
         "`python validation/study_field_noise_split.py`: the bundled 1 ms snapshot, 192 x 320 px, the scene's lens "
         f"and voxels, {PHOTONS:.3g} photons and {SPP} spp, seeds {SEEDS}. Relative noise of one render over the "
         "spray (analysis.pixel_noise's pixels), in bands of the blurred mean's fraction of its maximum.", "",
         f"Noise per pixel {100 * res['noise_per_px']:.2f} %: single scattering's part "
         f"{100 * res['single_part_per_px']:.2f} %, orders >= 2 {100 * res['multiple_part_per_px']:.2f} % (single "
         f"scattering is {100 * res['single_share_of_light']:.1f} % of the light).", "",
         "| brightness (of the maximum) | pixels | noise per px | share of the mean square |", "|---|---:|---:|---:|"]
    for b in bands:
        L.append(f"| {b['from']:.2f}-{b['to']:.2f} | {b['pixels']} | {100 * b['noise_per_px']:.2f} % | "
                 f"{100 * b['share_of_mean_square']:.1f} % |")
    L += ["", "Orders >= 2 alone (field_image, same photons with paths cut after 2 or 3 scatterings), noise of one "
          "render relative to the uncut field's mean:", "", "| orders | share of orders >= 2 light | noise per px |",
          "|---|---:|---:|"]
    L += [f"| {o['orders']} | {100 * o['share_of_light']:.1f} % | {100 * o['noise_per_px']:.2f} % |" for o in orders]
    (OUT / "field_noise_split.md").write_text("\n".join(L) + "\n")
    print("\n".join(L))


if __name__ == "__main__":
    main()
