"""Scaling of mitsuspray: time and peak memory vs parcels, grid resolution and Dask workers.

    PYTHONPATH=. python validation/bench_scaling.py            # the study, ~10-20 min on 2 cores
    PYTHONPATH=. python validation/bench_scaling.py --quick    # small sizes only (~2 min)
    MITSUSPRAY_CACHE=$(mktemp -d) PYTHONPATH=. python validation/bench_scaling.py \
        --skip workers --merge --note "..."   # rerun parts, keep the others' records

Optics tables go through the on-disk cache (``$MITSUSPRAY_CACHE``); point it at a fresh folder
so that the benchmark neither fills ``~/.cache`` nor reads tables from earlier runs. The report
says, per point, whether the table was computed or read.

Writes ``validation/results/bench_scaling.md`` (and ``bench_scaling.json`` with every number).

Every measured point runs in a fresh subprocess (``--point JSON``) so that peak memory is
that point's alone. Within a point, each stage (generate, place, optics, voxelise, raw,
eq12, incoherent, render_quick) resets the kernel's peak-RSS counter (``/proc/self/clear_refs``
= 5) before it starts and reads ``VmHWM`` from ``/proc/self/status`` when it ends: the
stage's peak resident memory, everything already held included; "extra" is that peak minus
the resident memory at the stage's start. Stages report as they finish (one JSON line each),
so a point cut by its time limit keeps the stages it completed.

Clouds: :func:`mitsuspray.synthetic.synthetic_spray` shaped like the bundled sample at 1 ms
(its liquid-mass penetration, Sauter mean diameter, liquid mass, injector and axis), built in
chunks of 1e6 parcels into preallocated arrays (:func:`chunked_synthetic_spray`) so that
generating 1e7 parcels holds ~0.4 GB (position, diameter, count) instead of the ~10 arrays of
temporaries ``synthetic_spray`` allocates at full size.

Workers: :func:`mitsuspray.batch.run_batch` on a synthetic OpenFOAM case (several snapshots)
with a LocalCluster of 1 and of 2 worker processes, same tasks, same machine, same run; the
speed-up is the ratio of the two wall times (cluster start-up included and also reported
separately). The machine is shared with other work, so timings carry that noise.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import re
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
RESULTS = ROOT / "validation" / "results"
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "tests"))  # foam_writers: synthetic OpenFOAM cases

CHUNK = 1_000_000


# ------------------------------------------------------------------ memory probes
def rss_mib() -> float:
    return _status_kib("VmRSS") / 1024


def peak_mib() -> float:
    return _status_kib("VmHWM") / 1024


def _status_kib(field: str) -> int:
    with open("/proc/self/status") as fh:
        m = re.search(rf"^{field}:\s+(\d+)\s+kB", fh.read(), re.M)
    return int(m.group(1)) if m else 0


def reset_peak() -> bool:
    """Set the peak-RSS counter to the current RSS (Linux >= 4.0); False if not allowed."""
    try:
        with open("/proc/self/clear_refs", "w") as fh:
            fh.write("5")
        return True
    except OSError:
        return False


class Stage:
    """Context manager timing one stage and measuring its peak RSS; prints a JSON line."""

    def __init__(self, point: dict, name: str, optional: bool = True, **extra):
        self.point, self.name, self.extra, self.optional = point, name, extra, optional

    def __enter__(self):
        self.reset_ok = reset_peak()
        self.rss0 = rss_mib()
        self.t0 = time.perf_counter()
        return self

    def __exit__(self, exc_type, exc, tb):
        rec = {**self.point, "stage": self.name, "seconds": time.perf_counter() - self.t0,
               "load_avg_1min": os.getloadavg()[0],
               "rss_start_mib": self.rss0, "peak_mib": peak_mib(),
               "peak_is_stage_peak": self.reset_ok, **self.extra}
        rec["extra_mib"] = rec["peak_mib"] - self.rss0
        if exc is not None:
            rec["error"] = f"{exc_type.__name__}: {exc}"
        print(json.dumps(rec), flush=True)
        # An optional stage's failure is recorded and the next stages go on.
        return exc is not None and self.optional and not isinstance(exc, (KeyboardInterrupt, MemoryError))


# ------------------------------------------------------------------ synthetic clouds
def sample_shape() -> dict:
    """Penetration, D32, liquid mass, injector and axis of the bundled sample at ~1 ms."""
    from mitsuspray import io
    from mitsuspray.analysis import cfd as cfd_metrics

    s = io.sample_snapshot()
    origin, axis = s.injector()
    return {
        "penetration_m": float(cfd_metrics.liquid_penetration(s, 0.99, origin=origin, axis=axis)),
        "d32_m": float(s.d32), "liquid_mass_kg": float(s.liquid_mass),
        "origin": [float(v) for v in origin], "axis": [float(v) for v in axis],
        "time_s": float(s.time), "n_parcels": len(s), "source": s.source,
    }


def chunked_synthetic_spray(n: int, shape: dict, seed: int = 0, chunk: int = CHUNK):
    """A synthetic_spray-shaped cloud of ``n`` parcels built ``chunk`` parcels at a time.

    Each chunk is ``synthetic_spray(chunk, seed=seed + i, ...)`` with the chunk's share of
    the liquid mass, so the whole cloud has the distribution of one ``synthetic_spray(n)``
    (independent samples of the same shape) without its full-size temporaries.
    """
    from mitsuspray.parcels import ParcelCloud
    from mitsuspray.synthetic import synthetic_spray

    pos = np.empty((n, 3))
    dia = np.empty(n)
    cnt = np.empty(n)
    for i, a in enumerate(range(0, n, chunk)):
        b = min(n, a + chunk)
        c = synthetic_spray(b - a, penetration_m=shape["penetration_m"], d32_m=shape["d32_m"],
                            liquid_mass_kg=shape["liquid_mass_kg"] * (b - a) / n,
                            origin=shape["origin"], axis=shape["axis"], time_s=shape["time_s"],
                            seed=seed + i)
        pos[a:b], dia[a:b], cnt[a:b] = c.position, c.diameter, c.count
        del c
    return ParcelCloud(position=pos, diameter=dia, count=cnt, time=shape["time_s"],
                       source=f"chunked_synthetic_spray(n={n}, seed={seed})",
                       origin=np.asarray(shape["origin"]), axis=np.asarray(shape["axis"]))


def _scene(overrides: dict | None = None):
    from mitsuspray import scene

    sc = scene.default_scene()
    return scene.with_overrides(sc, overrides) if overrides else sc


# ------------------------------------------------------------------ one point (subprocess)
def run_point(spec: dict) -> None:
    """Run one measurement point; print one JSON line per stage."""
    from mitsuspray import optics as _optics
    from mitsuspray import scene as _scene_mod
    from mitsuspray.models import eq12 as EQ12
    from mitsuspray.models import incoherent as INC
    from mitsuspray.models import raw as RAW
    from mitsuspray import medium as voxels

    point = {"kind": spec["kind"], "n": int(spec["n"])}
    if "voxel_size_mm" in spec:
        point["voxel_size_mm"] = spec["voxel_size_mm"]
    shape = spec["shape"]
    sc = _scene(spec.get("overrides"))
    stages = spec["stages"]
    with Stage(point, "generate", optional=False):
        cloud = chunked_synthetic_spray(point["n"], shape, seed=spec.get("seed", 0))
    with Stage(point, "place", optional=False):
        geometry = _scene_mod.place(sc, cloud)
    from mitsuspray.optics import cache as _cache

    before = _cache.stats()
    st = Stage(point, "optics", optional=False)
    with st:
        table = _optics.build_optics(sc, cloud)
    # Optics tables go through the on-disk cache ($MITSUSPRAY_CACHE): say whether this point
    # computed them or read them, since the two differ by ~10x.
    after = _cache.stats()
    st_rec = {k: after.get(k, 0) - before.get(k, 0) for k in after}
    print(json.dumps({**point, "stage": "optics_cache", "cache_root": str(_cache.cache_root()),
                      "cache_enabled": bool(_cache.cache_enabled()), **st_rec}), flush=True)
    grid = None
    if "voxelize" in stages:
        st = Stage(point, "voxelize")
        with st:
            grid = voxels.voxelize(cloud, table, geometry)
            st.extra.update(grid_shape=list(grid.shape), voxel_size_mm=grid.voxel_size_m * 1e3,
                            grid_mib=grid.nbytes / 2**20 if hasattr(grid, "nbytes") else None)
    if "raw" in stages:
        with Stage(point, "raw"):
            RAW.raw_image(cloud, geometry)
    if "incoherent" in stages and grid is not None:
        with Stage(point, "incoherent"):
            INC.incoherent_image(cloud, geometry, table, grid)
    if "render_quick" in stages and grid is not None:
        st = Stage(point, "render_quick")
        with st:
            from mitsuspray import engine as render

            res = render.render_snapshot(cloud, sc, spp=sc.render.quick_spp, geometry=geometry,
                                         grid=grid, optics=table)
            st.extra.update(spp=int(res.spp), image_shape=list(np.shape(res.image)))
    if "eq12" in stages:  # last: the slowest at 1e7 (neighbour counting)
        with Stage(point, "eq12"):
            EQ12.eq12_image(cloud, geometry)


def run_workers_point(spec: dict) -> None:
    """Time one batch (a synthetic case) on a LocalCluster of ``spec['workers']`` processes."""
    from mitsuspray import batch

    point = {"kind": "workers", "n": int(spec["n"]), "workers": int(spec["workers"]),
             "models": spec["models"], "n_snapshots": len(spec["times"])}
    out = Path(tempfile.mkdtemp(prefix="bench_workers_"))
    t0 = time.perf_counter()
    with batch.dask_client(n_workers=point["workers"]) as client:
        t_up = time.perf_counter() - t0
        t1 = time.perf_counter()
        rep = batch.run_batch([spec["case"]], out, models=spec["models"], client=client,
                              group_models=False, progress=False,
                              cache_root=spec["cache_root"], force=True)
        t_run = time.perf_counter() - t1
    rec = {**point, "stage": "batch", "seconds": t_run, "startup_seconds": t_up,
           "load_avg_1min": os.getloadavg()[0],
           "tasks": rep.n_tasks, "failed": len(rep.failed),
           "errors": sorted({r.get("error") for r in rep.rows if r.get("error")})[:3],
           "task_seconds_sum": float(np.nansum([r.get("seconds", np.nan) or np.nan
                                                for r in rep.rows]))}
    print(json.dumps(rec), flush=True)


def run_cache_point(spec: dict) -> None:
    """build_optics on the sample snapshot: no cache, first call (miss + write), disk hit
    (fresh process state: memory layer cleared), memory hit."""
    from mitsuspray import io, optics
    from mitsuspray.optics import cache

    sc = _scene()
    cloud = io.sample_snapshot()
    point = {"kind": "cache", "n": len(cloud)}
    with tempfile.TemporaryDirectory(prefix="bench_cache_") as root:
        with cache.settings(enabled=False):
            optics.clear_cross_section_cache()
            with Stage(point, "no cache", optional=False):
                ref = optics.build_optics(sc, cloud.diameter)
        with cache.settings(root=root, enabled=True):
            optics.clear_cross_section_cache()
            with Stage(point, "miss (compute + write)", optional=False):
                optics.build_optics(sc, cloud.diameter)
            cache.clear_memory()
            optics.clear_cross_section_cache()
            st = Stage(point, "disk hit", optional=False)
            with st:
                hit = optics.build_optics(sc, cloud.diameter)
            st.extra["same_phase"] = bool(np.array_equal(hit.phase, ref.phase))
            with Stage(point, "memory hit", optional=False):
                optics.build_optics(sc, cloud.diameter)
        sizes = sorted(p.stat().st_size for p in Path(root).rglob("*.npz"))
        print(json.dumps({**point, "stage": "entries", "entry_bytes": sizes,
                          "n_bins": int(ref.n_bins), "n_mu": int(len(ref.mu)),
                          "sub_diameters": int(ref.sub_diameter_m.shape[1])}), flush=True)


def write_synthetic_case(root: Path, n: int, times, shape: dict) -> Path:
    """A decomposed-free OpenFOAM case of synthetic snapshots (binary lagrangian fields),
    with the sample case's ``constant/`` (injector position and direction)."""
    import shutil

    from mitsuspray import io
    import foam_writers as of  # tests/ is on sys.path (above)

    src = io.sample_case_path()
    shutil.copytree(src / "constant", root / "constant", dirs_exist_ok=True,
                    ignore=shutil.ignore_patterns("polyMesh"))
    (root / "system").mkdir(parents=True, exist_ok=True)
    for i, t in enumerate(times):
        frac = (i + 1) / len(times)
        sh = dict(shape, penetration_m=shape["penetration_m"] * (0.5 + 0.5 * frac),
                  liquid_mass_kg=shape["liquid_mass_kg"] * frac, time_s=t)
        c = chunked_synthetic_spray(n, sh, seed=100 + i)
        d = root / f"{t:g}" / "lagrangian" / "sprayCloud"
        d.mkdir(parents=True, exist_ok=True)
        (d / "positions").write_bytes(of.format_positions(c.position, np.zeros(n, int), fmt="binary"))
        (d / "d").write_bytes(of.format_field(c.diameter, "d", fmt="binary"))
        (d / "nParticle").write_bytes(of.format_field(c.count, "nParticle", fmt="binary"))
    return root


# ------------------------------------------------------------------ driver
def _spawn(spec: dict, timeout_s: float) -> list[dict]:
    cmd = [sys.executable, str(Path(__file__).resolve()), "--point", json.dumps(spec)]
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")]))
    t0 = time.perf_counter()
    try:
        proc = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout_s, env=env)
        out, err, rc = proc.stdout, proc.stderr, proc.returncode
    except subprocess.TimeoutExpired as exc:
        out = exc.stdout.decode() if isinstance(exc.stdout, bytes) else (exc.stdout or "")
        err, rc = f"timed out after {timeout_s:.0f} s", None
    recs = [json.loads(line) for line in out.splitlines() if line.startswith("{")]
    if rc != 0:
        tail = (err or "").strip().splitlines()[-3:]
        recs.append({**{k: spec.get(k) for k in ("kind", "n", "workers", "voxel_size_mm")},
                     "stage": "(point)", "error": f"rc={rc}: " + " | ".join(tail),
                     "seconds": time.perf_counter() - t0})
    for r in recs:
        print("  " + json.dumps({k: r.get(k) for k in ("kind", "n", "workers", "voxel_size_mm",
                                                       "stage", "seconds", "peak_mib", "extra_mib",
                                                       "error") if r.get(k) is not None}),
              flush=True)
    return recs


def _render_available() -> bool:
    try:
        from mitsuspray import _llvm

        _llvm.find_libllvm()
        import importlib.util

        return importlib.util.find_spec("mitsuspray.engine") is not None
    except Exception:
        return False


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--point", help=argparse.SUPPRESS)
    ap.add_argument("--quick", action="store_true", help="small sizes only")
    ap.add_argument("--sizes", default=None, help="parcel counts, comma-separated")
    ap.add_argument("--skip", default="", help="comma-separated parts to skip: parcels,grid,workers,cache")
    ap.add_argument("--merge", action="store_true",
                    help="keep the records of skipped parts from the existing JSON next to --out")
    ap.add_argument("--timeout", type=float, default=900, help="seconds per point")
    ap.add_argument("--repeats", type=int, default=2, help="alternating repeats of the worker runs")
    ap.add_argument("--out", default=str(RESULTS / "bench_scaling.md"))
    ap.add_argument("--note", default=os.environ.get("MITSUSPRAY_BENCH_NOTE", ""),
                    help="what else ran on the machine, printed in the report")
    ap.add_argument("--report-only", action="store_true",
                    help="rewrite the Markdown from the JSON next to --out, measuring nothing")
    args = ap.parse_args(argv)
    if args.report_only:
        out = Path(args.out)
        data = json.loads(out.with_suffix(".json").read_text())
        out.write_text(report(data["meta"], data["records"]))
        print(f"wrote {out}")
        return 0
    if args.point:
        spec = json.loads(args.point)
        {"workers": run_workers_point, "cache": run_cache_point}.get(spec["kind"], run_point)(spec)
        return 0

    commit = os.environ.get("MITSUSPRAY_BENCH_COMMIT")
    if not commit:
        try:
            commit = subprocess.run(["git", "-C", str(ROOT), "rev-parse", "--short", "HEAD"],
                                    capture_output=True, text=True, timeout=10).stdout.strip()
        except (OSError, subprocess.SubprocessError):
            commit = ""
    commit = commit or "unknown"
    shape = sample_shape()
    render_ok = _render_available()
    skip = set(filter(None, args.skip.split(",")))
    sizes = [int(float(s)) for s in args.sizes.split(",")] if args.sizes else (
        [10_000, 100_000] if args.quick else [10_000, 100_000, 1_000_000, 10_000_000])
    records: list[dict] = []
    print(f"sample shape: {shape}", flush=True)

    if "parcels" not in skip:
        for n in sizes:
            stages = ["voxelize", "raw", "eq12", "incoherent"]
            if render_ok and n <= 1_000_000:
                stages.append("render_quick")
            print(f"parcels n={n}: {stages}", flush=True)
            records += _spawn({"kind": "parcels", "n": n, "shape": shape, "stages": stages},
                              args.timeout)

    if "grid" not in skip:
        n_grid = 100_000 if args.quick else 1_000_000
        for h in ([1.2, 0.6] if args.quick else [2.4, 1.2, 0.6, 0.3]):
            stages = ["voxelize", "incoherent"] + (["render_quick"] if render_ok else [])
            print(f"grid h={h} mm, n={n_grid}", flush=True)
            records += _spawn({"kind": "grid", "n": n_grid, "shape": shape, "stages": stages,
                               "voxel_size_mm": h, "overrides": {"grid.voxel_size_mm": h}},
                              args.timeout)

    if "workers" not in skip:
        n_w = 50_000 if args.quick else 200_000
        times = [0.0004, 0.0006, 0.0008, 0.001] if args.quick else \
            [0.0003, 0.0004, 0.0005, 0.0006, 0.0007, 0.0008, 0.0009, 0.001]
        with tempfile.TemporaryDirectory(prefix="bench_case_") as tmp:
            case = write_synthetic_case(Path(tmp) / "synthetic_case", n_w, times, shape)
            cache_root = str(Path(tmp) / "cache")
            model_sets = [["raw", "eq12", "incoherent"]] + ([["render_quick"]] if render_ok else [])
            for models in model_sets:
                # Alternate 1, 2, 1, 2 workers so that a drift of the machine's load hits both;
                # the table keeps the faster run of each.
                for rep in range(1 if args.quick else max(1, args.repeats)):
                    for w in (1, 2):
                        print(f"workers={w}, models={models}, {len(times)} snapshots x {n_w}, "
                              f"repeat {rep + 1}", flush=True)
                        recs = _spawn({"kind": "workers", "n": n_w, "workers": w, "models": models,
                                       "times": times, "case": str(case), "cache_root": cache_root},
                                      args.timeout)
                        records += [dict(r, repeat=rep) for r in recs]

    sc = _scene()
    if "cache" not in skip:
        print("cache: build_optics on the sample snapshot", flush=True)
        records += _spawn({"kind": "cache", "n": 0}, args.timeout)

    out = Path(args.out)
    if args.merge and out.with_suffix(".json").exists():
        kinds_run = {r.get("kind") for r in records}
        old = json.loads(out.with_suffix(".json").read_text())
        kept = [dict(r, commit=r.get("commit", old["meta"].get("commit", "unknown")),
                     date=r.get("date", old["meta"].get("date", "unknown")))
                for r in old["records"] if r.get("kind") not in kinds_run]
        records = kept + records
        print(f"merged {len(kept)} earlier records of parts not run now", flush=True)
    now = time.strftime("%Y-%m-%d %H:%M")
    for r in records:
        r.setdefault("commit", commit)
        r.setdefault("date", now)
    meta = {"date": now, "python": platform.python_version(),
            "commit": commit,
            "scene": {"name": sc.name, "image_shape": list(sc.camera.image_shape),
                      "pixel_size_mm": sc.camera.pixel_size_m * 1e3,
                      "n_size_bins": sc.grid.n_size_bins, "n_mu": sc.optics.n_mu,
                      "quick_spp": sc.render.quick_spp},
            "machine": f"{platform.machine()}, {os.cpu_count()} cores",
            "memory_gib": round(os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES") / 2**30, 1),
            "shape": shape, "render_available": render_ok, "command": " ".join(sys.argv),
            "note": args.note}
    out.parent.mkdir(parents=True, exist_ok=True)
    out.with_suffix(".json").write_text(json.dumps({"meta": meta, "records": records}, indent=1))
    out.write_text(report(meta, records))
    print(f"wrote {out}")
    return 0


# ------------------------------------------------------------------ report
def _commits(records: list[dict]) -> str:
    """'commit (date) for parts; ...' when the parts were measured at different times."""
    by: dict[tuple, list[str]] = {}
    for r in records:
        kinds = by.setdefault((r.get("commit", "unknown"), r.get("date")), [])
        if r.get("kind") not in kinds:
            kinds.append(r.get("kind"))
    if len(by) <= 1:
        return next(iter(by), ("", None))[0]
    return "; ".join(f"{c}{f' ({d})' if d else ''} for {', '.join(map(str, k))}"
                     for (c, d), k in by.items())


def _measured_at(recs: list[dict], meta: dict) -> str:
    """'kept from an earlier run, ...: measured at commit X on DATE' for parts kept from an older run."""
    cd = sorted({(r.get("commit"), r.get("date")) for r in recs})
    if not cd or cd == [(meta.get("commit"), meta.get("date"))]:
        return ""
    return ("kept from an earlier run, not rerun now: measured at " +
            ", ".join(f"commit {c} on {d}" for c, d in cd))


def _rec(records, **match):
    return next((r for r in records if all(r.get(k) == v for k, v in match.items())
                 and not r.get("error")), None)


def summary(records: list[dict], meta: dict | None = None) -> list[str]:
    """Headline numbers, computed from the records (nothing typed in by hand)."""
    out = ["## Summary", ""]
    parcels = [r for r in records if r.get("kind") == "parcels"]
    ns = sorted({r["n"] for r in parcels if r.get("n")})
    if len(ns) >= 2:
        a, b = ns[-2], ns[-1]
        parts = []
        for st in ("voxelize", "raw", "eq12", "incoherent"):
            ra, rb = _rec(parcels, n=a, stage=st), _rec(parcels, n=b, stage=st)
            if ra and rb and ra["seconds"] > 0:
                k = np.log(rb["seconds"] / ra["seconds"]) / np.log(b / a)
                parts.append(f"{st} N^{k:.2f} ({_fmt_s(ra['seconds'])} s -> {_fmt_s(rb['seconds'])} s)")
        if parts:
            out.append(f"- Time from {a:.0e} to {b:.0e} parcels grows as " + ", ".join(parts) + ".")
    big = max(ns) if ns else None
    v = _rec(parcels, n=big, stage="voxelize") if big else None
    if v:
        out.append(f"- Voxelising {big:.0e} parcels (`voxels.voxelize`, grid {v.get('grid_shape')}): "
                   f"{_fmt_s(v['seconds'])} s, process peak {v['peak_mib'] / 1024:.2f} GiB, of which "
                   f"{v['extra_mib'] / 1024:.2f} GiB during the call "
                   f"({v['extra_mib'] * 2**20 / big:.0f} bytes per parcel; `voxelize` deposits "
                   "in slices of parcels itself). Goal: a peak of no more than a few GB: "
                   + ("met." if v["peak_mib"] <= 4 * 1024 else "NOT met (peak above 4 GiB)."))
    work = [r for r in records if r.get("kind") == "workers" and r.get("stage") == "batch"]
    for models in sorted({tuple(r["models"]) for r in work}):
        t = {w: min(r["seconds"] for r in work if tuple(r["models"]) == models and r["workers"] == w)
             for w in (1, 2) if any(r["workers"] == w and tuple(r["models"]) == models for r in work)}
        if len(t) == 2:
            loads = [r["load_avg_1min"] for r in work if tuple(r["models"]) == models and "load_avg_1min" in r]
            label = _measured_at([r for r in work if tuple(r["models"]) == models], meta or {})
            out.append(f"- Dask, {'+'.join(models)}: 1 worker {t[1]:.1f} s, 2 workers {t[2]:.1f} s, "
                       f"speed-up {t[1] / t[2]:.2f}x at a load average of {min(loads):.1f}-{max(loads):.1f} "
                       f"on {os.cpu_count()} cores" + (f" ({label})" if label else "") + ".")
    cache = {r["stage"]: r for r in records if r.get("kind") == "cache"}
    if "no cache" in cache and "disk hit" in cache:
        out.append(f"- Optics cache: `build_optics` of the sample snapshot {_fmt_s(cache['no cache']['seconds'])} s "
                   f"uncached, {_fmt_s(cache['disk hit']['seconds'])} s from disk "
                   f"({cache['no cache']['seconds'] / cache['disk hit']['seconds']:.0f}x), "
                   f"{_fmt_s(cache['memory hit']['seconds'])} s from the worker's memory.")
    out.append("")
    return out


def _fmt_s(v):
    return "" if v is None else (f"{v:.3g}" if v < 100 else f"{v:.0f}")


def _fmt_m(v):
    return "" if v is None else f"{v:.0f}"


def report(meta: dict, records: list[dict]) -> str:
    L = [
        "# Scaling: time and peak memory vs parcels, grid resolution and Dask workers",
        "",
        f"Produced by `python validation/bench_scaling.py` (code at commit "
        f"{_commits(records) or meta['commit']}) on {meta['date']} ({meta['machine']}, "
        f"{meta['memory_gib']} GiB, Python {meta['python']}); machine shared with other jobs, so "
        "times carry that noise" + (f" ({meta['note']})" if meta.get("note") else "") + ". Every point ran in its own process; memory is the stage's peak "
        "resident set (VmHWM after resetting it at the stage's start, so it includes what the "
        "process already held: the cloud, the optics table, the grid), and *extra* is that peak "
        "minus the resident set at the stage's start.",
        "",
        f"Clouds: `synthetic_spray` shaped like the bundled sample at {meta['shape']['time_s'] * 1e3:g} ms "
        f"(99 % mass penetration {meta['shape']['penetration_m'] * 1e3:.1f} mm, D32 "
        f"{meta['shape']['d32_m'] * 1e6:.1f} um, liquid mass {meta['shape']['liquid_mass_kg'] * 1e6:.3g} mg, "
        f"axis {meta['shape']['axis']}), generated in chunks of 1e6 parcels. Scene: "
        f"`{meta['scene']['name']}` ({meta['scene']['image_shape'][0]} x {meta['scene']['image_shape'][1]} "
        f"pixels (rows x cols) of {meta['scene']['pixel_size_mm']:.3g} mm, {meta['scene']['n_size_bins']} "
        f"size classes, {meta['scene']['n_mu']} phase-table cosines, render_quick at "
        f"{meta['scene']['quick_spp']} spp).",
        "",
    ]
    parcels = [r for r in records if r.get("kind") == "parcels"]
    L += summary(records, meta)
    if parcels:
        stages = [s for s in ("generate", "place", "optics", "voxelize", "raw", "eq12",
                              "incoherent", "render_quick")
                  if any(r.get("stage") == s for r in parcels)]
        ns = sorted({r["n"] for r in parcels if r.get("n")})
        L += ["## Time vs number of parcels (seconds per stage)", "",
              "| parcels | " + " | ".join(stages) + " |", "|---:|" + "---:|" * len(stages)]
        for n in ns:
            cells = []
            for s in stages:
                r = next((r for r in parcels if r["n"] == n and r.get("stage") == s), None)
                cells.append("" if r is None else ("error" if r.get("error") else _fmt_s(r["seconds"])))
            L.append(f"| {n:.0e} | " + " | ".join(cells) + " |")
        L += ["", "## Peak memory vs number of parcels (MiB: stage peak / extra over the stage's start)", "",
              "| parcels | " + " | ".join(stages) + " |", "|---:|" + "---:|" * len(stages)]
        for n in ns:
            cells = []
            for s in stages:
                r = next((r for r in parcels if r["n"] == n and r.get("stage") == s), None)
                cells.append("" if r is None or r.get("peak_mib") is None else
                             f"{_fmt_m(r['peak_mib'])} / {_fmt_m(r['extra_mib'])}")
            L.append(f"| {n:.0e} | " + " | ".join(cells) + " |")
        vox = [r for r in parcels if r.get("stage") == "voxelize" and not r.get("error")]
        if vox:
            L += ["", "Voxel grids chosen automatically (scene `voxel_size_mm = \"auto\"`):", ""]
            for r in vox:
                L.append(f"- {r['n']:.0e} parcels: grid {r.get('grid_shape')} (nz, ny, nx), "
                         f"h = {r.get('voxel_size_mm', float('nan')):.3g} mm, "
                         f"{(r['n'] / r['seconds']) / 1e6:.2g} M parcels/s, "
                         f"{r['extra_mib'] * 2**20 / r['n']:.0f} bytes/parcel extra")
        oc = [r for r in parcels if r.get("stage") == "optics_cache"]
        if oc:
            L += ["", "Optics tables came from the on-disk cache (`MITSUSPRAY_CACHE`, a fresh folder "
                  "for this run) where present: " + "; ".join(
                      f"{r['n']:.0e}: " + ("cache off" if not r.get("cache_enabled") else
                                           f"{r.get('misses', 0)} computed, {r.get('hits', 0)} from disk")
                      for r in sorted(oc, key=lambda r: r["n"])) + "."]
        loads = [r.get("load_avg_1min") for r in parcels if r.get("load_avg_1min") is not None]
        if loads:
            L += ["", f"1-minute load average during these points: {min(loads):.1f} to {max(loads):.1f} "
                  f"(on {os.cpu_count()} cores, this benchmark's own point included; above the core "
                  "count other jobs shared the CPU)."]
        errs = [r for r in parcels if r.get("error")]
        if errs:
            L += ["", "Errors / cut points:", ""] + [
                f"- n={r.get('n')}, {r.get('stage')}: {r['error']}" for r in errs]
    grid = [r for r in records if r.get("kind") == "grid"]
    if grid:
        stages = [s for s in ("voxelize", "incoherent", "render_quick") if any(r.get("stage") == s for r in grid)]
        L += ["", f"## Time and memory vs grid resolution ({grid[0]['n']:.0e} parcels)", "",
              "| voxel size, mm | grid (nz, ny, nx) | " + " | ".join(f"{s} s" for s in stages) +
              " | " + " | ".join(f"{s} peak MiB" for s in stages) + " |",
              "|---:|---|" + "---:|" * (2 * len(stages))]
        for h in sorted({r["voxel_size_mm"] for r in grid if "voxel_size_mm" in r}, reverse=True):
            rs = {r.get("stage"): r for r in grid if r.get("voxel_size_mm") == h}
            shape = rs.get("voxelize", {}).get("grid_shape", "")
            t = ["error" if rs.get(s, {}).get("error") else _fmt_s(rs.get(s, {}).get("seconds"))
                 for s in stages]
            m = [_fmt_m(rs.get(s, {}).get("peak_mib")) for s in stages]
            L.append(f"| {h:g} | {shape} | " + " | ".join(t) + " | " + " | ".join(m) + " |")
        loads = [r.get("load_avg_1min") for r in grid if r.get("load_avg_1min") is not None]
        if loads:
            L += ["", f"1-minute load average during these points: {min(loads):.1f} to {max(loads):.1f} "
                  f"(on {os.cpu_count()} cores)."]
        errs = [r for r in grid if r.get("error")]
        if errs:
            L += [""] + [f"- h={r.get('voxel_size_mm')} mm, {r.get('stage')}: {r['error']}" for r in errs]
    work = [r for r in records if r.get("kind") == "workers" and r.get("stage") == "batch"]
    if work:
        L += ["", "## Dask workers: one batch on a LocalCluster of 1 and 2 worker processes", ""]
        label = _measured_at(work, meta)
        if label:
            L += [f"These numbers are {label}; the parcel and grid tables above are newer.", ""]
        L += [
              "| models | snapshots x parcels | tasks | workers | batch wall s | cluster start s | "
              "sum of per-model seconds | speed-up | load avg |", "|---|---|---:|---:|---:|---:|---:|---:|---:|"]
        for models in sorted({tuple(r["models"]) for r in work}):
            best: dict[int, dict] = {}
            for r in work:
                if tuple(r["models"]) == models and (r["workers"] not in best or
                                                     r["seconds"] < best[r["workers"]]["seconds"]):
                    best[r["workers"]] = r
            rs = [best[w] for w in sorted(best)]
            base = next((r["seconds"] for r in rs if r["workers"] == 1), None)
            for r in rs:
                sp = "" if not base else f"{base / r['seconds']:.2f}x"
                L.append(f"| {'+'.join(models)} | {r['n_snapshots']} x {r['n']:.0e} | {r['tasks']} | "
                         f"{r['workers']} | {_fmt_s(r['seconds'])} | {_fmt_s(r['startup_seconds'])} | "
                         f"{_fmt_s(r['task_seconds_sum'])} | {sp} | {r.get('load_avg_1min', float('nan')):.1f} |" +
                         (f" failed: {r['failed']} {r['errors']}" if r.get("failed") else ""))
        reps = max((r.get("repeat", 0) for r in work), default=0) + 1
        L += ["", "Speed-up = wall time with 1 worker / wall time with 2 (cluster start-up excluded; "
              "the same tasks, outputs rewritten with `force=True`; the faster of "
              f"{reps} alternating run(s) of each). Each worker is one process with one thread; "
              "with the render, each worker gives Dr.Jit cores / workers threads. "
              "All runs: " + "; ".join(f"{'+'.join(r['models'])} x{r['workers']}: {r['seconds']:.1f} s"
                                       for r in work) + "."]
        for models in sorted({tuple(r["models"]) for r in work}):
            rs = [r for r in work if tuple(r["models"]) == models]
            pairs = [(a["seconds"] / b["seconds"]) for a, b in zip(rs, rs[1:])
                     if a["workers"] == 1 and b["workers"] == 2 and a.get("repeat") == b.get("repeat")]
            if pairs:
                L.append(f"\nPairwise speed-ups for {'+'.join(models)} (each 1-worker run / the 2-worker run "
                         f"right after it): {', '.join(f'{p:.2f}x' for p in pairs)}.")
        loads = [r["load_avg_1min"] for r in work if "load_avg_1min" in r]
        busy = bool(loads) and min(loads) >= (os.cpu_count() or 1)
        sums = {w: np.mean([r["task_seconds_sum"] for r in work if r["workers"] == w]) for w in (1, 2)
                if any(r["workers"] == w for r in work)}
        grow = sums[2] / sums[1] if len(sums) == 2 and sums[1] > 0 else float("nan")
        L += ["", ("Reading: the 1-minute load average stayed at or above the core count during every "
                   "run (other jobs kept the cores busy), so a second worker process mostly competed for "
                   "the same CPU time: " if busy else "Reading: ") +
              f"the summed per-model seconds were {grow:.2f}x as long with 2 workers as with 1 "
              "(2x = no extra CPU gained, 1x = perfect overlap). The shortcut models are mostly "
              "single-threaded NumPy (eq12's isolated-parcel filter runs on up to 2 numba threads), "
              "so on idle cores 2 workers can at best halve the wall time; the render already "
              "uses every core through Dr.Jit (cores / workers threads each), so more workers on one "
              "machine only overlap its Python-side preparation." +
              (" Neither expectation could be verified on this busy machine." if busy else "")]
    cache_recs = [r for r in records if r.get("kind") == "cache"]
    if cache_recs:
        ent = next((r for r in cache_recs if r.get("stage") == "entries"), {})
        L += ["", f"## Optics cache: `build_optics` on the bundled sample snapshot ({cache_recs[0]['n']} parcels)", "",
              f"{ent.get('n_bins')} size classes x {ent.get('sub_diameters')} sub-diameters, "
              f"{ent.get('n_mu')} cosines; entries on disk: "
              + ", ".join(f"{b / 2**20:.2f} MiB" for b in ent.get("entry_bytes", [])) + ".", "",
              "| call | seconds | peak MiB |", "|---|---:|---:|"]
        for r in cache_recs:
            if r.get("stage") != "entries":
                L.append(f"| {r['stage']} | {_fmt_s(r['seconds'])} | {_fmt_m(r.get('peak_mib'))} |" +
                         ("" if "same_phase" not in r else f" identical table: {r['same_phase']}"))
        L += ["", "A batch worker that finds the table on disk (another worker, an earlier run, another "
              "model or sweep point of the same snapshot) pays the disk-hit time instead of the compute."]
    bad = [r for r in records if r.get("stage") == "(point)"]
    if bad:
        L += ["", "## Points that did not finish", ""] + [
            f"- {r.get('kind')} n={r.get('n')} workers={r.get('workers')} h={r.get('voxel_size_mm')}: "
            f"{r['error']}" for r in bad]
    L.append("")
    return "\n".join(L)


if __name__ == "__main__":
    sys.exit(main())
