"""Images in: any camera or rendered image as one finite float64 (rows, cols) array."""

from __future__ import annotations

import os
import warnings
from pathlib import Path

import numpy as np

from mitsuspray import _lazy
from mitsuspray.io.images import ImageFileError, read_exr
from mitsuspray.analysis.frame import ImageAnalysisError

skimage_io = _lazy.load("skimage.io")

__all__ = ["as_image", "read_image", "read_exr_image"]


def as_image(image, name: str = "image") -> np.ndarray:
    arr = np.asarray(image)
    if arr.ndim == 3 and arr.shape[2] in (1, 2, 3, 4):
        # colour / alpha channels: drop alpha, average the colour channels (a mono camera).
        arr = arr[..., :3] if arr.shape[2] >= 3 else arr[..., :1]
        arr = arr.astype(np.float64).mean(axis=2)
    if arr.ndim != 2:
        raise ImageAnalysisError(f"{name}: expected a 2-D image (rows, cols), got shape {arr.shape}")
    if arr.size == 0:
        raise ImageAnalysisError(f"{name}: the image is empty (shape {arr.shape})")
    arr = np.asarray(arr, dtype=np.float64)
    bad = ~np.isfinite(arr)
    if bad.any():
        r, c = np.argwhere(bad)[0]
        raise ImageAnalysisError(f"{name}: {int(bad.sum())} non-finite pixel(s), first at row {r}, col {c}")
    return arr


def read_image(path: str | os.PathLike) -> np.ndarray:
    """Read a camera or rendered image as float64 (rows, cols).

    Parameters
    ----------
    path : str or os.PathLike
        PNG/TIFF/JPEG/BMP (scikit-image; 16-bit camera TIFFs keep their counts), EXR
        (:func:`mitsuspray.io.images.read_exr`, the ``OpenEXR`` package; Mitsuba is not
        imported) or ``.npy``.

    Returns
    -------
    numpy.ndarray
        (rows, cols) float64 image in the file's unit (counts or radiance); colour images are
        averaged over R, G, B (a monochrome camera).

    Raises
    ------
    FileNotFoundError
        The file does not exist.
    ImageAnalysisError
        Anything that is not one 2-D finite image.
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"image file not found: {path}")
    suffix = path.suffix.lower()
    if suffix == ".npy":
        return as_image(np.load(path, allow_pickle=False), str(path))
    if suffix == ".exr":
        return as_image(read_exr_image(path), str(path))
    imread = skimage_io.imread  # a missing scikit-image is an ImportError, not an unreadable file
    try:
        with warnings.catch_warnings():
            # imageio imports its legacy DICOM plugin while it looks for a reader and warns
            # that the plugin is deprecated: nothing a caller of read_image can act on
            warnings.filterwarnings("ignore", message="The legacy `DICOM` plugin", category=DeprecationWarning)
            data = imread(str(path))
    except Exception as exc:  # imageio raises many types for unreadable files
        raise ImageAnalysisError(f"{path}: cannot read as an image ({type(exc).__name__}: {exc})") from None
    return as_image(data, str(path))


def read_exr_image(path: Path) -> np.ndarray:
    """Read an OpenEXR image without starting Mitsuba.

    Parameters
    ----------
    path : pathlib.Path
        EXR file.

    Returns
    -------
    numpy.ndarray
        The image's pixels, in the file's unit (renders: radiance per unit sheet irradiance).

    Raises
    ------
    ImageAnalysisError
        The file cannot be read as an EXR image (the message names it).
    """
    try:
        return read_exr(path)
    except ImageFileError as exc:
        raise ImageAnalysisError(str(exc)) from None
