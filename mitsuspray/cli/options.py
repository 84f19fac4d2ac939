"""Argument types and option groups shared by the subcommands."""

from __future__ import annotations

import argparse
import math
import tomllib

from mitsuspray import models, scene
from mitsuspray._checks import check_count, check_seed
from mitsuspray._files import strict_json_text
from mitsuspray.instrument.sensor import MAX_FRAMES

__all__ = ["floats", "count", "frame_count", "seed", "fraction", "nonneg", "positive", "mapping",
           "reader_arguments", "reader_options", "cli_phrasing", "print_json", "models_help",
           "scene_overrides", "load_scene_arg", "SCENE_KEYS", "overrides_help", "cli_overrides",
           "render_options", "PIPELINE_SPP_KEYS", "PIPELINE_KEYS"]


def floats(text: str) -> list[float]:
    parts = text.split(",")
    if any(not v.strip() for v in parts):  # "0,,90" used to drop the empty entry
        raise argparse.ArgumentTypeError(f"expected comma-separated numbers, got an empty entry in {text!r}")
    try:
        out = [float(v) for v in parts]
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected comma-separated numbers, got {text!r}") from None
    if not out or not all(math.isfinite(v) for v in out):
        raise argparse.ArgumentTypeError(f"expected comma-separated finite numbers, got {text!r}")
    return out


def count(text: str) -> int:
    """An integer >= 1 (samples per pixel, orders, workers)."""
    try:
        return check_count(int(text), "the value")
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected an integer >= 1, got {text!r}") from None


def frame_count(text: str) -> int:
    """An integer in [1, sensor.MAX_FRAMES] (``render --frames``)."""
    try:
        v = int(text)
    except ValueError:
        v = 0
    if not 1 <= v <= MAX_FRAMES:
        raise argparse.ArgumentTypeError(f"expected an integer in [1, {MAX_FRAMES}], got {text!r}")
    return v


def seed(text: str) -> int:
    try:
        return check_seed(int(text), "the seed")
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"expected an integer in [0, 2**32) = [0, 4294967295], got {text!r}") from None


def fraction(text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        v = float("nan")
    if not 0.0 < v <= 1.0:
        raise argparse.ArgumentTypeError(f"expected a fraction in (0, 1], got {text!r}")
    return v


def nonneg(text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        v = float("nan")
    if not (math.isfinite(v) and v >= 0):
        raise argparse.ArgumentTypeError(f"expected a finite number >= 0, got {text!r}")
    return v


def positive(text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        v = float("nan")
    if not (math.isfinite(v) and v > 0):
        raise argparse.ArgumentTypeError(f"expected a finite number > 0, got {text!r}")
    return v


def mapping(text: str) -> dict[str, str]:
    """``KEY=VALUE,KEY=VALUE`` (for --units and --columns)."""
    out = {}
    for item in text.split(","):
        key, sep, value = item.partition("=")
        if not sep or not key.strip() or not value.strip():
            raise argparse.ArgumentTypeError(f"expected KEY=VALUE[,KEY=VALUE...], got {text!r}")
        out[key.strip()] = value.strip()
    return out


def reader_arguments(p, injector: bool = True) -> None:
    """Options of the snapshot readers, for commands that read snapshots."""
    if injector:
        p.add_argument("--origin", type=floats, default=None,
                       help="injector position x,y,z in m (a table with --units length=U: in U), for "
                            "exports that do not state it")
        p.add_argument("--axis", type=floats, default=None,
                       help="spray axis ax,ay,az, for exports that do not state it")
    p.add_argument("--units", type=mapping, default=None, metavar="GROUP=UNIT,...",
                   help="units of a CSV/Parquet table, e.g. d=um,length=mm (groups: length, d, "
                        "velocity, T, rho; default SI)")
    p.add_argument("--columns", type=mapping, default=None, metavar="NAME=COLUMN,...",
                   help="table column names for x, y, z, d, nParticle, Ux, Uy, Uz, T, rho, e.g. "
                        "d=diameter_um,nParticle=count")
    p.add_argument("--allow-implausible", action="store_true",
                   help="accept diameters above 5 mm and parcels more than 10 m from the "
                        "injector (refused by default as likely unit mistakes)")


def reader_options(args, injector: bool = True) -> dict:
    opts = {}
    for name in ("origin", "axis") if injector else ():
        v = getattr(args, name, None)
        if v is not None:
            if len(v) != 3:
                raise ValueError(f"--{name}: expected 3 comma-separated numbers, got {len(v)}")
            opts[name] = v
    if getattr(args, "units", None):
        opts["units"] = args.units
    if getattr(args, "columns", None):
        opts["columns"] = args.columns
    if getattr(args, "allow_implausible", False):
        opts["allow_implausible"] = True
    return opts


def cli_phrasing(text: str) -> str:
    """Library messages name API keywords; on the command line, name the options."""
    for api, cli in (("pass origin= and axis=", "pass --origin x,y,z and --axis ax,ay,az"),
                     ("pass origin=/axis= to place()", "pass --origin x,y,z / --axis ax,ay,az"),
                     ("pass origin=(x, y, z)", "pass --origin x,y,z"),
                     ("pass axis=(ax, ay, az)", "pass --axis ax,ay,az"),
                     ("origin=(x, y, z)", "--origin x,y,z"), ("axis=(ax, ay, az)", "--axis ax,ay,az"),
                     ("pass time=", "pass --time"), ("choose one with cloud=NAME", "choose one with --cloud NAME")):
        text = text.replace(api, cli)
    return text


def print_json(obj) -> None:
    """Print ``obj`` as standard JSON: NaN and infinities (an empty snapshot's diameters, a
    threshold the spray never reaches) as ``null``, which strict parsers accept."""
    print(strict_json_text(obj, indent=2, sort_keys=False))



def models_help(default_set: str) -> str:
    """``--models`` help: the default list and the other registered models."""
    default = models.names(default_set)
    others = [f"{s.name} ({s.label})" for s in models.specs() if s.name not in default]
    return (f"comma-separated models (default: {','.join(default)}"
            + (f"; also: {', '.join(others)}" if others else "") + ")")



def scene_overrides(items) -> dict:
    """``KEY=VALUE`` strings (dotted scene keys in file units, values in TOML syntax)."""
    out = {}
    for item in items or []:
        key, sep, value = item.partition("=")
        if not sep or not key.strip():
            raise ValueError(f"--set expects KEY=VALUE (e.g. camera.field_of_view_mm=96), got {item!r}")
        try:
            out[key.strip()] = tomllib.loads(f"v = {value.strip()}")["v"]
        except tomllib.TOMLDecodeError:
            out[key.strip()] = value.strip()
    return out


def load_scene_arg(path, overrides):
    sc = scene.as_scene(path or None)
    return scene.with_overrides(sc, overrides) if overrides else sc


#: The scene keys each option that overrides the scene stands for, by the option's dest: its
#: ``--help`` says so (:func:`overrides_help`) and a command's JSON records the ones given
#: (:func:`cli_overrides`). ``--spp`` of validate and compare also gives the DBI render its
#: paths per pixel, in place of the scene's ``[backlight] spp``.
SCENE_KEYS = {
    "spp": ("integrator.spp",),
    "seed": ("integrator.seed",),
    "quick_spp": ("render.quick_spp",),
    "method": ("integrator.method",),
    "max_scattering_order": ("integrator.max_scattering_order",),
}
#: ``--spp`` of the commands whose pipeline may run the DBI model (validate, demo, compare).
PIPELINE_SPP_KEYS = ("integrator.spp", "backlight.spp")
#: The options of :func:`render_options` and the scene keys they override.
PIPELINE_KEYS = {"spp": PIPELINE_SPP_KEYS, "quick_spp": SCENE_KEYS["quick_spp"],
                 "seed": SCENE_KEYS["seed"]}


def _toml_key(key: str) -> str:
    section, _, name = key.partition(".")
    return f"[{section}] {name}"


def overrides_help(text: str, keys) -> str:
    """``text`` and the scene keys the option overrides: ``"samples per pixel (overrides the
    scene's [integrator] spp)"``."""
    return f"{text} (overrides the scene's {' and '.join(_toml_key(k) for k in keys)})"


def cli_overrides(args, keys: dict | None = None, set_items=None) -> dict:
    """``{scene key: value}`` of the options given on the command line that override a scene
    key (``keys``: dest -> scene keys, default :data:`SCENE_KEYS`), and of ``--set`` items
    (``set_items``: their parsed dict), for the command's JSON."""
    out = dict(set_items or {})  # an option wins over a --set of the same key
    for dest, names in (SCENE_KEYS if keys is None else keys).items():
        value = getattr(args, dest, None)
        if value is not None:
            out.update({k: value for k in names})
    return out


def render_options(p) -> None:
    """``--spp``, ``--quick-spp`` and ``--seed`` of the commands that run the pipeline (validate,
    demo, compare), each saying which scene keys it overrides."""
    p.add_argument("--spp", type=count, default=None,
                   help=overrides_help("samples per pixel of the converged renders; also the paths "
                                       "per pixel of the DBI render", PIPELINE_SPP_KEYS))
    p.add_argument("--quick-spp", type=count, default=None,
                   help=overrides_help("samples per pixel of render_quick", SCENE_KEYS["quick_spp"]))
    p.add_argument("--seed", type=seed, default=None,
                   help=overrides_help("random seed, 0 <= seed < 2**32", SCENE_KEYS["seed"]))

