"""Does water's absorption (k of the built-in table) matter for droplet images?

For water droplets in air at 20 degC (built-in indices: IAPWS n, Hale & Querry 1973 /
Kedenburg et al. 2012 k) at 355, 532, 650 and 1064 nm: Mie absorption efficiency Q_abs and its
share of extinction Q_abs / Q_ext for diameters 5 um - 2 mm, next to the ray-optics estimate
for a weakly absorbing sphere, Q_abs ~ (4/3) alpha a n^2 (1 - (1 - 1/n^2)^(3/2)) (radius a,
alpha = 4 pi k / lambda, internal reflections neglected; at n = 1 it is alpha V / (pi a^2)),
an independent check of the order of magnitude where alpha a << 1.

Run: ``.venv/bin/python validation/study_water_absorption.py`` (seconds); writes
``validation/results/water_absorption.md`` and ``.json``.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

from mitsuspray.optics import materials
from mitsuspray.optics import mie

OUT = Path(__file__).parent / "results"
WAVELENGTHS_NM = (355.0, 532.0, 650.0, 1064.0)
DIAMETERS_UM = (5.0, 20.0, 50.0, 200.0, 1000.0, 2000.0)


def main() -> None:
    rows = []
    for nm in WAVELENGTHS_NM:
        lam = nm * 1e-9
        m = materials.relative_index("water", "air", lam, ambient_pressure_Pa=1e5)
        n_air = materials.refractive_index("air", lam, 293.15, 1e5)
        alpha = 4 * math.pi * m.imag * n_air / lam  # 1/m, in the droplet
        for d in DIAMETERS_UM:
            x = math.pi * d * 1e-6 * n_air / lam
            eff = mie.efficiencies(m, x)
            qext, qsca = float(eff.qext), float(eff.qsca)
            n = m.real
            geo = (4.0 / 3.0) * alpha * 0.5 * d * 1e-6 * n**2 * (1.0 - (1.0 - 1.0 / n**2) ** 1.5)
            rows.append({"wavelength_nm": nm, "diameter_um": d, "k": m.imag * n_air,
                         "alpha_per_m": alpha, "qext": qext, "qabs": qext - qsca,
                         "qabs_over_qext": (qext - qsca) / qext, "qabs_small_alphaD": geo})
    OUT.mkdir(exist_ok=True)
    (OUT / "water_absorption.json").write_text(json.dumps(rows, indent=1))
    L = ["# Water droplet absorption with the built-in k (20 degC, in air)\n",
         "`validation/study_water_absorption.py`. Q_abs from Mie (`mitsuspray.optics.mie`), the "
         "ray-optics estimate (4/3) alpha a n^2 (1 - (1 - 1/n^2)^1.5) beside it (radius a).\n",
         "| lambda (nm) | k | absorption length (mm) | D (um) | Q_ext | Q_abs | Q_abs/Q_ext | estimate |",
         "|---:|---:|---:|---:|---:|---:|---:|---:|"]
    for r in rows:
        L.append(f"| {r['wavelength_nm']:g} | {r['k']:.3g} | {1e3 / r['alpha_per_m']:.3g} | "
                 f"{r['diameter_um']:g} | {r['qext']:.4f} | {r['qabs']:.3g} | {r['qabs_over_qext']:.2e} | "
                 f"{r['qabs_small_alphaD']:.3g} |")
    (OUT / "water_absorption.md").write_text("\n".join(L) + "\n")
    print("\n".join(L))


if __name__ == "__main__":
    main()
