"""``mitsuspray figure``: Fig. 1 of the paper."""

from __future__ import annotations

import math

from mitsuspray._checks import check_output_file
from mitsuspray.scene.parse import GAS_MATERIALS
from mitsuspray.report.mie_figure import figure_mie_intensity

__all__ = ["add_parser", "run"]


def add_parser(sub) -> None:
    p = sub.add_parser("figure", help="figures: 'mie-intensity' is Fig. 1 of the paper")
    p.add_argument("name", choices=["mie-intensity"], help="which figure")
    p.add_argument("--out", default="mie_intensity_90deg.png", help="output PNG path")
    p.add_argument("--fuel", default="isooctane")
    p.add_argument("--wavelength-nm", type=float, default=650.0)
    p.set_defaults(func=run)


def run(args) -> int:
    # the figure's own checks name its Python arguments (out_png, wavelength_m): say the options
    if not str(args.out).lower().endswith(".png"):
        raise ValueError(f"--out {args.out}: the figure is a PNG; the name must end in .png")
    if not (math.isfinite(args.wavelength_nm) and args.wavelength_nm > 0):
        raise ValueError(f"--wavelength-nm must be a finite wavelength > 0 nm, got {args.wavelength_nm!r}")
    if args.fuel.lower() in GAS_MATERIALS:
        raise ValueError(f"--fuel {args.fuel}: a gas; the droplets must be a liquid")
    check_output_file(args.out, "--out")
    result = figure_mie_intensity(args.out, fuel=args.fuel, wavelength_m=args.wavelength_nm * 1e-9)
    print(f"wrote {args.out}")
    for key, value in result.items():
        print(f"{key}: {value}")
    return 0
