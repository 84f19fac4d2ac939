"""Would a kernel estimate of the radiance lower the field estimator's noise per pixel at an
acceptable bias? Measured, and not adopted: on the bundled sample at 0.25, 0.5 and 1 ms, orders
>= 2 alone (``ms_field.field_image``; the scene's thin lens and voxels).

The kernel: the emission toward the camera as each occupied voxel's own band-mean
last-scattering coefficient ``beta_bar`` times the "radiance" ``j / beta_bar`` averaged over the
occupied voxels by a Gaussian of sigma voxels per axis (normalised over the occupied voxels).
It would be unbiased if ``j / beta_bar`` were smooth from voxel to voxel. It is not: the study
also reports the correlation, over axial neighbours, of ``j / beta_bar`` with the voxel's own
extinction (light once scattered is densest in the voxels where it scattered, and the shelter
weight of a dense voxel is its own), which is the bias the kernel makes.

Each snapshot's photons are traced once per seed (8 seeds of 2^22 photons) and every kernel is
applied to the same traces, so a kernel's difference from the plain estimate is its own effect
and not another seed's noise:
- noise per pixel of one 2^22-photon render (``analysis.pixel_noise`` over seed pairs), at the
  scene's 192 x 320 and at 512 x 512;
- bias: the 8-seed mean with the kernel against the 8-seed mean without (the reference): total,
  worst 5-mm axial bin (> 5 % of the brightest), and the RMS per-pixel difference over the spray
  beyond its own noise (estimated from the difference of the two 4-seed halves).

    python validation/study_field_radiance_kernel.py     -> results/field_radiance_kernel.{md,json}

Measured before the field's aimed directions existed: it runs the photon pass with ``aim=0.0``
so that it reproduces its results file.
"""

from __future__ import annotations

import json
import math
import os
from pathlib import Path

import numpy as np
from scipy import ndimage

from mitsuspray import analysis, io, scene
from mitsuspray import engine as render
from mitsuspray.engine import _field_kernels
from mitsuspray.engine import ms_field
from mitsuspray.engine.camera import lens_half_angle_rad

from bench_field import bins

OUT = Path(__file__).parent / "results"
PHOTONS, SEEDS = 1 << 22, tuple(range(8))
#: (label, sigma in voxels along (sheet, spray axis, camera))
KERNELS = [("none", (0, 0, 0)), ("axis 0.5", (0, 0.5, 0)), ("axis 1", (0, 1, 0)), ("axis 1.5", (0, 1.5, 0)),
           ("axis 2", (0, 2, 0)), ("sheet 1", (1, 0, 0)), ("sheet+axis 1", (1, 1, 0)),
           ("all 1", (1, 1, 1))]
RESOLUTIONS = [(320, 192), (512, 512)]


def smooth_radiance(j, lut, beta_t, edges, shape, sigma_vox):
    """``j`` (occupied voxels, the kernel's order) as ``beta_bar x G * (j / beta_bar)`` over the
    occupied voxels (``lut``: voxel -> occupied index or -1; ``beta_t`` (B, V) band-major)."""
    dom = (2.0 * np.pi * (np.cos(edges[:-1]) - np.cos(edges[1:]))).astype(np.float32)
    bbar = (dom @ beta_t).astype(np.float64) / float(dom.sum())
    vox = np.flatnonzero(lut >= 0)
    li = lut[vox]
    ok = bbar[li] > 0
    vox, li = vox[ok], li[ok]
    rad = np.zeros(lut.size)
    rad[vox] = j[li] / bbar[li]
    mask = np.zeros(lut.size)
    mask[vox] = 1.0
    num = ndimage.gaussian_filter(rad.reshape(shape), sigma_vox, mode="constant", truncate=3.0).ravel()
    den = ndimage.gaussian_filter(mask.reshape(shape), sigma_vox, mode="constant", truncate=3.0).ravel()
    out = j.copy()
    out[li] = bbar[li] * num[vox] / den[vox]
    return out


def density_correlation(j, lut, beta_t, edges, sig_t, shape):
    """Pearson correlation, over pairs of occupied axial neighbours, of the change of
    log(j / beta_bar) with the change of log(sigma_t)."""
    dom = (2.0 * np.pi * (np.cos(edges[:-1]) - np.cos(edges[1:]))).astype(np.float32)
    bbar = (dom @ beta_t).astype(np.float64) / float(dom.sum())
    L = lut.reshape(shape)
    a, b = L[:, :-1, :].ravel(), L[:, 1:, :].ravel()
    ok = (a >= 0) & (b >= 0)
    a, b = a[ok], b[ok]
    ok = (j[a] > 0) & (j[b] > 0) & (bbar[a] > 0) & (bbar[b] > 0)
    a, b = a[ok], b[ok]
    vox = np.empty(int(lut.max()) + 1, np.int64)
    vox[lut[lut >= 0]] = np.flatnonzero(lut >= 0)
    s = np.asarray(sig_t, float).ravel()
    ok = (s[vox[a]] > 0) & (s[vox[b]] > 0)
    a, b = a[ok], b[ok]
    dr = np.log(j[b] / bbar[b]) - np.log(j[a] / bbar[a])
    ds = np.log(s[vox[b]]) - np.log(s[vox[a]])
    return float(np.corrcoef(dr, ds)[0, 1])


class _TraceOnce:
    """Stands in for the kernels module in ms_field: trace_source runs once per seed, later
    calls return its emission after the current kernel (``self.sigma``); ``self.last`` keeps
    each seed's unsmoothed emission and the trace's arrays."""

    def __init__(self, shape):
        self.memo = {}
        self.shape = shape
        self.sigma = (0, 0, 0)

    def __getattr__(self, name):
        if name != "trace_source":
            return getattr(_field_kernels, name)

        def trace(*a):
            key = (a[0], a[10])  # photons, seed
            if key not in self.memo:
                counts = _field_kernels.trace_source(*a)
                self.memo[key] = (a[30].sum(axis=0), counts, a[25], a[26], a[22], a[23], a[24], a[11])
            j, counts, lut, beta_t, lo, dth, nb, sig_t = self.memo[key]
            edges = lo + dth * np.arange(nb + 1)
            a[30][:] = 0.0
            a[30][0] = smooth_radiance(j, lut, beta_t, edges, self.shape, self.sigma) if any(self.sigma) else j
            return counts
        return trace


def spray_mask(m):
    blur = ndimage.gaussian_filter(m, 2.0)
    return (blur > 0.05 * blur.max()) & (m > 0)


def main():
    load_start = os.getloadavg()
    spec = scene.default_scene()
    lens_tan = math.tan(lens_half_angle_rad(spec))
    rows = {}
    for t in (2.5e-4, 5e-4, 1e-3):
        cloud = io.read_snapshot(io.sample_case_path(), time=t)
        inputs = render.prepare(cloud, spec)
        px_mm = inputs.geometry.pixel_size_m * 1e3
        proxy = _TraceOnce(inputs.medium.shape)
        ms_field.fk = proxy
        try:
            ims = {}
            for res in RESOLUTIONS:
                for label, sig in KERNELS:
                    proxy.sigma = sig
                    ims[res, label] = [ms_field.field_image(
                        inputs, inputs.grid, res[0], res[1], lens_tan,
                        ms_field.FieldSettings(photons=PHOTONS, seed=s, aim=0.0))[0] for s in SEEDS]
        finally:
            ms_field.fk = _field_kernels
        j, _, lut, beta_t, lo, dth, nb, sig_t = next(iter(proxy.memo.values()))
        corr = density_correlation(j, lut, beta_t, lo + dth * np.arange(nb + 1), sig_t, inputs.medium.shape)
        print(f"{t * 1e3:g} ms: correlation of the radiance with the voxel's extinction {corr:.2f}", flush=True)
        snap = {"density_correlation": corr}
        for label, _ in KERNELS:
            r = {}
            for res in RESOLUTIONS:
                im = ims[res, label]
                r[f"noise_{res[1]}x{res[0]}"] = float(np.mean([analysis.pixel_noise(im[i], im[i + 1])
                                                             for i in range(0, len(SEEDS), 2)]))
            ref = ims[RESOLUTIONS[0], "none"]
            im = ims[RESOLUTIONS[0], label]
            R, S = np.mean(ref, 0), np.mean(im, 0)
            h = len(SEEDS) // 2
            dA = np.mean(im[:h], 0) - np.mean(ref[:h], 0)
            dB = np.mean(im[h:], 0) - np.mean(ref[h:], 0)
            sp = spray_mask(R)
            rel = ((S - R) / R)[sp]
            noise_d = float(np.sqrt(np.mean((((dA - dB) / 2) / R)[sp] ** 2)))
            rms = float(np.sqrt(np.mean(rel ** 2)))
            _, worst, _ = bins(S, R, px_mm * 192 / RESOLUTIONS[0][1])
            r.update({"total": float(S.sum() / R.sum() - 1), "worst_5mm_bin_above_5pct": worst,
                      "rms_per_px": rms, "rms_noise": noise_d,
                      "rms_beyond_noise": float(math.sqrt(max(rms ** 2 - noise_d ** 2, 0.0))),
                      "worst_px_p99": float(np.quantile(np.abs(rel), 0.99))})
            snap[label] = r
            print(f"{t * 1e3:g} ms {label}: {r}", flush=True)
        rows[f"{t * 1e3:g} ms"] = snap
    OUT.mkdir(exist_ok=True)
    load = {"start": load_start, "end": os.getloadavg(), "cores": os.cpu_count()}
    (OUT / "field_radiance_kernel.json").write_text(json.dumps({"rows": rows, "kernels": KERNELS,
                                                                "photons": PHOTONS, "seeds": len(SEEDS),
                                                                "load_average": load}, indent=1))
    L = ["# A kernel estimate of the radiance in the field estimator: noise against bias", "",
         "`python validation/study_field_radiance_kernel.py`: the bundled sample, orders >= 2 alone "
         "(ms_field.field_image), the scene's thin lens and voxels; the emission toward the camera as each voxel's "
         "own band-mean last-scattering coefficient times the radiance (emission / that coefficient) averaged over "
         "the occupied voxels by a Gaussian of sigma voxels along (sheet, spray axis, camera). Not adopted: the bias "
         "exceeds the issue's 2 % per pixel long before the noise halves. The same "
         f"{len(SEEDS)} traces of {PHOTONS:.3g} photons for every kernel. Noise: one render's per pixel "
         "(analysis.pixel_noise, mean over seed pairs). Bias: the 8-seed mean against the 8-seed mean of "
         "'none' at 192 x 320 (total, worst 5-mm bin above 5 % of the brightest, RMS per pixel over the spray, "
         "that RMS beyond the difference's own noise from two 4-seed halves, 99th percentile of |difference|).", ""]
    for snap, rs in rows.items():
        L += [f"## {snap}", "",
              "Correlation, over axial neighbours, of the change of log(j / beta_bar) with the change of the voxel's "
              f"log sigma_t (one trace): {rs['density_correlation']:.2f}.", "",
              "| kernel (sigma, voxels) | noise 192x320 | noise 512x512 | total | worst 5-mm bin "
              "| RMS per px (its noise) | beyond noise | p99 per px |", "|---|---:|---:|---:|---:|---:|---:|---:|"]
        for (label, sig) in KERNELS:
            r = rs[label]
            L.append(f"| {label} {tuple(sig)} | {100 * r['noise_192x320']:.2f} % | {100 * r['noise_512x512']:.2f} % | "
                     f"{100 * r['total']:+.2f} % | {100 * r['worst_5mm_bin_above_5pct']:.2f} % | "
                     f"{100 * r['rms_per_px']:.2f} % ({100 * r['rms_noise']:.2f} %) | "
                     f"{100 * r['rms_beyond_noise']:.2f} % | {100 * r['worst_px_p99']:.2f} % |")
        L.append("")
    L.append(f"Load average {load['start'][0]:.1f} at the start, {load['end'][0]:.1f} at the end "
             f"({load['cores']} cores).")
    (OUT / "field_radiance_kernel.md").write_text("\n".join(L) + "\n")
    print("\n".join(L))


if __name__ == "__main__":
    main()
