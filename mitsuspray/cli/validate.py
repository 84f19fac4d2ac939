"""``mitsuspray validate``: every model on every snapshot of a case against the converged render.

The option group and the run are shared with ``demo``.
"""

from __future__ import annotations

import os
import sys

from mitsuspray import analysis, models
from mitsuspray._checks import check_output_dir, check_output_files
from mitsuspray.report.validation import output_files
from mitsuspray.io.folders import check_output_outside_input
from mitsuspray.analysis import ImageAnalysisError, check_threshold
from mitsuspray.io import read_case
from mitsuspray.pipeline import PipelineError, check_models
from mitsuspray.report import validate
from mitsuspray.report.markdown import reference_floor
from mitsuspray.cli.options import (floats, fraction, load_scene_arg, models_help, nonneg, reader_arguments,
    reader_options, render_options, scene_overrides)

__all__ = ["add_parser", "run", "validation_options", "run_validation", "validation_command"]


def validation_options(p, default_set: str) -> None:
    p.add_argument("--scene", default=None, help="scene TOML (default: the paper's)")
    p.add_argument("--set", action="append", metavar="KEY=VALUE", default=[],
                   help="override a scene key (file units), e.g. camera.field_of_view_mm=96; repeatable")
    p.add_argument("--models", default=",".join(models.names(default_set)),
                   help=models_help(default_set))
    p.add_argument("--times", type=floats, default=None, help="only these snapshot times, s, comma-separated")
    render_options(p)
    p.add_argument("--threshold", default="fraction_of_max",
                   help="fraction_of_max | cumulative | otsu | an absolute intensity")
    p.add_argument("--fraction", type=fraction, default=None,
                   help="the threshold rule's fraction (default 0.05 of max; 0.95 cumulative)")
    p.add_argument("--smooth-px", type=nonneg, default=analysis.DEFAULT_SMOOTH_PX,
                   help="Gaussian blur (sigma, pixels) before thresholding, same for every model "
                        "(stands in for the experiment's 20-injection average; default %(default)s)")
    p.add_argument("--no-sensitivity", action="store_true",
                   help="skip the eq. 12 free-parameter sensitivity study")
    p.add_argument("--no-reference-noise", action="store_true",
                   help="skip the reference's second render per snapshot (another seed, the same settings) "
                        "that measures its own noise, the floor under every model's NRMSE / SSIM")


def run_validation(args, case, out, command) -> int:
    models = tuple(m.strip() for m in args.models.split(",") if m.strip())
    try:  # before reading any snapshot
        check_models(models)
    except PipelineError as exc:
        raise ValueError(f"--models: {exc}") from None
    try:
        threshold = float(args.threshold)
    except ValueError:
        threshold = args.threshold
    try:
        check_threshold(threshold, args.fraction)
    except ImageAnalysisError as exc:
        raise ValueError(f"--threshold {args.threshold}: {exc}") from None
    check_output_dir(out, "--out")
    check_output_files(out, output_files(), "--out")
    check_output_outside_input(out, [case if isinstance(case, (str, os.PathLike)) else None], "--out")
    sc = load_scene_arg(args.scene, scene_overrides(args.set))
    try:  # before any work: a blur wider than the camera's image only allocates (sigma 1e9: 60 GiB)
        analysis.check_smooth_px(args.smooth_px, sc.camera.image_shape, "--smooth-px", "the scene camera's image")
    except ImageAnalysisError as exc:
        raise ValueError(str(exc)) from None
    opts = reader_options(args)
    if opts:
        case = read_case(case, **opts)
    rep = validate(case, out, sc, models, times=args.times, spp=args.spp, quick_spp=args.quick_spp,
                   seed=args.seed, progress=sys.stderr.isatty(), command=command,
                   sensitivity_study=not args.no_sensitivity, reference_noise=not args.no_reference_noise,
                   threshold=threshold, fraction=args.fraction, smooth_px=args.smooth_px)
    print(f"{'model':<14s}{'s/snapshot':>11s}{'mean |dev|':>12s}{'NRMSE':>8s}{'SSIM':>7s}")
    for m, s in rep.summary.items():
        dev = s["abs_dev_mean"]
        print(f"{m:<14s}{s['seconds']:>11.3g}{(f'{100 * dev:.1f} %' if dev == dev else 'n/a'):>12s}"
              f"{s['nrmse_mean']:>8.3f}{s['ssim_mean']:>7.3f}")
    floor = reference_floor(rep.summary)
    if floor is not None:
        print(f"reference seed-to-seed: NRMSE {floor['nrmse']:.3f}, SSIM {floor['ssim']:.4f}, "
              f"per-pixel noise {100 * floor['pixel_noise']:.1f} %")
    for k in ("report", "results", "headline"):
        if k in rep.files:
            print(f"{k}: {rep.files[k]}")
    print(f"done in {rep.seconds:.0f} s")
    for m, (n_failed, n_run, first) in rep.failed.items():
        text = " ".join(first.split())  # one line, whatever the message holds
        print(f"mitsuspray {args.command}: warning: model {m} failed on {n_failed} of {n_run} "
              f"snapshot(s) (its row in results.csv is empty): {text}", file=sys.stderr)
    return 0


def add_parser(sub) -> None:
    p = sub.add_parser("validate", help="every model on every snapshot of a case vs the converged render")
    p.add_argument("case", help="case folder or snapshot file (anything read_case opens)")
    p.add_argument("--out", required=True, help="output folder: report.md, results.csv, figures")
    validation_options(p, "validate")
    reader_arguments(p)
    p.set_defaults(func=run)


def validation_command(args, head: str, default_set: str) -> str:
    """The command line that reproduces this run (from the parsed options, not sys.argv)."""
    parts = [head]
    if args.scene:
        parts.append(f"--scene {args.scene}")
    parts += [f"--set {item}" for item in args.set]
    if args.models != ",".join(models.names(default_set)):
        parts.append(f"--models {args.models}")
    if args.times:
        parts.append("--times " + ",".join(f"{t:g}" for t in args.times))
    for opt in ("spp", "quick_spp", "seed", "fraction"):
        if getattr(args, opt) is not None:
            parts.append(f"--{opt.replace('_', '-')} {getattr(args, opt)}")
    if args.threshold != "fraction_of_max":
        parts.append(f"--threshold {args.threshold}")
    if args.smooth_px != analysis.DEFAULT_SMOOTH_PX:
        parts.append(f"--smooth-px {args.smooth_px:g}")
    if args.no_sensitivity:
        parts.append("--no-sensitivity")
    if args.no_reference_noise:
        parts.append("--no-reference-noise")
    return " ".join(parts)


def run(args) -> int:
    cmd = validation_command(args, f"mitsuspray validate {args.case} --out {args.out}", "validate")
    return run_validation(args, args.case, args.out, cmd)
