"""Why the field estimator read the sample's dense first 5-mm bin dark, and the fix measured.

The field's emission toward the camera is constant per voxel (its voxel mean), but in a voxel
of optical depth ~1-5 (the near-nozzle core at 0.3 mm voxels) the light lies near the faces it
came in through, and the camera sees the face toward it far better than the voxel mean: the
mean times the mean in-voxel transmittance reads such voxels dark. ``FieldSettings.shelter``
weights each track's emission by its own in-voxel transmittance to the camera-side face
(:func:`mitsuspray.engine._field_kernels._shelter`). This script measures orders >= 2 of the
field with and without it against the unbiased hybrid (``render_unbiased``) on the bundled
sample: 5-mm axial bins and totals, the mean over seeds, each with its standard error from the
seed-to-seed spread (field and hybrid combined); at the default voxels (0.3 mm) for three
snapshots, at 0.6 mm at 0.25 ms (the bias of the voxel mean grows with the voxels' optical
depth), and with the forward cone at 20 deg. "Full image" adds one shared
single-scattering render (the same code path in both estimators) to both. The camera pass is
the footprint one (``align=False``, as when this was measured): its own first-bin bias is
validation/study_field_footprint.py's.

    python validation/study_field_shelter.py [--quick]   -> results/field_shelter.{md,json}

Measured before the field's aimed directions existed: it runs the photon pass with ``aim=0.0``
so that it reproduces its results file.
"""

from __future__ import annotations

import argparse
import json
import math
import time
from pathlib import Path

import numpy as np

from mitsuspray import io, scene
from mitsuspray import engine as render
from mitsuspray.engine.ms_field import FieldSettings, field_image

OUT = Path(__file__).parent / "results"


def profile(img, nb):
    r = img.sum(1)
    k = len(r) // nb
    return r[:k * nb].reshape(k, nb).sum(1)


def compare(F, H, ss, nb):
    """Per 5-mm bin and in total: mean field / mean hybrid - 1 and its standard error, orders
    >= 2 and the full image; bins holding > 5 % of the brightest bin (full image)."""
    pf = np.array([profile(x, nb) for x in F])
    ph = np.array([profile(x, nb) for x in H])
    ps = profile(ss, nb)
    out = {}
    for name, add in (("ms", 0.0), ("full", ps)):
        a = np.concatenate([pf + add, pf.sum(1, keepdims=True) + np.sum(add)], axis=1)
        b = np.concatenate([ph + add, ph.sum(1, keepdims=True) + np.sum(add)], axis=1)
        ma, mb = a.mean(0), b.mean(0)
        sa, sb = a.std(0, ddof=1) / math.sqrt(len(a)), b.std(0, ddof=1) / math.sqrt(len(b))
        with np.errstate(invalid="ignore", divide="ignore"):  # bins beyond the spray: 0 / 0
            dev = ma / mb - 1
            err = (ma / mb) * np.hypot(sa / ma, sb / mb)
        dev, err = np.where(np.isfinite(dev), dev, 0.0), np.where(np.isfinite(err), err, 0.0)
        out[name] = {"bins": dev[:-1].tolist(), "bins_err": err[:-1].tolist(),
                     "total": float(dev[-1]), "total_err": float(err[-1])}
    full = ph.mean(0) + ps
    strong = full > 0.05 * full.max()
    out["strong"] = strong.tolist()
    return out


def run_case(t, vox, seeds, photons, spp, cones=(10.0,), shelters=(False, True)):
    spec = scene.default_scene()
    if vox is not None:
        spec = scene.with_overrides(spec, {"grid.voxel_size_mm": vox})
    cloud = io.read_snapshot(io.sample_case_path(), time=t)
    half = render.lens_half_angle_rad(spec, "thin")
    inp = render.prepare(cloud, spec, acceptance_half_angle_rad=half)
    rows, cols = inp.geometry.image_shape
    nb = max(1, int(round(5.0 / (inp.geometry.pixel_size_m * 1e3))))
    sig = np.asarray(inp.medium.sigma_t)
    t0 = time.perf_counter()
    H = [render.render_snapshot(cloud, spec, inputs=inp, seed=s, spp=spp, estimator="hybrid",
                                single_scattering=False).image for s in seeds]
    ss = render.render_snapshot(cloud, spec, inputs=inp, seed=1, spp=256, max_scattering_order=1).image
    t_h = time.perf_counter() - t0
    res = {"time_ms": t * 1e3, "voxel_mm": float(inp.medium.voxel[0]), "shape": list(inp.medium.shape),
           "max_voxel_optical_depth": float(sig.max() * inp.medium.voxel.min()),
           "hybrid_seconds": t_h, "runs": []}
    for cone in cones:
        for sh in shelters:
            t0 = time.perf_counter()
            F = [field_image(inp, inp.grid, rows, cols, math.tan(half),
                             FieldSettings(photons=photons, seed=s, forward_cone_deg=cone, shelter=sh,
                                           align=False, aim=0.0))[0]
                 for s in seeds]
            r = {"cone_deg": cone, "shelter": sh, **compare(F, H, ss, nb),
                 "field_seconds": time.perf_counter() - t0}
            res["runs"].append(r)
            print(f"{t * 1e3:g} ms, {res['voxel_mm']:g} mm, cone {cone:g}, shelter {sh}: "
                  f"ms bin0 {100 * r['ms']['bins'][0]:+.2f} +- {100 * r['ms']['bins_err'][0]:.2f} %, "
                  f"ms total {100 * r['ms']['total']:+.2f} +- {100 * r['ms']['total_err']:.2f} %, "
                  f"full bin0 {100 * r['full']['bins'][0]:+.2f} %, full total {100 * r['full']['total']:+.2f} %",
                  flush=True)
    return res


def _fmt(r, key, i=None):
    v = r[key]["total"] if i is None else r[key]["bins"][i]
    e = r[key]["total_err"] if i is None else r[key]["bins_err"][i]
    return f"{100 * v:+.2f} ± {100 * e:.2f}"


def _worst(r, key):
    b = np.array(r[key]["bins"])[np.array(r["strong"])]
    e = np.array(r[key]["bins_err"])[np.array(r["strong"])]
    i = int(np.argmax(np.abs(b)))
    return f"{100 * b[i]:+.2f} ± {100 * e[i]:.2f}"


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--quick", action="store_true", help="fewer photons, spp and cases (a smoke run)")
    ap.add_argument("--seeds", type=int, default=3)
    args = ap.parse_args()
    seeds = tuple(range(10, 10 + (2 if args.quick else args.seeds)))
    photons, spp = (1 << 20, 128) if args.quick else (1 << 22, 512)
    cases = [(2.5e-4, None, (10.0,)), (5e-4, None, (10.0,)), (1e-3, None, (10.0,))]
    if not args.quick:
        cases += [(2.5e-4, 0.6, (10.0,)), (2.5e-4, None, (20.0,))]
    rows = []
    for t, vox, cones in cases:  # the tables are rewritten after each case
        rows.append(run_case(t, vox, seeds, photons, spp, cones,
                             shelters=(True,) if cones != (10.0,) else (False, True)))
        write(rows, seeds, photons, spp, args.quick)


def write(rows, seeds, photons, spp, quick):
    OUT.mkdir(exist_ok=True)
    meta = {"seeds": list(seeds), "photons": photons, "hybrid_spp": spp, "resolution": "scene (320 x 192)",
            "cases": rows}
    (OUT / "field_shelter.json").write_text(json.dumps(meta, indent=1))
    lines = ["# The field estimator's dense-voxel deficit: in-voxel shelter", "",
             f"`python validation/study_field_shelter.py{' --quick' if quick else ''}`: orders >= 2 of the "
             f"field ({photons} photons) against the hybrid ({spp} spp), {len(seeds)} seeds each "
             "(the same seeds), bundled sample, scene's 320 x 192 px and thin lens; the mean over the "
             "seeds, ± its standard error (field and hybrid seed-to-seed spreads combined). Full image: "
             "plus one shared single-scattering render (256 spp). Worst bin: of the 5-mm bins above 5 % of "
             "the brightest.", "",
             "| snapshot | voxel (max tau per voxel) | cone | shelter | orders >= 2: first 5-mm bin | orders >= 2: "
             "total | full image: first bin | full: worst bin | full: total |",
             "|---|---|---:|---|---:|---:|---:|---:|---:|"]
    for c in rows:
        for r in c["runs"]:
            lines.append(f"| {c['time_ms']:g} ms | {c['voxel_mm']:g} mm ({c['max_voxel_optical_depth']:.1f}) | "
                         f"{r['cone_deg']:g} deg | {'on' if r['shelter'] else 'off'} | {_fmt(r, 'ms', 0)} % | "
                         f"{_fmt(r, 'ms')} % | {_fmt(r, 'full', 0)} % | {_worst(r, 'full')} % | "
                         f"{_fmt(r, 'full')} % |")
    (OUT / "field_shelter.md").write_text("\n".join(lines) + "\n")


if __name__ == "__main__":
    main()
