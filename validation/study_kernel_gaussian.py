"""The smooth "gaussian" deposition kernel against the default box ("cic") of the same
physical width (equal variance): totals, 5-mm axial bins and tip penetration of the default
render and of single scattering on the bundled sample, seed 0, the scene's 320 x 192 px.

    python validation/study_kernel_gaussian.py     -> results/kernel_gaussian.{md,json}
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from mitsuspray import analysis, io, scene
from mitsuspray import engine as render

OUT = Path(__file__).parent / "results"


def main():
    res = {}
    for t in (2.5e-4, 5e-4, 1e-3):
        cloud = io.read_snapshot(io.sample_case_path(), time=t)
        geom = scene.place(scene.default_scene(), cloud)
        px_mm = geom.pixel_size_m * 1e3
        out = {}
        for k in ("cic", "gaussian"):
            spec = scene.with_overrides(scene.default_scene(), {"grid.kernel": k})
            for model, kw in (("render", {}), ("render_ss", {"max_scattering_order": 1})):
                out[(k, model)] = render.render_snapshot(cloud, spec, seed=0, **kw).image
        for model in ("render", "render_ss"):
            a, b = out[("gaussian", model)], out[("cic", model)]
            nb = int(round(5 / px_mm))
            ra, rb = a.sum(1), b.sum(1)
            kk = len(rb) // nb
            A, B = ra[:kk * nb].reshape(kk, nb).sum(1), rb[:kk * nb].reshape(kk, nb).sum(1)
            ok = B > 0.05 * B.max()
            pa, pb = (analysis.analyse_image(x, geom, smooth_px=2).penetration_m for x in (a, b))
            res[f"{t * 1e3:g} ms {model}"] = {"total": float(a.sum() / b.sum() - 1),
                                               "worst_bin_above_5pct": float(np.abs(A[ok] / B[ok] - 1).max()),
                                               "penetration": float(pa / pb - 1)}
            print(t, model, res[f"{t * 1e3:g} ms {model}"], flush=True)
    OUT.mkdir(exist_ok=True)
    (OUT / "kernel_gaussian.json").write_text(json.dumps(res, indent=1))
    lines = ["# Gaussian against box deposition kernel (same variance), bundled sample", "",
             "`python validation/study_kernel_gaussian.py`; gaussian / cic - 1, seed 0, 320 x 192 px.", "",
             "| snapshot, model | total | worst 5-mm bin (bins > 5 % of the brightest) | tip penetration |",
             "|---|---:|---:|---:|"]
    lines += [f"| {k} | {100 * v['total']:+.2f} % | {100 * v['worst_bin_above_5pct']:.1f} % | "
              f"{100 * v['penetration']:+.3f} % |" for k, v in res.items()]
    (OUT / "kernel_gaussian.md").write_text("\n".join(lines) + "\n")


if __name__ == "__main__":
    main()
