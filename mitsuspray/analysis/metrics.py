"""Image error of one image against a reference (NRMSE and SSIM) and the per-pixel noise of a
sampled render from two independent seeds."""

from __future__ import annotations


import numpy as np

from mitsuspray import _lazy
from mitsuspray.analysis.frame import ImageAnalysisError
from mitsuspray.analysis.reading import as_image

skimage_metrics = _lazy.load("skimage.metrics")
ndimage = _lazy.load("scipy.ndimage")

__all__ = ["image_errors", "pixel_noise"]


def image_errors(image, reference, *, normalise: str = "max") -> dict:
    """Image error of ``image`` against ``reference`` (same shape).

    Parameters
    ----------
    image : array_like
        (rows, cols) image.
    reference : array_like
        (rows, cols) reference image, same unit as ``image``.
    normalise : {"max", None}, default "max"
        Scale both to unit maximum first (shortcut models are only proportional to the
        radiance), or compare them as they are (``incoherent`` and renders are absolute).

    Returns
    -------
    dict
        ``nrmse`` = ``||a - b||_2 / ||b||_2`` and ``ssim`` (structural similarity [1]_,
        ``skimage.metrics.structural_similarity``, data range 1 after scaling, else the
        reference's range). [dimensionless]

    References
    ----------
    .. [1] Z. Wang, A. C. Bovik, H. R. Sheikh and E. P. Simoncelli, "Image quality assessment:
           from error visibility to structural similarity", *IEEE Transactions on Image
           Processing* 13(4), 600-612, 2004.
    """
    a = as_image(image, "image")
    b = as_image(reference, "reference")
    if a.shape != b.shape:
        raise ImageAnalysisError(f"image shape {a.shape} differs from reference shape {b.shape}")
    if normalise == "max":
        am, bm = float(a.max()), float(b.max())
        if bm <= 0:
            raise ImageAnalysisError("reference image is all dark; image errors undefined")
        a = a / am if am > 0 else a
        b = b / bm
        rng = 1.0
    elif normalise is None:
        rng = float(b.max() - b.min())
        if rng <= 0:
            raise ImageAnalysisError("reference image is uniform; image errors undefined")
    else:
        raise ImageAnalysisError(f"normalise must be 'max' or None, got {normalise!r}")
    nb = float(np.linalg.norm(b))
    nrmse = float(np.linalg.norm(a - b) / nb) if nb > 0 else float("nan")
    win = min(7, min(a.shape) - (1 - min(a.shape) % 2))
    ssim = _ssim(a, b, rng, max(win, 3)) if min(a.shape) >= 3 else float("nan")
    return {"nrmse": nrmse, "ssim": ssim}


#: Rows of the SSIM map computed at a time: scikit-image holds about a dozen float64 arrays of
#: the image's size while it computes one; in strips (with the window's halo) they stay small.
SSIM_STRIP_ROWS = 256


def _ssim(a: np.ndarray, b: np.ndarray, data_range: float, win: int) -> float:
    """scikit-image's mean SSIM (the map cropped by half a window on each side, then averaged),
    computed over strips of rows: each strip carries the window's halo, so every value of the
    cropped map comes from the same neighbourhood as in one call on the whole image."""
    pad = (win - 1) // 2
    rows = a.shape[0]
    if rows <= SSIM_STRIP_ROWS + 2 * pad:
        return float(skimage_metrics.structural_similarity(a, b, data_range=data_range, win_size=win))
    total, count = 0.0, 0
    for r0 in range(pad, rows - pad, SSIM_STRIP_ROWS):
        r1 = min(r0 + SSIM_STRIP_ROWS, rows - pad)
        _, smap = skimage_metrics.structural_similarity(a[r0 - pad:r1 + pad], b[r0 - pad:r1 + pad],
                                                        data_range=data_range, win_size=win, full=True)
        block = smap[pad:pad + (r1 - r0), pad:smap.shape[1] - pad]
        total += float(block.sum(dtype=np.float64))
        count += block.size
    return total / count


def pixel_noise(a, b, *, smooth_px: float = 2.0, fraction: float = 0.05) -> float:
    """RMS relative per-pixel noise of ONE render, from two renders ``a`` and ``b`` of the same
    scene with independent seeds (same settings).

    Over the spray -- the pixels where the mean ``m = (a + b) / 2``, blurred by a Gaussian of
    sigma ``smooth_px`` pixels, is above ``fraction`` of its maximum (and ``m > 0``) -- it is
    ``sqrt(mean(((a - b) / m)^2) / 2)``: the difference of two independent renders has twice
    one render's variance, so this is ``(a - b) / (2 m) x sqrt(2)`` in RMS.

    Parameters
    ----------
    a, b : array_like
        (rows, cols) images, same shape and unit, non-negative.
    smooth_px : float, default 2
        Gaussian sigma (pixels) of the blur that selects the spray. [px]
    fraction : float, default 0.05
        The spray is where the blurred mean exceeds this fraction of its maximum. (0 < fraction < 1)

    Returns
    -------
    float
        The relative noise, a fraction (0.03 = 3 % per pixel). [dimensionless]
    """
    a = as_image(a, "a")
    b = as_image(b, "b")
    if a.shape != b.shape:
        raise ImageAnalysisError(f"pixel_noise: image a's shape {a.shape} differs from image b's {b.shape}")
    s, f = _real(smooth_px), _real(fraction)
    if not (np.isfinite(s) and s >= 0):
        raise ImageAnalysisError(f"pixel_noise: smooth_px must be a finite number >= 0, got {smooth_px!r}")
    if not 0 < f < 1:
        raise ImageAnalysisError(f"pixel_noise: fraction must be in (0, 1), got {fraction!r}")
    m = 0.5 * (a + b)
    blur = ndimage.gaussian_filter(m, s)
    if not float(blur.max()) > 0:
        raise ImageAnalysisError("pixel_noise: both images are dark; their relative noise is undefined")
    k = (blur > f * float(blur.max())) & (m > 0)  # relative noise needs m > 0
    return float(np.sqrt(np.mean(((a - b)[k] / m[k]) ** 2) / 2))


def _real(x) -> float:
    """``x`` as a float, NaN for anything that is not a real number (bools included)."""
    if isinstance(x, (bool, np.bool_)):
        return float("nan")
    try:
        return float(x)
    except (TypeError, ValueError):
        return float("nan")
