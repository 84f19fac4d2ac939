"""``mitsuspray demo``: the whole pipeline on the bundled sample case."""

from __future__ import annotations

from mitsuspray.io import sample_case_path
from mitsuspray.cli.validate import run_validation, validation_command, validation_options

__all__ = ["add_parser", "run"]


def add_parser(sub) -> None:
    p = sub.add_parser("demo", help="the whole pipeline on the bundled sample case (a few minutes)")
    p.add_argument("--out", default="./mitsuspray-demo", help="output folder (default: %(default)s)")
    validation_options(p, "demo")
    p.set_defaults(func=run, spp=None)


def run(args) -> int:
    case = sample_case_path()
    print(f"mitsuspray demo: bundled sample case {case}")
    print(f"  writing everything to {args.out}/ (report.md, results.csv, headline.png, ...)")
    return run_validation(args, case, args.out, validation_command(args, f"mitsuspray demo --out {args.out}", "demo"))
