"""``mitsuspray info``: describe a spray snapshot or case."""

from __future__ import annotations

from mitsuspray.analysis.cfd import summary
from mitsuspray.cli.options import nonneg, print_json, reader_arguments, reader_options
from mitsuspray.io import describe_formats, detect_format, read_case

__all__ = ["add_parser", "run"]


def add_parser(sub) -> None:
    p = sub.add_parser("info", help="describe a spray snapshot or case (any supported format)")
    p.add_argument("path", help="snapshot file or case of a registered format: "
                   + describe_formats().replace("%", "%%"))
    p.add_argument("--time", type=nonneg, default=None, help="snapshot time, s (default: the latest)")
    p.add_argument("--cloud", default=None, help="cloud name when the case holds several")
    p.add_argument("--json", action="store_true", help="print JSON")
    reader_arguments(p)
    p.set_defaults(func=run)


def run(args) -> int:
    fmt = detect_format(args.path)
    case = read_case(args.path, cloud=args.cloud, **reader_options(args))
    cloud = case.snapshot(args.time)
    info = {"path": str(args.path), "format": fmt, "n_times": len(case.times),
            "times_s": case.times}
    info.update(summary(cloud))
    if cloud.origin is not None:
        info["injector_origin_m"] = [float(v) for v in cloud.origin]
    if cloud.axis is not None:
        info["spray_axis"] = [float(v) for v in cloud.axis]
    for key in ("mass_injected_kg", "mass_evaporated_kg", "mass_escaped_kg"):
        if key in cloud.metadata:
            info[key] = cloud.metadata[key]
    info["fields"] = cloud.metadata.get("fields")
    if args.json:
        print_json(info)
        return 0
    print(f"{'path':>18s}: {info['path']}  ({fmt})")
    t = case.times
    print(f"{'times':>18s}: {len(t)}" + (f"  ({t[0]:g} .. {t[-1]:g} s)" if t else ""))
    print(f"{'snapshot':>18s}: t = {cloud.time:g} s   {cloud.source}")
    for key, value in info.items():
        if key in ("path", "format", "n_times", "times_s", "source", "time_s") or value is None:
            continue
        if isinstance(value, float):
            print(f"{key:>18s}: {value:.6g}")
        elif isinstance(value, list):
            print(f"{key:>18s}: " + (" ".join(f"{v:.6g}" if isinstance(v, float) else str(v) for v in value)))
        else:
            print(f"{key:>18s}: {value}")
    return 0
