"""Voxelisation speed: mitsuspray.medium.voxelize vs a plain np.add.at CIC baseline.

Both deposit the same 1e6-parcel synthetic spray on the same grid and produce the same
fields: sigma_t and sigma_s per size class (8 classes), the baseline with 8 np.add.at calls
per field (the textbook way), voxelize with one np.bincount per field on precomputed corner
indices (plus albedo and the dominant class, which the baseline skips). Timings are best-of-N wall times measured in the
same run (the machine is shared, so absolute numbers vary; the ratio is the figure of merit).

Memory (``--memory-n 10000000``): each of two child processes builds the same chunked
synthetic cloud (validation/bench_scaling.chunked_synthetic_spray) and voxelises it, one with
the current mitsuspray.medium, one with the file at ``--memory-ref`` (default: the commit
before slice-wise deposition, read with ``git show``). Each reports the process peak
(``resource.getrusage(RUSAGE_SELF).ru_maxrss``, which includes building the cloud), the
call's own peak (Linux VmHWM reset just before the call) and the resident set at the call's
start; the parent checks that both grids are bit-identical.

Run:  PYTHONPATH=. python validation/bench_voxels.py [--n 1000000] [--repeat 3] [--memory-n 0]
Writes validation/results/bench_voxels.json (the memory part, when run, under "memory").
"""

from __future__ import annotations

import argparse
import json
import os
import re
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np


def _baseline_cic(q, w, lower, h, shape):
    nz, ny, nx = shape
    u = (q - lower) / h - 0.5
    i0 = np.floor(u).astype(np.int64)
    f = u - i0
    acc = np.zeros(nz * ny * nx)
    for dz in (0, 1):
        for dy in (0, 1):
            for dx in (0, 1):
                ww = ((f[:, 2] if dz else 1 - f[:, 2]) * (f[:, 1] if dy else 1 - f[:, 1])
                      * (f[:, 0] if dx else 1 - f[:, 0]))
                np.add.at(acc, ((i0[:, 2] + dz) * ny + i0[:, 1] + dy) * nx + i0[:, 0] + dx, ww * w)
    return (acc / h**3).reshape(shape)


def _baseline(q, w_ext, w_sca, cls, n_classes, lower, h, shape):
    sig_t = _baseline_cic(q, w_ext, lower, h, shape)
    by_class = [_baseline_cic(q[cls == k], w_sca[cls == k], lower, h, shape)
                for k in range(n_classes)]
    return sig_t, by_class


#: Commit of mitsuspray/medium.py before slice-wise deposition (the memory reference).
MEMORY_REF = "3c0edb4"
_HERE = Path(__file__).resolve().parent


def _status_kib(field: str) -> int:
    with open("/proc/self/status") as fh:
        m = re.search(rf"^{field}:\s+(\d+)\s+kB", fh.read(), re.M)
    return int(m.group(1)) if m else 0


def _memory_child(n: int, module_file: str, save: str) -> None:
    """One voxelize of n parcels; prints a JSON line of peaks (GiB) and saves the grid."""
    import importlib.util

    sys.path.insert(0, str(_HERE))
    from bench_scaling import chunked_synthetic_spray
    from mitsuspray.optics import build_optics
    from mitsuspray.scene import default_scene, place

    if module_file == "-":
        from mitsuspray import medium as vox
    else:  # the reference version, loaded as a sibling module of the package
        spec = importlib.util.spec_from_file_location("mitsuspray._voxels_reference", module_file)
        vox = importlib.util.module_from_spec(spec)
        sys.modules[spec.name] = vox
        spec.loader.exec_module(vox)
    shape = {"penetration_m": 0.05, "d32_m": 12e-6, "liquid_mass_kg": 5e-6,
             "origin": [0.0, 0.0, 0.0], "axis": [0.0, 0.0, 1.0], "time_s": 1e-3}
    cloud = chunked_synthetic_spray(n, shape, seed=0)
    scene = default_scene()
    geom = place(scene, cloud)
    table = build_optics(scene, cloud, n_mu=2001, sub_diameters=16)
    rss0 = _status_kib("VmRSS") / 2**20
    try:
        with open("/proc/self/clear_refs", "w") as fh:
            fh.write("5")  # VmHWM := VmRSS (Linux >= 4.0)
        reset = True
    except OSError:
        reset = False
    t0 = time.perf_counter()
    g = vox.voxelize(cloud, table, geom)
    dt = time.perf_counter() - t0
    call_peak = _status_kib("VmHWM") / 2**20 if reset else float("nan")
    proc_peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 2**20
    np.savez(save, sigma_t=g.sigma_t, sigma_s_by_class=g.sigma_s_by_class, albedo=g.albedo,
             dominant_class=g.dominant_class)
    print(json.dumps({"seconds": dt, "process_peak_GiB": proc_peak, "call_peak_GiB": call_peak,
                      "rss_at_call_GiB": rss0, "call_extra_GiB": call_peak - rss0,
                      "call_extra_bytes_per_parcel": (call_peak - rss0) * 2**30 / n,
                      "grid_shape_zyx": list(g.shape), "grid_MiB": g.nbytes / 2**20,
                      "deposit_slice": g.stats.get("deposit_slice")}))


def _memory(n: int, ref: str, repeat: int) -> dict:
    tmp = Path(tempfile.mkdtemp(prefix="bench_voxels_"))
    ref_file = tmp / "voxels_reference.py"
    if Path(ref).is_file():
        ref_file.write_text(Path(ref).read_text())
        ref_name = ref
    else:
        ref_file.write_text(subprocess.run(["git", "show", f"{ref}:mitsuspray/medium.py"],
                                           cwd=_HERE.parent, check=True, capture_output=True,
                                           text=True).stdout)
        ref_name = f"git {ref}:mitsuspray/medium.py"
    env = {**os.environ, "PYTHONPATH": str(_HERE.parent)}
    runs: dict = {"current": [], "reference": []}
    for _ in range(repeat):  # alternate, so a load change hits both
        for name, mod in (("current", "-"), ("reference", str(ref_file))):
            out = subprocess.run([sys.executable, str(Path(__file__).resolve()), "--memory-child",
                                  str(n), mod, str(tmp / f"{name}.npz")], env=env, check=True,
                                 capture_output=True, text=True)
            runs[name].append(json.loads(out.stdout.strip().splitlines()[-1]))
    a, b = np.load(tmp / "current.npz"), np.load(tmp / "reference.npz")
    identical = all(np.array_equal(a[k], b[k]) for k in a.files)
    for f in tmp.iterdir():
        f.unlink()
    tmp.rmdir()

    def best(rs):
        return {**min(rs, key=lambda r: r["call_peak_GiB"]), "seconds_best": min(r["seconds"] for r in rs)}

    cur, old = best(runs["current"]), best(runs["reference"])
    return {"n_parcels": n, "reference": ref_name, "repeats": repeat, "current": cur,
            "reference_run": old, "grids_bit_identical": bool(identical),
            "call_peak_ratio_reference_over_current": old["call_peak_GiB"] / cur["call_peak_GiB"],
            "process_peak_ratio_reference_over_current": old["process_peak_GiB"] / cur["process_peak_GiB"]}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--n", type=int, default=1_000_000)
    ap.add_argument("--repeat", type=int, default=2)
    ap.add_argument("--out", default=str(Path(__file__).resolve().parent / "results"))
    ap.add_argument("--memory-n", type=int, default=0,
                    help="also measure peak memory of voxelize at this many parcels (0: skip)")
    ap.add_argument("--memory-ref", default=MEMORY_REF,
                    help="commit (or file) of the reference voxels.py for the memory comparison")
    ap.add_argument("--memory-repeat", type=int, default=1)
    ap.add_argument("--memory-child", nargs=3, help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.memory_child:
        _memory_child(int(args.memory_child[0]), args.memory_child[1], args.memory_child[2])
        return 0

    from mitsuspray.optics import build_optics
    from mitsuspray.scene import default_scene, place
    from mitsuspray.synthetic import synthetic_spray
    from mitsuspray.medium import voxelize

    cloud = synthetic_spray(args.n)
    scene = default_scene()
    geom = place(scene, cloud)
    optics = build_optics(scene, cloud, n_mu=2001, sub_diameters=16)
    grid = voxelize(cloud, optics, geom)  # warm-up; also fixes h for the timed runs
    h = grid.voxel_size_m
    t_auto, t_fixed, t_base = [], [], []
    for _ in range(args.repeat):
        t0 = time.perf_counter()
        voxelize(cloud, optics, geom)
        t_auto.append(time.perf_counter() - t0)
        t0 = time.perf_counter()
        g2 = voxelize(cloud, optics, geom, voxel_size_m=h)
        t_fixed.append(time.perf_counter() - t0)
        t0 = time.perf_counter()
        ce, cs = optics.parcel_cross_sections(cloud.diameter)
        cls = optics.bin_index(cloud.diameter)
        q = geom.to_scene(cloud.position)
        base, base_k = _baseline(q, cloud.count * ce, cloud.count * cs, cls, optics.n_bins,
                                 g2.lower, h, g2.shape)
        t_base.append(time.perf_counter() - t0)
    agree = float(max(np.abs(base - g2.sigma_t).max() / g2.sigma_t.max(),
                      max(np.abs(b - g2.sigma_s_by_class[k]).max() / max(g2.sigma_s_by_class[k].max(), 1e-300)
                          for k, b in enumerate(base_k))))
    res = {
        "n_parcels": args.n, "grid_shape_zyx": list(g2.shape), "voxel_size_m": h,
        "n_classes": optics.n_bins, "cpu_count": os.cpu_count(),
        "load_average": list(os.getloadavg()),
        "voxelize_auto_s_best": min(t_auto), "voxelize_fixed_s_best": min(t_fixed),
        "baseline_add_at_s_best": min(t_base),
        "ratio_baseline_over_voxelize_fixed": min(t_base) / min(t_fixed),
        "max_rel_difference_fields": agree,
    }
    if args.memory_n > 0:
        res["memory"] = _memory(args.memory_n, args.memory_ref, args.memory_repeat)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=out, suffix=".json")
    with os.fdopen(fd, "w") as fh:
        json.dump(res, fh, indent=2)
    os.replace(tmp, out / "bench_voxels.json")
    print(json.dumps(res, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
