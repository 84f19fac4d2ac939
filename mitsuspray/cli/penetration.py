"""``mitsuspray penetration``: raw-CFD liquid penetration per time."""

from __future__ import annotations

from mitsuspray.analysis.cfd import ECN_PLV_THRESHOLDS, liquid_penetration, projected_liquid_volume
from mitsuspray.io import read_case
from mitsuspray.cli.options import floats, fraction, print_json, reader_arguments, reader_options

__all__ = ["add_parser", "run"]


def add_parser(sub) -> None:
    p = sub.add_parser("penetration", help="raw-CFD liquid penetration per time (mass fraction and ECN PLV)")
    p.add_argument("case", help="OpenFOAM case, .vtp.series, EnSight .case (or one snapshot file)")
    p.add_argument("--fraction", type=fraction, default=0.99,
                   help="liquid mass fraction (0.99 as in the paper; 0.95 common)")
    p.add_argument("--cloud", default=None, help="cloud name when the case holds several")
    p.add_argument("--origin", type=floats, default=None, help="injector position x,y,z in m (default: from the case)")
    p.add_argument("--axis", type=floats, default=None, help="spray axis ax,ay,az (default: from the case)")
    p.add_argument("--json", action="store_true", help="print JSON (a list of rows)")
    reader_arguments(p, injector=False)
    p.set_defaults(func=run)


def run(args) -> int:
    for name in ("origin", "axis"):
        v = getattr(args, name)
        if v is not None and len(v) != 3:
            raise ValueError(f"--{name}: expected 3 comma-separated numbers, got {len(v)}")
    case = read_case(args.case, cloud=args.cloud, **reader_options(args, injector=False))
    tag = f"pen{args.fraction * 100:.10g}_m".replace(".", "p")  # :g made 99.9999999 % "pen100"
    rows = []
    for cloud in case:
        row = {"time_s": cloud.time, "n_parcels": len(cloud), "liquid_mass_kg": cloud.liquid_mass}
        if len(cloud):
            row[tag] = liquid_penetration(cloud, args.fraction, args.origin, args.axis)
            plv = projected_liquid_volume(cloud, origin=args.origin, axis=args.axis)
            for thr in ECN_PLV_THRESHOLDS:
                row[f"plv_pen_{thr:g}_m"] = plv.penetration_m[thr]
        else:
            row[tag] = float("nan")
        rows.append(row)
    if args.json:
        print_json(rows)
        return 0
    keys = list(rows[0]) if rows else ["time_s"]
    for r in rows:
        keys += [k for k in r if k not in keys]
    print("  ".join(f"{k:>16s}" for k in keys))
    for r in rows:
        print("  ".join(f"{r.get(k, float('nan')):>16.6g}" for k in keys))
    return 0
