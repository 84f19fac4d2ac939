"""A measurement: shots per time, a background and a calibration, from a file pattern or a TOML."""

from __future__ import annotations

import glob as _glob
import os
import re
import tomllib
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from mitsuspray.instrument import frames as _frames
from mitsuspray.io.times import same_time
from mitsuspray.scene import SceneError, Section
from mitsuspray.compare.calibration import Calibration, CompareError

__all__ = ["Measurement", "TIME_UNITS", "PLACEHOLDERS", "parse_time", "measurement_from_pattern", "load_measurement"]


@dataclass(frozen=True)
class Measurement:
    """Shots per time, background, calibration.

    times_s : measurement times, s.  shots : one list of files per time.  background : a file
    (one for all times) or None.  calibration : :class:`Calibration`.  bit_depth : ADC bits
    when the files do not say (None: from the files).  source : where it was described.
    """

    times_s: tuple[float, ...]
    shots: tuple[tuple[Path, ...], ...]
    calibration: Calibration
    background: Path | None = None
    bit_depth: int | None = None
    source: str = "<arguments>"


TIME_UNITS = {"s": 1.0, "ms": 1e-3, "us": 1e-6, "µs": 1e-6}
PLACEHOLDERS = {"<time>": 1.0, "<time_s>": 1.0, "<time_ms>": 1e-3, "<time_us>": 1e-6}


def parse_time(text: str, unit: float, where: str) -> float:
    m = re.fullmatch(r"[tT]?([0-9]*\.?[0-9]+(?:[eE][-+]?[0-9]+)?)\s*(s|ms|us|µs)?", text.strip())
    if not m:
        raise CompareError(f"{where}: cannot read a time from {text!r} (expected e.g. 0.0005, "
                           "0.5ms, 500us)")
    v = float(m.group(1))
    return v * (TIME_UNITS[m.group(2)] if m.group(2) else unit)


def measurement_from_pattern(pattern: str, calibration: Calibration, *, background=None,
                             bit_depth: int | None = None, time_s: float | None = None,
                             argname: str = "--images") -> Measurement:
    """Shots from a glob pattern with a time placeholder.

    ``<time>`` (or ``<time_s>``) is read as seconds unless the text carries a unit
    (``0.5ms``, ``500us``); ``<time_ms>`` and ``<time_us>`` read bare numbers in those units.
    A pattern without a placeholder is one time: ``time_s`` must then be given (and only then).
    """
    pattern = str(pattern)
    found = [p for p in PLACEHOLDERS if p in pattern]
    if not found:
        if time_s is None:
            raise CompareError(f"{argname} {pattern!r}: has no <time> placeholder; put one in the "
                               "path (e.g. 'shots/<time_us>us/*.tif') or give the time (--time)")
        files = _frames.expand_pattern(pattern)
        return Measurement((float(time_s),), (tuple(files),), calibration,
                           Path(background) if background else None, bit_depth, f"{argname} {pattern}")
    if len(found) > 1 or pattern.count(found[0]) != 1:
        raise CompareError(f"{argname} {pattern!r}: use one time placeholder once")
    if time_s is not None:
        raise CompareError(f"{argname} {pattern!r}: its {found[0]} gives the times, a time ({time_s:g} s) "
                           "is for a pattern without placeholder")
    ph = found[0]
    unit = PLACEHOLDERS[ph]
    head, tail = pattern.split(ph)
    matches = sorted(_glob.glob(head + "*" + tail))
    rx = re.compile(re.escape(head).replace(r"\*", "[^/]*").replace(r"\?", "[^/]")
                    + "(?P<t>[^/]+?)"
                    + re.escape(tail).replace(r"\*", "[^/]*").replace(r"\?", "[^/]") + "$")
    by_time: dict[float, list[Path]] = {}
    text_of: dict[float, str] = {}
    for f in matches:
        m = rx.match(f)
        if not m or not Path(f).is_file():
            continue
        t = parse_time(m.group("t"), unit, f"{argname}: {f}")
        key = round(t, 12)
        if key in text_of and text_of[key] != m.group("t"):
            raise CompareError(f"{argname}: {m.group('t')!r} and {text_of[key]!r} both read as t = {t:g} s")
        text_of[key] = m.group("t")
        by_time.setdefault(key, []).append(Path(f))
    if not by_time:
        folder = Path(head) if head.endswith(("/", os.sep)) else Path(head or ".").parent
        missing = None
        while not folder.exists() and folder != folder.parent:
            missing, folder = folder, folder.parent
        why = f"{missing} does not exist" if missing is not None else f"{folder} holds no matching files"
        raise CompareError(f"{argname} {pattern!r}: no image files ({why})")
    times = tuple(sorted(by_time))
    return Measurement(times, tuple(tuple(sorted(by_time[t])) for t in times), calibration,
                       Path(background) if background else None, bit_depth, f"{argname} {pattern}")


def load_measurement(path) -> Measurement:
    """Read a measurement TOML (paths relative to the file)::

        bit_depth = 12                      # optional: ADC bits when the files do not say
        background = "background.tif"       # optional
        images = "shots/<time_us>us/*.tif"  # a pattern with a time placeholder, or:
        # [[time]]
        # time_s = 0.0005
        # images = "t500/*.tif"
        [calibration]
        pixel_size_mm = 0.3
        injector_px = [9.6, 96.0]           # continuous (row, col)
        axis_px = [1.0, 0.0]                # (d_row, d_col), default down
        mirrored = false                    # sheet enters from the other side

    Unknown keys are errors naming the file and the dotted key.
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"measurement file not found: {path}")
    try:
        data = tomllib.loads(path.read_text())
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
        raise CompareError(f"{path}: not valid TOML ({exc})") from None
    src = str(path)
    base = path.parent
    try:
        top = Section(data, "", src, "measurement")
        cal_sec = Section(data.get("calibration"), "calibration", src, "measurement")
        if "calibration" not in data:
            raise CompareError(f"{src}: needs a [calibration] table (pixel_size_mm, injector_px)")
        px = cal_sec.number("pixel_size_mm", None, gt=0)
        inj = cal_sec.vector("injector_px", 2, None)
        if px is None or inj is None:
            raise CompareError(f"{src}: calibration needs pixel_size_mm and injector_px")
        ax = cal_sec.vector("axis_px", 2, (1.0, 0.0), unit=True)
        mir = cal_sec.get("mirrored", False)
        if not isinstance(mir, bool):
            raise cal_sec.err("mirrored", f"must be true or false, got {mir!r}")
        cal_sec.done()
        cal = Calibration(px * 1e-3, inj, ax, mir, names={
            "pixel_size_m": f"{src}: calibration.pixel_size_mm",
            "injector_px": f"{src}: calibration.injector_px",
            "axis_px": f"{src}: calibration.axis_px"})
        bits = top.number("bit_depth", None, ge=1, le=32, integer=True, allow_none=True)
        bg = top.get("background", None)
        if bg is not None and not isinstance(bg, str):
            raise top.err("background", "must be a file name")
        top.get("name", None)
        top.get("description", None)
        images = top.get("images", None)
        tlist = top.get("time", None)
        top.done(subsections=("calibration",))
    except SceneError as exc:
        raise CompareError(str(exc)) from None
    bgp = (base / bg) if bg else None
    if (images is None) == (tlist is None):
        raise CompareError(f"{src}: give either images = 'pattern with <time>' or [[time]] tables")
    if images is not None:
        if not isinstance(images, str):
            raise CompareError(f"{src}: images must be a glob pattern string")
        m = measurement_from_pattern(str(base / images), cal, background=bgp, bit_depth=bits,
                                     argname=f"{src}: images")
        return replace(m, source=src)
    if not isinstance(tlist, list) or not tlist:
        raise CompareError(f"{src}: [[time]] must be a non-empty array of tables")
    times, shots = [], []
    for k, item in enumerate(tlist):
        sec = Section(item, f"time[{k}]", src, "measurement")
        try:
            t = sec.number("time_s", None, ge=0)
            pat = sec.string("images", "")
            sec.done()
        except SceneError as exc:
            raise CompareError(str(exc)) from None
        if t is None:
            raise CompareError(f"{src}: time[{k}].time_s is missing")
        times.append(float(t))
        shots.append(tuple(_frames.expand_pattern(str(base / pat))))
    for i in range(len(times)):  # the readers' same-time rule: 0.001 and 0.0010000001 are one
        for j in range(i):
            if same_time(times[i], times[j]):
                raise CompareError(f"{src}: time[{j}] and time[{i}] ({times[j]:g} and {times[i]:.10g} s) "
                                   "are the same snapshot time; list each time once in [[time]]")
    seen = {}
    for k, files in enumerate(shots):  # one camera frame is of one time
        for f in files:
            key = os.path.realpath(f)
            if key in seen and seen[key] != k:
                raise CompareError(f"{src}: {f} is listed for time[{seen[key]}] ({times[seen[key]]:g} s) and for "
                                   f"time[{k}] ({times[k]:g} s); each shot belongs to one time")
            seen[key] = k
    order = np.argsort(times)
    return Measurement(tuple(times[i] for i in order), tuple(shots[i] for i in order), cal, bgp, bits, src)
