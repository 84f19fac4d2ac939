"""The multiple-scattering reference: truncation angle -> 0, two seeds, the camera lens, order cap.

For each snapshot (the bundled sample at 0.25, 0.5 and 1 ms and a dense synthetic spray) the
default render (``render``: every order, full Mie phase, thin lens f/2.8) is compared with

1. the same render on delta-M truncated optics (``optics.forward_truncation_deg`` = 10, 5, 2,
   1 deg; optics and voxel grid rebuilt for each angle): total radiance, each 5-mm axial bin,
   tip penetration (the pipeline's default threshold rule);
2. the same render with another seed (the Monte Carlo noise at the study's spp);
3. the lens: ``camera.lens = "pinhole"`` and f/16 against the default f/2.8;
4. the order cap: ``max_scattering_order`` = 12 (no roulette) against the default;
5. single scattering (``render_ss``), for scale.

The truncated renders use the full-phase render's seed (common random numbers), so their
differences carry less noise than the seed-to-seed difference. Bins holding < 1 % of the
image's light are left out.

Run:  PYTHONPATH=. python validation/study_ms_truncation.py [--res COLS ROWS] [--spp N]
Writes ms_truncation.json / .md / .png into validation/results/.
"""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path

import numpy as np

RESULTS = Path(__file__).resolve().parent / "results"
ANGLES = (10.0, 5.0, 2.0, 1.0)
BIN_MM = 5.0


def _axial_bins(img, geo):
    """Sum of ``img`` in 5-mm bins of axial distance below the injector (rows)."""
    rows = np.arange(img.shape[0]) + 0.5
    axial_mm = (rows - geo.injector_px[0]) * geo.pixel_size_m * 1e3
    idx = np.floor(axial_mm / BIN_MM).astype(int)
    prof = img.sum(axis=1)
    keep = idx >= 0
    n = int(idx[keep].max()) + 1 if keep.any() else 0
    return np.bincount(idx[keep], weights=prof[keep], minlength=n)


def _compare(img, ref, geo, pen_ref):
    from mitsuspray.analysis import ImageFrame, analyse_image

    b, br = _axial_bins(img, geo), _axial_bins(ref, geo)
    m = min(len(b), len(br))
    b, br = b[:m], br[:m]
    sel = br > 0.01 * br.sum()
    pen = analyse_image(img, ImageFrame.from_geometry(geo), smooth_px=2.0).penetration_m
    return {"total_ratio": float(img.sum() / ref.sum()),
            "worst_bin_dev": float(np.max(np.abs(b[sel] / br[sel] - 1))),
            "bin_devs": [float(v) for v in (b[sel] / br[sel] - 1)],
            "penetration_mm": 1e3 * float(pen),
            "penetration_dev": float(pen / pen_ref - 1)}


def _snapshots(n_synth):
    from mitsuspray.io import read_case, sample_case_path
    from mitsuspray.synthetic import synthetic_spray

    case = read_case(sample_case_path())
    out = []
    for t in (0.25e-3, 0.5e-3, 1.0e-3):
        tt = min(case.times, key=lambda v: abs(v - t))
        out.append((f"sample {tt * 1e3:g} ms", case.snapshot(tt)))
    # dense: the synthetic default spray with 3x the liquid of 0.5 ms injection
    out.append(("dense synthetic", synthetic_spray(n_synth, penetration_m=0.05,
                                                    liquid_mass_kg=3.9e-6, seed=1)))
    return out


def _render(cloud, sc, spp, seed, inputs=None, **kw):
    """(image, seconds of the render passes, RenderResult); ``inputs`` (a RenderInputs of the
    same optics and grid) skips the preparation, with ``sc`` replacing its scene."""
    from dataclasses import replace

    from mitsuspray import engine as render

    if inputs is not None:
        inputs = replace(inputs, scene=sc)
        r = render.render_snapshot(None, inputs=inputs, spp=spp, seed=seed, **kw)
    else:
        r = render.render_snapshot(cloud, sc, spp=spp, seed=seed, **kw)
    return r.image, r.seconds, r


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--res", type=int, nargs=2, default=(96, 160), metavar=("COLS", "ROWS"),
                    help="image size, same field of view as the scene (default 96 160)")
    ap.add_argument("--spp", type=int, default=256)
    ap.add_argument("--synthetic", type=int, default=20000, help="parcels of the dense synthetic spray")
    ap.add_argument("--only", default=None, help="comma-separated snapshot labels (default: all)")
    ap.add_argument("--out", default=str(RESULTS))
    ap.add_argument("--lens-only", action="store_true",
                    help="only the one-size lens comparison, added to an existing ms_truncation.json")
    ap.add_argument("--seeds-only", action="store_true",
                    help="only two seeds of the default render; writes ms_seeds.json / .md")
    args = ap.parse_args(argv)
    if args.seeds_only:
        return _seeds_only(args)
    if args.lens_only:
        path = Path(args.out) / "ms_truncation.json"
        results = json.loads(path.read_text())
        results["lens_monodisperse_20um_single_scattering"] = lens_on_monodisperse()
        path.write_text(json.dumps(results, indent=2))
        _write_md(results, Path(args.out) / "ms_truncation.md")
        _figure(None, results, Path(args.out) / "ms_truncation.png")
        return 0

    from mitsuspray import scene as S
    from mitsuspray._llvm import import_mitsuba
    from mitsuspray.analysis import ImageFrame, analyse_image

    import_mitsuba("llvm_ad_mono")
    base = S.default_scene()
    cols, rows = args.res
    fov = base.camera.field_of_view_m[0] * 1e3
    sc0 = S.with_overrides(base, {"camera.resolution": [cols, rows], "camera.field_of_view_mm": fov})
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    results = {"scene": base.source, "resolution": [cols, rows], "spp": args.spp,
               "acceptance_half_angle_deg": math.degrees(S.camera_acceptance_half_angle_rad(base)),
               "snapshots": []}
    snaps = _snapshots(args.synthetic)
    if args.only:
        want = set(args.only.split(","))
        snaps = [s for s in snaps if s[0] in want]
        prev = out / "ms_truncation.json"
        if prev.exists():  # rerun those snapshots, keep the others' rows
            old = json.loads(prev.read_text())
            if [old["resolution"], old["spp"]] != [results["resolution"], results["spp"]]:
                raise SystemExit(f"{prev} was made at {old['resolution']} px, {old['spp']} spp; "
                                 "rerun every snapshot or pass the same --res / --spp")
            results["snapshots"] = old["snapshots"]
    figs = []
    for label, cloud in snaps:
        print(f"== {label}: {len(cloud)} parcels", flush=True)
        from mitsuspray import engine as render

        inp = render.prepare(cloud, sc0)
        ref, t_ref, rr = _render(cloud, sc0, args.spp, 1, inputs=inp)
        geo = rr.geometry
        pen_ref = analyse_image(ref, ImageFrame.from_geometry(geo), smooth_px=2.0).penetration_m
        entry = {"label": label, "n_parcels": len(cloud), "source": str(cloud.source),
                 "seconds_default": t_ref, "penetration_default_mm": 1e3 * float(pen_ref),
                 "max_optical_depth_sheet": rr.metadata["grid"]["max_optical_depth_sheet"],
                 "forward_chain": rr.metadata["integrator"]["forward_chain"],
                 "rows": []}

        def add(name, img, secs):
            row = {"variant": name, "seconds": secs, **_compare(img, ref, geo, pen_ref)}
            entry["rows"].append(row)
            print(f"  {name:28s} total {row['total_ratio']:.4f}  worst bin {row['worst_bin_dev']:+.4f}"
                  f"  pen {row['penetration_mm']:.2f} mm ({row['penetration_dev']:+.4f})  {secs:.1f} s",
                  flush=True)

        img, t, _ = _render(cloud, sc0, args.spp, 2, inputs=inp)
        add("seed 2 (noise)", img, t)
        for ang in ANGLES:
            sc = S.with_overrides(sc0, {"optics.forward_truncation_deg": ang})
            img, t, _ = _render(cloud, sc, args.spp, 1)
            add(f"delta-M {ang:g} deg", img, t)
        img, t, _ = _render(cloud, S.with_overrides(sc0, {"camera.lens": "pinhole"}), args.spp, 1,
                            inputs=inp)
        add("pinhole lens", img, t)
        img, t, _ = _render(cloud, S.with_overrides(sc0, {"camera.f_number": 16.0}), args.spp, 1,
                            inputs=inp)
        add("f/16 lens", img, t)
        img, t, _ = _render(cloud, S.with_overrides(sc0, {"integrator.max_scattering_order": 12,
                                                          "integrator.roulette_order": 12}),
                            args.spp, 1, inputs=inp)
        add("orders <= 12", img, t)
        img, t, _ = _render(cloud, sc0, args.spp, 1, inputs=inp, max_scattering_order=1)
        add("single scattering", img, t)
        figs.append((label, geo, ref))
        snap = results["snapshots"]
        at = [i for i, e in enumerate(snap) if e["label"] == label]
        if at:
            snap[at[0]] = entry
        else:
            snap.append(entry)
        (out / "ms_truncation.json").write_text(json.dumps(results, indent=2))
    results["lens_monodisperse_20um_single_scattering"] = lens_on_monodisperse()
    print("lens on 20 um droplets (single scattering, total / pinhole):",
          results["lens_monodisperse_20um_single_scattering"], flush=True)
    (out / "ms_truncation.json").write_text(json.dumps(results, indent=2))
    _write_md(results, out / "ms_truncation.md")
    _figure(figs, results, out / "ms_truncation.png")
    return 0


def _seeds_only(args):
    """Two seeds of the default render at ``--res`` / ``--spp`` (total, worst 5-mm bin,
    penetration), for the snapshots selected with ``--only``."""
    from mitsuspray import engine as render
    from mitsuspray import scene as S
    from mitsuspray.analysis import ImageFrame, analyse_image

    base = S.default_scene()
    cols, rows = args.res
    sc = S.with_overrides(base, {"camera.resolution": [cols, rows],
                                 "camera.field_of_view_mm": base.camera.field_of_view_m[0] * 1e3})
    snaps = _snapshots(args.synthetic)
    if args.only:
        snaps = [x for x in snaps if x[0] in set(args.only.split(","))]
    res = {"resolution": [cols, rows], "spp": args.spp, "rows": []}
    for label, cloud in snaps:
        inp = render.prepare(cloud, sc)
        a, ta, ra = _render(cloud, sc, args.spp, 1, inputs=inp)
        b, tb, _ = _render(cloud, sc, args.spp, 2, inputs=inp)
        pen = analyse_image(a, ImageFrame.from_geometry(ra.geometry), smooth_px=2.0).penetration_m
        row = {"label": label, "seconds_per_render": 0.5 * (ta + tb),
               **_compare(b, a, ra.geometry, pen)}
        res["rows"].append(row)
        print(label, row["total_ratio"], row["worst_bin_dev"], row["penetration_dev"], flush=True)
    out = Path(args.out)
    (out / "ms_seeds.json").write_text(json.dumps(res, indent=2))
    L = [f"# Two seeds of the default render at {cols}x{rows} px, {args.spp} spp "
         "(validation/study_ms_truncation.py --seeds-only)", "",
         "| snapshot | seed 2 / seed 1 total | worst 5-mm bin | penetration dev. | seconds per render |",
         "|---|---:|---:|---:|---:|"]
    for r in res["rows"]:
        L.append(f"| {r['label']} | {r['total_ratio']:.4f} | {r['worst_bin_dev']:+.2%} | "
                 f"{r['penetration_dev']:+.2%} | {r['seconds_per_render']:.1f} |")
    (out / "ms_seeds.md").write_text("\n".join(L) + "\n")
    return 0


def lens_on_monodisperse(spp=64):
    """Single scattering of a thin cloud of 20 um droplets (one size: the optics table holds the
    droplet's own p(theta), no size average) through a pinhole, f/16 and f/2.8: the cone
    average of p(theta) about 90 deg is what the lens changes when the sizes are sharp."""
    from mitsuspray import engine as render
    from mitsuspray import scene as S
    from mitsuspray.parcels import ParcelCloud

    sc = S.scene_from_dict({
        "name": "lens_mono", "sheet": {"thickness_mm": 1.0, "height_mm": 100.0},
        "camera": {"resolution": [32, 32], "field_of_view_mm": 8.0, "injector_in_frame": [0.5, 0.5]},
        "grid": {"voxel_size_mm": 0.25, "n_size_bins": 1},
        "optics": {"n_mu": 100001, "sub_diameters": 1},
        "integrator": {"max_scattering_order": 1}})
    rng = np.random.default_rng(0)
    q = rng.uniform(-3e-3, 3e-3, (4000, 3)) * [1, 1, 0.15]
    pos = q[:, :1] * [1.0, 0, 0] + q[:, 1:2] * [0, 0, 1.0] + q[:, 2:3] * [0, -1.0, 0]
    cloud = ParcelCloud(position=pos, diameter=np.full(len(q), 20e-6), count=np.full(len(q), 5.0),
                        origin=np.zeros(3), axis=np.array([0, 0, 1.0]), source="20 um thin cloud")
    out = {}
    for name, ov in (("pinhole", {"camera.lens": "pinhole"}), ("f/16", {"camera.f_number": 16.0}),
                     ("f/2.8", {})):
        img = render.render_snapshot(cloud, S.with_overrides(sc, ov), spp=spp, seed=1).image
        out[name] = float(img.sum())
    return {k: v / out["pinhole"] for k, v in out.items()}


def _write_md(res, path):
    L = ["# Multiple-scattering reference: truncation, seeds, lens, order cap "
         "(validation/study_ms_truncation.py)", "",
         f"Scene `{Path(res['scene']).name}` at {res['resolution'][0]}x{res['resolution'][1]} px "
         f"(same field of view), {res['spp']} spp; thin lens f/2.8, acceptance half-angle "
         f"{res['acceptance_half_angle_deg']:.2f} deg. Every row is compared with the default render "
         "(seed 1): total radiance ratio, worst 5-mm axial bin (bins with >= 1 % of the light), "
         "penetration (default threshold rule). Truncated renders share seed 1 with the reference "
         "(common random numbers); 'seed 2' is the Monte Carlo noise at this spp.", ""]
    for e in res["snapshots"]:
        L += [f"## {e['label']} ({e['n_parcels']} parcels, peak sheet optical depth "
              f"{e['max_optical_depth_sheet']:.1f}; default render {e['seconds_default']:.1f} s "
              "(render passes)"
              + (f", forward_chain {e['forward_chain']}" if e.get("forward_chain") else "") + ", "
              f"penetration {e['penetration_default_mm']:.2f} mm)", "",
              "| variant | total ratio | worst 5-mm bin | penetration (mm) | penetration dev. | seconds |",
              "|---|---:|---:|---:|---:|---:|"]
        for r in e["rows"]:
            L.append(f"| {r['variant']} | {r['total_ratio']:.4f} | {r['worst_bin_dev']:+.2%} | "
                     f"{r['penetration_mm']:.2f} | {r['penetration_dev']:+.2%} | {r['seconds']:.1f} |")
        L.append("")
    lm = res.get("lens_monodisperse_20um_single_scattering")
    if lm:
        L += ["## The lens on one droplet size (20 um, single scattering, thin cloud)", "",
              "Image total relative to the pinhole: " + ", ".join(f"{k} {v:.4f}" for k, v in lm.items())
              + ". With one size the table holds the droplet's own oscillating p(theta), which the "
              "acceptance cone averages.", ""]
    path.write_text("\n".join(L) + "\n")


def _figure(figs, res, path):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    n = len(res["snapshots"])
    fig, axes = plt.subplots(1, n, figsize=(3.2 * n, 3.2), squeeze=False)
    for ax, e in zip(axes[0], res["snapshots"]):
        ang, tot, worst = [], [], []
        for r in e["rows"]:
            if r["variant"].startswith("delta-M"):
                ang.append(float(r["variant"].split()[1]))
                tot.append(r["total_ratio"] - 1)
                worst.append(r["worst_bin_dev"])
        noise = next(r for r in e["rows"] if r["variant"].startswith("seed"))
        ax.semilogx(ang, 100 * np.array(tot), "o-", label="total")
        ax.semilogx(ang, 100 * np.array(worst), "s--", label="worst 5-mm bin (largest |dev|)")
        ax.axhspan(-100 * abs(noise["total_ratio"] - 1), 100 * abs(noise["total_ratio"] - 1),
                   color="0.85", label="seed-to-seed (total)")
        ax.axhline(100 * noise["worst_bin_dev"], color="0.5", ls=":", label="seed-to-seed (worst bin)")
        ax.axhline(0, color="k", lw=0.5)
        ax.set_title(e["label"], fontsize=9)
        ax.set_xlabel("truncation angle (deg)")
    axes[0][0].set_ylabel("deviation from the full phase function (%)")
    axes[0][0].legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=120)


if __name__ == "__main__":
    raise SystemExit(main())
