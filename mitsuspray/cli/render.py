"""``mitsuspray render``: a snapshot as the camera records it (EXR + PNG + JSON)."""

from __future__ import annotations

import os
from pathlib import Path

from mitsuspray._checks import check_output_dir, check_output_file, check_output_name
from mitsuspray.io.folders import check_output_outside_input
from mitsuspray.io import read_snapshot
from mitsuspray.scene import as_scene
from mitsuspray import engine
from mitsuspray.engine import RenderError, RenderSettings
from mitsuspray.instrument.sensor import SensorError, check_frames_sensor, frames_nbytes, write_camera_frames
from mitsuspray.cli.options import (SCENE_KEYS, cli_overrides, count, floats, frame_count, nonneg,
    overrides_help, reader_arguments, reader_options, seed)

__all__ = ["add_parser", "run"]

#: The options of ``render`` that override a scene key (the sidecar's ``cli_overrides``).
_KEYS = {k: SCENE_KEYS[k] for k in ("spp", "seed", "method", "max_scattering_order")}


def add_parser(sub) -> None:
    p = sub.add_parser("render", help="render a snapshot as the camera records it (EXR + PNG + JSON)")
    p.add_argument("snapshot", help="snapshot or case: anything mitsuspray.io.read_snapshot reads")
    p.add_argument("--scene", default=None, help="scene TOML (default: the paper's, "
                   "scenes/paper_isooctane_10MPa.toml)")
    p.add_argument("--out", required=True, help="output .exr (the .png preview and .json sidecar "
                   "are written next to it)")
    p.add_argument("--time", type=nonneg, default=None, help="snapshot time in seconds (case folders)")
    p.add_argument("--spp", type=count, default=None,
                   help=overrides_help("samples per pixel", _KEYS["spp"]))
    p.add_argument("--seed", type=seed, default=None,
                   help=overrides_help("random seed, 0 <= seed < 2**32", _KEYS["seed"]))
    p.add_argument("--method", choices=["sheet", "volpath"], default=None,
                   help=overrides_help("integrator: sheet sampling or stock Mitsuba volpath",
                                       _KEYS["method"]))
    p.add_argument("--max-scattering-order", type=count, default=None,
                   help=overrides_help("scattering events per path (1 = single)",
                                       _KEYS["max_scattering_order"]))
    p.add_argument("--origin", type=floats, default=None,
                   help="injector position x,y,z in m (a table with --units length=U: in U), for "
                            "exports that do not state it")
    p.add_argument("--axis", type=floats, default=None,
                   help="spray axis ax,ay,az, for exports that do not state it")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    reader_arguments(p, injector=False)
    p.add_argument("--frames", type=frame_count, default=None, metavar="N",
                   help="also write N (<= 10000) synthetic camera frames (16-bit TIFF, the scene's "
                        "[sensor] noise model), a background frame and a measurement.toml for "
                        "'compare'")
    p.add_argument("--frames-dir", default=None,
                   help="folder of the frames (default: OUT without .exr, plus _frames)")
    p.set_defaults(func=run)


def run(args) -> int:
    if not str(args.out).lower().endswith(".exr"):
        raise RenderError(f"--out {args.out}: the output must end in .exr")
    out = Path(args.out)
    for target in (out, out.with_suffix(".png"), out.with_suffix(".json")):
        check_output_file(target, "--out")  # before the render, not after it
        check_output_outside_input(target, [args.snapshot], "--out")
    fdir = None
    if args.frames:
        fdir = Path(args.frames_dir) if args.frames_dir else Path(str(args.out)[:-4] + "_frames")
        # written under a temporary name first: it must fit too (a default 3 bytes longer than --out)
        check_output_name(fdir, "--frames-dir" if args.frames_dir else "--out's frames folder")
        if fdir.exists() and not (fdir / "frames.json").is_file():  # checked before rendering
            raise RenderError(f"--frames-dir {fdir}: exists and is not a frames folder written by "
                              "mitsuspray (no frames.json); choose another folder")
        check_output_dir(fdir, "--frames-dir")  # a file among its parents: refused now too
        check_output_outside_input(fdir, [args.snapshot], "--frames-dir")
        taken = {t.resolve() for t in (out, out.with_suffix(".png"), out.with_suffix(".json"))}
        if fdir.resolve() in taken:
            raise RenderError(f"--frames-dir {fdir}: is one of the render's own files (--out "
                              f"{out}); choose another folder")
    scene = as_scene(args.scene or None)
    # the options were checked by their argparse types; the settings hold them from here on
    settings = RenderSettings.from_scene(scene, spp=args.spp, seed=args.seed, method=args.method,
                                         max_scattering_order=args.max_scattering_order)
    if fdir is not None:  # what the frames need is known from the scene: checked before rendering
        check_frames_sensor(scene.sensor)
        rows, cols = scene.camera.image_shape
        need, limit = frames_nbytes(args.frames, rows, cols), scene.grid.memory_limit_bytes
        if need > limit:
            raise RenderError(f"--frames {args.frames}: {args.frames} frames of {cols}x{rows} px "
                              f"need about {_mib(need)} MiB, above grid.memory_limit_MB = "
                              f"{_mib(limit)} ({scene.source}); write fewer frames")
    injector = {}
    for name in ("origin", "axis"):
        v = getattr(args, name)
        if v is not None:
            if len(v) != 3:
                raise ValueError(f"--{name}: expected 3 comma-separated numbers, got {len(v)}")
            injector[name] = v
    cloud = read_snapshot(args.snapshot, time=args.time, **injector,
                          **reader_options(args, injector=False))
    try:
        result = engine.render_snapshot(cloud, scene, settings, progress=not args.no_progress)
    except MemoryError:
        raise RenderError(out_of_memory(scene, "the render")) from None
    result.metadata["cli_overrides"] = cli_overrides(args, _KEYS)
    files = engine.save_render(result, args.out)
    rows, cols = result.image.shape
    print(f"rendered {cloud.source} t={cloud.time:g} s: {cols}x{rows} px, {result.spp} spp, "
          f"seed {result.seed}, {result.seconds:.1f} s ({result.metadata['integrator']['method']})")
    for key in ("exr", "png", "json"):
        print(f"{key}: {files[key]}")
    if fdir is not None:
        try:
            info = write_camera_frames(result, scene, fdir, args.frames)
        except MemoryError:
            raise RenderError(out_of_memory(scene, f"--frames {args.frames}") + " (the render's "
                              f"files are written: {out})") from None
        except SensorError as exc:
            raise SensorError(f"{exc} (the render's files are written: {out})") from None
        print(f"frames: {args.frames} x {info['bit_depth']}-bit in {fdir}/ (peak expected "
              f"{info['expected_counts_max']:.0f} counts, {info['saturated_frames']} frame(s) with "
              f"saturated pixels); compare with: mitsuspray compare {args.snapshot} "
              f"--measurement {fdir / 'measurement.toml'} --out DIR")
    return 0


def _mib(nbytes: float) -> str:
    """MiB as a number that shows its size: whole MiB from 100 up, else three significant
    figures (``:.0f`` made a 64 KiB need read "0 MiB")."""
    v = nbytes / 2**20
    return f"{v:.0f}" if v >= 100 else f"{v:.3g}"


def out_of_memory(scene, what: str) -> str:
    """The one-line message of a MemoryError: the scene's memory budget, and this machine's."""
    limit = int(scene.grid.memory_limit_bytes)
    try:
        phys = os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES")
    except (ValueError, OSError, AttributeError):
        phys = None
    return (f"{scene.source}: out of memory in {what} ({scene.camera.resolution[0]}x"
            f"{scene.camera.resolution[1]} px camera): grid.memory_limit_MB = {_mib(limit)} is more "
            "than this machine could give"
            + (f" (it has {_mib(phys)} MiB in all)" if phys else "")
            + "; lower grid.memory_limit_MB so the film and grid are refused before they are "
            "allocated, or use a smaller camera.resolution")
