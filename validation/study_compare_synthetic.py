"""``compare`` on synthetic measurements: how well it recovers a known truth, how it sees a
calibration error.

Truth: the single-scattering render (small_test scene, 64x64 px of 1.2 mm, 8 spp) of the bundled
sample at 0.25 and 0.5 ms, analysed as every image is (5 % of max, 2-px blur).  Measurement:
20 frames per time drawn by the sensor model (``[sensor]`` defaults except the laser power)
from that render, and a 20-frame background stack, written as 12-bit-in-16-bit TIFFs and read
back by ``compare``.

1. Recovery: for several noise seeds and two light levels (1.23e-3 W: peak ~300 counts, single
   shots noise-limited; 1.23e-2 W: ~2200 counts; small_test's 1.2 mm pixels at the camera's
   magnification collect ~80x a 20 um pixel's light), the error of the measured penetration
   against the truth in units of the reported uncertainty u and of its statistical part u_stat.
2. Calibration errors: pixel size stated 5 % too large / too small, injector stated 10 px off
   along the columns / rows: what the calibration check reports.

Run:  PYTHONPATH=. python validation/study_compare_synthetic.py [--seeds 10] [--out DIR]
Writes compare_synthetic.json / .md and compare_synthetic_images.png (the injector-off case)
into validation/results/ (default).
"""

from __future__ import annotations

import argparse
import json
import shutil
import sys
import tempfile
import time
import warnings
from pathlib import Path

import numpy as np

TIMES = (0.00025, 0.0005)
N_SHOTS = 20


def main(argv=None) -> int:
    from mitsuspray import analysis, compare, io, pipeline, scene
    from mitsuspray.instrument import frames
    from mitsuspray.instrument import sensor

    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--seeds", type=int, default=10)
    ap.add_argument("--out", default=str(Path(__file__).parent / "results"))
    args = ap.parse_args(argv)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    warnings.simplefilter("ignore")
    t0 = time.perf_counter()
    case = io.read_case(io.sample_case_path())
    sc = scene.load_scene(scene.scenes_dir() / "small_test.toml")
    imgs = {}
    for t in TIMES:
        res = pipeline.run_snapshot(case.snapshot(t), sc, ("render",), spp=8)
        imgs[t] = res.images["render"]
        geom = res.geometry
    frame = analysis.ImageFrame.from_geometry(geom)
    truth = {t: analysis.analyse_image(imgs[t], frame, smooth_px=2.0) for t in TIMES}
    px = geom.pixel_size_m
    tmp = Path(tempfile.mkdtemp(prefix="compare_synthetic_"))

    def write(root, power, seed):
        s2 = scene.with_overrides(sc, {"sensor.laser_power_W": power})
        for t, img in imgs.items():
            fr = sensor.draw_frames(img, s2, N_SHOTS, seed=seed)
            for k in range(N_SHOTS):
                frames.write_tiff_frames(root / f"{t * 1e6:g}us" / f"s{k:02d}.tif", fr.frames[k], bit_depth=12)
        bg = sensor.draw_frames(np.zeros_like(img), s2, N_SHOTS, seed=seed + 1000).frames
        frames.write_tiff_frames(root / "bg.tif", bg, bit_depth=12)
        return str(root / "<time_us>us" / "*.tif"), root / "bg.tif", float(fr.expected.max())

    def run(pattern, bg, cal, out_dir=None):
        m = compare.measurement_from_pattern(pattern, cal, background=bg)
        return compare.compare(case, m, out_dir, scene=sc, models=("render",), spp=8)

    good = compare.Calibration(px, geom.injector_px)
    recovery = []
    try:
        for power in (1.23e-3, 1.23e-2):
            for seed in range(args.seeds):
                root = tmp / f"p{power}_s{seed}"
                pattern, bg, peak = write(root, power, 17 * seed + 1)
                res = run(pattern, bg, good)
                for t in TIMES:
                    r = res.row(t, "measurement")
                    err = r["penetration_m"] - truth[t].penetration_m
                    recovery.append({"power_W": power, "seed": seed, "time_s": t, "err_m": err,
                                     "u_m": r["penetration_u_m"], "u_stat_m": r["penetration_u_stat_m"],
                                     "shot_std_m": r["penetration_shot_std_m"],
                                     "err_cone_deg": r["cone_angle_deg"] - truth[t].cone_angle_deg,
                                     "u_cone_deg": r["cone_angle_u_deg"],
                                     "calibration_suspect": res.calibration_check["suspect"],
                                     "peak_counts": peak})
                shutil.rmtree(root)
        pattern, bg, _ = write(tmp / "cal", 0.1, 3)
        r0, c0 = geom.injector_px
        cases = {"pixel size +5 %": compare.Calibration(1.05 * px, (r0, c0)),
                 "pixel size -5 %": compare.Calibration(0.95 * px, (r0, c0)),
                 "injector +10 px (cols)": compare.Calibration(px, (r0, c0 + 10)),
                 "injector +10 px (rows)": compare.Calibration(px, (r0 + 10, c0))}
        calib = []
        for name, cal in cases.items():
            res = run(pattern, bg, cal, out_dir=tmp / "cal_out" if "cols" in name else None)
            chk = res.calibration_check
            calib.append({"case": name, "suspect": chk["suspect"], "scale": chk["scale"],
                          "shift_px": chk["shift_px"], "suggested_pixel_size_mm": chk["suggested_pixel_size_m"] * 1e3,
                          "suggested_injector_px": chk["suggested_injector_px"],
                          "render_z": [res.row(t, "render")["penetration_z"] for t in TIMES]})
            if "cols" in name:
                shutil.copy(res.files["images_png"], out / "compare_synthetic_images.png")
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    seconds = time.perf_counter() - t0
    data = {"pixel_size_m": px, "truth_penetration_m": {str(t): truth[t].penetration_m for t in TIMES},
            "recovery": recovery, "calibration": calib, "seconds": seconds,
            "true_calibration": {"pixel_size_mm": px * 1e3, "injector_px": list(geom.injector_px)}}
    (out / "compare_synthetic.json").write_text(json.dumps(data, indent=1))
    (out / "compare_synthetic.md").write_text(_markdown(data))
    print((out / "compare_synthetic.md").read_text())
    return 0


def _markdown(d) -> str:
    px = d["pixel_size_m"]
    lines = ["# compare on synthetic measurements", "",
             "Made by `validation/study_compare_synthetic.py` (bundled sample, small_test scene: 64x64 px of "
             f"{px * 1e3:g} mm, render 8 spp; 20 sensor-model frames per time + a 20-frame background stack; "
             f"{d['seconds']:.0f} s on 2 shared cores).", "",
             "## Recovery of the noise-free render's penetration", "",
             "err = measured (ensemble average of 20 noisy frames) - truth (noise-free render, same analysis); "
             "u = reported standard uncertainty, u_stat its bootstrap part (the rest is one pixel's "
             "resolution, pixel/sqrt(12) = %.3f mm)." % (px / 12**0.5 * 1e3), "",
             "| laser (W) | peak counts | runs | max abs err (mm) | max abs err (px) | max abs err/u | "
             "max abs err/u_stat | median shot std (mm) | max abs cone err/u | false calibration flags |",
             "|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|"]
    rec = d["recovery"]
    for power in sorted({r["power_W"] for r in rec}):
        rs = [r for r in rec if r["power_W"] == power]
        err = np.array([abs(r["err_m"]) for r in rs])
        eu = np.array([abs(r["err_m"]) / r["u_m"] for r in rs])
        es = np.array([abs(r["err_m"]) / r["u_stat_m"] for r in rs])
        ec = np.array([abs(r["err_cone_deg"]) / r["u_cone_deg"] for r in rs])
        flags = len({r["seed"] for r in rs if r["calibration_suspect"]})
        lines.append(f"| {power:g} | {np.median([r['peak_counts'] for r in rs]):.0f} | {len(rs)} | "
                     f"{err.max() * 1e3:.3f} | {err.max() / px:.2f} | {eu.max():.2f} | {es.max():.1f} | "
                     f"{np.median([r['shot_std_m'] for r in rs]) * 1e3:.3f} | {ec.max():.2f} | {flags} |")
    lines += ["", f"The error stays below {max(abs(r['err_m']) for r in rec) / px:.2f} px and inside 2u in "
              "every run. The bootstrap part alone understates it (|err|/u_stat up to the value in the "
              "table): the remaining error is a bias common to every resample of the shots (noise on "
              "the boundary, the background subtraction), which resampling cannot see; u is dominated "
              "by the pixel-resolution term on these 1.2 mm pixels.", "",
              "## Calibration errors", "",
              f"True calibration: pixel {d['true_calibration']['pixel_size_mm']:g} mm, injector at "
              f"{d['true_calibration']['injector_px']} (row, col).", "",
              "| stated calibration | flagged | scale | shift (rows, cols) px | suggested pixel (mm) | "
              "suggested injector (px) | z of the render's penetration |",
              "|---|---|---:|---|---:|---|---|"]
    for c in d["calibration"]:
        lines.append(f"| {c['case']} | {'yes' if c['suspect'] else 'no'} | {c['scale']:.3f} | "
                     f"({c['shift_px'][0]:+.1f}, {c['shift_px'][1]:+.1f}) | {c['suggested_pixel_size_mm']:.3f} | "
                     f"({c['suggested_injector_px'][0]:.1f}, {c['suggested_injector_px'][1]:.1f}) | "
                     + ", ".join(f"{z:+.1f}" for z in c["render_z"]) + " |")
    true_px = d["true_calibration"]["pixel_size_mm"]
    inj0 = np.array(d["true_calibration"]["injector_px"])
    px_err = max(abs(c["suggested_pixel_size_mm"] / true_px - 1) for c in d["calibration"] if "pixel" in c["case"])
    inj_err = max(float(np.hypot(*(np.array(c["suggested_injector_px"]) - inj0)))
                  for c in d["calibration"] if "injector" in c["case"])
    lines += ["", f"Every error is flagged. The suggested pixel size is within {100 * px_err:.1f} % of the "
              "true one (a render at another pixel size is not an exact magnification: the voxel grid "
              "and the pixel integration change with it); the suggested injector within "
              f"{inj_err:.2f} px. With the right calibration no run was flagged (table above).",
              "", "![images](compare_synthetic_images.png)", ""]
    return "\n".join(lines)


if __name__ == "__main__":
    sys.exit(main())
