"""``mitsuspray batch``: the pipeline on every snapshot of many cases, on Dask."""

from __future__ import annotations

import argparse
import functools
import sys

from mitsuspray import models
from mitsuspray._checks import check_output_dir, check_output_files
from mitsuspray.batch.driver import BATCH_FILES
from mitsuspray.io.folders import check_output_outside_input
from mitsuspray.io import read_case
from mitsuspray.batch import run_batch
from mitsuspray.batch.plan import BatchError, check_pipeline_value
from mitsuspray.cli.options import count, floats, models_help, reader_arguments, reader_options

__all__ = ["add_parser", "run", "case_opener"]


def _sweep_value(text: str):
    if text in ("true", "false"):  # TOML's spelling, as in a scene file
        return text == "true"
    try:
        return int(text) if text.lstrip("+-").isdigit() else float(text)
    except ValueError:
        return text


def _sweep_arg(text: str) -> tuple[str, list]:
    """``NAME=V1,V2,...`` as (name, values); a pipeline option's bad name or value is refused
    here, while the command line is parsed (the tasks would each fail on a worker)."""
    name, sep, values = text.partition("=")
    name = name.strip()
    if not sep or not name or not values.strip():
        raise argparse.ArgumentTypeError(f"expected NAME=V1,V2,..., got {text!r}")
    out = [_sweep_value(v.strip()) for v in values.split(",")]
    if not name.startswith("scene."):  # scene keys need the scene (--scene), checked before any task
        try:
            for v in out:
                check_pipeline_value(name, v)
        except BatchError as exc:
            raise argparse.ArgumentTypeError(str(exc)) from None
    return name, out


def case_opener(options: dict):
    """A picklable ``open_case`` for batch workers that passes the reader options."""
    return functools.partial(read_case, **options)


def add_parser(sub) -> None:
    p = sub.add_parser(
        "batch", help="run the pipeline on every snapshot of many cases, on Dask (resumable)",
        description="Run the per-snapshot pipeline (read, optics, shortcut models or render, "
                    "analysis) for every snapshot of every CASE as Dask tasks. Results: DIR/"
                    "results.parquet and DIR/results.csv (one row per snapshot and model, column "
                    "'case' first, 'error' for failed ones), images in DIR/images/. A rerun with the same --out "
                    "skips each task whose done-marker (DIR/tasks/...done.json) matches: same case "
                    "path, snapshot time, model, scene, sweep point, reader options and mitsuspray "
                    "version, and the same content (SHA-256) of every input file the "
                    "snapshot is read from (its time directory and constant/, or the table, VTK or "
                    "EnSight files). Anything else (new, failed, or with changed inputs) is run "
                    "again; --force reruns everything.")
    p.add_argument("cases", nargs="+", metavar="CASE",
                   help="case directory (OpenFOAM, VTK series, EnSight) or snapshot file")
    p.add_argument("--scene", default=None, help="scene TOML file (default: the paper's scene)")
    p.add_argument("--out", required=True, help="output directory")
    p.add_argument("--models", default=",".join(models.names("batch")), help=models_help("batch"))
    p.add_argument("--scheduler", default=None, metavar="ADDRESS",
                   help="address of a running Dask scheduler (default: a local cluster)")
    p.add_argument("--workers", type=count, default=None,
                   help="worker processes of the local cluster (default: number of cores)")
    p.add_argument("--times", type=floats, default=None,
                   help="only these snapshot times, s, comma-separated")
    p.add_argument("--sweep", type=_sweep_arg, action="append", default=[], metavar="NAME=V1,V2",
                   help="parameter sweep (repeatable; Cartesian product): scene.<key> sets a scene "
                        "key in the file's units (scene.sheet.thickness_mm=0.5,1,2); other names "
                        "are options of the pipeline (spp=16,64), their values checked here; "
                        "true/false are booleans")
    p.add_argument("--group-models", action="store_true", default=None,
                   help="one task per snapshot running all models (default: only when 'render' "
                        "is asked for, so that the errors against it are computed; else one "
                        "task per model)")
    p.add_argument("--no-cache", action="store_true", help="bypass the on-disk Mie table cache")
    p.add_argument("--cache-dir", default=None,
                   help="cache directory (default $MITSUSPRAY_CACHE or ~/.cache/mitsuspray)")
    p.add_argument("--force", action="store_true", help="rerun tasks that are already done")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    reader_arguments(p)
    p.set_defaults(func=run)


def run(args) -> int:
    check_output_dir(args.out, "--out")
    check_output_files(args.out, BATCH_FILES, "--out")
    check_output_outside_input(args.out, args.cases, "--out")
    sweep = {}
    for name, values in args.sweep:
        if name in sweep:
            raise ValueError(f"--sweep {name} given twice")
        sweep[name] = values
    report = run_batch(
        args.cases, args.out, scene=args.scene,
        models=[m for m in args.models.split(",") if m.strip()],
        sweep=sweep or None, times=args.times, group_models=args.group_models,
        scheduler=args.scheduler, n_workers=args.workers,
        use_cache=False if args.no_cache else None,
        cache_root=args.cache_dir, force=args.force, progress=not args.no_progress,
        **({"open_case": case_opener(reader_options(args))} if reader_options(args) else {}),
    )
    print(report.summary())
    for err in report.case_errors:
        print(f"  case {err['case']}: {err['error']}", file=sys.stderr)
    if report.failed:
        print(f"  {len(report.failed)} task(s) failed; see {report.files.get('errors_log')}",
              file=sys.stderr)
    return 0 if report.ok else 1
