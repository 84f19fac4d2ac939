"""Where the default render's per-pixel noise sits: by brightness over the spray, and single
scattering against orders >= 2. The measurement behind keeping the photon pass analog (no
splitting toward dim regions) and the single scattering at 256 spp.

The bundled 1 ms snapshot at the scene's 192 x 320, 2^22 photons and 256 spp, two seeds; each
seed rendered once in full and once as single scattering alone (same seed and samples, so the
difference is the orders >= 2). Relative noise ``(a - b) / (sqrt 2 m)`` per pixel over the
spray (the pixels of :func:`mitsuspray.analysis.pixel_noise`), in bands of the blurred mean's
fraction of its maximum, and each band's share of the mean square.

    python validation/study_field_noise_split.py     -> results/field_noise_split.{md,json}
"""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np
from scipy import ndimage

from mitsuspray import analysis, io, scene
from mitsuspray import engine as render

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
    res = {"noise_per_px": analysis.pixel_noise(*full),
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
    (OUT / "field_noise_split.md").write_text("\n".join(L) + "\n")
    print("\n".join(L))


if __name__ == "__main__":
    main()
