"""Orders >= 2 in 2-mm blocks: the default render against a per-size random walk.

The bundled snapshots with their diameters put on 48 sizes (nearest in log d of 48 sizes
log-spaced over the snapshot's range, 4-53 um; the counts kept), so that 48 size classes with
edges halfway (in log d) between neighbouring sizes hold one size each: their phase functions
are each size's own Mie phase function. The reference is the unbiased hybrid
(``render_unbiased``: light tracing from the sheet and the camera-side walk) with those 48
per-size classes, so every scattering -- transport and the last one toward the camera -- has
its droplet's own phase function; it shares the voxel grid with the default render but not
its estimator (the field's photon pass, bands and camera pass). Against it:

- ``render``: the default render (8 size classes for transport, the last scattering toward
  the camera exact per droplet through the bands);
- ``render, 48 classes``: the default render with the 48 per-size classes for transport too.

Orders >= 2 = the full image minus the single scattering (1024 spp, common to all, exact per
droplet in every model); blocks of 7 x 7 pixels (2.1 mm at the scene's 0.3 mm pixels) holding
more than 5 % of the brightest block's orders >= 2. Two seeds per model; the reference's
seed-to-seed difference gives each block's standard error.

    python validation/check_per_size_blocks.py [--times-ms 0.5 1] [--spp 1024]
        -> results/per_size_blocks.{md,json}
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
from mitsuspray.optics import build_optics

OUT = Path(__file__).parent / "results"
N_SIZES = 48
BLOCK_PX = 7
SEEDS = (20, 21)
#: the models held against the reference: the hybrid with the default classes separates the
#: classes' share of a block's deviation from the field estimator's
MODELS = ("hybrid, 8 classes", "render", "render, 48 classes")


def per_size_cloud(cloud, n=N_SIZES):
    """``cloud`` with each diameter replaced by the nearest (in log d) of ``n`` log-spaced sizes
    over its range; returns the cloud and the class edges halfway between the sizes."""
    d = np.asarray(cloud.diameter, float)
    sizes = np.geomspace(d.min(), d.max(), n)
    ld = np.log(sizes)
    idx = np.clip(np.rint((np.log(d) - ld[0]) / (ld[1] - ld[0])).astype(int), 0, n - 1)
    mid = np.exp(0.5 * (ld[1:] + ld[:-1]))
    edges = np.concatenate([[sizes[0] * 0.99], mid, [sizes[-1] * 1.01]])
    return dataclasses.replace(cloud, diameter=sizes[idx], source=f"{cloud.source} on {n} sizes"), edges


def blocks(img, b=BLOCK_PX):
    r, c = (img.shape[0] // b) * b, (img.shape[1] // b) * b
    return img[:r, :c].reshape(r // b, b, c // b, b).sum(axis=(1, 3))


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--times-ms", type=float, nargs="+", default=[0.25, 0.5, 1.0])
    ap.add_argument("--spp", type=int, default=1024, help="the reference's samples per pixel")
    ap.add_argument("--reference-seeds", type=int, default=2,
                    help="seeds of the reference (the models keep two): more pin each block's own error")
    args = ap.parse_args()
    load_start = os.getloadavg()
    spec = scene.default_scene()
    rows = {}
    for t_ms in args.times_ms:
        cloud, edges = per_size_cloud(io.read_snapshot(io.sample_case_path(), time=t_ms * 1e-3))
        geom = scene.place(spec, cloud)
        opt48 = build_optics(spec, cloud.diameter, counts=cloud.count, edges_m=edges)
        assert len(opt48.edges_m) == N_SIZES + 1
        ss = render.render_snapshot(cloud, spec, geometry=geom, spp=1024, seed=5, max_scattering_order=1).image
        ms = {}
        for key, kw in (("reference", dict(estimator="hybrid", spp=args.spp, optics=opt48)),
                        ("hybrid, 8 classes", dict(estimator="hybrid", spp=args.spp)),
                        ("render", dict()),
                        ("render, 48 classes", dict(optics=opt48))):
            seeds = (SEEDS + tuple(range(SEEDS[-1] + 1, SEEDS[-1] + args.reference_seeds - 1))
                     if key == "reference" else SEEDS)
            ms[key] = [blocks(render.render_snapshot(cloud, spec, geometry=geom, seed=s, **kw).image - ss)
                       for s in seeds]
            print(t_ms, key, [float(m.sum()) for m in ms[key]], flush=True)
        R = np.array(ms["reference"])
        ref = R.mean(axis=0)
        strong = ref > 0.05 * ref.max()
        # each block's relative standard error of the reference's mean (its seeds' spread), and
        # pooled over the blocks (two seeds: rms(a - b) / 2)
        se_block = R[:, strong].std(axis=0, ddof=1) / np.sqrt(len(R)) / ref[strong]
        se_rel = float(np.sqrt(np.mean(se_block ** 2)))
        diff = (R[0] - R[1])[strong] / ref[strong]
        res = {"n_blocks": int(strong.sum()), "reference_se_per_block": se_rel, "reference_seeds": len(R),
               "reference_seed_to_seed_rms": float(np.sqrt(np.average(diff ** 2, weights=ref[strong]))),
               "reference_total_orders2": float(ref.sum()), "ss_share": float(ss.sum() / (ss.sum() + ref.sum()))}
        rr, cc = np.nonzero(strong)
        for key in MODELS:
            m = 0.5 * (ms[key][0] + ms[key][1])
            dev = m[strong] / ref[strong] - 1
            z = dev / se_rel
            w = int(np.argmax(np.abs(dev)))
            res[key] = {"total": float(m.sum() / ref.sum() - 1),
                        "rms_light_weighted": float(np.sqrt(np.average(dev ** 2, weights=ref[strong]))),
                        "worst_block": float(dev[np.argmax(np.abs(dev))]),
                        "blocks_over_5pct": int((np.abs(dev) > 0.05).sum()),
                        "worst_block_in_se": float(z[w]),
                        "worst_block_own_se": float(se_block[w]),
                        # the worst block's place: its centre in pixels from the image's top left
                        "worst_block_px": [int(rr[w] * BLOCK_PX + BLOCK_PX // 2),
                                           int(cc[w] * BLOCK_PX + BLOCK_PX // 2)],
                        "worst_block_light_share": float(ref[strong][w] / ref[strong].sum()),
                        "deviation_map": [[None if not strong[i, j] else round(float(m[i, j] / ref[i, j] - 1), 4)
                                           for j in range(ref.shape[1])] for i in range(ref.shape[0])]}
        rows[f"{t_ms:g} ms"] = res
    old = OUT / "per_size_blocks.json"
    if old.exists():  # runs of some snapshots replace their rows only
        rows = {**json.loads(old.read_text())["rows"], **rows}
    write(dict(sorted(rows.items(), key=lambda kv: float(kv[0].split()[0]))), args.spp, load_start)


def write(rows, spp, load_start):
    OUT.mkdir(exist_ok=True)
    load = {"start": load_start, "end": os.getloadavg()}
    (OUT / "per_size_blocks.json").write_text(json.dumps({"rows": rows, "spp": spp, "load_average": load}, indent=1))
    L = ["# Orders >= 2 in 2-mm blocks against a per-size random walk", "",
         f"`python validation/check_per_size_blocks.py`: the bundled sample's diameters on {N_SIZES} sizes, "
         f"192 x 320 px (0.3 mm), the scene's lens and voxels; reference: the unbiased hybrid with {N_SIZES} "
         f"per-size classes at {spp} spp; models at their defaults (2^22 photons); two seeds each. Blocks of "
         f"{BLOCK_PX} x {BLOCK_PX} px (2.1 mm) above 5 % of the brightest; light-weighted RMS of the relative "
         "deviation; the worst block also in the reference's standard error per block (pooled over the blocks) "
         "and its centre (row, column from the top left). 'hybrid, 8 classes': the unbiased hybrid with the "
         "default classes, so a block's deviation splits into the classes' share and the field estimator's.", "",
         "| snapshot | model | blocks | total | light-weighted RMS | worst block (in s.e.) | blocks > 5 % | "
         "reference s.e. per block |", "|---|---|---:|---:|---:|---:|---:|---:|"]
    for t, r in rows.items():
        for key in MODELS:
            if key not in r:  # a row from before the hybrid was held against it
                continue
            d = r[key]
            at = d.get("worst_block_px")
            at = "" if at is None else f" at px ({at[0]}, {at[1]})"
            if "worst_block_own_se" in d and r.get("reference_seeds", 2) > 2:  # its own error, from its seeds
                at += f", own s.e. {100 * d['worst_block_own_se']:.1f} % ({r['reference_seeds']} seeds)"
            L.append(f"| {t} | {key} | {r['n_blocks']} | {100 * d['total']:+.2f} % | "
                     f"{100 * d['rms_light_weighted']:.2f} % | {100 * d['worst_block']:+.1f} % "
                     f"({d['worst_block_in_se']:+.1f}){at} | {d['blocks_over_5pct']} | "
                     f"{100 * r['reference_se_per_block']:.2f} % |")
    (OUT / "per_size_blocks.md").write_text("\n".join(L) + "\n")


if __name__ == "__main__":
    main()
