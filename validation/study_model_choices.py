"""Which physics does the sample scene need, in the reference image and in single scattering?

Renders the bundled sample snapshot (1 ms; the paper scene at ``--res``, default 96 x 160 px with
the scene's field of view, 0.6 mm pixels) with one model choice changed at a time, against two
references:

* ``render`` -- the default reference: every scattering order (Russian roulette from order 16),
  the full untruncated Mie phase table, per-droplet exact order 1, thin lens f/2.8;
* ``render_ss`` -- the same scene with ``max_scattering_order = 1`` (single scattering).

Choices (each in both references where it means something):

* scattering orders: the default render capped at 1, 2, 3, 5, 8 and 16 orders;
* a polarised sheet, perpendicular / parallel to the scattering plane (scene key
  ``sheet.polarization``; the paper's eq. 2 in the per-droplet order-1 coefficient; the
  render's orders >= 2 use unpolarised phase functions, so the multiple-scattering row measures
  the order-1 effect diluted by the higher orders, not vector transport);
* size classes: order 1 from the 8 size classes instead of per droplet (``exact_single=False``),
  and the classes' phase functions replaced by one table for every size (the n C_sca-weighted
  mixture of the whole snapshot) or by the phase function of one D32 droplet (cross sections
  stay per parcel in every case). In ``render`` these tables carry orders >= 2 only (order 1
  stays per droplet); in ``render_ss`` they are used for order 1 (``exact_single=False``);
* delta-M forward truncation at 10 and 2 deg (``optics.forward_truncation_deg``; optics and
  voxel grid rebuilt).

Every variant uses seed 1 like its reference (common random numbers); the noise floor is the
reference with seed 2. Variants that change the phase functions or the extinction (which
decorrelates the paths) are also rendered with seed 2 and compared with the seed-2 reference.
Compared: total radiance, the worst 5-mm axial bin (bins holding >= 1 % of the light),
sum |I - I_ref| / sum I_ref over pixels (noisy per pixel for multiple scattering), and the tip
penetration (default threshold rule, 2 px blur).

Writes validation/results/model_choices.md and .json.
Run:  PYTHONPATH=. python validation/study_model_choices.py [--res COLS ROWS] [--spp N]
      (wall time in the md; ``--markdown-only`` rewrites the md)
"""

from __future__ import annotations

import argparse
import json
import sys
import time
import warnings
from dataclasses import replace
from pathlib import Path

import numpy as np

RESULTS = Path(__file__).resolve().parent / "results"
BIN_MM = 5.0
MS, SS = "render", "render_ss"
ORDERS = (1, 2, 3, 5, 8, 16)
NOISE = "seed 2 (noise floor)"


def _axial_bins(img, geo):
    """Sum of ``img`` in 5-mm bins of axial distance below the injector (image rows)."""
    rows = np.arange(img.shape[0]) + 0.5
    idx = np.floor((rows - geo.injector_px[0]) * geo.pixel_size_m * 1e3 / BIN_MM).astype(int)
    keep = idx >= 0
    return np.bincount(idx[keep], weights=img.sum(axis=1)[keep], minlength=int(idx.max()) + 1)


def _penetration_mm(img, geo):
    from mitsuspray.analysis import ImageFrame, analyse_image

    return 1e3 * float(analyse_image(img, ImageFrame.from_geometry(geo), smooth_px=2.0).penetration_m)


def _compare(img, ref, geo):
    b, br = _axial_bins(img, geo), _axial_bins(ref, geo)
    sel = br > 0.01 * br.sum()
    return {"total_rel": float(img.sum() / ref.sum() - 1),
            "worst_bin_rel": float(np.max(np.abs(b[sel] / br[sel] - 1))),
            "image_l1_rel": float(np.abs(img - ref).sum() / ref.sum())}


def _with_phase(optics, phase):
    """The same optics (classes, cross sections) with another (K, M) or (M,) phase table."""
    p = np.broadcast_to(np.asarray(phase, float), optics.phase.shape).copy()
    return replace(optics, phase=p, phase_full=p)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--res", type=int, nargs=2, default=(96, 160), metavar=("COLS", "ROWS"),
                    help="image size, same field of view as the scene (default 96 160)")
    ap.add_argument("--spp", type=int, default=512, help="spp of every render (default 512)")
    ap.add_argument("--markdown-only", action="store_true", help="rewrite the md from the json")
    args = ap.parse_args(argv)
    if args.markdown_only:
        _write_md(json.loads((RESULTS / "model_choices.json").read_text()))
        return 0
    warnings.simplefilter("ignore", UserWarning)
    from mitsuspray.optics import mie
    from mitsuspray import engine as render
    from mitsuspray import scene as S
    from mitsuspray.io import sample_snapshot
    from mitsuspray.optics import build_optics

    t_start = time.perf_counter()
    cloud = sample_snapshot()
    base = S.default_scene()
    cols, res_rows = args.res
    sc0 = S.with_overrides(base, {"camera.resolution": [cols, res_rows],
                                  "camera.field_of_view_mm": base.camera.field_of_view_m[0] * 1e3})
    acc = S.camera_acceptance_half_angle_rad(sc0.camera)
    geo = S.place(sc0, cloud)
    t = time.perf_counter()
    opt0 = build_optics(sc0, cloud)
    t_opt = time.perf_counter() - t
    spp = args.spp
    renders: dict = {}  # (reference, variant) -> (image, seconds)
    rows: list = []

    def prep(sc=sc0, optics=opt0, exact_single=True):
        return render.prepare(cloud, sc, geometry=geo, optics=optics, exact_single=exact_single,
                              acceptance_half_angle_rad=acc)

    def run(ref, name, inp, *, seed=1, order=None, compared_with=None, note=""):
        r = render.render_snapshot(None, inputs=inp, spp=spp, seed=seed,
                                   max_scattering_order=1 if ref == SS else order)
        renders[(ref, name)] = r.image
        pen = _penetration_mm(r.image, r.geometry)
        rows.append({"reference": ref, "variant": name, "seed": seed,
                     "max_scattering_order": r.metadata.get("integrator", {}).get("max_scattering_order"),
                     "render_seconds": r.seconds, "penetration_mm": pen, "total_radiance": float(r.image.sum()),
                     "compared_with": compared_with or ref, "note": note})
        print(f"{ref:9s} {name:44s} {r.seconds:6.1f} s  pen {pen:6.2f} mm  total {r.image.sum():.5g}",
              flush=True)
        return r

    inp0 = prep()
    ref_ms = run(MS, MS, inp0)
    run(SS, SS, inp0)
    run(MS, NOISE, inp0, seed=2)
    run(SS, NOISE, inp0, seed=2)
    for n in ORDERS:
        run(MS, f"orders <= {n}", inp0, order=n)

    for pol in ("perpendicular", "parallel"):
        inp = prep(S.with_overrides(sc0, {"sheet.polarization": pol}))
        for ref in (MS, SS):
            run(ref, f"polarised {pol}", inp)

    inp = prep(exact_single=False)
    for ref in (MS, SS):
        run(ref, "order 1 from the 8 size classes", inp)
    one = build_optics(sc0, cloud, n_bins=1)
    d32 = float(cloud.d32)
    x32 = mie.size_parameter(np.array([d32]), sc0.wavelength_m, sc0.n_medium())
    p32 = mie.phase_function(sc0.relative_index(), x32, opt0.mu)
    for name, phase in (("one phase table, all sizes (mixture)", one.phase[0]),
                        (f"one phase table, D32 = {1e6 * d32:.1f} um droplet", np.ravel(p32))):
        opt = _with_phase(opt0, phase)
        inp = prep(optics=opt)
        run(MS, name, inp, note="orders >= 2 only; order 1 per droplet")
        run(MS, f"{name}, seed 2", inp, seed=2, compared_with=NOISE)
        run(SS, name, prep(optics=opt, exact_single=False), note="order 1 from this table")

    for deg in (10.0, 2.0):
        sc = S.with_overrides(sc0, {"optics.forward_truncation_deg": deg})
        opt = build_optics(sc, cloud)
        inp = prep(sc, opt)
        note = f"forward fraction removed per class: {np.round(opt.trunc_fraction, 3).tolist()}"
        for ref in (MS, SS):
            run(ref, f"delta-M {deg:g} deg", inp, note=note)
        run(MS, f"delta-M {deg:g} deg, seed 2", inp, seed=2, compared_with=NOISE)

    geo_r = ref_ms.geometry
    pen = {(r["reference"], r["variant"]): r["penetration_mm"] for r in rows}
    for r in rows:
        ref_key = (r["reference"], r["compared_with"])
        r.update(_compare(renders[(r["reference"], r["variant"])], renders[ref_key], geo_r))
        r["penetration_diff_mm"] = r["penetration_mm"] - pen[ref_key]
    out = {"snapshot": str(cloud.source), "scene": base.name, "resolution": [cols, res_rows],
           "pixel_mm": 1e3 * geo_r.pixel_size_m, "spp": spp,
           "acceptance_half_angle_deg": float(np.degrees(acc)), "optics_seconds": t_opt,
           "n_parcels": len(cloud), "d32_um": 1e6 * d32,
           "max_optical_depth_sheet": inp0.grid_info["max_optical_depth_sheet"],
           "voxel_mm": 1e3 * float(inp0.grid_info["voxel_m"][0]),
           "study_seconds": time.perf_counter() - t_start, "rows": rows}
    RESULTS.mkdir(parents=True, exist_ok=True)
    (RESULTS / "model_choices.json").write_text(json.dumps(out, indent=2))
    _write_md(out)
    return 0


def _write_md(out: dict) -> None:
    by = {(r["reference"], r["variant"]): r for r in out["rows"]}
    noise = {ref: by[(ref, "seed 2 (noise floor)")] for ref in (MS, SS)}
    lines = [
        "# Model choices on the sample snapshot (validation/study_model_choices.py)", "",
        f"Snapshot `mitsuspray/data/{out['snapshot'].split('mitsuspray/data/')[-1]}` "
        f"({out['n_parcels']} parcels, D32 {out['d32_um']:.1f} um, peak sheet optical depth "
        f"{out['max_optical_depth_sheet']:.1f}), scene `{out['scene']}` at "
        f"{out['resolution'][0]}x{out['resolution'][1]} px ({out['pixel_mm']:.2f} mm pixels, the "
        f"scene's field of view; voxels {out['voxel_mm']:.2f} mm, the 'auto' rule at this pixel "
        f"size), {out['spp']} spp, thin lens (acceptance half-angle "
        f"{out['acceptance_half_angle_deg']:.2f} deg). Study wall time {out['study_seconds'] / 60:.1f} min "
        "on 2 shared cores.", "",
        "Two references: **`render`** (the default: every scattering order, full Mie phase, "
        "order 1 per droplet) and **`render_ss`** (the same with single scattering only). Each "
        "row changes one choice and is compared with its reference (both seed 1: common random "
        "numbers). total = relative change of the summed radiance; worst bin = largest |relative "
        "change| of a 5-mm axial bin holding >= 1 % of the light; pixel L1 = sum |I - I_ref| / "
        "sum I_ref; penetration by the default rule (5 % of max, 2 px blur).", "",
        f"**Noise floor** (the reference with seed 2): `render` total {100 * noise[MS]['total_rel']:+.2f} %, "
        f"worst bin {100 * noise[MS]['worst_bin_rel']:.1f} %, pixel L1 {100 * noise[MS]['image_l1_rel']:.0f} %, "
        f"penetration {noise[MS]['penetration_diff_mm']:+.2f} mm; `render_ss` total "
        f"{100 * noise[SS]['total_rel']:+.2f} %, worst bin {100 * noise[SS]['worst_bin_rel']:.1f} %, pixel L1 "
        f"{100 * noise[SS]['image_l1_rel']:.0f} %, penetration {noise[SS]['penetration_diff_mm']:+.2f} mm. "
        "Rows sharing the reference's random numbers and its optics (orders, polarisation, order 1 "
        "from classes) differ by less noise than this; rows that change the phase functions or "
        "the extinction decorrelate the paths and carry about this noise, so they are repeated "
        "with seed 2 against the seed-2 reference (rows ending in ', seed 2'): the spread of the two "
        "estimates of one difference is its noise.", ""]
    for ref, title in ((MS, "Against `render` (multiple scattering, the reference)"),
                       (SS, "Against `render_ss` (single scattering, what SLIPI approximates)")):
        lines += [f"## {title}", "",
                  "| variant | render s | total | worst 5-mm bin | pixel L1 | penetration mm | diff mm |",
                  "|---|---:|---:|---:|---:|---:|---:|"]
        for r in out["rows"]:
            if r["reference"] != ref:
                continue
            lines.append(f"| {r['variant']} | {r['render_seconds']:.1f} | {100 * r['total_rel']:+.2f} % | "
                         f"{100 * r['worst_bin_rel']:.1f} % | {100 * r['image_l1_rel']:.1f} % | "
                         f"{r['penetration_mm']:.2f} | {r['penetration_diff_mm']:+.2f} |")
        lines.append("")
    notes = list(dict.fromkeys(f"{r['variant']} (`{r['reference']}`): {r['note']}"
                               for r in out["rows"] if r["note"]))
    lines += ["Notes: " + "; ".join(notes) + ".", ""]

    def g(ref, name):
        return by[(ref, name)]

    ss_share = g(MS, "orders <= 1")["total_radiance"] / g(MS, MS)["total_radiance"]
    o2 = g(MS, "orders <= 2")["total_radiance"] / g(MS, MS)["total_radiance"]
    o8 = g(MS, "orders <= 8")["total_radiance"] / g(MS, MS)["total_radiance"]
    o16 = g(MS, "orders <= 16")
    pol = [v for v in by if v[1].startswith("polarised")]
    d32 = next(v[1] for v in by if v[1].startswith("one phase table, D32"))
    mix = "one phase table, all sizes (mixture)"
    fl = lambda ref, k: abs(noise[ref][k])  # noqa: E731

    def two(name, k="total_rel", scale=100.0, fmt="+.2f"):  # seed 1 / seed 2 estimates
        return " / ".join(f"{scale * g(MS, n)[k]:{fmt}}" for n in (name, f"{name}, seed 2"))
    lines += [
        "## What the numbers say", "",
        f"* Scattering orders: single scattering holds {100 * ss_share:.1f} % of the reference's light, "
        f"orders <= 2 {100 * o2:.0f} %, <= 8 {100 * o8:.0f} %, <= 16 {100 * (1 + o16['total_rel']):.1f} %; "
        f"the single-scattering tip is {g(MS, 'orders <= 1')['penetration_diff_mm']:+.2f} mm from the "
        f"reference's ({g(MS, MS)['penetration_mm']:.2f} mm), orders <= 8 "
        f"{g(MS, 'orders <= 8')['penetration_diff_mm']:+.2f} mm. The default keeps every order "
        "(roulette from order 16).",
        "* Polarised sheet (eq. 2): in single scattering the total changes by "
        + " / ".join(f"{100 * g(SS, v[1])['total_rel']:+.2f} %" for v in pol if v[0] == SS)
        + " (perpendicular / parallel) and the tip by at most "
        f"{max(abs(g(SS, v[1])['penetration_diff_mm']) for v in pol if v[0] == SS):.2f} mm; in the "
        "reference by " + " / ".join(f"{100 * g(MS, v[1])['total_rel']:+.2f} %" for v in pol if v[0] == MS)
        + " and at most "
        f"{max(abs(g(MS, v[1])['penetration_diff_mm']) for v in pol if v[0] == MS):.2f} mm (order 1 only: "
        "the render has no vector transport for the higher orders). Default: unpolarised.",
        f"* Size classes for order 1 instead of per droplet: single scattering "
        f"{100 * g(SS, 'order 1 from the 8 size classes')['total_rel']:+.2f} % in total, worst bin "
        f"{100 * g(SS, 'order 1 from the 8 size classes')['worst_bin_rel']:.1f} % (noise floor "
        f"{100 * noise[SS]['worst_bin_rel']:.1f} %); the reference "
        f"{100 * g(MS, 'order 1 from the 8 size classes')['total_rel']:+.2f} %. Default: order 1 per droplet.",
        f"* One phase table for every size: orders >= 2 of the reference change the total by "
        f"{two(mix)} % (mixture; seed 1 / seed 2) and {two(d32)} % (D32 droplet; seed-to-seed "
        f"{100 * fl(MS, 'total_rel'):.2f} %), the tip by {two(mix, 'penetration_diff_mm', 1.0)} mm "
        f"(mixture) and {two(d32, 'penetration_diff_mm', 1.0)} mm (D32); used for "
        f"order 1 of single scattering they change its total by {100 * g(SS, mix)['total_rel']:+.2f} % / "
        f"{100 * g(SS, d32)['total_rel']:+.2f} % against per droplet. Default: 8 size classes.",
        f"* delta-M truncation: in the reference 10 deg changes the total by "
        f"{two('delta-M 10 deg')} % (seed 1 / seed 2) and 2 deg by {two('delta-M 2 deg')} % "
        f"(seed-to-seed {100 * fl(MS, 'total_rel'):.2f} %); worst bin "
        f"{two('delta-M 10 deg', 'worst_bin_rel', fmt='.1f')} % (10 deg) and "
        f"{two('delta-M 2 deg', 'worst_bin_rel', fmt='.1f')} % (2 deg), tip "
        f"{two('delta-M 10 deg', 'penetration_diff_mm', 1.0)} and "
        f"{two('delta-M 2 deg', 'penetration_diff_mm', 1.0)} mm; in single scattering "
        f"{100 * g(SS, 'delta-M 10 deg')['total_rel']:+.0f} % / {100 * g(SS, 'delta-M 2 deg')['total_rel']:+.0f} %: "
        "truncation puts the forward-scattered light back into the sheet, which is right only "
        "when the higher orders are there to take it out again. Default: full table.",
        "", "Before (this study at 5ebc6c1: 192x320 px, 64 spp, single scattering from the size classes "
        "as the baseline, the superseded delta-M 10 deg orders 1-8 path as multiple scattering): multiple "
        "scattering 8.6x brighter and the tip -1.34 mm (now 1 / "
        f"{ss_share:.3f} = {1 / ss_share:.1f}x and {-g(MS, 'orders <= 1')['penetration_diff_mm']:+.2f} mm with "
        "every order and the full phase); polarisation +-3.3 % / <= 0.05 mm; one table +0.6 %, the D32 table "
        "-12.6 % (both against the 8 classes); delta-M 2 / 10 deg in single scattering +44 % / +83 %. The "
        "full-table multiple scattering did not converge then (fireflies through the diffraction peak); "
        "the sheet integrator's next-event mixture bounds it now (noise floor above).",
        "", "Polarised rendering in Mitsuba's `llvm_ad_mono_polarized` variant was not used; for "
        "single scattering seen by a camera without an analyser eq. 2 is exact.", ""]
    (RESULTS / "model_choices.md").write_text("\n".join(lines))


if __name__ == "__main__":
    sys.exit(main())
