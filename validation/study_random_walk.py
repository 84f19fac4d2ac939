"""The random-walk core (mitsuspray.engine.plugins.random_walk) against published slab benchmarks,
with more photons than the tests use.

1. MCML slab (Wang, Jacques & Zheng, Comput. Methods Programs Biomed. 47:131, 1995, from van
   de Hulst's tables): tau = 2, albedo 0.9, Henyey-Greenstein g = 0.75 tabulated on the
   renderer's 100001-cosine grid, n = 1, collimated normal incidence: diffuse reflectance
   0.09739, total transmittance 0.66096. Both absorption modes, several seeds.
2. A deep isotropic slab (tau = 40): reflectance against the integral-equation solution for
   the finite slab and the half-space limit 1 - H(1) sqrt(1 - omega) from Chandrasekhar's
   H-function (both in tests/rt_reference.py, independent computations).

Run:  PYTHONPATH=. python validation/study_random_walk.py [--photons N] [--seeds S] [--out DIR]
Writes study_random_walk.json / .md into validation/results/ (default).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests"))

from rt_reference import henyey_greenstein, isotropic_slab, semi_infinite_plane_albedo  # noqa: E402

from mitsuspray.engine.plugins import MediumData  # noqa: E402
from mitsuspray.engine.plugins.random_walk import random_walk  # noqa: E402

TOP, BOTTOM = 4, 5
MCML = {"Rd": 0.09739, "Tt": 0.66096}


def _slab(tau, albedo, phase, nz=4, lateral=1.0e4, n_mu=100_001):
    mu = np.linspace(-1.0, 1.0, n_mu)
    p = phase(mu)
    p = p / (2 * np.pi * np.trapezoid(p, mu))
    sig_t = np.full((3, 3, nz), float(tau))
    return MediumData(sig_t, albedo * sig_t, p[None], mu, corner=[-1.5 * lateral] * 2 + [0.0],
                      e_sheet=[1, 0, 0], e_axis=[0, 1, 0], e_normal=[0, 0, 1],
                      voxel=[lateral, lateral, 1.0 / nz])


def _pooled(runs, face):
    """Mean and standard error over all photons of several equal-size runs, and the
    seed-to-seed spread as a check of the per-photon error."""
    means = np.array([r.fraction(face)[0] for r in runs])
    errs = np.array([r.fraction(face)[1] for r in runs])
    return {"value": float(means.mean()), "stderr": float(np.sqrt(np.sum(errs**2)) / len(runs)),
            "seed_spread_stderr": float(means.std(ddof=1) / np.sqrt(len(runs))) if len(runs) > 1 else None}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--photons", type=int, default=1_000_000, help="photons per seed")
    ap.add_argument("--seeds", type=int, default=8)
    ap.add_argument("--out", type=Path, default=ROOT / "validation" / "results")
    a = ap.parse_args(argv)
    out = {"photons_per_seed": a.photons, "seeds": a.seeds, "mcml": {}, "semi_infinite": {}}
    med = _slab(2.0, 0.9, lambda m: henyey_greenstein(0.75, m))
    for mode in ("weight", "analog"):
        t0 = time.perf_counter()
        runs = [random_walk(med, np.zeros((a.photons, 3)), [0, 0, 1], mode=mode, max_order=400,
                            seed=1000 + s) for s in range(a.seeds)]
        res = {"Rd": _pooled(runs, TOP), "Tt": _pooled(runs, BOTTOM),
               "seconds": time.perf_counter() - t0}
        for key in ("Rd", "Tt"):
            res[key]["reference"] = MCML[key]
            res[key]["z"] = (res[key]["value"] - MCML[key]) / res[key]["stderr"]
        out["mcml"][mode] = res
        print(mode, json.dumps(res))
    for omega in (0.5, 0.9, 0.99):
        med = _slab(40.0, omega, lambda m: np.full_like(m, 1 / (4 * np.pi)), nz=8)
        runs = [random_walk(med, np.zeros((a.photons, 3)), [0, 0, 1], mode="analog",
                            max_order=100_000, seed=2000 + s) for s in range(max(1, a.seeds // 4))]
        r = _pooled(runs, TOP)
        r["reference"], t_ref = isotropic_slab(omega, 40.0, n=800)  # h = 0.05: error ~3e-6
        r["half_space"] = float(semi_infinite_plane_albedo(omega))
        r["z"] = (r["value"] - r["reference"]) / r["stderr"]
        r["transmitted"] = float(np.mean([x.fraction(BOTTOM)[0] for x in runs]))
        r["transmitted_reference"] = t_ref
        out["semi_infinite"][f"{omega}"] = r
        print(omega, json.dumps(r))
    a.out.mkdir(parents=True, exist_ok=True)
    (a.out / "study_random_walk.json").write_text(json.dumps(out, indent=2))
    lines = ["# Random-walk core against published slab benchmarks", "",
             "Written by `validation/study_random_walk.py` "
             f"({a.seeds} seeds x {a.photons} photons per case; deep slab: "
             f"{max(1, a.seeds // 4)} seeds).", "",
             "## MCML slab (tau 2, albedo 0.9, HG g 0.75, n = 1, normal incidence)", "",
             "| mode | Rd | z vs 0.09739 | Tt | z vs 0.66096 | s |", "|---|---|---|---|---|---|"]
    for mode, r in out["mcml"].items():
        lines.append(f"| {mode} | {r['Rd']['value']:.5f} +- {r['Rd']['stderr']:.5f} | {r['Rd']['z']:+.2f} | "
                     f"{r['Tt']['value']:.5f} +- {r['Tt']['stderr']:.5f} | {r['Tt']['z']:+.2f} | {r['seconds']:.1f} |")
    lines += ["", "## Isotropic slab tau = 40, normal incidence (analog walk)", "",
              "| omega | R (walk) | R (integral equation) | z | half space 1 - H(1) sqrt(1 - omega) | "
              "T (walk) | T (integral equation) |", "|---|---|---|---|---|---|---|"]
    for om, r in out["semi_infinite"].items():
        lines.append(f"| {om} | {r['value']:.5f} +- {r['stderr']:.5f} | {r['reference']:.5f} | {r['z']:+.2f} | "
                     f"{r['half_space']:.5f} | {r['transmitted']:.2e} | {r['transmitted_reference']:.2e} |")
    (a.out / "study_random_walk.md").write_text("\n".join(lines) + "\n")


if __name__ == "__main__":
    main()
