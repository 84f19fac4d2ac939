"""The field estimator's speed against its code before the kernel rewrite, in one run.

The reference is ``mitsuspray/engine/ms_field.py`` and ``_field_kernels.py`` at commit
``REF_COMMIT`` (read with ``git show``, imported from a cache folder under the temporary
directory). Both estimate the bundled 1 ms snapshot's orders >= 2 at the scene's resolution
from the same prepared inputs, seeds and settings, in alternation (best of ``--repeat`` per
configuration: the machine is shared, so only the ratio of the two is a measure), with the
seconds of each step (bands, photons, camera pass) and photons per second.

Same estimator: per seed, the two images' totals and 5-mm axial bins (relative difference);
then the mean of 4 seeds of each, total and 5-mm bins against the bins' seed-to-seed error.

    python validation/bench_field_speed.py [--quick]   -> results/field_speed.{md,json}
"""

from __future__ import annotations

import argparse
import importlib
import json
import math
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from mitsuspray import io, scene
from mitsuspray import engine as render
from mitsuspray.engine import ms_field
from mitsuspray._checks import pass_seed
from mitsuspray.engine.driver import LIGHT_PASS
from mitsuspray.engine.camera import lens_half_angle_rad

ROOT = Path(__file__).resolve().parents[1]
OUT = Path(__file__).parent / "results"
#: The last commit before the kernel rewrite (scalar traversal, band-major bands, in-kernel
#: emission): the reference the new code is timed against.
REF_COMMIT = "540ca12"


def load_reference(commit: str = REF_COMMIT):
    """The field estimator module at ``commit`` (its kernels imported next to it)."""
    d = Path(tempfile.gettempdir()) / f"mitsuspray-field-ref-{commit}"
    d.mkdir(exist_ok=True)
    for src, name in (("mitsuspray/engine/_field_kernels.py", "_field_kernels_ref"),
                      ("mitsuspray/engine/ms_field.py", "ms_field_ref")):
        text = subprocess.run(["git", "show", f"{commit}:{src}"], cwd=ROOT, capture_output=True,
                              text=True, check=True).stdout
        text = text.replace("from mitsuspray.engine import _field_kernels as fk", "import _field_kernels_ref as fk")
        p = d / f"{name}.py"
        if not p.exists() or p.read_text() != text:  # keeps numba's cache next to it valid
            p.write_text(text)
    if str(d) not in sys.path:
        sys.path.insert(0, str(d))
    return importlib.import_module("ms_field_ref")


def axial_bins(img, px_mm, mm=5.0):
    nb = max(1, int(round(mm / px_mm)))
    r = img.sum(1)
    k = len(r) // nb
    return r[:k * nb].reshape(k, nb).sum(1)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--quick", action="store_true", help="one photon count, fewer repeats")
    ap.add_argument("--repeat", type=int, default=3)
    args = ap.parse_args()
    ref = load_reference()
    cloud = io.read_snapshot(io.sample_case_path(), time=1e-3)
    spec = scene.default_scene()
    res = (320, 192)
    inputs = render.prepare(cloud, spec, acceptance_half_angle_rad=lens_half_angle_rad(spec, spec.camera.lens))
    lens_tan = math.tan(lens_half_angle_rad(spec, spec.camera.lens))
    isp = spec.integrator
    px_mm = spec.camera.field_of_view_m[0] * 1e3 / res[1]

    def settings(mod, photons, seed):
        return mod.FieldSettings(photons=photons, forward_cone_deg=float(isp.forward_cone_deg),
                                 band_deg=float(isp.field_band_deg), seed=pass_seed(seed, LIGHT_PASS),
                                 max_order=int(isp.max_scattering_order),
                                 # both codes' estimator: the reference predates the aimed directions
                                 **({"aim": 0.0} if "aim" in mod.FieldSettings.__dataclass_fields__ else {}))

    def run(mod, photons, seed):
        t = time.perf_counter()
        img, info = mod.field_image(inputs, inputs.grid, res[0], res[1], lens_tan, settings(mod, photons, seed))
        return img, time.perf_counter() - t, info

    for mod in (ref, ms_field):  # compile / load the kernels
        run(mod, 20_000, 0)
    rows = []
    photons = [1 << 20] if args.quick else [1 << 20, 1 << 22]
    repeat = 2 if args.quick else args.repeat
    for ph in photons:
        best = {}
        for _ in range(repeat):  # alternate: the load other jobs put on the machine hits both
            for name, mod in (("reference", ref), ("new", ms_field)):
                img, wall, info = run(mod, ph, 0)
                if name not in best or wall < best[name][1]:
                    best[name] = (img, wall, info)
        (a, ta, ia), (b, tb, ib) = best["reference"], best["new"]
        ba, bb = axial_bins(a, px_mm), axial_bins(b, px_mm)
        ok = ba > 0.01 * ba.max()
        row = {"photons": ph, "resolution": list(res),
               "reference_seconds": ta, "new_seconds": tb, "ratio": ta / tb,
               "reference_steps": ia["seconds"], "new_steps": ib["seconds"],
               "photon_ratio": ia["seconds"]["photons"] / ib["seconds"]["photons"],
               "camera_pass_ratio": ia["seconds"]["camera_pass"] / ib["seconds"]["camera_pass"],
               "reference_photons_per_s": ph / ia["seconds"]["photons"],
               "new_photons_per_s": ph / ib["seconds"]["photons"],
               "total_rel_diff": float(b.sum() / a.sum() - 1),
               "max_bin_rel_diff": float(np.abs(bb[ok] / ba[ok] - 1).max()),
               "max_pixel_rel_diff": float(np.abs(b - a).max() / np.abs(a).max()),
               "segments_equal": ia["collisions_recorded"] == ib["collisions_recorded"]}
        rows.append(row)
        print(json.dumps(row), flush=True)
    # the mean of 4 seeds of each against each other (independent of the two being equal)
    ph = 1 << 20
    seeds = range(20, 24)
    imgs = {name: [run(mod, ph, s)[0] for s in seeds] for name, mod in (("reference", ref), ("new", ms_field))}
    bins = {k: np.array([axial_bins(x, px_mm) for x in v]) for k, v in imgs.items()}
    tot = {k: np.array([x.sum() for x in v]) for k, v in imgs.items()}
    mr, mn = bins["reference"].mean(0), bins["new"].mean(0)
    err = np.hypot(bins["reference"].std(0, ddof=1), bins["new"].std(0, ddof=1)) / math.sqrt(len(seeds))
    ok = mr > 0.01 * mr.max()
    z = (mn[ok] - mr[ok]) / np.where(err[ok] > 0, err[ok], np.inf)
    stat = {"photons": ph, "seeds": list(seeds),
            "total_rel_diff": float(tot["new"].mean() / tot["reference"].mean() - 1),
            "total_seed_to_seed_rel_sd": float(tot["reference"].std(ddof=1) / tot["reference"].mean()),
            "bins": int(ok.sum()), "max_abs_z_5mm_bin": float(np.abs(z).max()) if z.size else 0.0,
            "max_bin_rel_diff": float(np.abs(mn[ok] / mr[ok] - 1).max())}
    print(json.dumps(stat), flush=True)
    OUT.mkdir(exist_ok=True)
    load = os.getloadavg()
    (OUT / "field_speed.json").write_text(json.dumps({"reference_commit": REF_COMMIT, "rows": rows,
                                                       "four_seeds": stat, "load_average": load}, indent=1))
    lines = ["# The field estimator's speed against its code before the kernel rewrite",
             "", f"`python validation/bench_field_speed.py`: reference = commit {REF_COMMIT} "
             "(`git show`), same prepared inputs, settings and seeds, run in alternation, best of "
             f"{repeat} each; bundled sample, 1 ms, {res[1]}x{res[0]} px, the scene's thin lens. This "
             f"machine: {os.cpu_count()} cores shared with other jobs (load average at the end "
             f"{load[0]:.1f} / {load[1]:.1f} / {load[2]:.1f}): the ratios are the measure, not the seconds.",
             "", "| photons | field_image s (ref / new) | ratio | photon pass s (ref / new) | ratio "
             "| photons/s (ref / new) | camera pass s (ref / new) | bands s (ref / new) | image total diff "
             "| worst 5-mm bin diff |", "|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|"]
    for r in rows:
        ra, rb = r["reference_steps"], r["new_steps"]
        lines.append(f"| {r['photons']:.2e} | {r['reference_seconds']:.2f} / {r['new_seconds']:.2f} | "
                     f"{r['ratio']:.2f} | {ra['photons']:.2f} / {rb['photons']:.2f} | {r['photon_ratio']:.2f} | "
                     f"{r['reference_photons_per_s']:.2e} / {r['new_photons_per_s']:.2e} | "
                     f"{ra['camera_pass']:.2f} / {rb['camera_pass']:.2f} | {ra['bands']:.2f} / {rb['bands']:.2f} | "
                     f"{r['total_rel_diff']:+.1e} | {r['max_bin_rel_diff']:.1e} |")
    lines += ["", f"Four seeds each at {stat['photons']:.2e} photons (means against each other): total "
              f"{100 * stat['total_rel_diff']:+.3f} % (one render's seed-to-seed sd "
              f"{100 * stat['total_seed_to_seed_rel_sd']:.2f} %), {stat['bins']} 5-mm bins, worst "
              f"|difference| / error {stat['max_abs_z_5mm_bin']:.2f}, worst relative difference "
              f"{100 * stat['max_bin_rel_diff']:.3f} %.", ""]
    (OUT / "field_speed.md").write_text("\n".join(lines) + "\n")


if __name__ == "__main__":
    main()
