"""The field estimator's aimed directions: how the photon pass's noise and time move with
``aim`` (the probability of drawing a scattering's direction toward the camera, uniformly in
angle from the forward cone to ``aim_deg``, weight-corrected) and ``aim_deg``. The measurement
behind the defaults (aim 0.1, 60 deg).

Why it helps: orders >= 2 of the sample come mostly from flights 10-45 deg from the direction
toward the camera, where the band coefficients are largest and the phase function, from a
flight along the sheet, sends few photons (the split by bands below, at 1 ms without aiming:
each group of bands' share of the light and of the per-pixel variance, the others' band
coefficients set to zero).

Why only the first ``aim_orders`` scatterings: every unaimed draw multiplies the weight by up to
1 / (1 - aim), so over the hundreds of scatterings of an optically thick medium the weights
spread without bound. A uniform cube (16^3 voxels of 1 mm, albedo 0.999, HG g = 0.85, optical
depth 8 and 32 across) is the hard case, 8 seeds per setting.

The bundled sample at 0.25, 0.5 and 1 ms, orders >= 2 alone (``ms_field.field_image``), the
scene's 192 x 320 px, thin lens and voxels, two seeds of 2^21 photons per setting (the same
seeds for every setting): noise per pixel (``analysis.pixel_noise``), photon-pass seconds (the
faster seed), the photons a noise needs against aim 0 (noise ratio squared, at equal
photons), the time it needs (that times the photon-pass time ratio), and the two-seed mean's
total and worst 5-mm bin against aim 0 (the estimator is unbiased for any aim: these bound
its bias together with the seed-to-seed total).

    python validation/study_field_aim.py     -> results/field_aim.{md,json}
"""

from __future__ import annotations

import json
import math
import os
from pathlib import Path
from types import SimpleNamespace

import numpy as np
from scipy import ndimage

from mitsuspray import analysis, io, scene
from mitsuspray import engine as render
from mitsuspray.engine import ms_field
from mitsuspray.engine.camera import lens_half_angle_rad

from bench_field import bins

OUT = Path(__file__).parent / "results"
PHOTONS, SEEDS = 1 << 21, (0, 1)
#: (aim, aim_deg, aim_orders): none first (the others are against it), then the default and its
#: neighbours
CASES = ((0.0, 60.0, 8), (0.1, 60.0, 8), (0.05, 60.0, 8), (0.2, 60.0, 8), (0.1, 30.0, 8), (0.1, 45.0, 8),
         (0.1, 90.0, 8), (0.1, 60.0, 4), (0.1, 60.0, 16), (0.1, 60.0, 256))
#: groups of bands (deg from the direction toward the camera) of the split at 1 ms
BAND_GROUPS = ((10, 15), (15, 20), (20, 30), (30, 45), (45, 70), (70, 110), (110, 180))
CUBE_DEPTHS, CUBE_SEEDS, CUBE_PHOTONS = (8.0, 32.0), 8, 100_000
CUBE_CASES = ((0.0, 8), (0.1, 4), (0.1, 8), (0.1, 256))


def band_split(inputs, lens_tan):
    """Each band group's share of the orders >= 2 light and of the per-pixel variance (two
    seeds, aim 0; the other bands' coefficients zero; the shares of the variance need not add
    to 1: one photon's flights fall in several groups)."""
    orig = ms_field.last_scattering_bands
    keep = {"lo": 0.0, "hi": 999.0}

    def masked(*a, **k):
        occ, beta, sig_fwd = orig(*a, **k)
        mid = np.degrees(0.5 * (EDGES[:-1] + EDGES[1:]))
        return occ, np.where(((mid >= keep["lo"]) & (mid < keep["hi"]))[None, :], beta, 0.0), sig_fwd

    EDGES = ms_field.band_edges_rad(ms_field.FieldSettings().forward_cone_deg, ms_field.FieldSettings().band_deg)
    ms_field.last_scattering_bands = masked
    try:
        def run(lo, hi):
            keep["lo"], keep["hi"] = lo, hi
            return [ms_field.field_image(inputs, inputs.grid, 320, 192, lens_tan,
                                         ms_field.FieldSettings(photons=PHOTONS, seed=s, aim=0.0))[0] for s in SEEDS]
        full = run(0.0, 999.0)
        m = 0.5 * (full[0] + full[1])
        blur = ndimage.gaussian_filter(m, 2)
        spray = blur > 0.05 * blur.max()
        var_full = np.sum(((full[0] - full[1]) ** 2 / 2)[spray])
        out = {}
        for lo, hi in BAND_GROUPS:
            g = run(lo, hi)
            mg = 0.5 * (g[0] + g[1])
            out[f"{lo}-{hi}"] = {"light_share": float(mg[spray].sum() / m[spray].sum()),
                                 "variance_share": float(np.sum(((g[0] - g[1]) ** 2 / 2)[spray]) / var_full)}
            print(f"bands {lo}-{hi} deg: {out[f'{lo}-{hi}']}", flush=True)
        return out
    finally:
        ms_field.last_scattering_bands = orig


def _hg(g, M=2001):
    """A Henyey-Greenstein table (1/sr over 4 pi) as a stand-in optics table."""
    mu = np.linspace(-1, 1, M)
    return SimpleNamespace(mu=mu, phase=((1 - g * g) / (4 * np.pi * (1 + g * g - 2 * g * mu) ** 1.5))[None, :],
                           n_bins=1, truncation_deg=0.0)


def _cube_scene():
    """A 16 mm telecentric view of a 16 mm cube lit by a 4 mm Gaussian sheet."""
    sc = scene.scene_from_dict({
        "name": "cube", "sheet": {"thickness_mm": 4.0, "profile": "gaussian", "height_mm": 100.0},
        "camera": {"resolution": [16, 16], "field_of_view_mm": 16.0, "projection": "telecentric",
                   "distance_mm": 120.0, "injector_in_frame": [0.5, 0.5], "lens": "pinhole"},
        "integrator": {"max_scattering_order": 1, "estimator": "field"}})
    return sc, scene.place(sc, None, origin=[0, 0, 0], axis=[0, 0, 1], check=False)


def cube(depth):
    """The hard case: noise per pixel and the spread of the total over seeds per setting."""
    sc, geo = _cube_scene()
    sig_t = np.full((16, 16, 16), depth / 16e-3)  # 1 mm voxels
    inp = render.inputs_from_arrays(geo, sc, sig_t, np.stack([0.999 * sig_t]), [-8e-3] * 3, 1e-3, _hg(0.85))
    out = {}
    for aim, orders in CUBE_CASES:
        ims = np.array([ms_field.field_image(inp, None, 16, 16, 0.0, ms_field.FieldSettings(
            photons=CUBE_PHOTONS, seed=s, aim=aim, aim_orders=orders))[0] for s in range(CUBE_SEEDS)])
        tot = ims.sum(axis=(1, 2))
        m, sd = ims.mean(0), ims.std(0, ddof=1)
        lit = m > 0.05 * m.max()
        out[f"{aim:g}, {orders}"] = {"aim": aim, "aim_orders": orders,
                                    "noise_per_px": float(np.sqrt(np.mean((sd[lit] / m[lit]) ** 2))),
                                    "total_sd_per_run": float(tot.std(ddof=1) / tot.mean()),
                                    "total": float(tot.mean()),
                                    "total_se": float(tot.std(ddof=1) / np.sqrt(CUBE_SEEDS))}
        print(f"cube depth {depth:g}, aim {aim:g}, orders {orders}: {out[f'{aim:g}, {orders}']}", flush=True)
    return out


def main():
    load_start = os.getloadavg()
    spec = scene.default_scene()
    lens_tan = math.tan(lens_half_angle_rad(spec))
    rows = {}
    for t in (2.5e-4, 5e-4, 1e-3):
        inputs = render.prepare(io.read_snapshot(io.sample_case_path(), time=t), spec)
        px_mm = inputs.geometry.pixel_size_m * 1e3
        snap, ref = {}, None
        for aim, deg, orders in CASES:
            ims, secs = [], []
            for s in SEEDS:
                im, info = ms_field.field_image(inputs, inputs.grid, 320, 192, lens_tan,
                                                ms_field.FieldSettings(photons=PHOTONS, seed=s, aim=aim, aim_deg=deg,
                                                                       aim_orders=orders))
                ims.append(im)
                secs.append(info["seconds"]["photons"])
            m = 0.5 * (ims[0] + ims[1])
            r = {"aim": aim, "aim_deg": deg, "aim_orders": orders, "noise_per_px": analysis.pixel_noise(*ims),
                 "photon_seconds": min(secs), "seed_to_seed_total": float(ims[0].sum() / ims[1].sum() - 1)}
            if ref is None:
                ref, base = m, r
            r["photons_for_a_noise_vs_aim0"] = (r["noise_per_px"] / base["noise_per_px"]) ** 2
            r["time_for_a_noise_vs_aim0"] = (r["photons_for_a_noise_vs_aim0"] * r["photon_seconds"]
                                             / base["photon_seconds"])
            r["total_vs_aim0"] = float(m.sum() / ref.sum() - 1)
            r["worst_5mm_bin_vs_aim0"] = bins(m, ref, px_mm)[1]
            key = f"{aim:g} to {deg:g} deg, {orders} orders"
            snap[key] = r
            print(f"{t * 1e3:g} ms, aim {key}: {r}", flush=True)
        rows[f"{t * 1e3:g} ms"] = snap
        if t == 1e-3:
            split = band_split(inputs, lens_tan)
    cubes = {f"{d:g}": cube(d) for d in CUBE_DEPTHS}
    load = {"start": load_start, "end": os.getloadavg(), "cores": os.cpu_count()}
    OUT.mkdir(exist_ok=True)
    (OUT / "field_aim.json").write_text(json.dumps({"rows": rows, "band_split_1ms": split, "cube": cubes,
                                                    "photons": PHOTONS, "seeds": list(SEEDS),
                                                    "load_average": load}, indent=1))
    L = ["# The field estimator's directions aimed toward the camera", "",
         "`python validation/study_field_aim.py`: the bundled sample, orders >= 2 alone (ms_field.field_image), "
         f"192 x 320 px, the scene's thin lens and voxels, seeds {SEEDS} of {PHOTONS:.3g} photons for every "
         "setting. 'photons' and 'time': what a given noise per pixel needs against aim 0 (noise ratio squared; "
         "times the photon pass's time ratio, the faster seed of each; < 1 is better). Totals and bins: the two "
         "seeds' mean against aim 0's, to compare with the seed-to-seed total. Load average "
         f"{load['start'][0]:.1f} at the start, {load['end'][0]:.1f} at the end ({load['cores']} cores).", "",
         "| snapshot | aim (to deg) | noise per px | photon pass s | photons for a noise | time for a noise "
         "| total vs aim 0 | worst 5-mm bin vs aim 0 | seed to seed (total) |",
         "|---|---|---:|---:|---:|---:|---:|---:|---:|"]
    for snap, rs in rows.items():
        for key, r in rs.items():
            L.append(f"| {snap} | {key} | {100 * r['noise_per_px']:.2f} % | {r['photon_seconds']:.2f} | "
                     f"{r['photons_for_a_noise_vs_aim0']:.2f} | {r['time_for_a_noise_vs_aim0']:.2f} | "
                     f"{100 * r['total_vs_aim0']:+.2f} % | {100 * r['worst_5mm_bin_vs_aim0']:.2f} % | "
                     f"{100 * r['seed_to_seed_total']:+.2f} % |")
    L += ["", "Split by bands at 1 ms, aim 0 (each group alone; shares of the spray's orders >= 2 light and of "
          "its summed per-pixel variance):", "", "| bands (deg from the camera direction) | light | variance |",
          "|---|---:|---:|"]
    L += [f"| {k} | {100 * v['light_share']:.1f} % | {100 * v['variance_share']:.1f} % |" for k, v in split.items()]
    L += ["", f"The hard case: a uniform cube of 16^3 1-mm voxels, albedo 0.999, HG g = 0.85, {CUBE_SEEDS} seeds of "
          f"{CUBE_PHOTONS} photons per setting (a 16 mm telecentric view lit by a 4 mm Gaussian sheet, "
          "16 x 16 px):", "",
          "| optical depth across | aim, aimed orders | noise per px | total's sd per run | total (s.e.) |",
          "|---|---|---:|---:|---:|"]
    for d, cs in cubes.items():
        for k, v in cs.items():
            L.append(f"| {d} | {k} | {100 * v['noise_per_px']:.1f} % | {100 * v['total_sd_per_run']:.1f} % | "
                     f"{v['total']:.4g} ({v['total_se']:.2g}) |")
    (OUT / "field_aim.md").write_text("\n".join(L) + "\n")
    print("\n".join(L))


if __name__ == "__main__":
    main()
