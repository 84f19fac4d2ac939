"""The last-scattering bands from Mie tables against exact Mie per distinct diameter, in the image.

Beyond ``ms_field.MAX_EXACT_BAND_DIAMETERS`` distinct diameters the per-droplet band
coefficients come from a table of that many sizes uniform in size parameter (each droplet
interpolated between two), which misses Mie ripples between table sizes: per voxel and band
the table is off by up to tens of per cent where one droplet dominates a voxel. This measures
what that does to the image: a synthetic spray of 2e4 parcels (all diameters distinct,
1-72 um) rendered twice on the same inputs and seed (the same photon paths: the bands weight
the recording only), with the table and with exact Mie for every diameter.

    python validation/check_band_table.py     -> results/band_table.{md,json}
"""

from __future__ import annotations

import json
import time
from pathlib import Path

import numpy as np
from scipy import ndimage

from mitsuspray import scene, synthetic
from mitsuspray import engine as render
from mitsuspray.engine import ms_field

from check_per_size_blocks import blocks

OUT = Path(__file__).parent / "results"
N_PARCELS = 20_000


def main():
    cloud = synthetic.synthetic_spray(N_PARCELS, seed=3)
    spec = scene.default_scene()
    inp = render.prepare(cloud, spec)
    limit = ms_field.MAX_EXACT_BAND_DIAMETERS
    images, secs = {}, {}
    try:
        for key, lim in (("table", limit), ("exact", 10 * N_PARCELS)):
            ms_field.MAX_EXACT_BAND_DIAMETERS = lim
            t0 = time.perf_counter()
            r = render.render_snapshot(cloud, spec, inputs=inp, spp=64, seed=1, light_photons=1 << 22)
            secs[key] = {"render": time.perf_counter() - t0,
                         "bands": r.metadata["integrator"]["field"]["seconds"].get("bands")}
            images[key] = r.image
    finally:
        ms_field.MAX_EXACT_BAND_DIAMETERS = limit
    a, b = images["table"], images["exact"]
    blur = ndimage.gaussian_filter(b, 2.0)
    spray = (blur > 0.05 * blur.max()) & (b > 0)
    d = a[spray] / b[spray] - 1
    A, B = blocks(a), blocks(b)
    s = B > 0.05 * B.max()
    db = A[s] / B[s] - 1
    res = {"n_parcels": N_PARCELS, "distinct_diameters": int(np.unique(cloud.diameter).size),
           "table_sizes": limit, "total": float(a.sum() / b.sum() - 1),
           "rms_per_px": float(np.sqrt(np.mean(d ** 2))), "worst_px": float(d[np.argmax(np.abs(d))]),
           "rms_block": float(np.sqrt(np.mean(db ** 2))), "worst_block": float(db[np.argmax(np.abs(db))]),
           "seconds": secs}
    OUT.mkdir(exist_ok=True)
    (OUT / "band_table.json").write_text(json.dumps(res, indent=1))
    L = ["# Last-scattering bands: Mie tables against exact Mie, in the image", "",
         f"`python validation/check_band_table.py`: a synthetic spray of {N_PARCELS} parcels "
         f"({res['distinct_diameters']} distinct diameters), the default scene (192 x 320 px), 2^22 photons, "
         f"64 spp, the same inputs and seed; bands from the {limit}-size table against exact Mie per diameter "
         "(table / exact - 1).", "",
         "| total | RMS per pixel | worst pixel | RMS per 2.1-mm block | worst block | bands s, table / exact |",
         "|---:|---:|---:|---:|---:|---:|",
         f"| {100 * res['total']:+.3f} % | {100 * res['rms_per_px']:.2f} % | {100 * res['worst_px']:+.1f} % | "
         f"{100 * res['rms_block']:.2f} % | {100 * res['worst_block']:+.2f} % | "
         f"{secs['table']['bands']:.1f} / {secs['exact']['bands']:.1f} |"]
    (OUT / "band_table.md").write_text("\n".join(L) + "\n")
    print("\n".join(L))


if __name__ == "__main__":
    main()
