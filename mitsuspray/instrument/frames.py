"""Camera frames from disk: one file or a set of shots, read robustly.

:func:`read_frames` reads every frame a file holds -- a TIFF (one page or a multi-page stack, also
one written page by page; 8/12/16-bit integer or float), PNG (8/16-bit), EXR (float), or NumPy
``.npy`` (2-D, or a 3-D stack ``(frames, rows, cols)``) -- as float64 with what is known of the recording: the
container's integer type, the bit depth, and the count at which the camera saturates.
:func:`read_shot_set` reads a set of files (a glob pattern or a list) and checks that they are
one measurement: every frame the same size and bit depth, none constant (a frame whose every
pixel holds one value carries no image: a missed trigger, a closed shutter).  Every error
names the file.

Bit depth and saturation
------------------------
Cameras store 12-bit data in 16-bit TIFF containers, so the container does not tell the bit
depth.  It is taken from (first found): what the file says -- a ``"bit_depth"`` entry of a JSON
ImageDescription (written by ``mitsuspray render --frames``), the TIFF BitsPerSample tag when
it is below the container's size; the ``bit_depth`` argument (e.g. ``--bit-depth 12``), for
files that do not say, and never above what the integer type holds (an 8-bit file is 8-bit
whatever the argument); the integer type (8 or 16).  Float images have no saturation level.
A pixel at ``2**bit_depth - 1`` is saturated.

A 10-, 12- or 14-bit camera saved as a plain 16-bit file (no bit-depth tag, no argument) would
otherwise be read as 16-bit, and its saturated pixels, at 1023, 4095 or 16383, would pass as
unsaturated.  So where the bit depth comes from the container alone, :func:`read_shot_set`
looks for the pile-up that clipping leaves (:func:`pile_up_bit_depth`): when the largest count
of the whole set is ``2**k - 1`` for k in :data:`PILEUP_BITS`, at least :data:`PILEUP_MIN_PX`
pixels sit exactly there, and at least :data:`PILEUP_RATIO` times as many as one count below,
the set is taken as ``k``-bit, those pixels are saturated, and ``bit_depth_from`` says
``"pile-up"``.  A stated bit depth (the file's, or the argument: ``--bit-depth 16``) is never
overridden.
"""

from __future__ import annotations

import glob as _glob
import json
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Sequence

import numpy as np

from mitsuspray import _lazy
from mitsuspray._files import atomic_path
from mitsuspray.analysis import ImageAnalysisError, read_exr_image

tifffile = _lazy.load("tifffile")
iio = _lazy.load("imageio.v3")
PIL_Image = _lazy.load("PIL.Image")

__all__ = ["FrameError", "FrameStack", "ShotSet", "read_frames", "read_shot_set", "declared_shape",
           "IMAGE_SUFFIXES", "write_tiff_frames", "PILEUP_BITS", "PILEUP_MIN_PX", "PILEUP_RATIO",
           "pile_up_bit_depth"]

IMAGE_SUFFIXES = (".tif", ".tiff", ".png", ".exr", ".npy", ".jpg", ".jpeg", ".bmp")


class FrameError(ValueError):
    """A camera frame or shot set that cannot be used (names the file and what is wrong)."""


@dataclass(eq=False)
class FrameStack:
    """Every frame of one file.

    frames : (n, rows, cols) float64 counts (or radiance for float files).
    source : the file.  dtype : the stored type (``"uint16"``, ``"float32"``, ...).
    bit_depth : ADC bits (None for float data).  saturation : count of a saturated pixel, or None.
    bit_depth_from : where the bit depth came from: ``"file"`` (a tag of the file),
    ``"argument"``, ``"container"`` (the integer type alone) or None (float data).
    """

    frames: np.ndarray
    source: str
    dtype: str
    bit_depth: int | None
    saturation: float | None
    bit_depth_from: str | None = None

    def __len__(self) -> int:
        return int(self.frames.shape[0])


def _check_stack(arr: np.ndarray, path: Path) -> np.ndarray:
    if arr.ndim == 2:
        arr = arr[None]
    if arr.ndim != 3:
        raise FrameError(f"{path}: expected a 2-D image or a stack of 2-D frames, got shape {arr.shape}")
    if arr.size == 0 or min(arr.shape[1:]) < 1:
        raise FrameError(f"{path}: the image is empty (shape {arr.shape})")
    out = np.asarray(arr, dtype=np.float64)
    bad = ~np.isfinite(out)
    if bad.any():
        k, r, c = np.argwhere(bad)[0]
        raise FrameError(f"{path}: {int(bad.sum())} non-finite pixel(s), first in frame {k} at row {r}, col {c}")
    return out


def _bits_of_dtype(dtype: np.dtype) -> int | None:
    if dtype.kind in "ui":
        return int(dtype.itemsize * 8)
    return None


def _tiff_bits(page, dtype: np.dtype) -> int | None:
    """The bit depth a TIFF page states: a JSON ImageDescription's ``bit_depth``, else a
    BitsPerSample below the integer container's size; None where it states neither."""
    desc = getattr(page, "description", "") or ""
    bps = getattr(page, "bitspersample", None)
    bits = None
    try:
        meta = json.loads(desc) if desc.strip().startswith("{") else {}
        bits = int(meta["bit_depth"]) if "bit_depth" in meta else None
    except (ValueError, TypeError, KeyError):
        bits = None
    if bits is None and isinstance(bps, int) and dtype.kind in "ui" and bps < 8 * dtype.itemsize:
        bits = bps
    return bits


def _series_frames(data: np.ndarray, axes: str) -> np.ndarray:
    """One TIFF series as frames: colour samples averaged (a monochrome camera), leading axes flattened."""
    if "S" in axes:  # colour samples: average R, G, B (a monochrome camera); drop alpha
        s = axes.index("S")
        data = np.moveaxis(data, s, -1)
        data = data[..., :3].astype(np.float64).mean(axis=-1) if data.shape[-1] >= 3 else data[..., 0]
    if data.ndim > 3:  # e.g. TZYX: all leading axes are frames
        data = data.reshape((-1,) + data.shape[-2:])
    return data


def _read_tiff(path: Path):
    """Every page of every series: a file written page by page (one series per page) is a
    stack like one written as a multi-page series.  Series that differ in frame shape, type
    or stated bit depth are an error naming the file."""
    TiffFile = tifffile.TiffFile  # a missing tifffile is an ImportError, not an unreadable file
    parts = []  # (frames, stored dtype, stated bits) per series
    try:
        with TiffFile(str(path)) as tif:
            for series in tif.series:
                data = np.asarray(series.asarray())
                parts.append((_series_frames(data, series.axes), data.dtype,
                              _tiff_bits(series.pages[0], data.dtype)))
    except Exception as exc:  # tifffile raises many types for corrupt/unsupported files
        raise FrameError(f"{path}: cannot read as a TIFF ({type(exc).__name__}: {exc}); packed "
                         "12-bit TIFFs need the imagecodecs package") from None
    if not parts:
        raise FrameError(f"{path}: the TIFF holds no image")
    data, dtype, bits = parts[0]
    for k, (d, t, b) in enumerate(parts[1:], 1):
        for what, mine, first in (("frame shape", d.shape[-2:], data.shape[-2:]), ("type", t, dtype),
                                  ("stated bit depth", b, bits)):
            if mine != first:
                raise FrameError(f"{path}: TIFF series {k} has {what} {mine}, series 0 has {first}; "
                                 "the pages of one file must be frames of one camera")
    if len(parts) > 1:
        data = np.concatenate([d if d.ndim == 3 else d[None] for d, _, _ in parts])
    return data, bits


def _read_plain(path: Path):
    imread = iio.imread  # a missing imageio is an ImportError, not an unreadable file
    try:
        data = imread(str(path))
    except Exception as exc:  # imageio raises many types for unreadable files
        raise FrameError(f"{path}: cannot read as an image ({type(exc).__name__}: {exc})") from None
    data = np.asarray(data)
    dtype = data.dtype
    if data.ndim == 3 and data.shape[2] in (2, 3, 4):  # grey+alpha / RGB(A): a mono camera
        data = data[..., :3].astype(np.float64).mean(axis=2) if data.shape[2] >= 3 else data[..., 0]
    return data, dtype


def declared_shape(path: str | os.PathLike) -> tuple[int, int, int] | None:
    """(frames, rows, cols) a file declares in its header, without decoding its pixels (TIFF,
    NumPy, PNG/JPEG/BMP); None where the header cannot tell (EXR, unreadable files: reading
    them names the problem)."""
    path = Path(path)
    suffix = path.suffix.lower()
    try:
        if suffix in (".tif", ".tiff"):
            with tifffile.TiffFile(str(path)) as tif:
                shapes = [tuple(int(n) for n, a in zip(se.shape, se.axes) if a != "S") for se in tif.series]
            if not shapes or any(len(sh) < 2 or sh[-2:] != shapes[0][-2:] for sh in shapes):
                return None  # reading the file names the problem
            shape = (sum(int(np.prod(sh[:-2], dtype=np.int64)) for sh in shapes),) + shapes[0][-2:]
        elif suffix == ".npy":
            shape = tuple(int(n) for n in np.load(path, mmap_mode="r", allow_pickle=False).shape)
        elif suffix in (".png", ".jpg", ".jpeg", ".bmp"):
            with PIL_Image.open(path) as im:  # reads the header only
                shape = (int(im.size[1]), int(im.size[0]))
        else:
            return None
    except Exception:  # noqa: BLE001  (reading the file reports what is wrong with it)
        return None
    if len(shape) < 2:
        return None
    n = int(np.prod(shape[:-2], dtype=np.int64)) if len(shape) > 2 else 1
    return n, shape[-2], shape[-1]


def read_frames(path: str | os.PathLike, *, bit_depth: int | None = None) -> FrameStack:
    """Read every frame of ``path`` (see the module docstring for formats and bit depth).

    Raises ``FileNotFoundError`` for a missing file and :class:`FrameError` (a ``ValueError``)
    naming the file for anything unreadable, empty, non-finite or not 2-D frames.
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"image file not found: {path}")
    suffix = path.suffix.lower()
    stored_bits = None
    if suffix in (".tif", ".tiff"):
        raw, stored_bits = _read_tiff(path)
        dtype = raw.dtype
    elif suffix == ".npy":
        try:
            raw = np.load(path, allow_pickle=False)
        except Exception as exc:
            raise FrameError(f"{path}: cannot read as a NumPy array ({type(exc).__name__}: {exc})") from None
        dtype = raw.dtype
        if dtype.kind not in "uif":
            raise FrameError(f"{path}: NumPy array of type {dtype} is not an image")
    elif suffix == ".exr":
        try:
            raw = np.asarray(read_exr_image(path))
        except ImageAnalysisError as exc:
            raise FrameError(str(exc)) from None
        except Exception as exc:
            raise FrameError(f"{path}: cannot read as an EXR ({type(exc).__name__}: {exc})") from None
        dtype = np.dtype(np.float32)
    else:
        raw, dtype = _read_plain(path)
    frames = _check_stack(np.asarray(raw), path)
    container = _bits_of_dtype(np.dtype(dtype))
    if container is None:  # float data: no ADC range unless stated
        bits, origin = bit_depth, None if bit_depth is None else "argument"
    elif stored_bits is not None:  # the file says: the argument is for files that do not
        bits, origin = stored_bits, "file"
    elif bit_depth is not None:
        bits, origin = min(int(bit_depth), container), "argument"
    else:
        bits, origin = container, "container"
    if bits is not None:
        if not 1 <= int(bits) <= 32:
            raise FrameError(f"{path}: bit depth {bits} outside 1..32")
        top = float((1 << int(bits)) - 1)
        if frames.max() > top:
            raise FrameError(f"{path}: holds counts up to {frames.max():g}, above the {bits}-bit "
                             f"maximum {top:g}; give the right bit depth")
        sat = top
    else:
        sat = None
    return FrameStack(frames=frames, source=str(path), dtype=str(np.dtype(dtype)),
                      bit_depth=None if bits is None else int(bits), saturation=sat, bit_depth_from=origin)


@dataclass(eq=False)
class ShotSet:
    """The shots of one measurement time.

    shots : (n, rows, cols) float64; sources : the file (and ``#page``) of each shot;
    bit_depth, saturation : as in :class:`FrameStack`; saturated_px : (n,) saturated pixels
    per shot (0 where the saturation level is unknown).  bit_depth_from : as in
    :class:`FrameStack`, or ``"pile-up"`` where the bit depth was read from the counts piled up
    at the top of a smaller ADC range (module docstring).
    """

    shots: np.ndarray
    sources: list[str]
    bit_depth: int | None
    saturation: float | None
    saturated_px: np.ndarray
    bit_depth_from: str | None = None

    def __len__(self) -> int:
        return int(self.shots.shape[0])


def expand_pattern(pattern: str | os.PathLike) -> list[Path]:
    """Files of a glob pattern (or a folder: its image files), sorted; error when none."""
    p = Path(pattern)
    if p.is_dir():
        files = sorted(f for f in p.iterdir() if f.is_file() and f.suffix.lower() in IMAGE_SUFFIXES)
        if not files:
            raise FrameError(f"{p}: the folder holds no image files ({', '.join(IMAGE_SUFFIXES)})")
        return files
    files = sorted(Path(f) for f in _glob.glob(str(pattern)) if Path(f).is_file())
    if not files:
        parent = p.parent
        why = (f"folder {parent} does not exist" if not parent.exists() else
               f"folder {parent} is empty" if parent.is_dir() and not any(parent.iterdir()) else
               "no file matches")
        raise FrameError(f"{pattern}: no image files ({why})")
    return files


#: ADC bit depths that cameras store in 16-bit containers, looked for in the pile-up at the top.
PILEUP_BITS = (10, 12, 14)
#: Pixels of a set that must sit at ``2**k - 1`` for a pile-up (chosen: noise puts the largest of
#: a set on one or two pixels; a clipped spray core spans tens to thousands).
PILEUP_MIN_PX = 8
#: ...and how many times the count one below: clipping gathers every brighter pixel on the top
#: value, a smooth peak that just reaches it spreads over both (chosen).
PILEUP_RATIO = 2.0


def pile_up_bit_depth(frames: np.ndarray) -> tuple[int, int] | None:
    """``(k, n)`` when ``frames`` (counts, any shape) look clipped at ``2**k - 1`` for k in
    :data:`PILEUP_BITS`: their maximum is that value and ``n`` pixels sit on it, at least
    :data:`PILEUP_MIN_PX` and :data:`PILEUP_RATIO` x those one count below; else None."""
    arr = np.asarray(frames)
    if arr.size == 0:
        return None
    top = float(arr.max())
    for k in PILEUP_BITS:
        if top == float((1 << k) - 1):
            n_top, n_below = int((arr == top).sum()), int((arr == top - 1.0).sum())
            if n_top >= PILEUP_MIN_PX and n_top >= PILEUP_RATIO * n_below:
                return k, n_top
            return None
    return None


def read_shot_set(files: str | os.PathLike | Sequence, *, bit_depth: int | None = None) -> ShotSet:
    """Read a set of shots (pattern, folder or list of files; multi-page files give several).

    Every frame must have the shape and bit depth of the first; a constant frame is an error.
    Where every file's bit depth comes from its 16-bit container alone, a pile-up at the top
    of a 10-, 12- or 14-bit range sets the bit depth (module docstring).
    """
    paths = expand_pattern(files) if isinstance(files, (str, os.PathLike)) else [Path(f) for f in files]
    if not paths:
        raise FrameError("no image files given")
    declared = [declared_shape(p) for p in paths]
    # one float64 stack, filled file by file (a list of frames and its np.stack held both)
    n_decl = sum(d[0] for d in declared) if all(d is not None for d in declared) else None
    arr, shots, sources = None, [], []
    first, origins = None, set()
    for path in paths:
        st = read_frames(path, bit_depth=bit_depth)
        if first is None:
            first = st
            if n_decl is not None and declared[0][1:] == st.frames.shape[1:]:
                arr = np.empty((n_decl,) + st.frames.shape[1:])
        if st.frames.shape[1:] != first.frames.shape[1:]:
            raise FrameError(f"{path}: frame size {st.frames.shape[2]}x{st.frames.shape[1]} px (cols x rows) "
                             f"differs from {first.source}'s {first.frames.shape[2]}x{first.frames.shape[1]}")
        origins.add(st.bit_depth_from)
        if st.bit_depth != first.bit_depth or (st.bit_depth is None) != (first.bit_depth is None):
            raise FrameError(f"{path}: bit depth {st.bit_depth or st.dtype} differs from "
                             f"{first.source}'s {first.bit_depth or first.dtype}")
        for k, fr in enumerate(st.frames):
            name = f"{path}#{k}" if len(st) > 1 else str(path)
            if float(fr.max()) == float(fr.min()):
                raise FrameError(f"{name}: every pixel holds {fr.max():g}: an all-dark (or constant) "
                                 "frame carries no image (missed trigger?); remove it")
            i = len(sources)
            if arr is not None and i < len(arr):
                arr[i] = fr
            else:  # a header that did not tell (or told less): keep the frames and stack them at the end
                shots.append(fr)
            sources.append(name)
        del st
    if arr is None:
        arr = np.stack(shots)
    elif len(sources) != len(arr):
        arr = np.concatenate([arr[:min(len(arr), len(sources))], np.asarray(shots).reshape((-1,) + arr.shape[1:])])
    bits, saturation, origin = first.bit_depth, first.saturation, first.bit_depth_from
    if origins == {"container"} and bits == 16:
        pile = pile_up_bit_depth(arr)
        if pile is not None:
            bits, saturation, origin = pile[0], float((1 << pile[0]) - 1), "pile-up"
    sat = [int((fr >= saturation).sum()) if saturation is not None else 0 for fr in arr]
    return ShotSet(shots=np.asarray(arr, dtype=np.float64), sources=sources, bit_depth=bits,
                   saturation=saturation, saturated_px=np.asarray(sat, dtype=np.int64), bit_depth_from=origin)


def write_tiff_frames(path: str | os.PathLike, frames: np.ndarray, *, bit_depth: int,
                      metadata: dict | None = None) -> Path:
    """Write one 16-bit TIFF (``frames`` (rows, cols), or a stack -> a multi-page TIFF),
    atomically, with a JSON ImageDescription holding ``bit_depth`` and ``metadata``."""
    arr = np.asarray(frames)
    if arr.dtype != np.uint16:
        if arr.min() < 0 or arr.max() > 65535:
            raise FrameError(f"{path}: counts outside the 16-bit range [0, 65535]")
        arr = np.rint(arr).astype(np.uint16)
    desc = json.dumps({"bit_depth": int(bit_depth), **(metadata or {})})
    with atomic_path(path) as tmp:
        tifffile.imwrite(str(tmp), arr, description=desc, metadata=None, photometric="minisblack")
    return Path(path)
