"""Image files without Mitsuba: float OpenEXR (the ``OpenEXR`` package) and PNG previews.

Renders are written and camera images read here, so that analysing an image never imports
Mitsuba or Dr.Jit. :func:`write_exr` stores one float32 luminance channel ``Y`` (radiance,
W m^-2 sr^-1, as :mod:`mitsuspray.engine` computes it); :func:`read_exr` reads any scanline or
tiled EXR with a ``Y`` channel or ``R``/``G``/``B`` channels (averaged: a monochrome camera).
:func:`write_png_preview` is the one tone map of every PNG preview (renders, batch images).
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from mitsuspray import _lazy
from mitsuspray._files import atomic_path

OpenEXR = _lazy.load("OpenEXR")
mpimg = _lazy.load("matplotlib.image")

__all__ = ["ImageFileError", "read_exr", "write_exr", "TONE_MAP", "tone_map", "write_png_preview"]


class ImageFileError(ValueError):
    """An image file that cannot be read or an image that cannot be written (names the file)."""


def _openexr():
    try:
        return _lazy.resolve(OpenEXR)
    except ImportError:
        raise ImageFileError("reading or writing EXR needs the OpenEXR package "
                             "(pip install OpenEXR)") from None


def write_exr(path: str | os.PathLike, image: np.ndarray, *, atomic: bool = True) -> Path:
    """Write ``image`` (rows, cols) as a one-channel (``Y``) float32 EXR.

    Parameters
    ----------
    path : output file; must end in ``.exr`` when ``atomic``.
    image : finite 2-D array (radiance, W m^-2 sr^-1, or any float quantity); stored as float32.
    atomic : write a temporary file beside ``path`` and rename it when complete (default);
        False writes ``path`` itself, under any name (for a caller that renames several files
        together, e.g. :func:`mitsuspray.engine.save_render`).

    Returns
    -------
    The path written.
    """
    path = Path(path)
    if atomic and path.suffix.lower() != ".exr":
        raise ImageFileError(f"{path}: an EXR file name must end in .exr")
    img = np.asarray(image)
    if img.ndim != 2 or img.size == 0:
        raise ImageFileError(f"{path}: expected a non-empty 2-D image, got shape {img.shape}")
    if not np.isfinite(img).all():
        raise ImageFileError(f"{path}: the image holds {int((~np.isfinite(img)).sum())} non-finite pixel(s)")
    exr = _openexr()
    header = {"compression": exr.ZIP_COMPRESSION, "type": exr.scanlineimage}
    data = np.ascontiguousarray(img, dtype=np.float32)
    if not atomic:
        with exr.File(header, {"Y": data}) as f:
            f.write(str(path))
        return path
    with atomic_path(path) as tmp:
        with exr.File(header, {"Y": data}) as f:
            f.write(str(tmp))
    return path


def read_exr(path: str | os.PathLike) -> np.ndarray:
    """Read an EXR file as a float64 (rows, cols) image.

    The ``Y`` channel when present, else the mean of ``R``, ``G`` and ``B`` (or of those
    present); an RGB(A) channel stored interleaved is averaged over its colour components.
    Raises ``FileNotFoundError`` for a missing file and :class:`ImageFileError` for a file that
    is not a readable EXR or holds none of these channels.
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"image file not found: {path}")
    exr = _openexr()
    try:
        with exr.File(str(path)) as f:
            channels = {name: np.array(ch.pixels) for name, ch in f.channels().items()}
    except Exception as exc:  # the OpenEXR bindings raise RuntimeError/OSError/ValueError
        raise ImageFileError(f"{path}: cannot read as EXR ({type(exc).__name__}: {exc})") from None
    if "Y" in channels:
        plane = channels["Y"]
    elif "RGB" in channels or "RGBA" in channels:  # the bindings merge R, G, B (A) into one
        rgb = channels.get("RGB", channels.get("RGBA"))
        plane = rgb[..., :3].astype(np.float64).mean(axis=-1)
    else:
        planes = [channels[c] for c in ("R", "G", "B") if c in channels]
        if not planes:
            raise ImageFileError(f"{path}: EXR has none of the channels Y, R, G, B "
                                 f"(has {', '.join(sorted(channels))})")
        plane = np.mean([p.astype(np.float64) for p in planes], axis=0)
    plane = np.asarray(plane, dtype=np.float64)
    if plane.ndim != 2:
        raise ImageFileError(f"{path}: expected a 2-D image, got shape {plane.shape}")
    return plane


#: Tone map of every PNG preview (also written into a render's sidecar).
TONE_MAP = ("linear, scaled so the 99.5th percentile of the image maps to 1, clipped to [0, 1], "
            "then gamma 1/2.2, 8 bit grey")


def tone_map(image: np.ndarray) -> tuple[np.ndarray, float]:
    """8-bit preview of ``image`` and the value that maps to white (see :data:`TONE_MAP`).

    Non-finite pixels are shown black; when the 99.5th percentile is not positive (a sparse
    image), the maximum maps to white (1 for an all-dark image).
    """
    img = np.asarray(image, float)
    img = np.where(np.isfinite(img), img, 0.0)
    white = float(np.percentile(img, 99.5)) if img.size else 1.0
    if not white > 0:
        white = float(img.max()) if img.size and img.max() > 0 else 1.0
    v = np.clip(img / white, 0.0, 1.0) ** (1.0 / 2.2)
    return np.round(v * 255).astype(np.uint8), white


def write_png_preview(path: str | os.PathLike, image: np.ndarray, *, atomic: bool = True) -> float:
    """Write the :func:`tone_map` preview of ``image`` as an 8-bit grey PNG; returns the value
    that maps to white. ``atomic`` as in :func:`write_exr`."""
    png, white = tone_map(image)
    path = Path(path)
    if not atomic:
        mpimg.imsave(path, png, cmap="gray", vmin=0, vmax=255, format="png")
        return white
    with atomic_path(path) as tmp:
        mpimg.imsave(tmp, png, cmap="gray", vmin=0, vmax=255, format="png")
    return white
