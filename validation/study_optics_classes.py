"""Study: how exact are the size classes? Single scattering through the classes vs per droplet.

The render's higher orders (and its single scattering with ``exact_single=False``) see each
voxel's droplets through K size classes: ``sum_k sigma_s_k(x) p_k(theta)``. This study
measures what that costs against the exact per-droplet coefficient ``sum n dC_sca/dOmega / V``
at the camera angle (90 deg), weighting every voxel by its exact sheet x camera transmittance
into the image (``validation/study_single_exact.voxel_weights``: NGP 0.3 mm voxels, the
paper's scene). ``p_k(90 deg)`` is read from the class's tabulated phase function exactly as
the integrator reads it (linear interpolation of the table); ``sigma_s_k`` deposits each
parcel's own C_sca. One configuration is also rendered, to show that the estimate is what the
integrator produces.

Cases: a synthetic spray whose diameters take 48 discrete values (Rosin-Rammler, D32 ~19 um,
20000 parcels), and the bundled sample at 0.25 and 1 ms (continuous diameters). Variants:
class edges log-spaced or at equal shares of n C_sca ("light"); sub_diameters N (the most
distinct diameters per class evaluated exactly; more get N equal-light groups); table build
time.

Writes validation/results/optics_classes.json / .md (``--tag`` names the run, e.g. to record
the numbers of an older version of the code run with PYTHONPATH pointing at it).
Run:  PYTHONPATH=. python validation/study_optics_classes.py
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from study_single_exact import bin_edges, voxel_weights  # noqa: E402

from mitsuspray import engine as render  # noqa: E402
from mitsuspray.io import sample_snapshot  # noqa: E402
from mitsuspray.optics import build_optics  # noqa: E402
from mitsuspray.parcels import ParcelCloud  # noqa: E402
from mitsuspray.scene import default_scene, place, with_overrides  # noqa: E402
from mitsuspray.synthetic import synthetic_spray  # noqa: E402

RESULTS = Path(__file__).resolve().parent / "results"


def discrete_spray(n=20000, n_sizes=48, seed=3):
    """Synthetic spray (mitsuspray.synthetic) with Rosin-Rammler diameters (X = 27.5 um, q = 2.5) snapped to
    ``n_sizes`` log-spaced values over 4..60 um; counts keep each parcel's liquid mass."""
    c = synthetic_spray(n, penetration_m=0.045, d32_m=19e-6, liquid_mass_kg=2.6e-6, seed=seed,
                        axis=(0.0, -1.0, 0.0))
    rng = np.random.default_rng(seed + 1)
    d = 27.5e-6 * (-np.log(rng.uniform(size=n))) ** (1 / 2.5)
    sizes = np.geomspace(4e-6, 60e-6, n_sizes)
    i = np.clip(np.round(np.interp(np.log(d), np.log(sizes), np.arange(n_sizes))).astype(int), 0, n_sizes - 1)
    d = sizes[i]
    mass = c.count * np.pi / 6 * c.diameter**3
    count = mass / (np.pi / 6 * d**3)
    return ParcelCloud(position=c.position, diameter=d, count=count, origin=c.origin, axis=c.axis,
                       time=c.time, source=f"synthetic spray, {n_sizes} discrete sizes")


def class_error(cloud, scene, inp, optics, W, ijk, rows, edges, a_lo, h):
    """(total error, worst bin error) of single scattering through ``optics``'s classes."""
    shape = W.shape
    flat = np.ravel_multi_index(ijk.T, shape)
    w_p = W.ravel()[flat] * cloud.count  # weight of each droplet into the image
    _, c_sca = optics.parcel_cross_sections(cloud.diameter)
    p_k = np.asarray(optics.phase_at([0.0]))[:, 0].astype(np.float32).astype(float)  # as the table is read
    k = optics.bin_index(cloud.diameter)
    a_mid = a_lo[ijk[:, 1]] + 0.5 * h
    b = np.clip(np.searchsorted(edges, a_mid, side="right") - 1, 0, len(edges) - 2)
    from mitsuspray.optics import mie

    m, wl, nmed = complex(scene.relative_index()), scene.wavelength_m, float(scene.n_medium())
    x = np.pi * cloud.diameter * nmed / wl
    s1, s2 = mie.amplitudes(m, x, np.array([0.0]))
    kk = 2 * np.pi * nmed / wl
    dcs = 0.5 * (np.abs(s1[:, 0]) ** 2 + np.abs(s2[:, 0]) ** 2) / kk**2
    ex = np.bincount(b, w_p * dcs, len(edges) - 1)
    cl = np.bincount(b, w_p * c_sca * p_k[k], len(edges) - 1)
    lit = ex > 0.01 * ex.max()
    rel = cl[lit] / ex[lit] - 1
    return float(cl.sum() / ex.sum() - 1), float(rel[np.argmax(np.abs(rel))])


def write_md():
    """validation/results/optics_classes.md from every optics_classes_<tag>.json there."""
    runs = {p.stem.removeprefix("optics_classes_"): json.loads(p.read_text())
            for p in sorted(RESULTS.glob("optics_classes_*.json"))}
    L = ["# Size classes vs exact per-droplet single scattering (validation/study_optics_classes.py)", "",
         "Single scattering at 90 deg through the K = 8 size classes (sum_k sigma_s_k p_k, the table "
         "read as the integrator reads it) against the exact per-droplet coefficient, every droplet "
         "weighted by its exact sheet x camera transmittance into the image (paper's scene, NGP "
         "0.3 mm voxels). Worst bin: 17-row (5.1 mm) axial bins holding >= 1 % of the peak bin's light. "
         "'before_c2c9b5c': the code before this change (512-cell histogram per class evaluated at "
         "cell midpoints); 'current': classes of the snapshot's own diameters.", "",
         "| run | case | distinct diameters | D32 | peak sheet tau | class edges | sub_diameters | "
         "total | worst bin | classes exact | build |", "|---|---|---|---|---|---|---|---|---|---|---|"]
    for tag, run in runs.items():
        for c in run["cases"]:
            for v in c["variants"]:
                ex = v.get("class_exact")
                ex = "-" if ex is None else f"{sum(ex)}/{len(ex)}"
                L.append(f"| {tag} | {c['case']} | {c['distinct_diameters']} | {c['d32_um']:.1f} um | "
                         f"{c['tau_sheet_max']:.1f} | {v['class_edges']} | {v['sub_diameters']} | "
                         f"{100 * v['total_err']:+.3f} % | {100 * v['worst_bin_err']:+.1f} % | {ex} | "
                         f"{v['build_s']:.2f} s |")
            if "render_check" in c:
                L.append(f"| {tag} | {c['case']}: rendered (exact_single=False, default classes) | | | | log | 512 | "
                         f"{100 * c['render_check']['total_err_rendered']:+.3f} % | | | |")
    L += ["", "Reading. With counts a class is now the exact n C_sca mixture of the snapshot's "
          "droplets in it (8/8 classes exact on the 48-size spray), so there the total through the "
          "classes is +0.05 % of exact per-droplet Mie (rendered: +0.03 %; before: -1.7 %, and "
          "-8.5 % with 64 sub-diameters); in the optically thin limit it is exact "
          "(tests/engine/test_single_exact.py; the code before: +4.3 %). What no class table can fix is "
          "that a voxel's droplets are not its classes' average: in a dense cloud the few droplets "
          "nearest the sheet entry and the camera carry the light, so per 5-mm bin the classes "
          "miss by up to 20 % on the 48-size spray, and on the sample's continuous sizes (one "
          "diameter per parcel) by 14-80 % per bin and +2.7 / +5.8 % in total (before +2.9 / "
          "+5.5 %: no gain there). That is why the render's single scattering is per droplet "
          "(single_exact.md) and the classes serve only the higher orders. Equal-light class "
          "edges lower the worst bin on the 48-size spray (6 % vs 20 %) and the sample's totals "
          "(+1.5 / +5.5 %) but raise the 48-size total to +0.6 %: no uniform gain, so the "
          "default stays log-spaced ([grid] size_class_edges = \"light\" selects them). "
          "sub_diameters = 64 (groups instead of exact classes) doubles the sample's total error; "
          "512 keeps most classes of a few-thousand-parcel snapshot exact with a K x 512 table "
          "(build <= 0.4 s with log edges; the equal-light edges put more distinct diameters "
          "into the exact classes, up to 3.7 s).", ""]
    (RESULTS / "optics_classes.md").write_text("\n".join(L))


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--tag", default="current")
    ap.add_argument("--render-check", action="store_true", help="also render one configuration")
    ap.add_argument("--md-only", action="store_true", help="only rewrite optics_classes.md")
    args = ap.parse_args(argv)
    if args.md_only:
        return write_md()
    base = with_overrides(default_scene(), {"grid.kernel": "ngp", "grid.voxel_size_mm": 0.3})
    cases = [("48 discrete sizes", discrete_spray()), ("sample 0.25 ms", sample_snapshot(0.25e-3)),
             ("sample 1 ms", sample_snapshot(1e-3))]
    variants = [(e, N) for e in ("log", "light") for N in (64, 512)]
    out = {"tag": args.tag, "cases": []}
    for name, cloud in cases:
        geom = place(base, cloud)
        inp = render.prepare(cloud, base, geometry=geom)
        _, W, a_lo, h, ijk, tau = voxel_weights(cloud, base, inp)
        rows, edges = bin_edges(geom, geom.image_shape[0])
        dd = cloud.diameter
        d32 = float((cloud.count * dd**3).sum() / (cloud.count * dd**2).sum())
        row = {"case": name, "n_parcels": len(cloud), "distinct_diameters": int(np.unique(dd).size),
               "d32_um": d32 * 1e6, "tau_sheet_max": tau, "variants": []}
        for edges_mode, N in variants:
            t0 = time.perf_counter()
            try:
                opt = build_optics(base, cloud, sub_diameters=N, class_edges=edges_mode)
            except TypeError:  # an older version without class_edges
                if edges_mode != "log":
                    continue
                opt = build_optics(base, cloud, sub_diameters=N)
            t_build = time.perf_counter() - t0
            tot, worst = class_error(cloud, base, inp, opt, W, ijk, rows, edges, a_lo, h)
            v = {"class_edges": edges_mode, "sub_diameters": N, "n_classes": opt.n_bins,
                 "total_err": tot, "worst_bin_err": worst, "build_s": t_build,
                 "table_nodes": int(opt.sub_diameter_m.size),
                 "class_exact": opt.info.get("class_exact")}
            row["variants"].append(v)
            print(f"[{args.tag}] {name:18s} edges {edges_mode:5s} N {N:4d}: total {100 * tot:+.3f} %  "
                  f"worst bin {100 * worst:+.2f} %  (build {t_build:.2f} s, exact classes "
                  f"{v['class_exact']})", flush=True)
        if args.render_check and name == cases[0][0]:
            res = render.render_snapshot(cloud, base, spp=1024, seed=1,
                                         inputs=render.prepare(cloud, base, geometry=geom, exact_single=False))
            beta, W2, a_lo2, h2, _, _ = voxel_weights(cloud, base, inp)
            ref = float((beta * W2).sum() * h2)
            row["render_check"] = {"total_err_rendered": float(res.image.sum() * geom.pixel_size_m**2 / ref - 1)}
            print("  rendered through the default classes: total "
                  f"{100 * row['render_check']['total_err_rendered']:+.3f} %")
        out["cases"].append(row)
    RESULTS.mkdir(exist_ok=True)
    path = RESULTS / f"optics_classes_{args.tag}.json"
    path.write_text(json.dumps(out, indent=2))
    write_md()
    print(path)


if __name__ == "__main__":
    main()
