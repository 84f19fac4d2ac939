"""``[optics] n_mu = "auto"`` on the bundled sample: the count chosen and the table build cost.

For the bundled isooctane sample at 0.25, 0.5 and 1 ms and three set-ups (the paper's side
scatter scene; the bundled DBI scene, 8.5 deg Lambertian diffuser, f/2.8; the same diffuser
with its light only into an f/16 lens cone, 0.18 deg), the count ``"auto"`` picks, what limits
it, and the phase-table build time (optics cache off) and size against the former fixed
100001. Then the forward-peak check of ``check_dbi_forward_peak.py`` (its results: rendered
against independent optical depths at fixed counts and at ``"auto"``).

Run: ``.venv/bin/python validation/bench_n_mu_auto.py`` (~5 min on 2 cores); writes
``validation/results/n_mu_auto.json`` and ``dbi_forward_peak.json``; the markdown summary
``validation/results/dbi_forward_peak.md`` is written from both (``--markdown``: only that,
from the stored JSON).
"""

from __future__ import annotations

import json
import os
import sys
import time
from pathlib import Path

import numpy as np

os.environ["MITSUSPRAY_NO_CACHE"] = "1"  # time the builds, not the cache

sys.path.insert(0, str(Path(__file__).resolve().parent))

import check_dbi_forward_peak as fp  # noqa: E402

from mitsuspray.io import read_case, sample_case_path  # noqa: E402
from mitsuspray.optics import build_optics  # noqa: E402
from mitsuspray.scene import load_scene, scenes_dir  # noqa: E402

OUT = Path(__file__).resolve().parent / "results"
SETUPS = {
    "side scatter (paper_isooctane_10MPa)": ("paper_isooctane_10MPa.toml", {}),
    "DBI 8.5 deg diffuser, f/2.8 (dbi_isooctane_460nm)": ("dbi_isooctane_460nm.toml", {}),
    "DBI light into the lens cone only, f/16": ("dbi_isooctane_460nm.toml", {
        "camera.aperture_diameter_mm": 50.0 / 16, "backlight.emission_half_angle_deg": "lens"}),
}


def sample_rows(times=(0.25e-3, 0.5e-3, 1e-3)) -> list[dict]:
    case = read_case(sample_case_path())
    rows = []
    for t in times:
        tt = min(case.times, key=lambda v: abs(v - t))
        cloud = case.snapshot(tt)
        for label, (name, over) in SETUPS.items():
            row = {"time_s": tt, "setup": label, "d_max_um": float(cloud.diameter.max() * 1e6)}
            tables = {}
            for setting in (100001, "auto"):
                sc = load_scene(scenes_dir() / name, {**over, "optics.n_mu": setting})
                t0 = time.perf_counter()
                opt = build_optics(sc, cloud)
                key = "fixed" if setting == 100001 else "auto"
                row[f"{key}_build_s"] = time.perf_counter() - t0
                row[f"{key}_n_mu"] = int(len(opt.mu))
                row[f"{key}_table_mib"] = opt.phase.nbytes / 2**20
                tables[key] = opt.phase
                if key == "auto":
                    row["rule"] = opt.info["n_mu_rule"]
            row["same_table"] = bool(tables["fixed"].shape == tables["auto"].shape
                                     and np.array_equal(tables["fixed"], tables["auto"]))
            rows.append(row)
            print(row, flush=True)
    return rows


def markdown(sample: list[dict], peak: dict) -> str:
    ref = peak["cases"][0]["reference"]
    lines = [
        "# Forward peak of the phase tables: `[optics] n_mu = \"auto\"`",
        "",
        "Produced by `validation/bench_n_mu_auto.py` (which runs "
        "`validation/check_dbi_forward_peak.py`); numbers from "
        "`dbi_forward_peak.json` and `n_mu_auto.json`. CPU (LLVM), 2 shared cores.",
        "",
        "## DBI optical depth against an independent reference",
        "",
        "Slab of monodisperse isooctane droplets, 650 nm, 2 mm thick, 8 x 8 pixels of a 6 mm view. "
        "Reference: miepython C_ext, C_sca and phase function (0.001 deg steps to 3 deg), the "
        "small-angle order expansion T = exp(-tau_e) sum tau_s^n / n! P_n, P_1 by a 2-D "
        "midpoint quadrature of the source cone over the lens disk, P_2..P_8 by Monte Carlo "
        f"({ref['mc_paths']:,} paths). Render: {peak['cases'][0]['renders'][0]['spp']} paths per "
        "pixel, one seed (the same for every count, so differences between counts are "
        "less noisy than the standard error shown).",
        "",
        "| d (um) | source / lens half-angle (deg) | x | tau ref | n_mu | tau render | error | "
        "std. error | render (s) |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for c in peak["cases"]:
        r = c["reference"]
        for row in c["renders"]:
            lines.append(
                f"| {c['diameter_m'] * 1e6:g} | {c['source_half_angle_deg']:g} / "
                f"{c['lens_half_angle_deg']:g} | {r['x']:.0f} | {r['tau_apparent']:.4f} | "
                f"{row['n_mu']}{' (' + str(row['n_mu_used']) + ')' if row['n_mu'] == 'auto' else ''} | "
                f"{row['tau']:.4f} | {100 * row['error']:+.2f} % | {100 * row['error_se']:.2f} % | "
                f"{row['render_s']:.1f} |")
    main_case = {r["n_mu"]: r for r in peak["cases"][0]["renders"]}
    lo, hi, au = main_case[100001], main_case[1600001], main_case["auto"]
    worst = max(sample, key=lambda r: r["auto_n_mu"])
    lines += [
        "",
        "Residual at the finest counts (+0.05 to +0.1 %, a few standard errors): not resolved "
        "here; candidates are the reference's small-angle approximations and the float32 "
        "cosines of the Dr.Jit kernels (1 - mu is quantised at 6e-8, 1/80 of a 0.18 deg cone).",
        "",
        "## Decision: uniform-mu tables with an automatic count (not a non-uniform grid)",
        "",
        f"- The issue's case (60 um, 0.5 / 0.25 deg): {100 * lo['error']:+.2f} % at 100001, "
        f"{100 * au['error']:+.2f} % at auto ({au['n_mu_used']}), target 0.5 %.",
        f"- Cost of the finer uniform table, same case: build {lo['build_s']:.2f} s -> "
        f"{hi['build_s']:.2f} s at 1600001, render {lo['render_s']:.1f} s -> {hi['render_s']:.1f} s "
        "(noise of the timing on 2 shared cores ~ 1 s; phase evaluation is an index, sampling "
        "a binary search: log2 of the count), table "
        f"{lo['table_mib']:.1f} -> {hi['table_mib']:.1f} MiB per class (float64; the render "
        "adds float32 phase + CDF, the field estimator float64 pdf + CDF: ~32 B per cosine per "
        "class in all).",
        f"- On the bundled sample the largest count auto picks is {worst['auto_n_mu']} "
        f"({worst['setup']}, {worst['time_s'] * 1e3:g} ms: {worst['auto_table_mib']:.1f} MiB "
        "table, build "
        f"{worst['auto_build_s']:.2f} s vs {worst['fixed_build_s']:.2f} s). Side scatter keeps "
        "100001 (the same table, bitwise): its renders are unchanged by design. For the bundled "
        "DBI scene auto would pick 100001; its file keeps its explicit 200001.",
        "- A non-uniform grid (uniform in theta near forward) would need fewer cosines for the "
        "same forward cells (not measured here) but changes every consumer of the uniform "
        "spacing (Dr.Jit "
        "phase evaluation and sampling, the numba field kernels, the field estimator's CDF, "
        "truncation, the cell averages, the cache key); for tens of MiB saved in the few "
        "set-ups that need the refinement it is not worth that risk now.",
        "- Where the count matters (measured above): only when an acceptance edge lies inside "
        "the first lobes. Edges at 2.3-3 first minima (60 um, 2 / 0.25 deg) and droplets whose "
        "peak is wide against the cone (20 um at 0.5 deg, 5 um at 0.18 deg) are within 0.05 % "
        "at 100001, so the rule refines only for an edge within two first minima "
        "(16 cells across the lobe: +0.15 to +0.17 % in both cases that need it).",
    ]
    lines += [
        "",
        "## Chosen counts and build cost on the bundled sample",
        "",
        "Optics cache off; table = the (classes x n_mu) float64 phase array (the render holds "
        "float32 copies of it and of its CDF besides).",
        "",
        "| t (ms) | set-up | d_max (um) | auto n_mu | limited by | build 100001 (s) | "
        "build auto (s) | table 100001 / auto (MiB) | auto table = 100001 table |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for r in sample:
        lines.append(
            f"| {r['time_s'] * 1e3:.2f} | {r['setup']} | {r['d_max_um']:.1f} | {r['auto_n_mu']} | "
            f"{r['rule']['limited_by']} | {r['fixed_build_s']:.2f} | {r['auto_build_s']:.2f} | "
            f"{r['fixed_table_mib']:.1f} / {r['auto_table_mib']:.1f} | "
            f"{'bitwise' if r['same_table'] else 'no'} |")
    return "\n".join(lines) + "\n"


def rewrite_markdown() -> None:
    """The summary again from the stored JSON (no runs)."""
    sample = json.loads((OUT / "n_mu_auto.json").read_text())["sample"]
    peak = json.loads((OUT / "dbi_forward_peak.json").read_text())
    (OUT / "dbi_forward_peak.md").write_text(markdown(sample, peak))


def main(spp: int = 65536) -> None:
    sample = sample_rows()
    (OUT / "n_mu_auto.json").write_text(json.dumps({"sample": sample}, indent=1, default=str))
    peak = fp.main(counts=(100001, 200001, 400001, 800001, 1600001, "auto"), spp=spp)
    (OUT / "dbi_forward_peak.md").write_text(markdown(sample, peak))


if __name__ == "__main__":
    if sys.argv[1:] == ["--markdown"]:
        rewrite_markdown()
    else:
        main(int(sys.argv[1]) if len(sys.argv) > 1 else 65536)
