"""``mitsuspray mie``: Mie efficiencies and scattering of one droplet."""

from __future__ import annotations

from mitsuspray.optics.mie import X_MAX, X_MIN, droplet_report, size_parameter
from mitsuspray.cli.options import floats, positive, print_json

__all__ = ["add_parser", "run"]


def add_parser(sub) -> None:
    p = sub.add_parser("mie", help="Mie efficiencies and scattering of one droplet")
    p.add_argument("--m", required=True, type=complex,
                   help="relative refractive index n_drop/n_medium, e.g. 1.3892 or 1.5+0.1j")
    p.add_argument("--wavelength-nm", type=positive, default=650.0, help="vacuum wavelength, nm")
    p.add_argument("--diameter-um", type=positive, required=True, help="droplet diameter, um")
    p.add_argument("--n-medium", type=positive, default=1.0, help="refractive index of the medium")
    p.add_argument("--angles-deg", type=floats, default=None,
                   help="scattering angles, degrees, comma-separated (e.g. 0,90,180)")
    p.add_argument("--json", action="store_true", help="print JSON")
    p.set_defaults(func=run)


def run(args) -> int:
    x = size_parameter(args.diameter_um * 1e-6, args.wavelength_nm * 1e-9, args.n_medium)
    if not X_MIN <= x <= X_MAX:
        raise ValueError(
            f"--diameter-um {args.diameter_um:g} with --wavelength-nm {args.wavelength_nm:g} and "
            f"--n-medium {args.n_medium:g} gives the size parameter x = pi d n / lambda = {x:.4g}, "
            f"outside the supported range [{X_MIN:g}, {X_MAX:g}]")
    report = droplet_report(args.m, args.wavelength_nm * 1e-9, args.diameter_um * 1e-6,
                            n_medium=args.n_medium, angles_deg=args.angles_deg)
    if args.json:
        print_json(report)
    else:
        for key, value in report.items():
            if isinstance(value, list):
                print(f"{key:>22s}: " + ", ".join(f"{v:.6g}" for v in value))
            else:
                print(f"{key:>22s}: {value:.10g}" if isinstance(value, float) else f"{key:>22s}: {value}")
    return 0
