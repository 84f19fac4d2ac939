"""Which axis of the voxels the render's voxel dependence comes from: the bundled sample's
0.15 mm medium averaged over pairs of voxels along one grid axis at a time (and kept on the
0.15 mm grid), rendered by the unbiased hybrid (``render_unbiased``), so that the estimator
and the grid's layout stay those of 0.15 mm and only the medium's resolution along that axis
is the 0.3 mm grid's.

Axes: ``e_normal`` (across the sheet: the camera's line of sight), ``e_sheet`` (the sheet's
direction of travel), ``e_axis`` (the spray's axis). The pair average of all three axes, from
voxel 0 and from voxel 1, is the 0.3 mm grid's medium at two placements; the genuine 0.3 mm
grid (its own placement and deposit) is the third. "1-2-1" cases smooth the 0.15 mm medium
instead by the shift-invariant filter (1/4, 1/2, 1/4) along the named axes (a variance of half a
voxel squared, 1.5x the pair average's): if they cost less than the pairs, what the coarse grid
loses is the blocks' placement, not smoothing. The exact single-scattering coefficient
(the order-1 emission) stays the 0.15 mm deposit; only extinction and the size classes'
scattering are averaged. Totals and 5-mm axial bins (above 5 % of the brightest) against the
unaveraged 0.15 mm medium.

    python validation/study_voxel_axes.py [--times-ms 0.25 0.5 1] [--spp 512] [--only CASE ...]
        -> results/voxel_axes.{md,json} (--only: those cases, merged into the existing results)
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
from pathlib import Path

import numpy as np

from mitsuspray import io, scene
from mitsuspray import engine as render

from study_voxel_convergence_split import against, profile

OUT = Path(__file__).parent / "results"
SEEDS = (10, 11)
#: the grid's stored axes (nz, ny, nx) = (e_normal, e_axis, e_sheet)
AXES = {"e_normal": 0, "e_axis": 1, "e_sheet": 2}
CASES = [("e_normal", ("e_normal",), 0), ("e_sheet", ("e_sheet",), 0), ("e_axis", ("e_axis",), 0),
         ("all three, from voxel 0", ("e_normal", "e_axis", "e_sheet"), 0),
         ("all three, from voxel 1", ("e_normal", "e_axis", "e_sheet"), 1),
         ("e_normal, 1-2-1", ("e_normal",), "smooth"),
         ("all three, 1-2-1", ("e_normal", "e_axis", "e_sheet"), "smooth")]


def pair_average(a: np.ndarray, axis: int, offset: int) -> np.ndarray:
    """``a`` with voxels ``(offset + 2k, offset + 2k + 1)`` along ``axis`` replaced by their
    mean (a trailing odd voxel kept)."""
    a = np.array(a, np.float64)
    idx = np.arange(offset, a.shape[axis] - 1, 2)
    m = 0.5 * (np.take(a, idx, axis=axis) + np.take(a, idx + 1, axis=axis))
    for j in (idx, idx + 1):
        sl = [slice(None)] * a.ndim
        sl[axis] = j
        a[tuple(sl)] = m
    return a


def smooth_121(a: np.ndarray, axis: int) -> np.ndarray:
    """``a`` filtered by (1/4, 1/2, 1/4) along ``axis`` (zero beyond the grid: the grid's
    padding is empty)."""
    a = np.asarray(a, np.float64)
    out = 0.5 * a
    n = a.shape[axis]
    lo = [slice(None)] * a.ndim
    hi = [slice(None)] * a.ndim
    lo[axis], hi[axis] = slice(0, n - 1), slice(1, n)
    out[tuple(hi)] += 0.25 * a[tuple(lo)]
    out[tuple(lo)] += 0.25 * a[tuple(hi)]
    return out


def averaged_grid(grid, axes, offset):
    """The grid with extinction and the classes' scattering pair-averaged along ``axes``
    (``offset`` 0 or 1), or 1-2-1 filtered (``offset = "smooth"``)."""
    st, ss = grid.sigma_t, grid.sigma_s_by_class
    for name in axes:
        if offset == "smooth":
            st = smooth_121(st, AXES[name])
            ss = smooth_121(ss, AXES[name] + 1)
            continue
        st = pair_average(st, AXES[name], offset)
        ss = pair_average(ss, AXES[name] + 1, offset)
    alb = np.divide(ss.sum(0), st, out=np.zeros_like(st), where=st > 0)
    return dataclasses.replace(grid, sigma_t=st.astype(np.float32), sigma_s_by_class=ss.astype(np.float32),
                               albedo=alb.astype(np.float32), dominant_class=np.argmax(ss, 0).astype(np.uint8),
                               derived={})


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--times-ms", type=float, nargs="+", default=[0.25, 0.5, 1.0])
    ap.add_argument("--spp", type=int, default=512)
    ap.add_argument("--only", nargs="+", default=None, help="run these cases, merged into the existing results")
    args = ap.parse_args()
    cases = [c for c in CASES if args.only is None or c[0] in args.only]
    if args.only is not None and len(cases) != len(args.only):
        ap.error(f"--only: unknown case among {args.only}; cases: {[c[0] for c in CASES]}")
    load_start = os.getloadavg()
    base = scene.default_scene()
    fine = scene.with_overrides(base, {"grid.voxel_size_mm": 0.15})
    coarse = scene.with_overrides(base, {"grid.voxel_size_mm": 0.3})
    rows = {}
    for t_ms in args.times_ms:
        cloud = io.read_snapshot(io.sample_case_path(), time=t_ms * 1e-3)
        geom = scene.place(fine, cloud)
        g15 = render.prepare(cloud, fine).grid

        def image(spec, grid, seed=SEEDS[0]):
            return profile(render.render_snapshot(cloud, spec, seed=seed, spp=args.spp, estimator="hybrid",
                                                  grid=grid).image, geom)

        ref = [image(fine, g15, s) for s in SEEDS]
        res = {"seed to seed (0.15 mm)": against(ref[1], ref[0])}
        for key, axes, off in cases:
            res[key] = against(image(fine, averaged_grid(g15, axes, off)), ref[0])
            print(t_ms, key, res[key]["total"], flush=True)
        if args.only is None:
            res["genuine 0.3 mm grid"] = against(image(coarse, None), ref[0])
        rows[f"{t_ms:g} ms"] = res
    if args.only is not None:  # merged: the other cases' and snapshots' results are kept
        old = json.loads((OUT / "voxel_axes.json").read_text())
        for t, r in rows.items():
            old["rows"].setdefault(t, {}).update(r)
        rows = old["rows"]
        if old.get("spp") != args.spp:
            raise SystemExit(f"--only with --spp {args.spp}: the existing results are at {old.get('spp')} spp")
    write(rows, args.spp, load_start)  # once, at the end: a failed run keeps the last results


def write(rows, spp, load_start):
    OUT.mkdir(exist_ok=True)
    load = {"start": load_start, "end": os.getloadavg()}
    (OUT / "voxel_axes.json").write_text(json.dumps({"rows": rows, "spp": spp, "load_average": load}, indent=1))
    L = ["# The voxel dependence, axis by axis", "",
         "`python validation/study_voxel_axes.py`: bundled sample, 320 x 192 px, the scene's lens, the unbiased "
         f"hybrid at {spp} spp, seed {SEEDS[0]}. The 0.15 mm medium with extinction and the size classes' scattering "
         "averaged over pairs of voxels along the named axis, rendered on the 0.15 mm grid, against the unaveraged "
         "0.15 mm medium. e_normal: the camera's line of sight (across the sheet); e_sheet: the sheet's direction "
         "of travel; e_axis: the spray's axis. Bins: 5-mm axial bins above 5 % of the brightest.", "",
         "| snapshot | averaged along | total | first 5-mm bin | worst 5-mm bin |", "|---|---|---:|---:|---:|"]
    for t, r in rows.items():
        for k, d in r.items():
            L.append(f"| {t} | {k} | {100 * d['total']:+.2f} % | {100 * d['first_bin']:+.2f} % | "
                     f"{100 * d['worst_bin']:+.2f} % |")
    (OUT / "voxel_axes.md").write_text("\n".join(L) + "\n")


if __name__ == "__main__":
    main()
