"""How the DBI collection angle changes tau and the ECN liquid length of the bundled sample,
and how far the simple Beer-Lambert / PLV conversion is from the rendered tau.

Scene: ``scenes/dbi_isooctane_460nm.toml`` (bundled isooctane sample at 1 ms, 460 nm) with
``[optics] n_mu = 2000001`` so the narrowest cone (f/16, 0.18 deg: 1 - cos = 4.9e-6) spans
~5 phase-table cells. One voxel grid and optics table for all cases (one ``prepare``).

Sweeps
------
A. Lambertian diffuser, f/2.8 lens (half-angle 1.03 deg): the diffuser's emission cone
   limited to 1.5, 2, 4 deg and unlimited (its 150 mm / 500 mm geometry: 8.5 deg).
B. Diffuser whose light goes only into the lens cone (field-lens set-up,
   ``emission_half_angle_deg = "lens"``): f/2.8 ... f/16 of a 50 mm lens 500 mm from the
   spray -> collection half-angle 1.03 ... 0.18 deg.
C. Lambertian 8.5 deg diffuser with f/16 instead of f/2.8 (the f-number alone).

For each: mean tau over the pixels with Beer-Lambert tau > 0.01 (render, Beer-Lambert with full
C_ext, cone-corrected Beer-Lambert), the PLV conversion coefficient, and the liquid length at
0.2e-3 and 2e-3 mm^3/mm^2 from the rendered tau (corrected coefficient and the naive full
C_ext one), from the corrected Beer-Lambert tau, and from the raw-CFD PLV.

Run: ``.venv/bin/python validation/study_dbi_collection.py`` (~2 min on 2 cores); writes
``validation/results/dbi_collection/``.
"""

from __future__ import annotations

import json
import math
import sys
import time
import warnings
from pathlib import Path

import numpy as np

from mitsuspray.engine import dbi
from mitsuspray.models.dbi import dbi_figure
from mitsuspray import engine as render
from mitsuspray.io import sample_snapshot
from mitsuspray.scene import load_scene, scenes_dir

OUT = Path(__file__).resolve().parent / "results" / "dbi_collection"
SPP = 64


def main(spp: int = SPP) -> dict:
    OUT.mkdir(parents=True, exist_ok=True)
    cloud = sample_snapshot()
    path = scenes_dir() / "dbi_isooctane_460nm.toml"
    base = {"optics.n_mu": 2000001}
    scene0 = load_scene(path, base)
    inp0 = render.prepare(cloud, scene0)
    cases = []
    for em in (1.5, 2.0, 4.0, 90.0):
        cases.append(("A", f"Lambertian, emission {em:g} deg, f/2.8",
                      {"backlight.emission_half_angle_deg": em}))
    for n in (2.8, 4.0, 5.6, 8.0, 11.0, 16.0):
        cases.append(("B", f"into lens cone only, f/{n:g}",
                      {"camera.aperture_diameter_mm": 50.0 / n,
                       "backlight.emission_half_angle_deg": "lens"}))
    cases.append(("C", "Lambertian 8.5 deg, f/16", {"camera.aperture_diameter_mm": 50.0 / 16}))
    rows = []
    fig_done = False
    for sweep, label, ov in cases:
        sc = load_scene(path, {**base, **ov})
        inp = render.RenderInputs(**{**inp0.__dict__, "scene": sc})  # same voxels and optics
        t0 = time.perf_counter()
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            res = dbi.render_dbi(cloud, inputs=inp, spp=spp, seed=0)
        sec = time.perf_counter() - t0
        m = dbi.dbi_metrics(res)
        m.update({"sweep": sweep, "label": label, "overrides": ov, "seconds": sec})
        rows.append(m)
        print(f"{label:40s} theta_c {m['collection_half_angle_deg']:.3g} deg  tau "
              f"{m['mean_tau_render']:.4f} BL {m['mean_tau_beer_lambert']:.4f} corr "
              f"{m['mean_tau_corrected']:.4f}  LL {m['liquid_length_mm']['dbi_render']}",
              flush=True)
        if not fig_done and sweep == "A" and ov["backlight.emission_half_angle_deg"] == 90.0:
            dbi_figure(res, OUT / "dbi_sample_8p5deg.png")
            fig_done = True
    out = {"scene": str(path), "snapshot": str(cloud.source), "time_s": float(cloud.time),
           "spp": spp, "grid": inp0.grid_info, "cases": rows}
    (OUT / "dbi_collection.json").write_text(json.dumps(out, indent=2, default=float))
    _markdown(out)
    return out


def _markdown(out: dict) -> None:
    L = ["# DBI: collection angle vs tau and ECN liquid length (bundled sample)", "",
         f"Scene `{Path(out['scene']).name}` with n_mu = 2000001; snapshot t = "
         f"{out['time_s'] * 1e3:g} ms; {out['spp']} paths per pixel; one voxel grid "
         f"{out['grid']['shape']} and optics table for every case. Produced by "
         "`validation/study_dbi_collection.py`.", "",
         "tau: mean over the pixels with Beer-Lambert tau > 0.01 (the same pixels in every "
         "case). BL: Beer-Lambert with full C_ext; corr: C_ext minus the scattered light the "
         "set-up records (source cone convolved with the lens cone, single scattering); "
         "corr/render > 1 is the multiply scattered light the MC adds. LL: ECN "
         "liquid length (mm) at 0.2e-3 / 2e-3 mm^3/mm^2: render = PLV from the rendered tau "
         "with the snapshot's cone-corrected coefficient; render, full C_ext = the same tau "
         "converted with the full-C_ext coefficient (what a naive conversion does); "
         "raw CFD = cfd_metrics PLV.", "",
         "| sweep | case | theta_c deg | tau render | tau BL | BL/render | tau corr | "
         "corr/render | k corr 1/mm | LL render | LL render, full C_ext | LL corr BL | "
         "LL raw CFD |", "|" + "---|" * 13]
    f2 = lambda d: f"{d['0.0002']:.1f} / {d['0.002']:.1f}"  # noqa: E731
    for r in out["cases"]:
        ll = r["liquid_length_mm"]
        L.append(f"| {r['sweep']} | {r['label']} | {r['collection_half_angle_deg']:.3g} | "
                 f"{r['mean_tau_render']:.4f} | {r['mean_tau_beer_lambert']:.4f} | "
                 f"{r['mean_tau_beer_lambert'] / r['mean_tau_render']:.3f} | "
                 f"{r['mean_tau_corrected']:.4f} | "
                 f"{r['mean_tau_corrected'] / r['mean_tau_render']:.3f} | "
                 f"{r['plv_coefficient_per_mm']:.1f} | {f2(ll['dbi_render'])} | "
                 f"{f2(ll['dbi_render_full_cext'])} | {f2(ll['beer_lambert_corrected'])} | "
                 f"{f2(ll['raw_cfd_plv'])} |")
    (OUT / "dbi_collection.md").write_text("\n".join(L) + "\n")


if __name__ == "__main__":
    main(int(sys.argv[1]) if len(sys.argv) > 1 else SPP)
