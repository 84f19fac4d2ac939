"""DBI image noise and bias at camera resolution: the bundled 1 ms snapshot under the bundled
DBI scene (`scenes/dbi_isooctane_460nm.toml`) at 512 x 512 pixels of 0.1125 mm (its 57.6-mm
field of view), per estimator and paths per pixel.

Noise: RMS over the spray (2-px-blurred tau above 0.1) of one render's relative per-pixel
noise in tau (two seeds). Bias: the mean of two renders against a long plain Monte Carlo run
(2 x 512 paths), in absorbance 1 - I/I0 (linear in the paths, so unbiased to compare): total,
8 x 8-pixel blocks and 5-mm axial bins, and the ECN liquid length. Rows "independent" use
Mitsuba's independent sampler (the DBI render before it became stratified).

    python validation/bench_dbi_noise.py     -> results/dbi_noise.{md,json}
"""

from __future__ import annotations

import json
import os
import time
from pathlib import Path

import numpy as np
from scipy.ndimage import gaussian_filter

from mitsuspray import io, scene
from mitsuspray import engine as render
from mitsuspray.engine import camera, dbi

OUT = Path(__file__).parent / "results"
ROOT = Path(__file__).resolve().parents[1]


def _render(cloud, inp, estimator, spp, seed):
    sc = scene.with_overrides(inp.scene, {"backlight.estimator": estimator})
    i2 = render.prepare(cloud, sc, optics=inp.optics)
    t = time.perf_counter()
    r = dbi.render_dbi(cloud, inputs=i2, spp=spp, seed=seed, cfd_plv=False)
    return r, time.perf_counter() - t


def _blocks(x, n=8):
    r, c = x.shape
    return x[:r // n * n, :c // n * n].reshape(r // n, n, c // n, n).sum(axis=(1, 3))


def main():
    load0 = os.getloadavg()
    spec = scene.load_scene(ROOT / "scenes" / "dbi_isooctane_460nm.toml",
                            overrides={"camera.resolution": [512, 512]})
    cloud = io.read_snapshot(io.sample_case_path(), time=1e-3)
    inp = render.prepare(cloud, spec)
    _render(cloud, inp, "residual", 4, 0)  # compile the kernels
    refs = [_render(cloud, inp, "monte_carlo", 512, s)[0] for s in (90, 91)]
    T_ref = 0.5 * (refs[0].transmission + refs[1].transmission)
    tau_ref = -np.log(np.clip(T_ref, 1e-4, None))
    mask = gaussian_filter(tau_ref, 2) > 0.1
    A_ref = 1 - T_ref
    bk = _blocks(A_ref * mask)
    ok = _blocks(mask.astype(float)) >= 32
    px_mm = float(inp.geometry.pixel_size_m * 1e3)
    nb = int(round(5.0 / px_mm))

    def bins(A):
        a = (A * mask).sum(axis=1)
        k = len(a) // nb
        return a[:k * nb].reshape(k, nb).sum(1)

    b_ref = bins(A_ref)
    strong = b_ref > 0.05 * b_ref.max()
    ref_seed_blocks = _blocks((refs[0].transmission - refs[1].transmission) * mask)[ok] / bk[ok] / 2
    ll_ref = dbi.liquid_length(refs[0].tau / refs[0].plv_coefficient_per_mm, inp.geometry)
    rows = []
    orig = camera.sensor_dict
    cases = [("residual", "multijitter", 16), ("residual", "multijitter", 32),
             ("residual", "multijitter", 64), ("residual", "multijitter", 128),
             ("monte_carlo", "multijitter", 32), ("monte_carlo", "multijitter", 128),
             ("monte_carlo", "independent", 32), ("monte_carlo", "independent", 128)]
    try:
        for est, sampler, spp in cases:
            dbi.sensor_dict = (lambda mi, i, n, r, c, s="multijitter", st=sampler:
                               orig(mi, i, n, r, c, st))
            (a, ta), (b, tb) = (_render(cloud, inp, est, spp, s) for s in (0, 1))
            m = 0.5 * (a.tau + b.tau)
            noise = float(np.sqrt(np.mean(((a.tau - b.tau)[mask] / m[mask]) ** 2) / 2))
            A = 1 - 0.5 * (a.transmission + b.transmission)
            dblk = _blocks(A * mask)[ok] / bk[ok] - 1
            dbin = bins(A)[strong] / b_ref[strong] - 1
            ll = dbi.liquid_length(m / a.plv_coefficient_per_mm, inp.geometry)
            rows.append({"estimator": est, "sampler": sampler, "spp": spp,
                         "spp_used": a.metadata["spp_used"], "noise_tau_per_px": noise,
                         "seconds": 0.5 * (ta + tb),
                         "seconds_paths": 0.5 * (a.metadata["seconds_render"] + b.metadata["seconds_render"]),
                         "total_absorbance_dev": float((A * mask).sum() / (A_ref * mask).sum() - 1),
                         "blocks_rms_dev": float(np.sqrt(np.mean(dblk ** 2))),
                         "blocks_worst_dev": float(np.abs(dblk).max()),
                         "bins_worst_dev": float(np.abs(dbin).max()),
                         "liquid_length_dev_mm": {k: 1e3 * (ll[k] - ll_ref[k]) for k in ll}})
            print(rows[-1], flush=True)
    finally:
        dbi.sensor_dict = orig
    tc = 1 - np.exp(-refs[0].tau_corrected)
    corr = {"total_absorbance_dev": float((tc * mask).sum() / (A_ref * mask).sum() - 1),
            "bins_worst_dev": float(np.abs(bins(tc)[strong] / b_ref[strong] - 1).max())}
    out = {"resolution": [512, 512], "pixel_mm": px_mm, "voxel_mm": float(np.mean(inp.medium.voxel)),
           "spray_pixels": int(mask.sum()), "reference": "monte_carlo, multijitter, 2 x 512 spp",
           "reference_seed_blocks_rms": float(np.sqrt(np.mean(ref_seed_blocks ** 2))),
           "corrected_beer_lambert_alone": corr, "rows": rows,
           "load_average_start": load0, "load_average_end": os.getloadavg()}
    OUT.mkdir(exist_ok=True)
    (OUT / "dbi_noise.json").write_text(json.dumps(out, indent=1))
    lines = ["# DBI image noise and bias at 512 x 512", "",
             "`python validation/bench_dbi_noise.py`: the bundled 1 ms snapshot, the bundled DBI scene "
             f"at 512 x 512 px of {px_mm:.4g} mm (voxels {out['voxel_mm']:.3g} mm), {out['spray_pixels']} "
             "spray pixels (2-px-blurred tau > 0.1). Noise: one render's RMS relative per-pixel noise in "
             "tau (two seeds). Bias: the two renders' mean against plain Monte Carlo at 2 x 512 paths "
             "(stratified), in absorbance 1 - I/I0 over the spray: total, 8 x 8-px blocks, 5-mm axial "
             "bins (> 5 % of the largest), ECN liquid length (0.2e-3 / 2e-3 mm^3/mm^2). Seconds: one "
             "render, warm, this 2-core machine shared with other jobs (load average "
             f"{load0[0]:.1f} at the start, {out['load_average_end'][0]:.1f} at the end).", "",
             "| estimator | sampler | paths/px | noise in tau per px | s per render (paths) | total | "
             "8x8 blocks rms / worst | worst 5-mm bin | liquid length (mm) |",
             "|---|---|---:|---:|---:|---:|---:|---:|---:|"]
    for r in rows:
        ll = r["liquid_length_dev_mm"]
        lls = " / ".join(f"{v:+.2f}" for v in ll.values())
        lines.append(f"| {r['estimator']} | {r['sampler']} | {r['spp_used']} | {100 * r['noise_tau_per_px']:.2f} % | "
                     f"{r['seconds']:.1f} ({r['seconds_paths']:.1f}) | {100 * r['total_absorbance_dev']:+.2f} % | "
                     f"{100 * r['blocks_rms_dev']:.2f} / {100 * r['blocks_worst_dev']:.2f} % | "
                     f"{100 * r['bins_worst_dev']:.2f} % | {lls} |")
    ref_blk = 100 * out["reference_seed_blocks_rms"]
    lines += ["", f"The reference's own 8x8-block noise (its two seeds): {ref_blk:.2f} % "
              "rms. The deterministic corrected Beer-Lambert image alone (the residual estimator without "
              f"its Monte Carlo part): total {100 * corr['total_absorbance_dev']:+.2f} %, worst 5-mm bin "
              f"{100 * corr['bins_worst_dev']:.2f} %.", ""]
    (OUT / "dbi_noise.md").write_text("\n".join(lines))


if __name__ == "__main__":
    main()
