"""Independent check of the DBI render's forward peak: 60 um droplets, near-collimated light.

A slab of monodisperse 60 um isooctane droplets (650 nm, x = 290: first diffraction minimum
at 3.83 / x = 0.76 deg) between a diffuser whose light is restricted to a 0.5 deg cone about
the axis and a lens of 0.25 deg half-angle. The render's apparent optical depth
``tau = -ln(I/I0)`` at the image centre is compared with a reference built here without the
code's optics or acceptance:

- C_ext, C_sca and the phase function from miepython (Prahl), the phase function on a fine
  angle grid (0.001 deg steps to 3 deg);
- the slab in the small-angle limit (all recorded light is deflected < 1 deg: path lengths
  change by < 2e-4): ``T = exp(-tau_e) sum_n tau_s^n / n! P_n``, ``P_n`` the probability that
  a camera direction uniform in the lens cone plus ``n`` independent deflections from the
  phase function lands inside the source cone;
- ``P_1`` by a direct 2-D quadrature (lens radius x azimuth, midpoint rule) of the source
  cone over the lens disk, integrated against miepython's phase function; ``P_2 .. P_8`` by
  Monte Carlo of 2-D deflection sums.

The render is repeated for several ``[optics] n_mu`` (fixed counts and ``"auto"``) on one
voxel grid. Run: ``.venv/bin/python validation/check_dbi_forward_peak.py`` (a few minutes on
2 cores); writes ``validation/results/dbi_forward_peak.{md,json}``.
"""

from __future__ import annotations

import json
import math
import sys
import time
import warnings
from pathlib import Path

import numpy as np

import miepython

from mitsuspray import engine as render
from mitsuspray.engine import dbi
from mitsuspray.optics import build_optics
from mitsuspray.parcels import ParcelCloud
from mitsuspray.scene import scene_from_dict

OUT = Path(__file__).resolve().parent / "results"
WL = 650e-9
D = 60e-6
SPACING = 0.125e-3  # lattice spacing of the parcels, m
SLAB = 2e-3  # slab thickness along the line of sight, m
COUNT = 0.17  # droplets per parcel: tau_ext ~ 1
THETA_SRC_DEG, THETA_LENS_DEG = 0.5, 0.25


def scene(n_mu, theta_src_deg=THETA_SRC_DEG, theta_lens_deg=THETA_LENS_DEG):
    return scene_from_dict({
        "name": "dbi_forward_peak",
        "camera": {"resolution": [8, 8], "field_of_view_mm": 6.0, "injector_in_frame": [0.5, 0.5]},
        "fuel": {"name": "isooctane"},
        "grid": {"voxel_size_mm": 0.25, "n_size_bins": 1},
        "optics": {"n_mu": n_mu, "sub_diameters": 1},
        "integrator": {"spp": 16, "seed": 1},
        "backlight": {"source_diameter_mm": 200.0, "source_distance_mm": 100.0,
                      "emission_half_angle_deg": theta_src_deg,
                      "lens_half_angle_deg": theta_lens_deg}}, "dbi_forward_peak.toml")


def slab_cloud(d=D, count=COUNT):
    """A regular lattice of parcels filling a 10 x 10 x 2 mm slab (the view is 6 x 6 mm)."""
    lo, hi = (-5e-3, -5e-3, -0.5 * SLAB), (5e-3, 5e-3, 0.5 * SLAB)
    axes = [np.arange(a + 0.5 * SPACING, b, SPACING) for a, b in zip(lo, hi)]
    q = np.stack([v.ravel() for v in np.meshgrid(*axes, indexing="ij")], axis=1)
    # scene frame (s, a, n) -> world with origin 0 and axis +z: e_s = x, e_a = z, e_n = -y
    pos = q[:, :1] * np.array([1.0, 0, 0]) + q[:, 1:2] * np.array([0, 0, 1.0]) \
        + q[:, 2:3] * np.array([0, -1.0, 0])
    n = len(q)
    return ParcelCloud(position=pos, diameter=np.full(n, d), count=np.full(n, count),
                       origin=np.zeros(3), axis=np.array([0, 0, 1.0]), source="forward-peak-slab")


def reference(m, n_med, d=D, count=COUNT, theta_src_deg=THETA_SRC_DEG,
              theta_lens_deg=THETA_LENS_DEG, n_mc=4_000_000, seed=7):
    """Apparent tau of the slab from miepython and the small-angle order expansion."""
    x = math.pi * d * n_med / WL
    qext, qsca, _, _ = miepython.efficiencies_mx(m, x)
    geo = math.pi * d * d / 4
    n_per_m3 = count / SPACING**3
    tau_e, tau_s = n_per_m3 * qext * geo * SLAB, n_per_m3 * qsca * geo * SLAB
    ts, tl = math.radians(theta_src_deg), math.radians(theta_lens_deg)
    # phase function on a fine angle grid: 0.001 deg to 3 deg, then 0.01 deg to 180 deg
    th = np.concatenate([np.linspace(0, math.radians(3.0), 3001),
                         np.linspace(math.radians(3.01), math.pi, 17700)])
    p = miepython.i_unpolarized(m, x, np.cos(th), norm="one")  # 4 pi-integral = 1
    cdf = np.concatenate([[0.0], np.cumsum(0.5 * (p[1:] * np.sin(th[1:]) + p[:-1] * np.sin(th[:-1]))
                                           * np.diff(th))]) * 2 * math.pi
    norm = cdf[-1]
    # P_1: source cone averaged over the lens disk (radius r, azimuth phi of the camera
    # direction; scattering azimuth psi), direct midpoint quadrature
    nr, nphi = 200, 720
    r = (np.arange(nr) + 0.5) / nr * tl
    wr = 2 * r / tl**2 * (tl / nr)
    psi = (np.arange(nphi) + 0.5) / nphi * 2 * math.pi
    sel = th <= ts + tl + 1e-9
    thq = th[sel]
    A = np.zeros(thq.size)
    for ri, wi in zip(r, wr):
        # |(r, 0) + theta (cos psi, sin psi)| < ts, averaged over psi
        inside = (ri + thq[:, None] * np.cos(psi)) ** 2 + (thq[:, None] * np.sin(psi)) ** 2 < ts * ts
        A += wi * inside.mean(axis=1)
    f = p[sel] * A * np.sin(thq)
    p1 = float(2 * math.pi * np.sum(0.5 * (f[1:] + f[:-1]) * np.diff(thq)) / norm)
    # P_n, n >= 2: Monte Carlo of 2-D deflection sums (inverse CDF of the fine table)
    rng = np.random.default_rng(seed)
    pn = {1: p1}
    rr = tl * np.sqrt(rng.random(n_mc))
    a0 = rng.random(n_mc) * 2 * math.pi
    vx, vy = rr * np.cos(a0), rr * np.sin(a0)
    for n in range(1, 9):
        t = np.interp(rng.random(n_mc) * norm, cdf, th)
        az = rng.random(n_mc) * 2 * math.pi
        vx, vy = vx + t * np.cos(az), vy + t * np.sin(az)
        if n >= 2:
            pn[n] = float(np.mean(vx * vx + vy * vy < ts * ts))
    series = 1.0 + sum(tau_s**n / math.factorial(n) * pn[n] for n in pn)
    tail = tau_s**9 / math.factorial(9)  # bound on the omitted orders (P_n <= 1)
    tau_app = tau_e - math.log(series)
    return {"x": x, "q_ext": float(qext), "q_sca": float(qsca), "tau_ext": tau_e,
            "tau_sca": tau_s, "P_n": pn, "tau_apparent": tau_app, "omitted_orders_bound": tail,
            "tau_apparent_single_only": tau_e - math.log(1 + tau_s * p1),
            "mc_paths": n_mc}


def run_case(d, count, theta_src_deg, theta_lens_deg, counts, spp):
    """Render the slab at each ``n_mu`` of ``counts`` (one voxel grid) against the reference."""
    cloud = slab_cloud(d, count)
    sc0 = scene(counts[0], theta_src_deg, theta_lens_deg)
    m = sc0.n_droplet() / sc0.n_medium()
    ref = reference(m, sc0.n_medium(), d, count, theta_src_deg, theta_lens_deg)
    grid = None
    rows = []
    for n in counts:
        sc = scene(n, theta_src_deg, theta_lens_deg)
        t0 = time.perf_counter()
        opt = build_optics(sc, cloud)
        t_build = time.perf_counter() - t0
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # the slab is wider than the view on purpose
            inp = render.prepare(cloud, sc, optics=opt, grid=grid)
            grid = grid if grid is not None else inp.grid
            t0 = time.perf_counter()
            res = dbi.render_dbi(cloud, inputs=inp, spp=spp, seed=1, cfd_plv=False)
            t_render = time.perf_counter() - t0
        tau = res.tau  # the slab is uniform over the whole view (it extends 2 mm past it)
        # the pixels' spread: standard error of their mean (pixels independent)
        row = {"n_mu": n, "n_mu_used": int(len(opt.mu)), "tau": float(tau.mean()),
               "tau_se": float(tau.std(ddof=1) / math.sqrt(tau.size)),
               "error": float(tau.mean() / ref["tau_apparent"] - 1.0),
               "build_s": t_build, "render_s": t_render, "spp": spp,
               "table_mib": opt.phase.nbytes / 2**20}
        row["error_se"] = row["tau_se"] / ref["tau_apparent"]
        rows.append(row)
        print(d, theta_src_deg, theta_lens_deg, row, flush=True)
    return {"diameter_m": d, "count_per_parcel": count, "source_half_angle_deg": theta_src_deg,
            "lens_half_angle_deg": theta_lens_deg, "reference": ref, "renders": rows}


CASES = [  # (diameter m, droplets per parcel, source half-angle deg, lens half-angle deg)
    (D, COUNT, THETA_SRC_DEG, THETA_LENS_DEG),  # the case
    (D, COUNT, 2.0, 0.25),  # acceptance edges at 2.3 and 3 first diffraction minima
    (20e-6, 1.5, THETA_SRC_DEG, THETA_LENS_DEG),  # x = 97: peak 3 x wider than the cone
    (50e-6, 0.245, 0.18, 0.18),  # light only into an f/16 lens cone (x = 242)
    (5e-6, 24.5, 0.18, 0.18),  # the same with a flat peak (x = 24)
]


def main(counts=(100001, 200001, 400001, 800001, 1600001), spp=16384, cases=CASES) -> dict:
    out = {"wavelength_m": WL, "slab_m": SLAB, "spacing_m": SPACING,
           "cases": [run_case(*c, counts, spp) for c in cases]}
    OUT.mkdir(parents=True, exist_ok=True)
    (OUT / "dbi_forward_peak.json").write_text(json.dumps(out, indent=1, default=str))
    return out


if __name__ == "__main__":
    main(spp=int(sys.argv[1]) if len(sys.argv) > 1 else 16384)
