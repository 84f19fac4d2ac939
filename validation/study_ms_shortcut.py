"""Does a deterministic shortcut track the multiple-scattering reference? (``incoherent_ms``)

Runs, on every bundled snapshot and on a dense synthetic spray (the clouds of
validation/study_dense_synthetic.py), the shortcut models ``raw_mass99``, ``raw``, ``eq12``,
``incoherent``, ``incoherent_ms`` and a reference model named on the command line (default:
the registry's reference, ``render``), and ``render_ss`` for the share of orders >= 2.
Every image goes through :func:`mitsuspray.pipeline.run_snapshot` with its default analysis (5 % of the maximum after a
2 px blur, largest region).

Also measured, on the same optics and voxel grid and analysed the same way: the sensitivity of
``incoherent_ms`` to its parameters (truncation angle, coarsening, diffusivity cap, the
Levermore-Pomraning flux limiter, the camera flux term) and its parts alone (the delta-M single
scattering without the diffuse term).

Time per snapshot: each model's ``seconds`` from run_snapshot (including the optics table and
voxel grid it shares with ``incoherent``), and its ratio to ``incoherent``'s in the same run;
the machine's load varies, so ratios are the comparable numbers.

Also, per snapshot, an independent total: the light leaving toward the camera from the
project's random-walk core (:func:`random_walk_intensity`), against which the reference's and
the shortcuts' image sums are compared, and the share of orders >= 2 in each.

Writes validation/results/ms_shortcut/{results.csv, variants.csv, random_walk.csv,
results.json, report.md, pareto.png}.
Run:  PYTHONPATH=. python validation/study_ms_shortcut.py [--reference render] [--spp 128]
      [--parcels 100000] [--photons 2e6] [--no-synthetic]
"""

from __future__ import annotations

import argparse
import csv
import io
import json
import sys
import time
import warnings
from pathlib import Path

import numpy as np

from scipy.ndimage import gaussian_filter

from mitsuspray import analysis, models, pipeline
from mitsuspray.models import diffusion
from mitsuspray._files import atomic_write_bytes
from mitsuspray.io import read_case, sample_case_path
from mitsuspray.models import SnapshotContext
from mitsuspray.scene import default_scene

sys.path.insert(0, str(Path(__file__).resolve().parent))
from study_dense_synthetic import SyntheticCase  # noqa: E402

OUT = Path(__file__).resolve().parent / "results" / "ms_shortcut"
SHORTCUTS = ("raw_mass99", "raw", "eq12", "incoherent", "incoherent_fwd", "incoherent_ms")
ANALYSIS = dict(threshold=analysis.DEFAULT_RULE, fraction=None, region="largest",
                cone_distance="half_penetration", smooth_px=analysis.DEFAULT_SMOOTH_PX)
#: incoherent_ms parameter variants (keyword arguments of diffusion.incoherent_ms_image)
VARIANTS = {
    "default (10 deg, 3x, 4 orders)": {},
    "single scattering part only (delta-M 10 deg)": "single",
    "truncation 5 deg": {"truncation_deg": 5.0},
    "truncation 20 deg": {"truncation_deg": 20.0},
    "coarsen 2x": {"coarsen": 2},
    "coarsen 4x": {"coarsen": 4},
    "8 orders one by one": {"n_orders": 8},
    "isotropic in-scattering (plain P1 angular)": {"angular": False},
    "D <= 1 coarse cell (the former cap)": {"d_max_cells": 1.0},
    "Levermore-Pomraning limiter": {"flux_limiter": True},
    "no camera flux term": {"flux_term": False},
}
#: half angle of the cone about the camera direction of the random-walk tally, deg
CONE_DEG = 10.0


def clouds(with_synthetic: bool, parcels: int):
    for c in read_case(sample_case_path()):
        yield "sample", c
    if with_synthetic:
        case = SyntheticCase([0.5e-3, 1.0e-3], parcels)
        for t in case.times:
            yield "dense synthetic", case.snapshot(t)


def _walk(cloud, geometry, optics, grid, n_photons: int, seed: int):
    """Sheet photons through the project's random-walk core: (result, power per photon in
    m^2 per W m^-2 of sheet irradiance, unit vector toward the camera in grid axes)."""
    from mitsuspray import engine as render
    from mitsuspray.engine.plugins.random_walk import random_walk

    inp = render.prepare(cloud, geometry.scene, geometry=geometry, grid=grid, optics=optics,
                         exact_single=False)
    med, sh = inp.medium, inp.sheet
    lo = med.corner
    hi = lo + np.array(med.sigma_t.shape) * med.voxel
    a0 = sh.axis_origin[1]
    ylo, yhi = max(lo[1], a0 + sh.axial_lo), min(hi[1], a0 + sh.axial_hi)
    rng = np.random.default_rng(seed)
    y = rng.uniform(ylo, yhi, n_photons)
    z = rng.uniform(sh.center[2] - sh.half_extent, sh.center[2] + sh.half_extent, n_photons)
    s = z - sh.center[2]
    prof = (np.exp(-s * s / (2 * sh.sigma**2)) if sh.profile == "gaussian"
            else (np.abs(s) <= 0.5 * sh.thickness).astype(float))
    power = prof * (yhi - ylo) * 2 * sh.half_extent * 1e-6 / n_photons  # render unit: mm
    res = random_walk(med, np.stack([np.full(n_photons, lo[0] - 1.0), y, z], 1), [1.0, 0.0, 0.0],
                      max_order=1000, seed=seed)
    e_cam = geometry.rotation @ np.asarray(geometry.camera_dir, float)
    return res, power, e_cam


def _cone_tally(res, power, e_cam, cone_deg: float):
    """(total, standard error, orders >= 2) per unit solid angle in a cone about e_cam."""
    cone = res.direction @ e_cam > np.cos(np.radians(cone_deg))
    om = 2 * np.pi * (1 - np.cos(np.radians(cone_deg)))
    w = np.where(cone & (res.face < 6), res.weight * power, 0.0)
    return float(w.sum() / om), float(np.sqrt((w * w).sum()) / om), float(w[res.order >= 2].sum() / om)


def _order_split(res, power, e_cam, cone_deg: float):
    """(order 1, its standard error, orders >= 2, their standard error) per unit solid angle."""
    cone = (res.direction @ e_cam > np.cos(np.radians(cone_deg))) & (res.face < 6)
    om = 2 * np.pi * (1 - np.cos(np.radians(cone_deg)))
    out = []
    for sel in (res.order == 1, res.order >= 2):
        w = np.where(cone & sel, res.weight * power, 0.0)
        out += [float(w.sum() / om), float(np.sqrt((w * w).sum()) / om)]
    return tuple(out)


def _extrapolated(res, power, e_cam, a_small: float = 5.0, a_large: float = CONE_DEG):
    """Radiance extrapolated to a zero cone from the tallies in two cones, per photon order 1,
    orders >= 2 and all: a cone average of half-angle a is f0 + c a^2 / 2 for a smooth f, so
    f0 = (a_large^2 f(a_small) - a_small^2 f(a_large)) / (a_large^2 - a_small^2). Returns
    {part: (value, standard error)} from the per-photon spread of that combination."""
    mu = res.direction @ e_cam
    out = (res.face < 6)
    k = 0.0
    for a, c in ((a_small, a_large**2), (a_large, -a_small**2)):
        om = 2 * np.pi * (1 - np.cos(np.radians(a)))
        k = k + c * (mu > np.cos(np.radians(a))) / om
    k = np.where(out, k / (a_large**2 - a_small**2), 0.0)
    parts = {}
    for name, sel in (("all", np.ones(res.n, bool)), ("order1", res.order == 1), ("orders_ge2", res.order >= 2)):
        w = np.where(sel, res.weight * power * k, 0.0)
        parts[name] = (float(w.sum()), float(np.sqrt((w * w).sum())))
    return parts


def random_walk_intensity(cloud, geometry, optics, grid, n_photons: int, cone_deg: float = CONE_DEG,
                          seed: int = 3):
    """Power per unit solid angle toward the camera, m^2 sr^-1 per W m^-2 of sheet irradiance,
    from the project's general random-walk core (:func:`mitsuspray.engine.plugins.random_walk.random_walk`,
    exact free flight, full phase tables, no camera and no next-event estimation): sheet
    photons launched at the grid's entry face with the sheet profile, tallied where they leave
    the grid within ``cone_deg`` of the direction to the camera (telecentric camera at 90 deg:
    the image sum times the pixel area is the same quantity). Returns (total, standard error,
    orders >= 2)."""
    return _cone_tally(*_walk(cloud, geometry, optics, grid, n_photons, seed), cone_deg)


def _mean_se(values):
    v = np.asarray(values, float)
    return float(v.mean()), (float(v.std(ddof=1) / np.sqrt(v.size)) if v.size > 1 else float("nan"))


def volpath_check(spp: int, photons: int, out: Path, cmd: str, render_seeds: int = 1,
                  walk_seeds: int = 1, volpath_spp: int | None = None):
    """Stock Mitsuba ``volpath`` (pinhole, the same full Mie tables and grid, two seeds), the
    default ``render`` with the pinhole lens (``render_seeds`` seeds) and the random walk
    (``walk_seeds`` seeds of ``photons`` each, tallied in a 10 deg and a 5 deg cone) on the
    bundled sample's last snapshot: three estimators of the total light toward the camera.
    Writes volpath_check.{md,json}."""
    from mitsuspray import engine as render
    from mitsuspray import scene as scene_mod
    from mitsuspray.scene import place

    warnings.simplefilter("ignore", UserWarning)
    volpath_spp = volpath_spp or spp
    sc = scene_mod.with_overrides(default_scene(), {"camera.lens": "pinhole"})
    cloud = list(read_case(sample_case_path()))[-1]
    geo = place(sc, cloud)
    opt, grid = SnapshotContext().optics_and_grid(cloud, geo)
    pix2 = float(geo.pixel_size_m) ** 2
    res = {"snapshot_time_s": float(cloud.time), "spp": spp, "volpath_spp": volpath_spp,
           "photons": photons, "walk_seeds": walk_seeds, "render_seeds": render_seeds}
    cones, split, extra = {}, [], []
    for seed in range(3, 3 + walk_seeds):
        t0 = time.perf_counter()
        walk = _walk(cloud, geo, opt, grid, photons, seed)
        for c in (CONE_DEG, 5.0):
            cones.setdefault(c, []).append(_cone_tally(*walk, c))
        split.append(_order_split(*walk, CONE_DEG))
        extra.append(_extrapolated(*walk))
        print(f"walk seed {seed}: {[cones[c][-1] for c in cones]} ({time.perf_counter() - t0:.0f} s)", flush=True)
    for c, tallies in cones.items():
        t = np.array(tallies)
        # photons of every seed pooled: mean of the seeds, s.e. from the per-photon spread
        res[f"random_walk_{c:g}deg"] = {"m2_sr": float(t[:, 0].mean()),
                                        "se": float(np.sqrt((t[:, 1] ** 2).sum()) / len(t)),
                                        "per_seed": t[:, 0].tolist(),
                                        "orders_ge2_share": float(t[:, 2].sum() / t[:, 0].sum())}
    w = res[f"random_walk_{CONE_DEG:g}deg"]["m2_sr"]
    w_rel = res[f"random_walk_{CONE_DEG:g}deg"]["se"] / w
    res["random_walk_m2_sr"], res["random_walk_se"] = w, w_rel * w
    runs = [("render", {"seed": s}, spp) for s in range(render_seeds)] + \
        [("render_ss", {"max_scattering_order": 1}, spp),
         ("volpath", {"method": "volpath", "seed": 0}, volpath_spp),
         ("volpath", {"method": "volpath", "seed": 1}, volpath_spp)]
    est = {}
    for name, kw, n_spp in runs:
        t0 = time.perf_counter()
        kw = {"seed": 0, **kw}
        img = np.asarray(render.render_snapshot(cloud, sc, spp=n_spp, geometry=geo, grid=grid, optics=opt,
                                                **kw).image, float)
        est.setdefault(name, []).append((float(img.sum() * pix2), time.perf_counter() - t0, kw["seed"], n_spp))
        print(name, est[name][-1], flush=True)
    for name, v in est.items():
        m, se = _mean_se([x[0] for x in v])
        rel = np.hypot(se / m if np.isfinite(se) else 0.0, w_rel)  # one seed: the walk's error only
        res[name] = {"m2_sr": m, "se_between_seeds": se, "per_seed": [x[0] for x in v],
                     "seeds": [x[2] for x in v], "spp": v[0][3], "over_walk": m / w,
                     "over_walk_se": rel * m / w, "seconds": float(np.mean([x[1] for x in v]))}
    inc = diffusion.incoherent_ms_image(cloud, geo, opt, grid)
    res["incoherent_ms"] = {"m2_sr": float(inc.sum() * pix2), "over_walk": float(inc.sum() * pix2 / w),
                            "over_walk_se": float(inc.sum() * pix2 / w) * w_rel}
    sp = np.array(split)
    n_s = len(sp)
    w1, se1 = sp[:, 0].mean(), np.sqrt((sp[:, 1] ** 2).sum()) / n_s
    w2, se2 = sp[:, 2].mean(), np.sqrt((sp[:, 3] ** 2).sum()) / n_s
    r_ss = res["render_ss"]["m2_sr"]
    r_ms, r_ms_se = res["render"]["m2_sr"] - r_ss, res["render"]["se_between_seeds"]
    r_ms_rel = r_ms_se / r_ms if np.isfinite(r_ms_se) else 0.0
    res["by_order"] = {"walk_order1": w1, "walk_order1_se": se1, "walk_orders_ge2": w2, "walk_orders_ge2_se": se2,
                       "render_ss_over_walk_order1": r_ss / w1, "render_ss_over_walk_order1_se": r_ss / w1 * se1 / w1,
                       "render_minus_ss_over_walk_ge2": r_ms / w2,
                       "render_minus_ss_over_walk_ge2_se": r_ms / w2 * np.hypot(se2 / w2, r_ms_rel)}
    ex = {}
    for part in ("all", "order1", "orders_ge2"):
        v = np.array([e[part] for e in extra])
        ex[part] = (float(v[:, 0].mean()), float(np.sqrt((v[:, 1] ** 2).sum()) / len(v)))
    r_all = res["render"]["m2_sr"]
    r_all_rel = res["render"]["se_between_seeds"] / r_all if np.isfinite(res["render"]["se_between_seeds"]) else 0.0
    res["cone_extrapolated"] = {
        "walk": ex,
        "render_over_walk": r_all / ex["all"][0],
        "render_over_walk_se": r_all / ex["all"][0] * np.hypot(ex["all"][1] / ex["all"][0], r_all_rel),
        "render_ss_over_walk_order1": r_ss / ex["order1"][0],
        "render_ss_over_walk_order1_se": r_ss / ex["order1"][0] * ex["order1"][1] / ex["order1"][0],
        "render_minus_ss_over_walk_ge2": r_ms / ex["orders_ge2"][0],
        "render_minus_ss_over_walk_ge2_se": r_ms / ex["orders_ge2"][0] * np.hypot(
            ex["orders_ge2"][1] / ex["orders_ge2"][0], r_ms_rel)}
    atomic_write_bytes(out / "volpath_check.json", json.dumps(res, indent=1).encode())
    w5, w10 = res["random_walk_5deg"], res[f"random_walk_{CONE_DEG:g}deg"]
    L = ["# Total light toward the camera: three estimators (bundled sample, "
         f"t = {cloud.time * 1e3:.2f} ms, pinhole)", "", f"Generated by `{cmd}`.", "",
         f"Random walk ({walk_seeds} seed(s) x {photons:.0e} photons, {CONE_DEG:g} deg cone): {w:.3e} m^2/sr "
         f"(+- {100 * w_rel:.1f} %, per seed " + ", ".join(f"{x:.3e}" for x in w10['per_seed'])
         + f"); in a 5 deg cone {w5['m2_sr']:.3e} (+- {100 * w5['se'] / w5['m2_sr']:.1f} %), ratio 5/10 deg "
         f"{w5['m2_sr'] / w:.3f}. Orders >= 2 in the walk: {w10['orders_ge2_share']:.2f} "
         "of the total.", "",
         "Errors: +- one standard error, the walk's (per-photon spread) and the estimator's "
         "(spread between its seeds, where it has more than one; one seed: the walk's alone) combined.", "",
         "| estimator | spp | seeds | m^2/sr | / random walk (10 deg) | s per run |", "|---|---:|---:|---:|---:|---:|"]
    for k, v in res.items():
        if isinstance(v, dict) and "over_walk" in v:
            err = v["over_walk_se"]
            ratio = f"{v['over_walk']:.3f} +- {err:.3f}"
            seeds = ", ".join(str(x) for x in v.get("seeds", [])) or "-"
            sec = v.get("seconds")
            L.append(f"| {k} | {v.get('spp', '-')} | {seeds} | {v['m2_sr']:.3e} | {ratio} | "
                     f"{'-' if sec is None else f'{sec:.0f}'} |")
    bo = res["by_order"]
    L += ["", f"By order ({CONE_DEG:g} deg cone): render_ss / walk order 1 = {bo['render_ss_over_walk_order1']:.3f} "
          f"+- {bo['render_ss_over_walk_order1_se']:.3f}; (render - render_ss) / walk orders >= 2 = "
          f"{bo['render_minus_ss_over_walk_ge2']:.3f} +- {bo['render_minus_ss_over_walk_ge2_se']:.3f}. "
          "render_ss uses the exact per-droplet single-scattering grid at the camera's angles, the walk the "
          "size classes' phase tables averaged over its cone."]
    ce = res["cone_extrapolated"]
    L += ["", "Extrapolated to a zero cone ((4 f(5 deg) - f(10 deg)) / 3: a cone average is f0 + c a^2 / 2 "
          f"for a smooth radiance): walk {ce['walk']['all'][0]:.3e} m^2/sr (+- "
          f"{100 * ce['walk']['all'][1] / ce['walk']['all'][0]:.1f} %); render / walk = "
          f"{ce['render_over_walk']:.3f} +- {ce['render_over_walk_se']:.3f}; render_ss / walk order 1 = "
          f"{ce['render_ss_over_walk_order1']:.3f} +- {ce['render_ss_over_walk_order1_se']:.3f}; "
          f"(render - render_ss) / walk orders >= 2 = {ce['render_minus_ss_over_walk_ge2']:.3f} +- "
          f"{ce['render_minus_ss_over_walk_ge2_se']:.3f}."]
    vp = res["volpath"]["per_seed"]
    L += ["", f"volpath's two seeds differ by {100 * abs(vp[0] - vp[1]) / np.mean(vp):.0f} % at "
          f"{volpath_spp} spp (its per-pixel estimate is heavy-tailed): it bounds nothing tighter than that."]
    atomic_write_bytes(out / "volpath_check.md", ("\n".join(L) + "\n").encode())


def shape_error(image, reference) -> float:
    """||a - b|| / ||b|| of the two images blurred as the analysis blurs them and scaled to unit
    sum: the error in the brightness distribution, insensitive to single hot pixels."""
    a = gaussian_filter(np.asarray(image, float), ANALYSIS["smooth_px"])
    b = gaussian_filter(np.asarray(reference, float), ANALYSIS["smooth_px"])
    if a.sum() <= 0 or b.sum() <= 0:
        return float("nan")
    a, b = a / a.sum(), b / b.sum()
    return float(np.linalg.norm(a - b) / np.linalg.norm(b))


def run(reference: str, spp: int, with_synthetic: bool, parcels: int, photons: int):
    warnings.simplefilter("ignore", UserWarning)
    models.get(reference)  # a clear error for an unknown name before anything runs
    sc = default_scene()
    rows, vrows, wrows = [], [], []
    for case, cloud in clouds(with_synthetic, parcels):
        t = float(cloud.time)
        extra = ("render_ss",) if reference != "render_ss" and models.is_registered("render_ss") else ()
        res = pipeline.run_snapshot(cloud, sc, models=SHORTCUTS + (reference,) + extra, spp=spp, seed=0,
                                    reference=reference, save_images=False)
        p_ref = res.row(reference)["penetration_m"]
        t_inc = res.row("incoherent")["seconds"]
        pix2 = float(res.geometry.pixel_size_m) ** 2
        for m in SHORTCUTS + (reference,) + extra:
            r = res.row(m)
            img = res.images.get(m)
            rows.append({"case": case, "time_s": t, "model": m, "penetration_m": r["penetration_m"],
                         "dev": r["penetration_dev"], "cone_angle_deg": r["cone_angle_deg"],
                         "nrmse": r.get("nrmse", np.nan),
                         "shape_error": shape_error(img, res.images[reference]) if img is not None else np.nan,
                         "seconds": r["seconds"],
                         "seconds_over_incoherent": r["seconds"] / t_inc,
                         "total_over_ref": (float(img.sum() / res.images[reference].sum())
                                            if img is not None and models.get(m).kind == models.ABSOLUTE
                                            else np.nan)})
        # variants on the same optics and grid, analysed as run_snapshot does
        opt, grid = SnapshotContext().optics_and_grid(cloud, res.geometry)
        ref_img = res.images[reference]
        _, parts = diffusion.incoherent_ms_image(cloud, res.geometry, opt, grid, return_parts=True)
        ms_share = {"incoherent_ms (diffuse part)": float(parts["diffuse"].sum() / (parts["single"].sum()
                                                                                     + parts["diffuse"].sum()))}
        if extra:
            ms_share[f"{reference} - render_ss"] = float(1.0 - res.images["render_ss"].sum() / ref_img.sum())
        if photons:
            t0 = time.perf_counter()
            I_rw, se_rw, I_rw2 = random_walk_intensity(cloud, res.geometry, opt, grid, photons)
            ms_share["random walk orders >= 2"] = I_rw2 / I_rw
            walk = {"case": case, "time_s": t, "random_walk_m2_sr": I_rw, "random_walk_se": se_rw,
                    "walk_seconds": time.perf_counter() - t0, "photons": photons,
                    "cone_deg": CONE_DEG}
            for m in (reference,) + extra + ("incoherent", "incoherent_fwd", "incoherent_ms"):
                img = res.images.get(m)
                walk[f"{m}_over_walk"] = float(img.sum() * pix2 / I_rw) if img is not None else np.nan
            walk.update({f"share_ms {k}": v for k, v in ms_share.items()})
            wrows.append(walk)
        frame = analysis.ImageFrame.from_geometry(res.geometry)
        for label, kw in VARIANTS.items():
            t0 = time.perf_counter()
            if kw == "single":
                img = diffusion.incoherent_ms_image(cloud, res.geometry, opt, grid, return_parts=True)[1]["single"]
            else:
                img = diffusion.incoherent_ms_image(cloud, res.geometry, opt, grid, **kw)
            dt = time.perf_counter() - t0
            p = analysis.analyse_image(img, frame, **ANALYSIS).penetration_m
            vrows.append({"case": case, "time_s": t, "variant": label, "penetration_m": p,
                          "dev": p / p_ref - 1, "model_seconds": dt,
                          "shape_error": shape_error(img, res.images[reference]),
                          "total_over_ref": float(img.sum() / res.images[reference].sum())})
        print(f"{case} t = {t * 1e3:.2f} ms: {reference} {p_ref * 1e3:.2f} mm; incoherent_ms "
              f"{100 * res.row('incoherent_ms')['penetration_dev']:+.2f} % "
              f"({res.row('incoherent_ms')['seconds']:.2f} s, incoherent {t_inc:.2f} s)", flush=True)
    return rows, vrows, wrows


def _csv(rows, path):
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=list(rows[0]))
    w.writeheader()
    for r in rows:
        w.writerow({k: (f"{v:.6g}" if isinstance(v, float) else v) for k, v in r.items()})
    atomic_write_bytes(path, buf.getvalue().encode())


def _mean(rows, key, **sel):
    v = np.array([r[key] for r in rows if all(r[k] == x for k, x in sel.items())], dtype=float)
    return float(np.mean(v[np.isfinite(v)])) if np.isfinite(v).any() else float("nan")


def pareto(rows, reference, path):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(5.5, 4))
    for case, mk in (("sample", "o"), ("dense synthetic", "s")):
        for m in SHORTCUTS:
            spec = models.get(m)
            sec = _mean(rows, "seconds", case=case, model=m)
            dev = abs(_mean(rows, "dev", case=case, model=m))
            if not np.isfinite(dev):
                continue
            ax.scatter(max(sec, 1e-4), 100 * dev, color=spec.color, marker=mk, s=40,
                       label=f"{m} ({case})")
    ax.set_xscale("log")
    ax.set_xlabel("seconds per snapshot (this machine, loaded)")
    ax.set_ylabel(f"|mean penetration deviation| vs {reference} (%)")
    ax.axhline(1.0, color="0.6", lw=0.8, ls=":")
    ax.legend(fontsize=6, ncol=2)
    fig.tight_layout()
    buf = io.BytesIO()
    fig.savefig(buf, dpi=130)
    plt.close(fig)
    atomic_write_bytes(path, buf.getvalue())


def report(rows, vrows, wrows, reference, spp, wall, cmd):
    cases = sorted({r["case"] for r in rows}, key=lambda c: c != "sample")
    L = ["# A deterministic shortcut against the multiple-scattering reference", "",
         f"Generated by `{cmd}` ({wall:.0f} s wall on 2 shared cores). Reference: `{reference}` "
         f"at {spp} spp, seed 0. Same analysis for every image (run_snapshot defaults). "
         "`incoherent_ms` = single scattering with the forward 10 deg lobe kept in the beam "
         "(delta-M) plus the light scattered outside the lobe transported order by order (P1 "
         "streaming, 4 orders, then P1 diffusion) on the grid coarsened 3x, each order "
         "scattered toward the camera with its own phase factor (mitsuspray/models/diffusion.py).", ""]
    if wrows:
        L += ["## Total light toward the camera against an independent Monte Carlo", "",
              f"Random walk: the project's general random-walk core (exact free flight, full phase "
              f"tables, every order, no camera and no next-event estimation), sheet photons tallied "
              f"where they leave the grid within {CONE_DEG:g} deg of the direction to the camera; "
              "the image sum times the pixel area of a model is the same quantity (m^2/sr per W/m^2).", "",
              "| case | t ms | photons | random walk m^2/sr (+- s.e.) | " +
              " | ".join(k.replace("_over_walk", "") + " / walk" for k in wrows[0] if k.endswith("_over_walk")) +
              " | " + " | ".join("share of orders >= 2: " + k[len("share_ms "):] for k in wrows[0]
                                 if k.startswith("share_ms ")) + " |",
              "|---|---:|---:|---:|" + "---:|" * sum(1 for k in wrows[0] if k.endswith("_over_walk") or
                                                      k.startswith("share_ms "))]
        for w in wrows:
            L.append(f"| {w['case']} | {w['time_s'] * 1e3:.2f} | {w['photons']:.0e} | "
                     f"{w['random_walk_m2_sr']:.3e} "
                     f"(+- {100 * w['random_walk_se'] / w['random_walk_m2_sr']:.1f} %) | " +
                     " | ".join(f"{w[k]:.2f}" for k in w if k.endswith("_over_walk")) + " | " +
                     " | ".join(f"{w[k]:.2f}" for k in w if k.startswith("share_ms ")) + " |")
        L += [""]
    L += ["## Penetration deviation from the reference (%)", ""]
    times = {c: sorted({r["time_s"] for r in rows if r["case"] == c}) for c in cases}
    head = "| model | " + " | ".join(f"{c} {t * 1e3:.2f} ms" for c in cases for t in times[c]) + \
        " | " + " | ".join(f"**mean, {c}**" for c in cases) + \
        " | NRMSE (mean) | shape error (mean) | time s (mean) | time / incoherent |"
    L += [head, "|---|" + "---:|" * (sum(len(v) for v in times.values()) + len(cases) + 4)]
    for m in SHORTCUTS + (reference,):
        cells = [f"{100 * _mean(rows, 'dev', case=c, time_s=t, model=m):+.2f}" for c in cases for t in times[c]]
        means = [f"**{100 * _mean(rows, 'dev', case=c, model=m):+.2f}**" for c in cases]
        L.append(f"| {m} | " + " | ".join(cells) + " | " + " | ".join(means) +
                 f" | {_mean(rows, 'nrmse', model=m):.3f} | {_mean(rows, 'shape_error', model=m):.3f}"
                 f" | {_mean(rows, 'seconds', model=m):.3g}"
                 f" | {_mean(rows, 'seconds_over_incoherent', model=m):.2f} |")
    L += ["", "Total radiance / reference (absolute models):", ""]
    for m in ("incoherent", "incoherent_ms", "render_ss"):
        if not any(r["model"] == m for r in rows):
            continue
        L.append(f"- `{m}`: " + ", ".join(
            f"{c} {t * 1e3:.2f} ms {_mean(rows, 'total_over_ref', case=c, time_s=t, model=m):.2f}"
            for c in cases for t in times[c]))
    L += ["", "## incoherent_ms: parameter sensitivity (same optics and grid)", "",
          "| variant | " + " | ".join(f"{c} {t * 1e3:.2f} ms" for c in cases for t in times[c]) +
          " | " + " | ".join(f"mean, {c}" for c in cases) +
          " | total / ref (mean) | shape error (mean) | model s (mean) |",
          "|---|" + "---:|" * (sum(len(v) for v in times.values()) + len(cases) + 3)]
    for label in VARIANTS:
        cells = [f"{100 * _mean(vrows, 'dev', case=c, time_s=t, variant=label):+.2f}" for c in cases for t in times[c]]
        means = [f"{100 * _mean(vrows, 'dev', case=c, variant=label):+.2f}" for c in cases]
        L.append(f"| {label} | " + " | ".join(cells) + " | " + " | ".join(means) +
                 f" | {_mean(vrows, 'total_over_ref', variant=label):.2f}"
                 f" | {_mean(vrows, 'shape_error', variant=label):.3f}"
                 f" | {_mean(vrows, 'model_seconds', variant=label):.3g} |")
    L += ["", "NRMSE: run_snapshot's, max-normalised images, no blur (dominated by single hot "
          "pixels). Shape error: ||a - b|| / ||b|| after the analysis's 2 px blur, both images "
          "scaled to unit sum (the brightness distribution). `model s`: incoherent_ms_image "
          "alone on a prepared optics table and grid.", "", "![Pareto](pareto.png)", ""]
    return "\n".join(L) + "\n"


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--reference", default=None,
                    help="registered model used as the reference (default: the registry's reference)")
    ap.add_argument("--spp", type=int, default=128)
    ap.add_argument("--parcels", type=int, default=100_000, help="parcels of the dense synthetic spray")
    ap.add_argument("--no-synthetic", action="store_true")
    ap.add_argument("--photons", type=float, default=2e6,
                    help="random-walk photons per snapshot for the independent total (0: skip)")
    ap.add_argument("--out", default=str(OUT))
    ap.add_argument("--volpath-check", type=int, default=0, metavar="SPP",
                    help="only run the three-estimator total check (volpath at SPP) and write "
                         "volpath_check.{md,json}")
    ap.add_argument("--render-seeds", type=int, default=1, help="--volpath-check: render seeds")
    ap.add_argument("--walk-seeds", type=int, default=1, help="--volpath-check: random-walk seeds")
    ap.add_argument("--volpath-spp", type=int, default=None,
                    help="--volpath-check: volpath's spp (default SPP)")
    args = ap.parse_args(argv)
    if args.volpath_check:
        cmd = "PYTHONPATH=. python validation/study_ms_shortcut.py " + " ".join(argv if argv is not None
                                                                                else sys.argv[1:])
        Path(args.out).mkdir(parents=True, exist_ok=True)
        volpath_check(args.volpath_check, int(args.photons), Path(args.out), cmd.strip(),
                      render_seeds=args.render_seeds, walk_seeds=args.walk_seeds,
                      volpath_spp=args.volpath_spp)
        return
    if args.reference is None:
        args.reference = models.reference()
    try:
        models.get(args.reference)
    except models.ModelError as e:
        ap.error(f"--reference: {e}")
    t0 = time.perf_counter()
    rows, vrows, wrows = run(args.reference, args.spp, not args.no_synthetic, args.parcels, int(args.photons))
    wall = time.perf_counter() - t0
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    _csv(rows, out / "results.csv")
    _csv(vrows, out / "variants.csv")
    if wrows:
        _csv(wrows, out / "random_walk.csv")
    summary = {"reference": args.reference, "spp": args.spp, "wall_s": wall, "random_walk": wrows,
               "mean_penetration_dev": {c: {m: _mean(rows, "dev", case=c, model=m) for m in
                                            sorted({r["model"] for r in rows})}
                                        for c in sorted({r["case"] for r in rows})},
               "mean_total_over_ref": {m: _mean(rows, "total_over_ref", model=m)
                                       for m in sorted({r["model"] for r in rows})},
               "mean_seconds": {m: _mean(rows, "seconds", model=m) for m in sorted({r["model"] for r in rows})},
               "variants": {v: {"dev_sample": _mean(vrows, "dev", variant=v, case="sample"),
                                "dev_dense": _mean(vrows, "dev", variant=v, case="dense synthetic"),
                                "total_over_ref": _mean(vrows, "total_over_ref", variant=v),
                                "model_seconds": _mean(vrows, "model_seconds", variant=v)} for v in VARIANTS}}
    atomic_write_bytes(out / "results.json", json.dumps(summary, indent=1, default=float).encode())
    pareto(rows, args.reference, out / "pareto.png")
    cmd = "PYTHONPATH=. python validation/study_ms_shortcut.py " + " ".join(argv if argv is not None else sys.argv[1:])
    text = report(rows, vrows, wrows, args.reference, args.spp, wall, cmd.strip())
    atomic_write_bytes(out / "report.md", text.encode())
    print(out / "report.md")


if __name__ == "__main__":
    main()
