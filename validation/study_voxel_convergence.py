"""Voxel convergence of the reference render: total radiance, multiple-scattering share and tip
penetration against the voxel size, before and after the physical smoothing length.

A CFD parcel of n droplets is a point; deposited with a kernel one voxel wide (the old
``grid.smoothing_length_mm = "voxel"``) its own optical depth across the kernel is
``tau_self = n C_ext / h^2``, so the parcel shadows itself more as the voxels get finer and the
image dims without limit. With a box of a physical width (``"auto"``: one width from the
median parcel spacing; ``"local"``: per parcel from its nearest neighbours), finer voxels only resolve a fixed
field and the render converges.

For the bundled sample (0.25 and 1 ms) and each kernel mode, at voxel sizes 0.6 / 0.3 /
0.15 / 0.1 mm with the pixel size fixed (``render`` for 'voxel' and 'auto' to 0.15 mm):

* ``render_ss`` total (single scattering; deterministic up to sub-pixel and lens jitter),
* ``render`` total (every order) and the multiple-scattering share 1 - ss / total,
* the imaged tip penetration of ``render`` (the pipeline's default threshold rule);

and with the voxel size fixed (0.3 mm) the pixel size varied (0.3 / 0.6 / 1.2 mm).

Independent diagnostic (numpy only, no renderer): every parcel's own-shadowing factor. An
isolated parcel deposited as a piecewise-constant block, lit along x and seen along z, sends
``sum_v beta_v E h exp(-A_v - B_v) g(sigma_v h)^2`` to the camera, g(a) = h (1 - e^-a) / a, A_v
and B_v the parcel's own optical depth before voxel v along x and after it along z; its ratio
to the thin limit ``sum_v beta_v h^3 E`` is the self-shadowing factor. The light-weighted mean of
that factor over the parcels in the sheet predicts how much the image dims with h from
self-shadowing alone; it is compared with the measured ``render_ss`` ratios.

Run:  PYTHONPATH=. python validation/study_voxel_convergence.py [--spp-ms 32] [--res 96 160]
Writes voxel_convergence.json / .md / .png into validation/results/.
"""

from __future__ import annotations

import argparse
import json
import math
import time
from pathlib import Path

import numpy as np

RESULTS = Path(__file__).resolve().parent / "results"
VOXELS_MM = (0.6, 0.3, 0.15, 0.1)
MS_VOXELS_MM = (0.6, 0.3, 0.15)
MODES = ("voxel", "auto", "local")
MS_MODES = ("voxel", "auto")  # render (every order) for the before / after kernels only
PIXELS_MM = (1.2, 0.6, 0.3)


def _box_axis_weights(u, half):
    """Overlap of [u - half, u + half] with unit voxel intervals, per unit length (independent
    of mitsuspray.medium): (first voxel index, (n, m) weights)."""
    m = int(math.ceil(2 * half.max() - 1e-9)) + 1
    i0 = np.floor(u - half).astype(int)
    idx = i0[:, None] + np.arange(m)[None, :]
    ov = np.minimum(idx + 1.0, (u + half)[:, None]) - np.maximum(idx, (u - half)[:, None])
    return i0, np.clip(ov, 0, None) / (2 * half[:, None])


def self_shadow_factor(frac_pos, width_vox, tau_unit):
    """Own-shadowing factor of isolated parcels deposited as boxes.

    frac_pos : (n, 3) parcel positions in voxel units (only the fractional part matters);
    width_vox : (n,) box widths in voxels (>= 1); tau_unit : (n,) n C_ext / h^2 of the parcel
    (its optical depth if it filled one voxel column). Returns (n,) factors in (0, 1].
    """
    out = np.empty(len(frac_pos))
    half = 0.5 * np.asarray(width_vox, float)
    wx = [_box_axis_weights(frac_pos[:, d] % 1.0, half)[1] for d in range(3)]
    for i in range(len(frac_pos)):
        # (z, y, x) block of the parcel's share per voxel; sigma_v h = tau_unit * share
        blk = wx[2][i][:, None, None] * wx[1][i][None, :, None] * wx[0][i][None, None, :]
        a = tau_unit[i] * blk  # optical depth across each voxel
        A = np.cumsum(a, axis=2) - a  # before voxel along x (sheet)
        B = np.cumsum(a[::-1], axis=0)[::-1] - a  # after voxel along z (camera)
        g = np.where(a > 1e-9, -np.expm1(-a) / np.where(a > 1e-9, a, 1), 1 - 0.5 * a)
        out[i] = float((blk * np.exp(-A - B) * g * g).sum() / blk.sum())
    return out


def _snapshots():
    from mitsuspray.io import read_case, sample_case_path

    case = read_case(sample_case_path())
    return [(f"sample {t * 1e3:g} ms", case.snapshot(t)) for t in (0.25e-3, 1.0e-3)]


def _scene(base, cols, rows, mode):
    from mitsuspray import scene as S

    fov = base.camera.field_of_view_m[0] * 1e3
    return S.with_overrides(base, {"camera.resolution": [cols, rows], "camera.field_of_view_mm": fov,
                                   "grid.smoothing_length_mm": mode})


def _diagnostic(cloud, inp, grid, h):
    """Light-weighted mean own-shadowing factor of the parcels in the sheet and tau_self
    statistics (numpy, see module docstring)."""
    from mitsuspray.optics import droplet_scattering

    geo, sc = inp.geometry, inp.scene
    q = geo.to_scene(cloud.position)
    n_c = float(geo.to_scene(np.asarray(geo.sheet_center, float)[None])[0, 2])
    ins = np.abs(q[:, 2] - n_c) <= sc.sheet.half_extent_m
    ce, _ = inp.optics.parcel_cross_sections(cloud.diameter, truncated=False)
    _, _, dcs = droplet_scattering(sc, cloud.diameter, np.array([0.0]), None)
    light = (cloud.count * dcs[:, 0])[ins]
    st = inp.grid_info["voxel_stats"]
    grid_w = grid.kernel_width_m
    width = grid_w[ins] if grid_w is not None else np.full(ins.sum(), h)
    tau_unit = (cloud.count * ce)[ins] / h**2
    f = self_shadow_factor(q[ins] / h, width / h, tau_unit)
    tau_self = (cloud.count * ce)[ins] / width**2
    w = light / light.sum()
    return {"mean_self_shadow_factor": float((w * f).sum()),
            "tau_self_median": float(np.median(tau_self)),
            "tau_self_light_weighted": float((w * tau_self).sum()),
            "light_share_tau_self_gt_1": float(w[tau_self > 1].sum()),
            "kernel_width_median_mm": 1e3 * float(np.median(width)),
            "parcels_in_sheet": int(ins.sum()), "voxel_stats_padding": st.get("padding_voxels")}


def _render_pair(cloud, sc, h, spp_ss, spp_ms, seed):
    from mitsuspray import engine as render
    from mitsuspray.analysis import ImageFrame, analyse_image
    from mitsuspray.medium import voxelize
    from mitsuspray import scene as S
    from mitsuspray.optics import build_optics

    geo = S.place(sc, cloud)
    opt = build_optics(sc, cloud)
    half = render.lens_half_angle_rad(sc)
    n_c = float(geo.to_scene(np.asarray(geo.sheet_center, float)[None])[0, 2])
    w = float(sc.sheet.half_extent_m)
    t0 = time.perf_counter()
    grid = voxelize(cloud, opt, geo, voxel_size_m=h,
                    beta_mu=render.single_scattering_mu_nodes(geo, half),
                    beta_slab_m=(n_c - w, n_c + w), polarization=sc.sheet.polarization_angle_rad)
    t_vox = time.perf_counter() - t0
    inp = render.prepare(cloud, sc, geometry=geo, grid=grid, optics=opt,
                         acceptance_half_angle_rad=half)
    pa = geo.pixel_size_m**2
    r1 = render.render_snapshot(None, inputs=inp, spp=spp_ss, seed=seed, max_scattering_order=1)
    out = {"voxel_mm": 1e3 * h, "pixel_mm": 1e3 * geo.pixel_size_m, "shape_zyx": list(grid.shape),
           "seconds_voxelize": t_vox, "ss_total": float(r1.image.sum() * pa)}
    if spp_ms:
        r2 = render.render_snapshot(None, inputs=inp, spp=spp_ms, seed=seed)
        r3 = render.render_snapshot(None, inputs=inp, spp=spp_ms, seed=seed + 1)
        tot = [float(r.image.sum() * pa) for r in (r2, r3)]
        img = 0.5 * (r2.image + r3.image)
        pen = analyse_image(img, ImageFrame.from_geometry(r2.geometry), smooth_px=2.0).penetration_m
        out.update({"total": float(np.mean(tot)), "total_seeds": tot,
                    "total_seed_rel_diff": float(abs(tot[0] - tot[1]) / np.mean(tot)),
                    "ms_share": float(1 - out["ss_total"] / np.mean(tot)),
                    "penetration_mm": 1e3 * float(pen)})
    return out, inp, grid


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--res", type=int, nargs=2, default=(96, 160), metavar=("COLS", "ROWS"))
    ap.add_argument("--spp-ss", type=int, default=8)
    ap.add_argument("--spp-ms", type=int, default=32)
    ap.add_argument("--out", default=str(RESULTS))
    ap.add_argument("--replot", action="store_true", help="only redraw md and png from the json")
    ap.add_argument("--ms-check", action="store_true",
                    help="only render (64 spp x 2 seeds) with 'auto' at 0.3 and 0.15 mm on the 0.25 ms "
                         "snapshot, added to an existing voxel_convergence.json")
    args = ap.parse_args(argv)
    if args.ms_check:
        return _ms_check(args)
    if args.replot:
        res = json.loads((Path(args.out) / "voxel_convergence.json").read_text())
        _write_md(res, Path(args.out) / "voxel_convergence.md")
        _figure(res, Path(args.out) / "voxel_convergence.png")
        return 0
    from mitsuspray import scene as S
    from mitsuspray._llvm import import_mitsuba

    import_mitsuba("llvm_ad_mono")
    base = S.default_scene()
    cols, rows = args.res
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    res = {"scene": base.source, "resolution": [cols, rows], "spp_ss": args.spp_ss,
           "spp_ms": args.spp_ms, "voxels_mm": list(VOXELS_MM), "snapshots": []}
    for label, cloud in _snapshots():
        entry = {"label": label, "n_parcels": len(cloud), "by_mode": {}, "pixel_scan": []}
        for mode in MODES:
            rows_m = []
            for hmm in VOXELS_MM:
                ms = args.spp_ms if (mode in MS_MODES and hmm in MS_VOXELS_MM) else 0
                r, inp, grid = _render_pair(cloud, _scene(base, cols, rows, mode), hmm * 1e-3,
                                            args.spp_ss, ms, 1)
                r["diagnostic"] = _diagnostic(cloud, inp, grid, hmm * 1e-3)
                rows_m.append(r)
                msg = (f"total {r['total']:.5g} (seeds {r['total_seed_rel_diff']:.3f}) ms "
                       f"{r['ms_share']:.3f} pen {r['penetration_mm']:.2f} mm, ") if ms else ""
                print(f"{label} {mode:6s} h {hmm:.2f} mm: ss {r['ss_total']:.5g} {msg}self-shadow "
                      f"{r['diagnostic']['mean_self_shadow_factor']:.3f} tau_self(light) "
                      f"{r['diagnostic']['tau_self_light_weighted']:.3f}", flush=True)
            entry["by_mode"][mode] = rows_m
            (out / "voxel_convergence.json").write_text(json.dumps(res | {"partial": entry}, indent=2))
        fov_w = base.camera.field_of_view_m[0] * 1e3
        for pmm in PIXELS_MM:
            c2 = int(round(fov_w / pmm))
            r2 = int(round(c2 * rows / cols))
            for mode in ("voxel", "auto"):
                r, _, _ = _render_pair(cloud, _scene(base, c2, r2, mode), 0.3e-3, args.spp_ss, 0, 1)
                r["mode"] = mode
                entry["pixel_scan"].append(r)
                print(f"{label} pixel {pmm} mm {mode}: ss {r['ss_total']:.5g}", flush=True)
        res["snapshots"].append(entry)
        (out / "voxel_convergence.json").write_text(json.dumps(res, indent=2))
    _write_md(res, out / "voxel_convergence.md")
    _figure(res, out / "voxel_convergence.png")
    return 0


def _ms_check(args):
    """render at more samples where the 16-spp scan is ambiguous (0.25 ms, 'auto' kernel)."""
    from mitsuspray import scene as S
    from mitsuspray._llvm import import_mitsuba

    import_mitsuba("llvm_ad_mono")
    base = S.default_scene()
    path = Path(args.out) / "voxel_convergence.json"
    res = json.loads(path.read_text())
    label, cloud = _snapshots()[0]
    rows = []
    for hmm in (0.3, 0.15):
        r, _, _ = _render_pair(cloud, _scene(base, *res["resolution"], "auto"), hmm * 1e-3, 8, 64, 11)
        r.update(label=label, mode="auto", spp_ms=64, seeds=[11, 12])
        rows.append(r)
        print(r, flush=True)
    res["ms_check"] = rows
    path.write_text(json.dumps(res, indent=2))
    _write_md(res, Path(args.out) / "voxel_convergence.md")
    return 0


def _write_md(res, path):
    L = ["# Voxel convergence of the reference render (validation/study_voxel_convergence.py)", "",
         f"Scene `{Path(res['scene']).name}` at {res['resolution'][0]}x{res['resolution'][1]} px "
         f"(same field of view), render_ss {res['spp_ss']} spp, render {res['spp_ms']} spp x 2 seeds "
         "(total = mean of the seeds; 'seeds' = their relative difference). Totals are the image "
         "integral (sum x pixel area, W/sr per unit sheet irradiance x m^2/m^2). 'voxel' = the kernel "
         "one voxel wide (before), 'auto' = one width from the median parcel spacing (after, the "
         "default), 'local' = per-parcel widths from the 8 nearest neighbours (render only for "
         "'voxel' and 'auto' up to 0.15 mm). 'self-shadow' = the independent numpy estimate of the "
         "light-weighted own-shadowing factor of the parcels in the sheet; 'pred. ss ratio' = its "
         "ratio to the 0.6-mm value, to compare with the measured ss ratio.", ""]
    for e in res["snapshots"]:
        L += [f"## {e['label']} ({e['n_parcels']} parcels)", "",
              "| kernel | voxel (mm) | kernel width median (mm) | ss total | ss / ss(0.6 mm) | pred. ss ratio "
              "| total | seeds | total / total(0.6 mm) | MS share | penetration (mm) | tau_self (light-wt) |",
              "|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|"]
        for mode, rows in e["by_mode"].items():
            s0, f0 = rows[0]["ss_total"], rows[0]["diagnostic"]["mean_self_shadow_factor"]
            t0 = rows[0].get("total")
            for r in rows:
                d = r["diagnostic"]
                ms = (f"{r['total']:.4g} | {r['total_seed_rel_diff']:.3f} | {r['total'] / t0:.3f} | "
                      f"{r['ms_share']:.3f} | {r['penetration_mm']:.2f}") if "total" in r else "- | - | - | - | -"
                L.append(f"| {mode} | {r['voxel_mm']:.2f} | {d['kernel_width_median_mm']:.3f} | "
                         f"{r['ss_total']:.5g} | {r['ss_total'] / s0:.3f} | "
                         f"{d['mean_self_shadow_factor'] / f0:.3f} | {ms} | {d['tau_self_light_weighted']:.3f} |")
        L += ["", "Pixel size varied at a fixed 0.3-mm voxel (render_ss total):", "",
              "| kernel | pixel (mm) | ss total |", "|---|---:|---:|"]
        for r in e["pixel_scan"]:
            L.append(f"| {r['mode']} | {r['pixel_mm']:.2f} | {r['ss_total']:.5g} |")
        L.append("")
    if res.get("ms_check"):
        L += ["## render at 64 spp x 2 seeds (seeds 11, 12), 'auto' kernel", "",
              "| snapshot | voxel (mm) | ss total | total (seeds) | seeds | MS share | penetration (mm) |",
              "|---|---:|---:|---:|---:|---:|---:|"]
        for r in res["ms_check"]:
            L.append(f"| {r['label']} | {r['voxel_mm']:.2f} | {r['ss_total']:.5g} | {r['total']:.4g} "
                     f"({', '.join(f'{v:.4g}' for v in r['total_seeds'])}) | {r['total_seed_rel_diff']:.3f} "
                     f"| {r['ms_share']:.3f} | {r['penetration_mm']:.2f} |")
        L.append("")
    path.write_text("\n".join(L) + "\n")


def _figure(res, path):
    import matplotlib
    import matplotlib.ticker

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axs = plt.subplots(len(res["snapshots"]), 3, figsize=(12, 3.6 * len(res["snapshots"])),
                            squeeze=False)
    for row, e in zip(axs, res["snapshots"]):
        for mode, rows in e["by_mode"].items():
            h = [r["voxel_mm"] for r in rows]
            ls = "--" if mode == "voxel" else "-"
            row[0].plot(h, [r["ss_total"] / rows[0]["ss_total"] for r in rows], "o" + ls,
                        label=f"{mode}: render_ss")
            rm = [r for r in rows if "total" in r]
            if not rm:
                continue
            hm = [r["voxel_mm"] for r in rm]
            row[0].errorbar(hm, [r["total"] / rm[0]["total"] for r in rm],
                            yerr=[r["total_seed_rel_diff"] / 2 for r in rm], fmt="s" + ls, capsize=3,
                            label=f"{mode}: render (+- half the seed difference)")
            row[1].plot(hm, [r["ms_share"] for r in rm], "o" + ls, label=mode)
            row[2].plot(hm, [r["penetration_mm"] for r in rm], "o" + ls, label=mode)
        row[0].set_ylabel("total / total at 0.6 mm")
        row[1].set_ylabel("multiple-scattering share")
        row[2].set_ylabel("imaged penetration (mm)")
        row[0].set_title(e["label"])
        for a in row:
            a.set_xscale("log")
            a.set_xticks(list(VOXELS_MM), [f"{v:g}" for v in VOXELS_MM])
            a.xaxis.set_minor_locator(matplotlib.ticker.NullLocator())
            a.set_xlabel("voxel size (mm)")
            a.invert_xaxis()
            a.legend(fontsize=7)
            a.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=110)


if __name__ == "__main__":
    raise SystemExit(main())
