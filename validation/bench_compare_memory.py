"""Peak memory of ``compare`` per frame pixel (tracemalloc: every NumPy array is counted).

Backs ``mitsuspray.compare.shots.WORK_BYTES_PER_PX`` (the check of the
frames' declared size against ``grid.memory_limit_MB`` before any frame is decoded): frames of
the ``eq12`` image of the bundled sample at 0.5 ms on an N x N grid, blurred to the 64-px
scene's resolution (12-bit TIFF, a few noisy
shots and a background stack), compared with ``eq12`` in a fresh process per size; reports the
peak traced memory of the ``compare`` call and its share per pixel, and the pre-decoding
estimate for the same set.

    python validation/bench_compare_memory.py [N ...] [--shots=K,...]   # -> validation/results/compare_memory.md
"""

from __future__ import annotations

import json
import subprocess
import sys
import tempfile
from pathlib import Path

ONE = r"""
import json, sys, tracemalloc, warnings
from pathlib import Path
import numpy as np
from mitsuspray import compare, io, pipeline, scene
from mitsuspray.compare import shots
from mitsuspray.instrument import frames

n_px, n_shots, root = int(sys.argv[1]), int(sys.argv[2]), Path(sys.argv[3])
warnings.simplefilter("ignore")
case = io.read_case(io.sample_case_path())
small = scene.load_scene(scene.scenes_dir() / "small_test.toml")
t = 0.0005
px = scene.place(small, case.snapshot(t)).pixel_size_m * 64 / n_px
cal = compare.Calibration(px, (n_px / 2, n_px * 2.5 / 64), (0.0, 1.0))
shape = (n_px, n_px)
sc = scene.with_overrides(small, {"grid.memory_limit_MB": 60000})
scc, gm = compare.scene_for_calibration(sc, cal, shape)
img = compare.to_measurement_grid(pipeline.run_snapshot(case.snapshot(t), scc, ("eq12",)).images["eq12"],
                                  cal, gm, shape)
from scipy.ndimage import gaussian_filter
img = gaussian_filter(img, n_px / 64.0)  # the 64-px scene's resolution: one connected spray
img /= img.max()
rng = np.random.default_rng(0)
(root / "shots").mkdir(parents=True, exist_ok=True)
for k in range(n_shots):
    f = 100.0 + 3000.0 * img * (1 + 0.03 * rng.standard_normal()) + rng.normal(0, 5, shape)
    frames.write_tiff_frames(root / "shots" / f"shot_{k}.tif", np.clip(f, 0, 4095), bit_depth=12)
frames.write_tiff_frames(root / "bg.tif", np.clip(100.0 + rng.normal(0, 5, (2,) + shape), 0, 4095), bit_depth=12)
del img, f
m = compare.measurement_from_pattern(str(root / "shots" / "*.tif"), cal, background=root / "bg.tif", time_s=t)
est = n_px * n_px * (8 * (n_shots + 2) + shots.WORK_BYTES_PER_PX)  # what check_frame_memory bounds
tracemalloc.start()
res = compare.compare(case, m, None, scene=sc, models=("eq12",), figures=False)
cur, peak = tracemalloc.get_traced_memory()
tracemalloc.stop()
print(json.dumps({"n_px": n_px, "pixels": n_px * n_px, "shots": n_shots, "background_frames": 2,
                  "peak_bytes": peak, "estimate_bytes": est,
                  "penetration_mm": res.row(t, "measurement")["penetration_m"] * 1e3}))
"""


def measure(n_px: int, n_shots: int = 3) -> dict:
    with tempfile.TemporaryDirectory() as tmp:
        out = subprocess.run([sys.executable, "-c", ONE, str(n_px), str(n_shots), tmp],
                             capture_output=True, text=True, check=True).stdout
    return json.loads(out.strip().splitlines()[-1])


def main(sizes, shot_counts) -> None:
    root = Path(__file__).resolve().parents[1]
    rows = [measure(n, k) for k in shot_counts for n in sizes]
    lines = ["# compare memory per frame pixel (bench_compare_memory.py)", "",
             "Peak traced memory (tracemalloc) of one `compare` call: one time, K noisy 12-bit TIFF "
             "shots and a 2-frame background stack of the `eq12` image of the bundled sample at 0.5 ms, "
             "compared with `eq12` (`scenes/small_test.toml`, camera from the calibration), figures off.", "",
             "| frame | shots K | peak MiB | peak B/pixel | of which frames (8 B x (K + 2)) | bound B/pixel |",
             "|---|---:|---:|---:|---:|---:|"]
    for r in rows:
        px = r["pixels"]
        lines.append(f"| {r['n_px']}² | {r['shots']} | {r['peak_bytes'] / 2**20:.0f} | {r['peak_bytes'] / px:.1f} | "
                     f"{8 * (r['shots'] + 2)} | {r['estimate_bytes'] / px:.1f} |")
    lines += ["", "The bound is what `compare` checks against `grid.memory_limit_MB` before decoding any "
              "frame: 8 B per pixel of every shot and background frame plus "
              "`WORK_BYTES_PER_PX` for the analysis; the peak must stay below it.", ""]
    out = root / "validation" / "results" / "compare_memory.md"
    out.write_text("\n".join(lines))
    print("\n".join(lines))
    print(json.dumps(rows))


if __name__ == "__main__":
    args = [a for a in sys.argv[1:] if not a.startswith("--shots=")]
    shots = [int(v) for a in sys.argv[1:] if a.startswith("--shots=") for v in a.split("=")[1].split(",")]
    main([int(a) for a in args] or [512, 1024], shots or [3, 20])
