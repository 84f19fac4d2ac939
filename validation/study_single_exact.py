"""Study: single scattering exact per droplet on the bundled sample, node spacing, cost.

1. Accuracy. The bundled sample (0.25, 0.5, 1 ms) in the paper's scene with 0.3 mm
   nearest-grid-point voxels, rendered (sheet integrator, single scattering) with the exact
   per-droplet coefficient beta (the default) and with the size classes (before), against an
   independent exact per-droplet single-scattering computation written here (own Mie calls
   through ``mitsuspray.optics.mie.amplitudes``, own NGP binning on the render's grid placement, exact
   sheet and camera transmittance and the exact integral of ``beta E T_sheet T_cam`` over every
   voxel). Totals and 17-row (5.1 mm) axial bins of the image. The camera is a pinhole, as the
   reference takes each voxel at the chief ray's angle (results/single_exact.md was made with
   the thin lens while prepare() still stored that one angle for it; it now spans the cone).
2. Node spacing. For cameras whose rays span a range of angles, beta is stored on nodes
   uniform in angle and interpolated linearly. At each spacing the interpolated beta is
   compared with exact per-droplet beta at 2001 angles over 90 +- 2.5 deg, weighted by each
   voxel's exact sheet x camera transmittance (as it enters the image): the worst error of
   the image total and of a 5.1-mm bin over all angles, and the same for the average over a
   +-1 deg aperture.
3. Cost. prepare + render of the default scene (CIC voxels, auto size) on each snapshot,
   exact beta vs size classes, median of 5, at the scene's 64 spp; memory of the beta grid;
   a perspective camera with +-2 deg acceptance.

Writes validation/results/single_exact.json and single_exact.md.
Run:  PYTHONPATH=. python validation/study_single_exact.py [--spp 64]
"""

from __future__ import annotations

import argparse
import json
import platform
import time
from pathlib import Path

import numpy as np

from mitsuspray.optics import mie
from mitsuspray import engine as render
from mitsuspray.io import sample_snapshot
from mitsuspray.scene import default_scene, place, with_overrides

RESULTS = Path(__file__).resolve().parent / "results"
TIMES = (0.25e-3, 0.5e-3, 1.0e-3)
ROWS_PER_BIN = 17


def voxel_weights(cloud, scene, inputs):
    """Independent per-voxel pieces: (beta at 90 deg, weight W_v such that the image's
    radiance x area of voxel v is beta_v W_v, the voxels' axial ranges, NGP indices)."""
    geom = inputs.geometry
    lower = np.asarray(inputs.grid_info["lower_frame_m"], float)
    h = float(inputs.grid_info["voxel_m"][0])
    shape = tuple(inputs.grid_info["shape"])
    q = geom.to_scene(cloud.position)
    ijk = np.clip(np.floor((q - lower) / h).astype(int), 0, np.array(shape) - 1)
    m, wl, nmed = complex(scene.relative_index()), scene.wavelength_m, float(scene.n_medium())
    x = np.pi * cloud.diameter * nmed / wl
    s1, s2 = mie.amplitudes(m, x, np.array([0.0]))
    k = 2 * np.pi * nmed / wl
    dcs = 0.5 * (np.abs(s1[:, 0]) ** 2 + np.abs(s2[:, 0]) ** 2) / k**2
    c_ext = mie.efficiencies(m, x).qext * 0.25 * np.pi * cloud.diameter**2
    flat = np.ravel_multi_index(ijk.T, shape)
    nv = int(np.prod(shape))
    vol = h**3
    sig = (np.bincount(flat, cloud.count * c_ext, nv) / vol).reshape(shape)
    beta = (np.bincount(flat, cloud.count * dcs, nv) / vol).reshape(shape)
    tau = sig * h
    tau_s0 = np.cumsum(tau, axis=0) - tau
    tau_c0 = np.cumsum(tau[:, :, ::-1], axis=2)[:, :, ::-1] - tau
    assert np.allclose(geom.camera_dir, geom.e_normal)
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        fx = np.where(sig > 0, -np.expm1(-sig * h) / sig, h)
        z_lo = lower[2] + np.arange(shape[2]) * h
        z_hi = z_lo + h
        half = scene.sheet.half_extent_m
        n_c = float(geom.to_scene(geom.sheet_center[None])[0, 2])
        a_ = np.clip(z_lo, n_c - half, n_c + half)
        b_ = np.clip(z_hi, n_c - half, n_c + half)
        fz = np.where(sig > 0, (np.exp(-sig * (z_hi - b_)) - np.exp(-sig * (z_hi - a_))) / sig, b_ - a_)
    W = scene.sheet.irradiance_W_m2 * np.exp(-tau_s0 - tau_c0) * fx * fz  # per m of axial length
    a_lo = lower[1] + np.arange(shape[1]) * h
    return beta, W, a_lo, h, ijk, float(tau.sum(0).max())


def axial_bins(per_a, a_lo, h, edges):
    """Integrate a per-axial-length profile (n_a,) over the bins [edges[i], edges[i+1])."""
    return np.array([(per_a * np.clip(np.minimum(a_lo + h, e1) - np.maximum(a_lo, e0), 0, None)).sum()
                     for e0, e1 in zip(edges[:-1], edges[1:])])


def bin_edges(geom, n_rows):
    """Axial coordinates (from the injector along e_axis) of every ROWS_PER_BIN-th pixel row."""
    r0 = geom.injector_px[0]
    rows = np.arange(0, n_rows + 1, ROWS_PER_BIN)
    return rows, (rows - r0) * geom.pixel_size_m  # telecentric, +e_axis -> +row


def accuracy(spp):
    out = []
    base = with_overrides(default_scene(), {"grid.kernel": "ngp", "grid.voxel_size_mm": 0.3,
                                            "grid.smoothing_length_mm": "voxel",  # ngp: one voxel per parcel
                                            "camera.lens": "pinhole"})  # the reference's chief ray
    for t in TIMES:
        cloud = sample_snapshot(t)
        geom = place(base, cloud)
        rows, edges = bin_edges(geom, geom.image_shape[0])
        row = {"time_s": t, "n_parcels": len(cloud), "coverage": geom.coverage}
        for name, ex in (("classes", False), ("exact", True)):
            inp = render.prepare(cloud, base, geometry=geom, exact_single=ex)
            beta, W, a_lo, h, _, tau_max = voxel_weights(cloud, base, inp)
            per_a = (beta * W).sum(axis=(0, 2))
            ref_bins = axial_bins(per_a, a_lo, h, edges)
            ref_total = float(per_a.sum() * h)
            res = render.render_snapshot(cloud, base, spp=spp, seed=1, inputs=inp, max_scattering_order=1)
            A = geom.pixel_size_m**2
            img_bins = np.array([res.image[a:b].sum() * A for a, b in zip(rows[:-1], rows[1:])])
            total = float(res.image.sum() * A)
            sig = ref_bins > 0.01 * ref_bins.max()  # bins holding light
            rel = img_bins[sig] / ref_bins[sig] - 1
            row[name] = {"total_err": total / ref_total - 1, "worst_bin_err": float(rel[np.argmax(np.abs(rel))]),
                         "bin_errs": [float(v) for v in rel], "render_s": res.seconds}
            row["tau_sheet_max"] = tau_max
            # far-half fraction of the light (image rows below the middle of the spray's rows)
            lit = np.flatnonzero(img_bins > 0)
            half = rows[lit[0]] + (rows[lit[-1] + 1] - rows[lit[0]]) // 2
            row[name]["far_half_fraction"] = float(res.image[half:].sum() / res.image.sum())
            ref_rows = axial_bins(per_a, a_lo, h, np.array([edges[0], (half - geom.injector_px[0]) * geom.pixel_size_m,
                                                            edges[-1]]))
            row["ref_far_half_fraction"] = float(ref_rows[1] / ref_rows.sum())
        out.append(row)
        print(f"t = {t * 1e3:.2f} ms  tau {row['tau_sheet_max']:.1f}  "
              f"classes {100 * row['classes']['total_err']:+.2f} % "
              f"(bin {100 * row['classes']['worst_bin_err']:+.1f} %)  exact {100 * row['exact']['total_err']:+.3f} % "
              f"(bin {100 * row['exact']['worst_bin_err']:+.2f} %)", flush=True)
    return out


def node_spacing(spacings_mrad=(0.1, 0.2, 0.5, 1.0, 2.0, 5.0), aperture_deg=1.0):
    """Interpolation error of beta(theta) on nodes (see module docstring)."""
    from mitsuspray.optics import droplet_scattering

    base = with_overrides(default_scene(), {"grid.kernel": "ngp", "grid.voxel_size_mm": 0.3,
                                            "grid.smoothing_length_mm": "voxel"})
    half_range = np.radians(2.5)
    th = np.pi / 2 + np.linspace(-half_range, half_range, 2001)
    res = {}
    for t in (0.25e-3, 1.0e-3):
        cloud = sample_snapshot(t)
        geom = place(base, cloud)
        inp = render.prepare(cloud, base, geometry=geom, exact_single=False)
        _, W, a_lo, h, ijk, _ = voxel_weights(cloud, base, inp)
        shape = W.shape
        flat = np.ravel_multi_index(ijk.T, shape)
        w_parcel = W.ravel()[flat] * cloud.count  # each droplet's weight in the image
        keep = w_parcel > 0
        _, _, dcs = droplet_scattering(base, cloud.diameter[keep], np.cos(th))  # (n, 2001)
        a_idx = ijk[keep, 1]
        rows, edges = bin_edges(geom, geom.image_shape[0])
        a_mid = a_lo[a_idx] + 0.5 * h
        b_idx = np.clip(np.searchsorted(edges, a_mid) - 1, 0, len(edges) - 2)
        wk = w_parcel[keep]
        exact_bins = np.stack([np.bincount(b_idx, wk * dcs[:, j], len(edges) - 1) for j in range(len(th))], 1)
        lit = exact_bins.mean(1) > 0.01 * exact_bins.mean(1).max()
        exact_tot = exact_bins.sum(0)
        n_ap = int(round(np.radians(aperture_deg) / (th[1] - th[0])))
        rows_out = []
        for sp in spacings_mrad:
            nodes = np.arange(th[0], th[-1] + 1e-12, sp * 1e-3)
            _, _, dn = droplet_scattering(base, cloud.diameter[keep], np.cos(nodes))
            interp = np.stack([np.interp(th, nodes, r) for r in dn])  # per droplet
            ib = np.stack([np.bincount(b_idx, wk * interp[:, j], len(edges) - 1) for j in range(len(th))], 1)
            inner = slice(n_ap, len(th) - n_ap)  # angles whose aperture lies inside the range
            e_tot = np.abs(ib.sum(0) / exact_tot - 1)[inner].max()
            e_bin = np.abs(ib[lit] / exact_bins[lit] - 1)[:, inner].max()
            ker = np.ones(2 * n_ap + 1) / (2 * n_ap + 1)
            ap_i = np.stack([np.convolve(r, ker, "valid") for r in ib[lit]])
            ap_e = np.stack([np.convolve(r, ker, "valid") for r in exact_bins[lit]])
            e_ap = np.abs(ap_i / ap_e - 1).max()
            rows_out.append({"spacing_mrad": sp, "worst_total_err": float(e_tot), "worst_bin_err": float(e_bin),
                             "worst_bin_err_aperture": float(e_ap)})
            print(f"t = {t * 1e3:.2f} ms spacing {sp:4.1f} mrad: total {100 * e_tot:.3f} %  bin {100 * e_bin:.3f} %  "
                  f"+-{aperture_deg:g} deg aperture bin {100 * e_ap:.4f} %", flush=True)
        res[f"{t * 1e3:g} ms"] = rows_out
    return res


def cost(repeats=5, spp=64):
    sc = default_scene()
    out = []
    for t in TIMES:
        cloud = sample_snapshot(t)
        geom = place(sc, cloud)
        row = {"time_s": t}
        times = {"classes": ([], []), "exact": ([], [])}
        for _ in range(repeats):  # interleaved, so that load drifts hit both alike
            for name, ex in (("classes", False), ("exact", True)):
                t0 = time.perf_counter()
                inp = render.prepare(cloud, sc, geometry=geom, exact_single=ex)
                t1 = time.perf_counter()
                res = render.render_snapshot(cloud, sc, spp=spp, seed=0, inputs=inp)
                times[name][0].append(t1 - t0)
                times[name][1].append(res.seconds)
                row[name] = {"beta_bytes": int(inp.grid_info["single_scattering"].get("nbytes", 0)),
                             "grid_bytes": int(inp.medium.sigma_t.nbytes + inp.medium.sigma_s_k.nbytes)}
        for name, (tp, tr) in times.items():
            row[name].update({"prepare_s": float(np.median(tp)), "render_s": float(np.median(tr))})
        out.append(row)
        print(f"t = {t * 1e3:.2f} ms: prepare {row['classes']['prepare_s']:.3f} -> {row['exact']['prepare_s']:.3f} s, "
              f"render {row['classes']['render_s']:.3f} -> {row['exact']['render_s']:.3f} s, beta "
              f"{row['exact']['beta_bytes'] / 1024:.0f} KiB", flush=True)
    # a perspective camera with a +-2 deg aperture: angles, memory, time
    sp = with_overrides(sc, {"camera.projection": "perspective"})
    cloud = sample_snapshot(1e-3)
    geom = place(sp, cloud)
    t0 = time.perf_counter()
    inp = render.prepare(cloud, sp, geometry=geom, acceptance_half_angle_rad=np.radians(2.0))
    t1 = time.perf_counter()
    res = render.render_snapshot(cloud, sp, spp=spp, seed=0, inputs=inp)
    inp0 = render.prepare(cloud, sp, geometry=geom, exact_single=False)
    res0 = render.render_snapshot(cloud, sp, spp=spp, seed=0, inputs=inp0)
    ss = inp.grid_info["single_scattering"]
    persp = {"n_angles": ss["n_angles"], "mu_range": ss["mu_range"], "beta_bytes": ss["nbytes"],
             "prepare_s": t1 - t0, "render_s": res.seconds, "render_s_classes": res0.seconds,
             "grid_bytes": int(inp.medium.sigma_t.nbytes + inp.medium.sigma_s_k.nbytes)}
    print(f"perspective +-2 deg, 1 ms: {ss['n_angles']} angles, beta {ss['nbytes'] / 2**20:.1f} MiB, prepare "
          f"{t1 - t0:.2f} s, render {res.seconds:.2f} s (classes {res0.seconds:.2f} s)", flush=True)
    return out, persp


def _md(data):
    L = ["# Single scattering exact per droplet (validation/study_single_exact.py)", "",
         "An earlier run with the size classes of the code before the snapshot-exact classes "
         "(512-cell histograms evaluated at cell midpoints) is kept in single_exact_old_classes.md "
         "(classes: +2.8 / +2.7 / +5.5 % in total, worst bins -13 / -16 / +84 %).", "",
         f"Machine: {data['machine']}; spp {data['spp']}.", "",
         "## 1. Against an independent exact per-droplet computation (bundled sample, NGP 0.3 mm)", "",
         "Error of the rendered single-scattering image (radiance x area) against the reference, "
         "in total and in the worst 17-row (5.1 mm) axial bin holding >= 1 % of the peak bin's light; "
         "'classes' = through the size classes (exact_single=False: the render's single scattering "
         "before this change, here with the snapshot-exact classes), 'exact' = per-droplet beta (now).", "",
         "| time | parcels | peak sheet tau | classes total | classes worst bin | exact total | exact worst bin "
         "| far-half light: ref / classes / exact |",
         "|---|---|---|---|---|---|---|---|"]
    for r in data["accuracy"]:
        c, e = r["classes"], r["exact"]
        L.append(f"| {r['time_s'] * 1e3:g} ms | {r['n_parcels']} | {r['tau_sheet_max']:.1f} | "
                 f"{100 * c['total_err']:+.2f} % | {100 * c['worst_bin_err']:+.1f} % | {100 * e['total_err']:+.3f} % | "
                 f"{100 * e['worst_bin_err']:+.2f} % | {r['ref_far_half_fraction']:.4f} / "
                 f"{c['far_half_fraction']:.4f} / {e['far_half_fraction']:.4f} |")
    L += ["", "## 2. Node spacing of beta(theta) (linear interpolation in angle)", "",
          "Worst error over 2001 angles in 90 +- 2.5 deg of the image total and of a 5.1-mm bin, "
          "weighting each droplet by its exact transmittance into the image; last column: the same "
          "bin error for the average over a +-1 deg aperture.", "",
          "| snapshot | spacing (mrad) | total | worst bin | worst bin, +-1 deg aperture |", "|---|---|---|---|---|"]
    for snap, rows in data["node_spacing"].items():
        for r in rows:
            L.append(f"| {snap} | {r['spacing_mrad']:g} | {100 * r['worst_total_err']:.3f} % | "
                     f"{100 * r['worst_bin_err']:.3f} % | {100 * r['worst_bin_err_aperture']:.4f} % |")
    L += ["", f"Default spacing: render.BETA_NODE_SPACING_RAD = {data['default_spacing_rad'] * 1e3:g} mrad.", "",
          "## 3. Cost (default scene: CIC, auto voxels, telecentric, 64 spp; median of 5)", "",
          "Both columns use the same exact per-droplet extinction; 'prepare' includes the Mie "
          "evaluations and deposits. Timings on a shared machine (load average at start: "
          f"{data['load_average']:.1f}).", "",
          "| time | prepare classes | prepare exact | render classes | render exact | beta grid "
          "| sigma_t + class grids |",
          "|---|---|---|---|---|---|---|"]
    for r in data["cost"]:
        c, e = r["classes"], r["exact"]
        L.append(f"| {r['time_s'] * 1e3:g} ms | {c['prepare_s']:.3f} s | {e['prepare_s']:.3f} s | "
                 f"{c['render_s']:.3f} s | "
                 f"{e['render_s']:.3f} s | {e['beta_bytes'] / 1024:.0f} KiB | {e['grid_bytes'] / 1024:.0f} KiB |")
    p = data["perspective"]
    L += ["", f"Perspective camera (500 mm), +-2 deg acceptance, 1 ms: {p['n_angles']} angles "
          f"(mu {p['mu_range'][0]:.4f}..{p['mu_range'][1]:.4f}), beta grid {p['beta_bytes'] / 2**20:.1f} MiB "
          f"(sigma_t + class grids {p['grid_bytes'] / 2**20:.1f} MiB), prepare {p['prepare_s']:.2f} s, "
          f"render {p['render_s']:.2f} s (size classes: {p['render_s_classes']:.2f} s).", ""]
    bench = RESULTS / "bench_prepare_render.json"
    if bench.exists():  # validation/bench_prepare_render.py: this code vs the code before it
        b = json.loads(bench.read_text())
        L += ["## 4. Against the code before (validation/bench_prepare_render.py)", "",
              "Default scene, 64 spp, median of 5 per round; rounds of the two versions run "
              "alternately (seconds, prepare + render).", "",
              "| round | version | " + " | ".join(b[next(iter(b))][0]["snapshots"]) + " |",
              "|---|---|" + "---|" * len(b[next(iter(b))][0]["snapshots"])]
        n_rounds = min(len(v) for v in b.values())
        for i in range(n_rounds):
            for tag, runs in b.items():
                cells = [f"{v['prepare_s']:.3f} + {v['render_s']:.3f}" for v in runs[i]["snapshots"].values()]
                L.append(f"| {i + 1} | {tag} | " + " | ".join(cells) + " |")
        L.append("")
    return "\n".join(L)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--spp", type=int, default=1024)
    ap.add_argument("--only-cost", action="store_true", help="rerun part 3 only (keeps 1 and 2)")
    ap.add_argument("--md-only", action="store_true", help="rewrite single_exact.md from the JSON")
    args = ap.parse_args(argv)
    import os

    path = RESULTS / "single_exact.json"
    if args.md_only:
        (RESULTS / "single_exact.md").write_text(_md(json.loads(path.read_text())))
        return
    if args.only_cost:
        data = json.loads(path.read_text())
    else:
        data = {"machine": f"{platform.processor() or platform.machine()}, {platform.python_version()}",
                "spp": args.spp, "default_spacing_rad": render.BETA_NODE_SPACING_RAD}
        data["accuracy"] = accuracy(args.spp)
        data["node_spacing"] = node_spacing()
    data["load_average"] = os.getloadavg()[0]
    data["cost"], data["perspective"] = cost(spp=64)  # the default scene's spp
    RESULTS.mkdir(exist_ok=True)
    path.write_text(json.dumps(data, indent=2))
    (RESULTS / "single_exact.md").write_text(_md(data))
    print(RESULTS / "single_exact.md")


if __name__ == "__main__":
    main()
