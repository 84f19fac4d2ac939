"""Per-pixel noise of the 512 x 512 reference render, and what image smoothing would cost.

The 512 x 512 speed goal read per pixel (1 % RMS per-pixel noise over the spray in <= 30 s) is
~190x short in variance (validation/results/bench_render.md). This study asks two questions
on the bundled 1 ms snapshot at 512 x 512 (the scene's own lens, default render, ``--seeds``
independent renders at ``--spp``):

1. *Is the per-pixel noise a tail that a better estimator could cut?* The share of the
   variance in the noisiest 1 % / 10 % of the spray pixels, the median relative standard
   deviation per pixel, and the largest |z| over all seeds and spray pixels against the
   largest |z| expected of as many normal draws (no firefly survives when they agree).
2. *Can smoothing trade the noise for a bias within the reference's tolerances* (1 % in
   total, 3 % per 5-mm axial bin, 0.2 % in penetration)? For a Gaussian filter of the image and a
   ratio filter guided by a noiseless image of the same spray (``guide * G(image) /
   G(guide)``, guides: single scattering at 256 spp, the ``incoherent_ms`` model), at
   sigma = 1, 2, 4, 6 pixels: the per-pixel noise after filtering, the RMS bias per pixel and
   per 4 x 4 block (the filter's change of the mean, as E[d_a d_b] of two disjoint halves of
   the seeds, so the renders' noise cancels), the change of the spray total, of the worst
   5-mm bin and of the mean tip penetration.

The spray pixels are those above 5 % of the maximum of the single-scattering render (the
bench's mask). Writes validation/results/pixel_noise.json and pixel_noise.md.
Run:  PYTHONPATH=. python validation/study_pixel_noise.py [--seeds 8] [--spp 128]
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path

import numpy as np
from scipy import ndimage

sys.path.insert(0, str(Path(__file__).resolve().parent))
import bench_render as B  # noqa: E402  (the bench's snapshot, scene and bins)

RESULTS = Path(__file__).resolve().parent / "results"
SIGMAS_PX = (1.0, 2.0, 4.0, 6.0)


def gaussian(img, sigma_px):
    """Gaussian filter of ``img`` (zero outside the frame, so the image total is kept)."""
    return ndimage.gaussian_filter(img, sigma_px, mode="constant")


def ratio_filter(img, guide, sigma_px, floor=0.01):
    """``g * G(img) / G(g)`` with ``g = guide + floor * max(guide)``: the local ratio of the
    image to a noiseless guide is smoothed, the guide's own structure is kept."""
    g = guide + floor * float(guide.max())
    return g * gaussian(img, sigma_px) / gaussian(g, sigma_px)


def _blocks(a, k=4):
    r, c = a.shape[0] // k * k, a.shape[1] // k * k
    return a[:r, :c].reshape(r // k, k, c // k, k).mean(axis=(1, 3))


def top_share(dev, q=0.01):
    """Share of the summed squared deviations (every seed, every pixel) held by the largest
    fraction ``q`` of them: large where rare big contributions (a heavy tail) make the noise."""
    d2 = np.sort((np.asarray(dev) ** 2).ravel())[::-1]
    return float(d2[: max(1, int(q * d2.size))].sum() / d2.sum())


def _stats(imgs, raw, mask, geo):
    """Noise and bias of ``imgs`` (filtered renders) against ``raw`` (the same renders unfiltered)."""
    from mitsuspray.analysis import analyse_image

    mean, raw_mean = imgs.mean(0), raw.mean(0)
    scale = raw_mean[mask].mean()
    noise = math.sqrt(imgs.var(0, ddof=1)[mask].mean()) / scale
    # bias^2 = E[d_a d_b]: the filter's change of the mean from two disjoint halves of the
    # seeds, whose noises are independent (no variance model needed)
    d_a = imgs[0::2].mean(0) - raw[0::2].mean(0)
    d_b = imgs[1::2].mean(0) - raw[1::2].mean(0)
    bias_px = math.sqrt(max(float((d_a * d_b)[mask].mean()), 0.0)) / scale
    mb = _blocks(mask.astype(float)) > 0.99  # blocks wholly in the spray
    bias_blk = (math.sqrt(max(float((_blocks(d_a) * _blocks(d_b))[mb].mean()), 0.0))
                / _blocks(raw_mean)[mb].mean())
    b, br = B._axial_bins(mean * mask, geo), B._axial_bins(raw_mean * mask, geo)
    sel = br > 0.01 * br.sum()
    pen = np.array([analyse_image(im, geo).penetration_m for im in imgs])
    return {"noise_px": noise, "bias_px": bias_px, "bias_block4": bias_blk,
            "total_dev": float((mean * mask).sum() / (raw_mean * mask).sum() - 1),
            "worst_bin_dev": float(np.max(np.abs(b[sel] / br[sel] - 1))),
            "penetration_mm": 1e3 * float(pen.mean()),
            "penetration_sd": float(pen.std(ddof=1) / pen.mean())}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seeds", type=int, default=8)
    ap.add_argument("--spp", type=int, default=128)
    ap.add_argument("--res", type=int, default=512)
    ap.add_argument("--out", default=str(RESULTS))
    args = ap.parse_args(argv)
    if args.seeds < 4:
        raise SystemExit("--seeds must be >= 4 (the bias takes two disjoint halves of the seeds)")

    from mitsuspray import engine as render
    from mitsuspray.models.diffusion import incoherent_ms_image
    from mitsuspray.medium import voxelize

    cloud, src = B._snapshot()
    inp, _ = B._inputs(cloud, args.res)
    geo = inp.geometry
    ss = render.render_snapshot(None, inputs=inp, spp=256, seed=77, max_scattering_order=1).image
    grid = voxelize(cloud, inp.optics, geo)
    ims = incoherent_ms_image(cloud, geo, inp.optics, grid)
    mask = ss > 0.05 * ss.max()
    raw, secs = [], []
    for s in range(1, args.seeds + 1):
        r = render.render_snapshot(None, inputs=inp, spp=args.spp, seed=s)
        raw.append(r.image)
        secs.append(r.seconds)
        print(f"seed {s}: {r.seconds:.1f} s", flush=True)
    raw = np.asarray(raw)
    m, v = raw.mean(0), raw.var(0, ddof=1)
    rel = np.sqrt(v[mask]) / m[mask]
    vs = np.sort(v[mask])[::-1]
    cum = np.cumsum(vs) / vs.sum()
    tail = top_share(raw[:, mask] - m[mask])
    # the same statistic of Gaussian noise with this variance map (independent of the render)
    rng = np.random.default_rng(0)
    g = rng.standard_normal(raw[:, mask].shape) * np.sqrt(v[mask])
    tail_normal = top_share(g - g.mean(0))
    width = mask.sum(axis=1)
    voxel_px = float(grid.voxel_size_m) / geo.pixel_size_m
    out = {"snapshot": src, "resolution": args.res, "spp": args.spp, "seeds": args.seeds,
           "lens": inp.scene.camera.lens, "render_seconds_mean": float(np.mean(secs)),
           "spray_pixels": int(mask.sum()), "pixel_mm": geo.pixel_size_m * 1e3,
           "voxel_px": voxel_px,
           "spray_width_px": {"median": float(np.median(width[width > 0])), "max": int(width.max())},
           "noise": {"rms_rel_per_px": float(math.sqrt(v[mask].mean()) / m[mask].mean()),
                     "median_rel_sd_per_px": float(np.median(rel)),
                     "variance_share_top1pc": float(cum[int(0.01 * len(vs))]),
                     "variance_share_top10pc": float(cum[int(0.10 * len(vs))]),
                     "top1pc_deviation_share": tail, "top1pc_deviation_share_normal": tail_normal},
           "filters": []}
    filters = [("none", 0.0, lambda im, s: im)]
    for s in SIGMAS_PX:
        filters += [("gaussian", s, lambda im, s: gaussian(im, s)),
                    ("ratio, single-scattering guide", s, lambda im, s: ratio_filter(im, ss, s)),
                    ("ratio, incoherent_ms guide", s, lambda im, s: ratio_filter(im, ims, s))]
    for name, s, fn in filters:
        row = {"filter": name, "sigma_px": s,
               **_stats(np.asarray([fn(im, s) for im in raw]), raw, mask, geo)}
        # 1 % per pixel at spp * (noise / 1 %)^2, the render time in proportion
        row["seconds_to_1pc_per_px"] = float(np.mean(secs) * (row["noise_px"] / 0.01) ** 2)
        row["within_tolerances"] = bool(abs(row["total_dev"]) <= 0.01 and row["worst_bin_dev"] <= 0.03
                                   and abs(row["penetration_mm"] / out["filters"][0]["penetration_mm"] - 1)
                                   <= 0.002) if out["filters"] else True
        out["filters"].append(row)
        print(f"{name:32s} s={s:g}: noise/px {100 * row['noise_px']:.2f} %  bias/px "
              f"{100 * row['bias_px']:.1f} %  bias/4x4 {100 * row['bias_block4']:.1f} %  total "
              f"{100 * row['total_dev']:+.2f} %  worst bin {100 * row['worst_bin_dev']:.1f} %  pen "
              f"{row['penetration_mm']:.3f} mm", flush=True)
    res = Path(args.out)
    res.mkdir(parents=True, exist_ok=True)
    (res / "pixel_noise.json").write_text(json.dumps(out, indent=2))
    _write_md(out, res / "pixel_noise.md")
    return 0


def _write_md(o, path):
    n = o["noise"]
    pen0 = o["filters"][0]["penetration_mm"]
    L = [f"# Per-pixel noise of the {o['resolution']} x {o['resolution']} reference render "
         "(validation/study_pixel_noise.py)", "",
         f"{o['snapshot']}; {o['resolution']} x {o['resolution']} px ({o['pixel_mm']:.4f} mm per "
         f"pixel), the scene's lens ({o['lens']}), default render, {o['seeds']} seeds at "
         f"{o['spp']} spp ({o['render_seconds_mean']:.1f} s per render). {o['spray_pixels']} spray "
         f"pixels; the spray is {o['spray_width_px']['median']:.0f} px wide at the median row "
         f"({o['spray_width_px']['max']} at most), a voxel is {o['voxel_px']:.1f} px.", "",
         "## 1. The noise", "",
         f"- RMS per-pixel noise over the spray: {100 * n['rms_rel_per_px']:.1f} % (the bench's "
         f"definition); median relative standard deviation per pixel {100 * n['median_rel_sd_per_px']:.1f} %.",
         f"- Share of the variance in the noisiest 1 % of the spray pixels: "
         f"{100 * n['variance_share_top1pc']:.0f} %; in the noisiest 10 %: {100 * n['variance_share_top10pc']:.0f} %.",
         f"- Tail: the largest 1 % of the squared deviations from the per-pixel mean (every seed "
         f"and spray pixel) hold {100 * n['top1pc_deviation_share']:.0f} % of their sum; Gaussian noise "
         f"with the same variance map holds {100 * n['top1pc_deviation_share_normal']:.0f} %. "
         f"Removing that tail entirely would cut the variance at most "
         f"{1 / (1 - n['top1pc_deviation_share'] + n['top1pc_deviation_share_normal']):.2f}x.", "",
         "## 2. Smoothing: noise against bias", "",
         "Bias: RMS of the filter's change of the mean image, relative to the mean spray radiance, "
         "as sqrt(E[d_a d_b]) of two disjoint halves of the seeds (their noise is independent, so "
         "it cancels), per pixel and per 4 x 4 block wholly in the spray. 'seconds to 1 %': the "
         "render time that would bring the filtered per-pixel noise to 1 % (noise^2 x time "
         "constant), without preparation and compilation. The reference's tolerances: 1 % in "
         "total, 3 % per 5-mm bin, 0.2 % in penetration.", "",
         "| filter | sigma (px) | noise per px | bias per px | bias per 4x4 | total | worst 5-mm bin "
         "| penetration (mm) | s to 1 % per px | within tolerances |",
         "|---|---:|---:|---:|---:|---:|---:|---:|---:|---|"]
    for r in o["filters"]:
        L.append(f"| {r['filter']} | {r['sigma_px']:g} | {100 * r['noise_px']:.2f} % | "
                 f"{100 * r['bias_px']:.1f} % | {100 * r['bias_block4']:.1f} % | "
                 f"{100 * r['total_dev']:+.2f} % | {100 * r['worst_bin_dev']:.1f} % | "
                 f"{r['penetration_mm']:.3f} ({100 * (r['penetration_mm'] / pen0 - 1):+.2f} %) | "
                 f"{r['seconds_to_1pc_per_px']:.0f} | {'yes' if r['within_tolerances'] else 'no'} |")
    ok = [r for r in o["filters"][1:] if r["within_tolerances"] and r["seconds_to_1pc_per_px"] <= 30]
    L += ["", "Filters within the tolerances that reach 1 % per pixel in <= 30 s of rendering: "
          + (", ".join(f"{r['filter']} sigma {r['sigma_px']:g}" for r in ok) if ok else "none") + "."]
    path.write_text("\n".join(L) + "\n")


if __name__ == "__main__":
    raise SystemExit(main())
