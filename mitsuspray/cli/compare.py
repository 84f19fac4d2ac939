"""``mitsuspray compare``: camera images of an experiment against every model's image."""

from __future__ import annotations

import os
from dataclasses import replace
from pathlib import Path

from mitsuspray import models
from mitsuspray._checks import OutputPathError, check_output_dir
from mitsuspray.io.folders import check_output_outside_input
from mitsuspray.compare import (COMPARE_SET, Calibration, CompareError, compare, load_measurement,
    measurement_from_pattern)
from mitsuspray.compare.measurement import PLACEHOLDERS
from mitsuspray.pipeline import PipelineError, check_models
from mitsuspray.cli.options import (PIPELINE_KEYS, cli_overrides, floats, fraction, load_scene_arg, models_help,
    nonneg, positive, render_options, scene_overrides)

__all__ = ["add_parser", "run", "compare_command", "OPTION_NAMES"]

#: The options that stand for compare()'s keywords in its messages.
OPTION_NAMES = {"smooth_px": "--smooth-px", "fraction": "--fraction", "threshold": "--threshold",
                "cfd_penetration_u_m": "--cfd-u-mm", "cfd_cone_u_deg": "--cfd-u-deg", "out_dir": "--out",
                "bit_depth": "--bit-depth (or bit_depth in a measurement TOML)"}


def add_parser(sub) -> None:
    p = sub.add_parser("compare", help="camera images of an experiment against every model's "
                       "image of the matching CFD snapshot")
    p.add_argument("case", help="case folder or snapshot file (anything read_case opens)")
    src = p.add_mutually_exclusive_group(required=True)
    src.add_argument("--images", help="glob pattern of the shots with a time placeholder, e.g. "
                     "'shots/<time_us>us/*.tif' (<time> reads seconds or a unit: 0.5ms, 500us)")
    src.add_argument("--measurement", help="measurement TOML (times, file patterns, calibration); "
                     "'render --frames' writes one")
    p.add_argument("--background", default=None, help="background frame (or stack) subtracted from every shot")
    p.add_argument("--pixel-size-mm", type=positive, default=None, help="object-plane pixel size, mm")
    p.add_argument("--injector-px", type=floats, default=None, metavar="ROW,COL",
                   help="injector tip, continuous pixel coordinates (pixel [i,j] covers [i,i+1) x [j,j+1))")
    p.add_argument("--axis-px", type=floats, default=None, metavar="D_ROW,D_COL",
                   help="spray axis direction in the image (default 1,0: downward)")
    p.add_argument("--mirrored", action="store_true",
                   help="the light sheet enters from the left of the spray looking along the axis "
                        "(the scene's camera sees it enter from the right)")
    p.add_argument("--time", type=nonneg, default=None, help="time, s, of an --images pattern without placeholder")
    p.add_argument("--bit-depth", type=int, default=None,
                   help="ADC bits when the files do not say (e.g. 12; without it a 16-bit file whose counts "
                        "pile up at 1023, 4095 or 16383 is read as 10, 12 or 14 bits)")
    p.add_argument("--scene", default=None, help="scene TOML (default: the paper's); its camera is "
                   "replaced by the calibration's")
    p.add_argument("--set", action="append", metavar="KEY=VALUE", default=[],
                   help="override a scene key (file units); repeatable")
    p.add_argument("--models", default=",".join(models.names(COMPARE_SET)), help=models_help(COMPARE_SET))
    render_options(p)
    p.add_argument("--threshold", default="fraction_of_max",
                   help="fraction_of_max | cumulative | otsu | an absolute level in counts of the "
                        "background-subtracted shots (the models, in other units, are thresholded at the "
                        "fraction of their own peak that it is of the shots' blurred average)")
    p.add_argument("--fraction", type=fraction, default=None, help="the threshold rule's fraction")
    p.add_argument("--smooth-px", type=nonneg, default=2.0,
                   help="Gaussian blur (sigma, px) before thresholding, same for measurement and models")
    p.add_argument("--cfd-u-mm", type=nonneg, default=None,
                   help="stated standard uncertainty of the CFD's penetration, mm (part of the model side of z)")
    p.add_argument("--cfd-u-deg", type=nonneg, default=None,
                   help="stated standard uncertainty of the CFD's cone angle, deg (part of the model side of z)")
    p.add_argument("--out", required=True, help="output folder: report.md, compare.csv, figures")
    p.set_defaults(func=run)


def compare_command(args) -> str:
    """The command line that reproduces this run (from the parsed options, not sys.argv)."""
    parts = [f"mitsuspray compare {args.case}",
             f"--measurement {args.measurement}" if args.measurement else f"--images '{args.images}'"]
    for opt in ("background", "pixel_size_mm", "time", "bit_depth", "scene", "spp", "quick_spp",
                "seed", "fraction", "cfd_u_mm", "cfd_u_deg"):
        if getattr(args, opt) is not None:
            parts.append(f"--{opt.replace('_', '-')} {getattr(args, opt)}")
    for opt in ("injector_px", "axis_px"):
        if getattr(args, opt):
            parts.append(f"--{opt.replace('_', '-')} " + ",".join(f"{v:g}" for v in getattr(args, opt)))
    if args.mirrored:
        parts.append("--mirrored")
    parts += [f"--set {item}" for item in args.set]
    if args.models != ",".join(models.names(COMPARE_SET)):
        parts.append(f"--models {args.models}")
    if args.threshold != "fraction_of_max":
        parts.append(f"--threshold {args.threshold}")
    if args.smooth_px != 2.0:
        parts.append(f"--smooth-px {args.smooth_px:g}")
    parts.append(f"--out {args.out}")
    return " ".join(parts)


def _check_out_outside_measurement(out, meas, toml=None) -> None:
    """Refuse an ``--out`` at or inside a folder that holds shots, or that is the folder of the
    background or of the measurement TOML: the frames and the TOML are inputs, and nothing is
    written into an input folder (compare's own file names could replace them). A results
    folder below the background's or the TOML's folder is fine."""
    target = Path(out).expanduser().resolve()
    shots = {Path(f).expanduser().resolve().parent for files in meas.shots for f in files}
    for folder in sorted(shots):
        if target == folder or target.is_relative_to(folder):
            raise OutputPathError(f"--out {out}: is inside {folder}, which holds the measurement's shots; "
                                  "nothing is written into an input folder, choose a place outside it")
    for what, path in (("the background", meas.background), ("the measurement file", toml)):
        if path is not None and target == Path(path).expanduser().resolve().parent:
            raise OutputPathError(f"--out {out}: is the folder of {what} {path}; nothing is written into "
                                  "an input folder, choose a place outside it")


def run(args) -> int:
    # Arguments first, before any frame or snapshot is read (a reader's native threads still
    # running when an early error exits could abort the process).
    models = tuple(m.strip() for m in args.models.split(",") if m.strip())
    try:
        check_models(models)
    except PipelineError as exc:
        raise CompareError(f"--models: {exc}") from None
    check_output_outside_input(args.out, [args.case], "--out")
    check_output_dir(args.out, "--out")  # a file in its place, or names the file system refuses
    flags = {"pixel_size_m": "--pixel-size-mm", "injector_px": "--injector-px", "axis_px": "--axis-px"}
    for name, value, n in (("--injector-px", args.injector_px, 2), ("--axis-px", args.axis_px, 2)):
        if value is not None and len(value) != n:
            raise CompareError(f"{name}: expected {n} comma-separated numbers, got {len(value)}")
    if args.bit_depth is not None and not 1 <= args.bit_depth <= 32:
        raise CompareError(f"--bit-depth must be in 1..32, got {args.bit_depth}")
    if args.images and args.time is not None:
        ph = [p for p in PLACEHOLDERS if p in args.images]
        if ph:
            raise CompareError(f"--time {args.time:g} with --images {args.images!r}: the pattern's {ph[0]} placeholder "
                               "gives the times; drop --time, or the placeholder for one time")
    if args.measurement and args.time is not None:
        raise CompareError(f"--time {args.time:g} with --measurement {args.measurement}: the measurement's TOML "
                           "gives the times (time_s of each [[time]], or its images pattern); drop --time")
    px = None if args.pixel_size_mm is None else args.pixel_size_mm * 1e-3
    if args.measurement:
        meas = load_measurement(args.measurement)
        c = meas.calibration
        if px is not None or args.injector_px or args.axis_px or args.mirrored:
            names = dict(c.names)
            names.update({k: v for k, v, given in (
                ("pixel_size_m", flags["pixel_size_m"], px is not None),
                ("injector_px", flags["injector_px"], bool(args.injector_px)),
                ("axis_px", flags["axis_px"], bool(args.axis_px))) if given})
            c = Calibration(px if px is not None else c.pixel_size_m,
                            tuple(args.injector_px) if args.injector_px else c.injector_px,
                            tuple(args.axis_px) if args.axis_px else c.axis_px,
                            c.mirrored or args.mirrored, names=names)
        meas = replace(meas, calibration=c,
                       background=args.background or meas.background,
                       bit_depth=args.bit_depth if args.bit_depth is not None else meas.bit_depth)
    else:
        missing = [f for f, v in (("--pixel-size-mm", px), ("--injector-px", args.injector_px)) if v is None]
        if missing:
            raise CompareError(f"--images needs the calibration: {' and '.join(missing)} "
                               "(or describe the measurement in a TOML: --measurement)")
        cal = Calibration(px, tuple(args.injector_px), tuple(args.axis_px or (1.0, 0.0)),
                          args.mirrored, names=flags)
        meas = measurement_from_pattern(args.images, cal, background=args.background,
                                        bit_depth=args.bit_depth, time_s=args.time)
    if args.background and not os.path.isfile(args.background):
        raise FileNotFoundError(f"--background {args.background}: no such file")
    _check_out_outside_measurement(args.out, meas, args.measurement)
    try:
        threshold = float(args.threshold)
    except ValueError:
        threshold = args.threshold
    sets = scene_overrides(args.set)
    sc = load_scene_arg(args.scene, sets)
    cmd = compare_command(args)
    res = compare(args.case, meas, args.out, scene=sc, models=models, threshold=threshold,
                  fraction=args.fraction, smooth_px=args.smooth_px, spp=args.spp,
                  quick_spp=args.quick_spp, seed=args.seed, command=cmd, names=OPTION_NAMES,
                  cfd_penetration_u_m=None if args.cfd_u_mm is None else args.cfd_u_mm * 1e-3,
                  cfd_cone_u_deg=args.cfd_u_deg,
                  cli_overrides=cli_overrides(args, PIPELINE_KEYS, sets))
    print(f"{'t (ms)':>7s} {'source':<15s}{'pen (mm)':>9s}{'± u':>7s}{'cone':>7s}{'± u':>6s} "
          f"{'u_model pen (mm): res noise cfd':>33s}{'z':>7s}{'z cone':>7s}")
    for r in res.rows:
        model = r["source"] != "measurement"
        if model:
            u = (f"{r['model_penetration_u_m'] * 1e3:7.3f}:" + "".join(
                f"{v * 1e3:8.3f}" if v == v else f"{'n/a':>8s}" for v in (
                    r["model_penetration_u_res_m"], r["model_penetration_u_noise_m"], r["model_penetration_u_cfd_m"])))
        else:
            u = f"{r['penetration_u_m'] * 1e3:7.3f}{'':26s}"
        z = ("  n/a (calibration failed)" if r.get("calibration_failed") else
             "".join(f"{v:7.1f}" if v == v else f"{'n/a':>7s}" for v in (r["penetration_z"], r["cone_angle_z"])))
        print(f"{r['time_s'] * 1e3:7.3g} {r['source']:<15s}{r['penetration_m'] * 1e3:9.2f}"
              + (f"{r['penetration_u_m'] * 1e3:7.3f}" if not model else " " * 7)
              + f"{r['cone_angle_deg']:7.1f}"
              + (f"{r['cone_angle_u_deg']:6.2f}" if not model else " " * 6) + " " + (u if model else " " * 33) + z)
    for f in res.flags:
        print(f"flag: {f}")
    if res.calibration_check.get("message", "") not in res.flags:
        print(res.calibration_check.get("message", ""))
    for k in ("report", "csv", "images_png", "penetration_png"):
        if k in res.files:
            print(f"{k}: {res.files[k]}")
    return 0
